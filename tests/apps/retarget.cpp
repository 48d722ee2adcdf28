// Motion transfer (apps/retarget.hpp, docs/method.md §9, paper Figure 16): onto the
// same puppet with the identity map every pose renders as the source's does;
// onto a copy of the puppet scaled ×1.5 the renders are the source's scaled
// ×1.5 (silhouette IoU); unmapped layers ride on their parent; a target of
// other proportions stays joined.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <lpuppet/apps/animate.hpp>
#include <lpuppet/apps/retarget.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/model/build.hpp>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/synth/posing.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <vector>

#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

/// A puppet drawn `f` times as large: every layer image resized, handles and
/// joints moved with the pixels (x ↦ f (x + ½) − ½), built.
Puppet scaled_copy(const Puppet& handed_over, double f) {
  Puppet q;
  q.width = static_cast<int>(std::lround(handed_over.width * f));
  q.height = static_cast<int>(std::lround(handed_over.height * f));
  auto move = [f](const Vec2d& x) -> Vec2d { return f * (x + Vec2d(0.5, 0.5)) - Vec2d(0.5, 0.5); };
  for (const Layer& l : handed_over.layers) {
    Layer n;
    n.name = l.name;
    n.image = l.image;
    n.depth = l.depth;
    n.parent = l.parent;
    for (const Vec2d& h : l.handles) n.handles.push_back(move(h));
    for (Joint j : l.joints) {
      j.at = move(j.at);
      n.joints.push_back(j);
    }
    cv::Mat tex, alpha;
    cv::resize(to_cv(l.texture), tex, cv::Size(q.width, q.height), 0, 0, cv::INTER_LINEAR);
    cv::resize(to_cv(l.alpha), alpha, cv::Size(q.width, q.height), 0, 0, cv::INTER_LINEAR);
    n.texture = from_cv<float>(tex);
    n.alpha = from_cv<std::uint8_t>(alpha);
    q.layers.push_back(std::move(n));
  }
  build_puppet(q);
  return q;
}

/// Poses as a fit gives them: true poses with a little jitter (the joints a little open).
std::vector<Pose> jittered_poses(const Puppet& truth, std::uint64_t seed, int n) {
  std::vector<Pose> out = random_sequence(truth, seed, n);
  std::mt19937_64 rng(seed + 1);
  std::normal_distribution<double> g(0.0, 1.0);
  for (Pose& p : out)
    for (Eigen::VectorXd& q : p.layers)
      for (Eigen::Index k = 0; k < q.size(); ++k) q[k] += (k % 3 == 0 ? 0.01 : 0.5) * g(rng);
  return out;
}

int largest_difference(const Rendering& a, const Rendering& b) {
  int worst = 0;
  for (std::size_t i = 0; i < a.color.data.size(); ++i)
    worst = std::max(worst, std::abs(int(io_detail::to_byte(a.color.data[i])) - int(io_detail::to_byte(b.color.data[i]))));
  for (std::size_t i = 0; i < a.alpha.data.size(); ++i) worst = std::max(worst, std::abs(int(a.alpha.data[i]) - int(b.alpha.data[i])));
  return worst;
}

/// IoU of the opaque pixels of `big` with those of `small` enlarged to its size.
double silhouette_iou(const Mask& small, const Mask& big) {
  cv::Mat up;
  cv::resize(to_cv(small), up, cv::Size(big.width, big.height), 0, 0, cv::INTER_LINEAR);
  long inter = 0, uni = 0;
  for (int y = 0; y < big.height; ++y)
    for (int x = 0; x < big.width; ++x) {
      const bool a = up.at<std::uint8_t>(y, x) >= 128, b = big(x, y) >= 128;
      inter += a && b;
      uni += a || b;
    }
  return uni ? double(inter) / double(uni) : 1.0;
}

}  // namespace

TEST_CASE("the identity map gives every pose back: the renders equal the source's within 1 level") {
  for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::mixed}) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& puppet = test::built(kind, 3);
    const std::vector<Pose> poses = jittered_poses(test::character(kind, 3).truth, 8, 3);
    const RetargetMap map = map_layers_by_name(puppet, puppet);
    const std::vector<Pose> carried = retarget_poses(puppet, puppet, map, poses);
    REQUIRE(carried.size() == poses.size());
    for (std::size_t i = 0; i < poses.size(); ++i) {
      CHECK(largest_difference(render(puppet, poses[i]), render(puppet, carried[i])) <= 1);
      CHECK(carried[i].scale == poses[i].scale);
    }
  }
}

