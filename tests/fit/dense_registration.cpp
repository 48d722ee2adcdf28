// Dense registration against ground truth on generated characters: from the
// reference pose to targets up to 30° and 20 px away per layer.
#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/fit/dense_registration.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>

#include "../support/fit_truth.hpp"

using namespace lpuppet;

namespace {
using test::visible_error;

PoseRanges up_to_30_degrees() {
  PoseRanges r;
  r.limb = 30.0 * 3.14159265358979 / 180;
  r.body_rotation = 15.0 * 3.14159265358979 / 180;
  r.translation = 20;
  r.scale_min = 0.9;
  r.scale_max = 1.1;
  return r;
}

// True correspondences: `per_layer` visible reference pixels of each layer and where they land.
std::vector<Correspondence> true_correspondences(const Puppet& p, const TruthFrame& f, int per_layer,
                                                 std::uint64_t seed) {
  std::vector<Correspondence> out;
  std::mt19937_64 rng(seed);
  for (int l = 0; l < p.layer_count(); ++l)
    for (int k = 0, n = 0; k < 200000 && n < per_layer; ++k) {
      const int x = static_cast<int>(rng() % static_cast<std::uint64_t>(f.alpha.width));
      const int y = static_cast<int>(rng() % static_cast<std::uint64_t>(f.alpha.height));
      if (f.validity(l, x, y) != TruthValidity::visible) continue;
      out.push_back({l, Vec2d(x, y), Vec2d(f.location[l](x, y, 0), f.location[l](x, y, 1)), 1.0});
      ++n;
    }
  return out;
}
}  // namespace

TEST_CASE("colour + ARAP + joints recover a bent deformable character to sub-pixel accuracy") {
  const GeneratedCharacter gc = make_character(CharacterKind::deformable, 4);
  const Puppet puppet = gc.built_puppet();
  std::mt19937_64 rng(21);
  for (int trial = 0; trial < 2; ++trial) {
    const Pose truth = random_pose(gc.truth, rng, up_to_30_degrees());
    const TruthFrame f = render_truth(gc.truth, truth, &puppet);
    const ColorTarget target = make_color_target(f.rgb, f.alpha, 4);
    const test::PixelError start = visible_error(puppet, Pose::reference(puppet), f);
    DenseRegistrationReport rep;
    const Pose fit = register_dense(puppet, Pose::reference(puppet), target, {}, {}, {}, &rep);
    const test::PixelError e = visible_error(puppet, fit, f);
    MESSAGE("deformable trial " << trial << ": start " << start.mean << " px, fitted " << e.mean << " px (max "
                                << e.max << "), " << rep.seconds << " s");
    CHECK(start.mean > 3.0);  // the target is really away from the start
    CHECK(e.mean < 0.5);
    CHECK(e.max < 3.0);
  }
}

TEST_CASE("with correspondences, articulated and mixed characters are recovered to sub-pixel accuracy") {
  for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::mixed}) {
    const GeneratedCharacter gc = make_character(kind, 4);
    const Puppet puppet = gc.built_puppet();
    std::mt19937_64 rng(21);
    for (int trial = 0; trial < 2; ++trial) {
      const Pose truth = random_pose(gc.truth, rng, up_to_30_degrees());
      const TruthFrame f = render_truth(gc.truth, truth, &puppet);
      const ColorTarget target = make_color_target(f.rgb, f.alpha, 4);
      const std::vector<Correspondence> corrs = true_correspondences(puppet, f, 20, 5 + trial);
      DenseRegistrationReport rep;
      const Pose fit = register_dense(puppet, Pose::reference(puppet), target, corrs, {}, {}, &rep);
      const test::PixelError e = visible_error(puppet, fit, f);
      MESSAGE(std::string(to_string(kind)) << " trial " << trial << ": fitted " << e.mean << " px (max " << e.max << "), "
                              << rep.seconds << " s");
      CHECK(e.mean < 0.2);
      // E_corrs is the mean over all correspondences (SPEC §2.2): the 20 of a
      // layer weigh 1/#layers of the term, and a few margin pixels stay ~3 px off.
      CHECK(e.max < 3.0);
    }
  }
}

