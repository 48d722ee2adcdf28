#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/synth/posing.hpp>

#include "cache.hpp"

using namespace lpuppet;
using test::character;

namespace {

/// The joint point of layer l followed on the layer and on its parent.
std::pair<Vec2d, Vec2d> joint_ends(const Puppet& p, const Pose& pose, int l) {
  const Vec2d j = p.layers[l].joints[0].at;
  return {test::skin_reference(p, pose, l, j), test::skin_reference(p, pose, p.layers[l].parent, j)};
}

}  // namespace

TEST_CASE("zero controls give the reference pose") {
  for (CharacterKind kind : all_character_kinds()) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& t = character(kind, 0).truth;
    PoseControls c;  // scale 1, nothing turned
    const Pose pose = pose_from_controls(t, c);
    REQUIRE(pose.fits(t));
    CHECK(pose.scale == 1.0);
    for (const Eigen::VectorXd& q : pose.layers) CHECK(q.cwiseAbs().maxCoeff() < 1e-9);
  }
}

TEST_CASE("random poses respect the ranges and the tree") {
  const PoseRanges ranges;
  for (CharacterKind kind : all_character_kinds()) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& t = character(kind, 0).truth;
    const Puppet& p = test::built(kind, 0);
    std::mt19937_64 rng(42);
    for (int n = 0; n < 4; ++n) {
      const Pose pose = random_pose(t, rng, ranges);
      REQUIRE(pose.fits(t));
      REQUIRE(pose.fits(p));
      CHECK(pose.scale >= ranges.scale_min);
      CHECK(pose.scale <= ranges.scale_max);
      const int root = t.root();
      if (test::rigid(t.layers[root])) CHECK(std::abs(pose.layers[root][0]) <= ranges.body_rotation + 1e-12);
      for (int l = 0; l < t.layer_count(); ++l) {
        const Layer& L = t.layers[l];
        if (L.parent < 0 || !test::rigid(L) || !test::rigid(t.layers[L.parent])) continue;
        const double rel = wrap_angle(pose.layers[l][0] - pose.layers[L.parent][0]);
        if (L.joints[0].type == JointType::welded)
          CHECK(std::abs(rel) < 1e-12);
        else
          CHECK(std::abs(rel) <= ranges.limb + 1e-12);
      }
    }
  }
}

TEST_CASE("joints hold under random poses") {
  for (CharacterKind kind : all_character_kinds()) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& t = character(kind, 0).truth;
    const Puppet& p = test::built(kind, 0);
    std::mt19937_64 rng(5);
    for (int n = 0; n < 3; ++n) {
      const Pose pose = random_pose(t, rng);
      for (int l = 0; l < t.layer_count(); ++l) {
        if (t.layers[l].parent < 0) continue;
        CAPTURE(t.layers[l].name);
        // On the truth every joint holds (rigid: by composition; multi-handle: by the shift).
        const auto [child, parent] = joint_ends(t, pose, l);
        CHECK((child - parent).norm() < 0.5);
        CHECK((child - parent).norm() < 1e-6);
        // On the fitted puppet the same Θ holds rigid hinges exactly.
        if (test::rigid(p.layers[l]) && test::rigid(p.layers[p.layers[l].parent])) {
          const auto [pc, pp] = joint_ends(p, pose, l);
          CHECK((pc - pp).norm() < 0.5);
          CHECK((pc - child).norm() < 1e-6);  // and moves it where the truth does
        }
      }
    }
  }
}

TEST_CASE("multi-handle layers bend smoothly") {
  for (CharacterKind kind : {CharacterKind::deformable, CharacterKind::mixed}) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& t = character(kind, 0).truth;
    std::mt19937_64 rng(11);
    double spread = 0;
    const int poses = 4;
    for (int n = 0; n < poses; ++n) {
      const Pose pose = random_pose(t, rng);
      for (int l = 0; l < t.layer_count(); ++l) {
        const Layer& L = t.layers[l];
        if (L.handle_count() < 3) continue;
        double lo = 1e9, hi = -1e9;
        for (int k = 0; k < L.handle_count(); ++k) {
          lo = std::min(lo, pose.layers[l][3 * k]);
          hi = std::max(hi, pose.layers[l][3 * k]);
        }
        spread = std::max(spread, hi - lo);
        // Smooth: no bone turns by more than the per-bone cap (+ noise) against its tree parent.
        const auto rig = detail::synth::make_rig(t).layers[l];
        for (int k = 0; k < L.handle_count(); ++k) {
          const int q = rig.handle_parent[k];
          if (q >= 0) CHECK(std::abs(pose.layers[l][3 * k] - pose.layers[l][3 * q]) < 0.45 * PoseRanges{}.limb);
        }
      }
    }
    CHECK(spread > 0.1);
  }
}

TEST_CASE("random sequences are deterministic; spaced keys interpolate") {
  const Puppet& t = character(CharacterKind::articulated, 0).truth;
  const std::vector<Pose> a = random_sequence(t, 99, 3), b = random_sequence(t, 99, 3), c = random_sequence(t, 98, 3);
  REQUIRE(a.size() == 3);
  for (std::size_t f = 0; f < a.size(); ++f)
    for (int l = 0; l < t.layer_count(); ++l) CHECK(a[f].layers[l] == b[f].layers[l]);
  CHECK(a[0].layers[1] != c[0].layers[1]);
  CHECK(a[0].layers[1] != a[1].layers[1]);
  // Key poses every 4 frames, linear in between: rotations of rigid layers are
  // linear in the controls, so frame 2 is halfway between frames 0 and 4.
  const std::vector<Pose> s = random_sequence(t, 5, 9, PoseRanges{}, 4);
  REQUIRE(s.size() == 9);
  for (int l = 0; l < t.layer_count(); ++l) {
    CHECK(s[2].layers[l][0] == doctest::Approx(0.5 * (s[0].layers[l][0] + s[4].layers[l][0])));
    CHECK(s[6].layers[l][0] == doctest::Approx(0.5 * (s[4].layers[l][0] + s[8].layers[l][0])));
  }
  CHECK(s[2].scale == doctest::Approx(0.5 * (s[0].scale + s[4].scale)));
}