TEST_CASE("onto a copy scaled x1.5 the renders are the source's scaled x1.5 (silhouette IoU >= 0.98)") {
  for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::mixed}) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const GeneratedCharacter& gc = test::character(kind, 3);
    const Puppet& source = test::built(kind, 3);
    const Puppet target = scaled_copy(gc.puppet, 1.5);
    const std::vector<Pose> poses = jittered_poses(gc.truth, 9, 3);
    const RetargetMap map = map_layers_by_name(source, target);
    const std::vector<Pose> carried = retarget_poses(source, target, map, poses);
    RetargetOptions unscaled;
    unscaled.translation_scale = 1;  // what the size ratio is for
    const std::vector<Pose> wrong = retarget_poses(source, target, map, poses, unscaled);
    double worst = 1, worst_unscaled = 1;
    for (std::size_t i = 0; i < poses.size(); ++i) {
      const Mask small = render(source, poses[i]).alpha;
      const double iou = silhouette_iou(small, render(target, carried[i]).alpha);
      worst = std::min(worst, iou);
      worst_unscaled = std::min(worst_unscaled, silhouette_iou(small, render(target, wrong[i]).alpha));
    }
    MESSAGE(kind_name << ": IoU " << worst << " (translations unscaled: " << worst_unscaled << ")");
    CHECK(worst >= 0.98);
    CHECK(worst_unscaled < 0.98);
  }
}

TEST_CASE("unmapped layers ride on their parent, unmapped handles on the nearest mapped one") {
  const Puppet& puppet = test::built(CharacterKind::mixed, 3);
  const std::vector<Pose> poses = jittered_poses(test::character(CharacterKind::mixed, 3).truth, 10, 2);
  const int torso = puppet.root();
  RetargetMap map;
  map.pairs.push_back({torso, 0, torso, 0});  // the torso's first handle only
  for (const Pose& carried : retarget_poses(puppet, puppet, map, poses)) {
    const Eigen::VectorXd& t = carried.layers[torso];
    CHECK(t[3] == doctest::Approx(t[0]));  // the second handle turns with the first
    const Vec2d h0 = puppet.layers[torso].handles[0], h1 = puppet.layers[torso].handles[1];
    const Vec2d moved = handle_transform<double>(t.data(), h0, h1);
    CHECK((Vec2d(h1.x() + t[4], h1.y() + t[5]) - moved).norm() < 1e-9);
    CHECK(JointGaps(puppet).largest(carried) < 1e-6);  // every child follows, joints closed
    for (int l = 0; l < puppet.layer_count(); ++l)
      if (l != torso && puppet.layers[l].parent == torso)
        for (Eigen::Index k = 0; k < carried.layers[l].size(); k += 3) CHECK(carried.layers[l][k] == doctest::Approx(t[0]));
  }
  RetargetMap empty;
  CHECK_THROWS_WITH_AS(retarget_poses(puppet, puppet, empty, poses), doctest::Contains("pairs no handles"), Error);
  RetargetMap twice;
  twice.pairs = {{torso, 0, torso, 0}, {torso, 1, torso, 0}};
  CHECK_THROWS_WITH_AS(check_retarget_map(twice, puppet, puppet), doctest::Contains("already driven"), Error);
  RetargetMap off;
  off.pairs = {{torso, 5, torso, 0}};
  CHECK_THROWS_WITH_AS(check_retarget_map(off, puppet, puppet), doctest::Contains("has no handle 5"), Error);
  RetargetOptions bad;
  bad.translation_scale = -1;
  CHECK_THROWS_AS(bad.validate(), Error);
}

TEST_CASE("a target of other proportions stays joined where the carried parameters alone would part it") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, 3);
  const Puppet& source = test::built(CharacterKind::articulated, 3);
  // The target's arms hold their handles elsewhere: the same motion about another point.
  Puppet target = gc.puppet;
  for (const char* arm : {"arm_l", "arm_r"}) {
    Layer& l = target.layers[target.find_layer(arm)];
    const Vec2d aim = 0.5 * (l.handles[0] + l.joints[0].at);
    Vec2d best = l.handles[0];
    for (int y = 0; y < l.alpha.height; ++y)
      for (int x = 0; x < l.alpha.width; ++x)
        if (opaque(l.alpha, x, y) && (Vec2d(x, y) - aim).norm() < (best - aim).norm()) best = Vec2d(x, y);
    REQUIRE((best - l.handles[0]).norm() > 8);
    l.handles[0] = best;
  }
  build_puppet(target);
  const std::vector<Pose> poses = random_sequence(gc.truth, 12, 3);
  const RetargetMap map = map_layers_by_name(source, target);
  RetargetOptions loose;
  loose.follow_joints = false;
  double held = 0, parted = 0, source_gap = 0;
  const JointGaps on_source(source), on_target(target);
  const std::vector<Pose> a = retarget_poses(source, target, map, poses), b = retarget_poses(source, target, map, poses, loose);
  for (std::size_t i = 0; i < poses.size(); ++i) {
    source_gap = std::max(source_gap, on_source.largest(poses[i]));
    held = std::max(held, on_target.largest(a[i]));
    parted = std::max(parted, on_target.largest(b[i]));
  }
  CHECK(held <= source_gap * 1.01 + 1e-6);
  CHECK(parted > 3);
}
