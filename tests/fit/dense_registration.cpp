// Dense registration against ground truth on generated characters: from the
// reference pose to targets up to 30° and 20 px away per layer.
#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/fit/dense_registration.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>
#include <sstream>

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
      // E_corrs is the mean over all correspondences (docs/method.md §3): the 20 of a
      // layer weigh 1/#layers of the term, and a few margin pixels stay ~3 px off.
      CHECK(e.max < 3.0);
    }
  }
}

TEST_CASE("scale_from_matches: the scale of layers moved rigidly, through half the matches wrong") {
  // Three layers, each turned and moved its own way, the whole scaled by s;
  // half of each layer's matches land anywhere in the frame.
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  auto matches = [&](double s, double junk_fraction, int per_layer) {
    std::vector<Correspondence> out;
    for (int l = 0; l < 3; ++l) {
      const double theta = 2 * u(rng) - 1;
      const Vec2d t(100 * u(rng), 100 * u(rng));
      for (int i = 0; i < per_layer; ++i) {
        const Vec2d q(80 * l + 60 * u(rng), 100 + 120 * u(rng));
        const Vec2d p = u(rng) < junk_fraction ? Vec2d(300 * u(rng), 400 * u(rng))
                                               : Vec2d(s * rotate<double>(theta, q) + t);
        out.push_back({l, q, p, 1.0});
      }
    }
    return out;
  };
  for (double s : {0.8, 0.93, 1.0, 1.07, 1.3}) {
    CHECK(scale_from_matches(matches(s, 0.0, 40)) == doctest::Approx(s).epsilon(1e-6));
    CHECK(std::abs(scale_from_matches(matches(s, 0.5, 40)) - s) < 0.01 * s);
  }
  // Matches that tell nothing: all wrong, too few, or weighted out.
  CHECK(scale_from_matches(matches(1.0, 1.0, 60)) == 0.0);
  CHECK(scale_from_matches(matches(1.0, 0.0, 3)) == 0.0);
  std::vector<Correspondence> out = matches(1.1, 0.0, 40);
  for (Correspondence& c : out) c.weight = 0;
  CHECK(scale_from_matches(out) == 0.0);
  CHECK(scale_from_matches({}) == 0.0);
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
  // explaining_layers: the layer each pixel shows, where its colour is the target's.
  const LabelImage shown = explaining_layers(puppet, pose, {}, target), shown_without = explaining_layers(puppet, pose, {l}, target);
  long agree = 0, shown_px = 0;
  for (std::size_t i = 0; i < shown.data.size(); ++i) {
    if (shown.data[i] >= 0) {
      ++shown_px;
      agree += shown.data[i] == r.layer.data[i];
    }
    REQUIRE((shown.data[i] < 0) == (none.data[i] != 0 || r.alpha.data[i] < 128));
    REQUIRE(shown_without.data[i] != l);
    REQUIRE((shown_without.data[i] < 0) == (left_for_l.data[i] != 0 || r.alpha.data[i] < 128));
  }
  CHECK(agree == shown_px);
  CHECK(shown_px > character * 99 / 100);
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

namespace {
// bench_accuracy's articulated seed 2, frame 1: a character with two-layer
// arms (upper arm → forearm), its true pose (fitted to true correspondences),
// the arm that shows most (an upper arm whose parent is the root, and its
// forearm), and true sparse matches on every other layer.
struct ArmCase {
  GeneratedCharacter gc;
  Puppet puppet;
  TruthFrame frame;
  ColorTarget target;
  Pose truth;
  int upper = -1, fore = -1;
  std::vector<Correspondence> others;  // matches of the layers other than the arm
  ArmCase()
      : gc(make_character(CharacterKind::articulated, 2)),
        puppet(gc.built_puppet()),
        frame(render_truth(gc.truth, random_sequence(gc.truth, 1002, 2)[1], &puppet)),
        target(make_color_target(frame.rgb, frame.alpha, 4)) {
    DenseRegistrationOptions truth_fit;
    truth_fit.tau_color = 0;
    truth = register_dense(puppet, Pose::reference(puppet), target, true_correspondences(puppet, frame, 200, 1), truth_fit);
    long most = 0;
    for (int l = 0; l < puppet.layer_count(); ++l) {
      const int parent = puppet.layers[l].parent;
      if (parent < 0 || puppet.layers[parent].parent < 0) continue;
      long n = 0;
      for (int y = 0; y < puppet.height; ++y)
        for (int x = 0; x < puppet.width; ++x)
          n += (frame.validity(parent, x, y) == TruthValidity::visible) + (frame.validity(l, x, y) == TruthValidity::visible);
      if (n > most) most = n, upper = parent, fore = l;
    }
    for (const Correspondence& c : true_correspondences(puppet, frame, 30, 2))
      if (c.layer != upper && c.layer != fore) others.push_back(c);
  }
  /// The truth with the arm turned at the shoulder and bent at the elbow (degrees).
  Pose turned(double shoulder_deg, double elbow_deg) const {
    Pose start = truth;
    const MeshLocator upper_loc(puppet.layers[upper].mesh), fore_loc(puppet.layers[fore].mesh);
    const double rad = 3.14159265358979 / 180;
    const Vec2d shoulder = layer_pivot(puppet.layers[upper], upper_loc, start.layers[upper].data());
    turn_layer(puppet.layers[upper], shoulder_deg * rad, shoulder, start.layers[upper].data());
    turn_layer(puppet.layers[fore], shoulder_deg * rad, shoulder, start.layers[fore].data());
    const Vec2d elbow = layer_pivot(puppet.layers[fore], fore_loc, start.layers[fore].data());
    turn_layer(puppet.layers[fore], elbow_deg * rad, elbow, start.layers[fore].data());
    return start;
  }
  /// The mean error of the visible pixels of `layers`.
  double error(const Pose& p, const std::vector<int>& layers) const {
    return visible_error(puppet, p, frame, Vec2d::Zero(), &layers).mean;
  }
};
}  // namespace

TEST_CASE("rotation search: an elbow bent far from the start is found by turning the forearm for every angle of the upper arm") {
  // The arm's start is the truth turned at the shoulder and bent at the
  // elbow; the other layers have true sparse matches, the arm none: colour
  // must bring it back.
  const ArmCase c;
  REQUIRE(c.upper >= 0);
  REQUIRE(visible_error(c.puppet, c.truth, c.frame).mean < 0.3);
  const Puppet& puppet = c.puppet;
  const int upper = c.upper, fore = c.fore;
  const std::vector<int> arm = {upper, fore};
  auto arm_error = [&](const Pose& p) { return c.error(p, arm); };
  // Starts: the truth with that arm turned at the shoulder and bent at the elbow (degrees).
  const double turns[][2] = {{150, -120}, {90, 90}, {-100, 120}, {-150, 60}, {120, 150}, {60, -90}};
  DenseRegistrationOptions nested, flat;
  flat.search_nested = false;
  int found_nested = 0, found_flat = 0;
  std::ostringstream msg;
  msg << puppet.layers[upper].name << " + " << puppet.layers[fore].name << ", arm error (px) start / nested / carried:";
  for (const auto& turn : turns) {
    const Pose start = c.turned(turn[0], turn[1]);
    REQUIRE(arm_error(start) > 20.0);
    const double a = arm_error(register_dense(puppet, start, c.target, c.others, nested));
    const double b = arm_error(register_dense(puppet, start, c.target, c.others, flat));
    found_nested += a < 1.0;
    found_flat += b < 1.0;
    msg << " (" << turn[0] << "°, " << turn[1] << "°) " << arm_error(start) << " / " << a << " / " << b << ";";
  }
  MESSAGE(msg.str() << " recovered " << found_nested << " and " << found_flat << " of 6");
  // Measured: 6 of 6 nested, 4 of 6 carried. (On seed 4, whose green arms
  // lie over a green body, colour alone finds 3 and 2 of the same starts.)
  CHECK(found_nested >= 5);
  CHECK(found_nested >= found_flat + 2);
}

TEST_CASE("searched_layers: only the listed layers are searched; search_keeps_start: the start competes once solved") {
  // The setting of the test above, the arm turned 150° at the shoulder and
  // bent -120° at the elbow. Searching the arm alone finds it; searching
  // every layer but the arm leaves it where the local solve takes it.
  const ArmCase c;
  REQUIRE(c.upper >= 0);
  const Puppet& puppet = c.puppet;
  const int upper = c.upper, fore = c.fore;
  const std::vector<int> arm = {upper, fore};
  std::vector<int> rest;
  for (int l = 0; l < puppet.layer_count(); ++l)
    if (l != upper && l != fore) rest.push_back(l);
  const Pose start = c.turned(150, -120);
  auto error_of = [&](const Pose& p, const std::vector<int>& layers) { return c.error(p, layers); };
  const ColorTarget& target = c.target;
  const std::vector<Correspondence>& others = c.others;
  DenseRegistrationOptions arm_only, all_but_arm;
  arm_only.searched_layers.assign(static_cast<std::size_t>(puppet.layer_count()), false);
  arm_only.searched_layers[static_cast<std::size_t>(upper)] = arm_only.searched_layers[static_cast<std::size_t>(fore)] = true;
  all_but_arm.searched_layers.assign(static_cast<std::size_t>(puppet.layer_count()), true);
  all_but_arm.searched_layers[static_cast<std::size_t>(upper)] = all_but_arm.searched_layers[static_cast<std::size_t>(fore)] = false;
  DenseRegistrationReport ra, rs;
  const Pose a = register_dense(puppet, start, target, others, arm_only, {}, &ra);
  const Pose b = register_dense(puppet, start, target, others, all_but_arm);
  MESSAGE("arm error: start " << error_of(start, arm) << ", arm searched " << error_of(a, arm)
                              << ", all but the arm searched " << error_of(b, arm) << " px; the rest " << error_of(a, rest)
                              << " and " << error_of(b, rest) << " px");
  CHECK(error_of(a, arm) < 1.0);
  CHECK(error_of(b, arm) > 5.0);
  CHECK(error_of(a, rest) < 1.0);
  CHECK(error_of(b, rest) < 1.0);
  // With the start among the candidates, every searched layer solves one
  // candidate more where the start was not chosen, and the turned arm's start
  // still loses to the true placement once both are solved.
  DenseRegistrationOptions with_start = arm_only;
  with_start.search_keeps_start = true;
  const Pose s = register_dense(puppet, start, target, others, with_start, {}, &rs);
  MESSAGE("solves: " << ra.solves << " searched from the candidates alone, " << rs.solves
                     << " with the start; arm error " << error_of(s, arm) << " px");
  CHECK(rs.solves > ra.solves);
  CHECK(error_of(s, arm) < 1.0);
}