TEST_CASE("turn_layer turns a layer's skinned shape about a point") {
  const GeneratedCharacter gc = make_character(CharacterKind::mixed, 2);
  const Puppet puppet = gc.built_puppet();
  for (const Layer& l : puppet.layers) {
    Eigen::VectorXd p = Eigen::VectorXd::Random(l.parameter_count()) * 0.3;
    const Eigen::VectorXd before = p;
    const Vec2d c(100, 150);
    turn_layer(l, 0.4, c, p.data());
    Eigen::Matrix<double, Eigen::Dynamic, 2> V0, V1;
    skin_vertices<double>(l, before.data(), V0);
    skin_vertices<double>(l, p.data(), V1);
    for (int v = 0; v < V0.rows(); ++v) {
      const Vec2d want = rotate<double>(0.4, Vec2d(V0.row(v).transpose()) - c) + c;
      CHECK((Vec2d(V1.row(v).transpose()) - want).norm() < 1e-9);
    }
  }
}

TEST_CASE("unexplained_pixels and coverage_reward: what the other layers leave to a layer") {
  const GeneratedCharacter gc = make_character(CharacterKind::articulated, 2);
  const Puppet puppet = gc.built_puppet();
  const Pose pose = Pose::reference(puppet);
  const Rendering r = render(puppet, pose);
  const ColorTarget target = make_color_target(r.color, r.alpha, 2);
  long character = 0;
  for (std::uint8_t a : r.alpha.data) character += a >= 128;
  // Every layer in place: nothing is left unexplained but a few edge pixels.
  const Mask none = unexplained_pixels(puppet, pose, {}, target);
  long left = 0;
  for (std::uint8_t m : none.data) left += m != 0;
  MESSAGE("all layers: " << left << " of " << character << " character pixels unexplained");
  CHECK(left < character / 100);
  // Without one limb: what is left is where that limb shows.
  int l = 1;
  long best = 0;
  for (int k = 1; k < puppet.layer_count(); ++k) {
    long n = 0;
    for (int v : r.layer.data) n += v == k;
    if (n > best) best = n, l = k;
  }
  const Mask left_for_l = unexplained_pixels(puppet, pose, {l}, target);
  long inter = 0, uni = 0;
  for (std::size_t i = 0; i < left_for_l.data.size(); ++i) {
    const bool a = left_for_l.data[i] != 0, b = r.layer.data[i] == l;
    inter += a && b;
    uni += a || b;
  }
  MESSAGE("without " << puppet.layers[l].name << ": IoU of the unexplained pixels and where it shows " << double(inter) / uni);
  CHECK(double(inter) / uni > 0.9);
  // The reward of the layer in place is nearly τ; turned away, much less.
  const MeshLocator locator(puppet.layers[l].mesh);
  const LayerColorPoints cp = color_points(puppet, l, locator, visible_reference_pixels(puppet, pose, l, r, locator));
  Eigen::VectorXd params = pose.layers[l];
  const double tau = 3.0;
  const double in_place = coverage_reward(puppet, cp, params.data(), 1.0, target, 0, left_for_l, tau);
  turn_layer(puppet.layers[l], 1.5, puppet.layers[l].joints.empty() ? Vec2d(150, 200) : puppet.layers[l].joints[0].at,
             params.data());
  const double turned = coverage_reward(puppet, cp, params.data(), 1.0, target, 0, left_for_l, tau);
  MESSAGE("coverage reward in place " << in_place << ", turned by 1.5 rad " << turned << " (tau " << tau << ")");
  CHECK(in_place > 0.9 * tau);
  CHECK(in_place <= tau + 1e-12);
  CHECK(turned < in_place - 0.3 * tau);
  CHECK(turned >= 0.0);
}
