// In-betweens (apps/animate.hpp, docs/method.md §9) on generated characters: the keys
// come back exactly, θ goes the shorter arc, hinges hold along the
// in-betweens (where the chord of each handle's own translation opens them),
// and in-betweens of keys fitted with an error stay within that error of the
// same interpolation of the true keys.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <lpuppet/apps/animate.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>
#include <vector>

#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

constexpr double kPi = 3.14159265358979323846;

/// Every 3rd opaque reference pixel of every layer, as (layer, mesh point).
std::vector<std::pair<int, MeshPoint>> sample_points(const Puppet& p) {
  std::vector<std::pair<int, MeshPoint>> out;
  for (int l = 0; l < p.layer_count(); ++l) {
    const MeshLocator loc(p.layers[l].mesh);
    for (int y = 0; y < p.height; y += 3)
      for (int x = 0; x < p.width; x += 3)
        if (opaque(p.layers[l].alpha, x, y)) out.emplace_back(l, loc.locate(Vec2d(x, y)));
  }
  return out;
}

/// Mean distance between where two poses put the sampled reference pixels (global scale included).
double pose_distance(const Puppet& p, const std::vector<std::pair<int, MeshPoint>>& pts, const Pose& a, const Pose& b) {
  double sum = 0;
  for (const auto& [l, mp] : pts) {
    const Vec2d pa = apply_scale<double>(a.scale, p.centroid, skin_point<double>(p.layers[l], a.layers[l].data(), mp));
    const Vec2d pb = apply_scale<double>(b.scale, p.centroid, skin_point<double>(p.layers[l], b.layers[l].data(), mp));
    sum += (pa - pb).norm();
  }
  return sum / std::max<std::size_t>(1, pts.size());
}

/// Keys as a fit gives them: the true pose's controls slightly off (joints
/// still hold), then a little unstructured jitter of every parameter.
std::vector<Pose> fitted_keys(const Puppet& truth, const std::vector<PoseControls>& controls, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  std::vector<Pose> out;
  for (PoseControls c : controls) {
    c.body_rotation += 0.01 * n(rng);
    c.translation += Vec2d(0.8 * n(rng), 0.8 * n(rng));
    c.scale *= 1 + 0.005 * n(rng);
    for (double& r : c.joint_rotation) r += 0.02 * n(rng);
    Pose p = pose_from_controls(truth, c);
    for (Eigen::VectorXd& q : p.layers)
      for (Eigen::Index k = 0; k < q.size(); ++k) q[k] += (k % 3 == 0 ? 0.003 : 0.2) * n(rng);
    out.push_back(p);
  }
  return out;
}

std::vector<PoseControls> random_keys(const Puppet& truth, std::uint64_t seed, int n) {
  std::mt19937_64 rng(seed);
  std::vector<PoseControls> out;
  for (int i = 0; i < n; ++i) out.push_back(random_controls(truth, rng));
  return out;
}

std::vector<Pose> poses_of(const Puppet& truth, const std::vector<PoseControls>& controls) {
  std::vector<Pose> out;
  for (const PoseControls& c : controls) out.push_back(pose_from_controls(truth, c));
  return out;
}

}  // namespace

TEST_CASE("easing: from 0 to 1, increasing, slow where it says") {
  for (Easing e : {Easing::linear, Easing::ease_in, Easing::ease_out, Easing::ease_in_out}) {
    CHECK(ease(e, 0.0) == 0.0);
    CHECK(ease(e, 1.0) == 1.0);
    for (double u = 0; u < 1; u += 0.05) CHECK(ease(e, u + 0.05) > ease(e, u));
    CHECK(parse_easing(to_string(e)) == e);
  }
  CHECK(ease(Easing::ease_in, 0.25) < 0.25);      // leaves the key slowly
  CHECK(ease(Easing::ease_out, 0.75) > 0.75);     // arrives slowly
  CHECK(ease(Easing::ease_in_out, 0.1) < 0.1);
  CHECK(ease(Easing::ease_in_out, 0.9) > 0.9);
  CHECK(ease(Easing::ease_in_out, 0.5) == doctest::Approx(0.5));
  CHECK_THROWS_WITH_AS(parse_easing("slow"), doctest::Contains("unknown easing 'slow'"), Error);
  CHECK_THROWS_WITH_AS(parse_curve("bezier"), doctest::Contains("expected linear or smooth"), Error);
}

TEST_CASE("the frames: every key exactly, its in-betweens after it, holds and easing from the timing") {
  const Puppet& truth = test::character(CharacterKind::articulated, 3).truth;
  const std::vector<Pose> keys = poses_of(truth, random_keys(truth, 5, 3));
  std::vector<KeyTiming> timing(3);
  timing[0].hold = 2;
  timing[0].easing = Easing::ease_in;
  timing[1].inbetweens = 5;
  InbetweenOptions options;
  options.inbetweens = 2;
  const std::vector<AnimationFrame> frames = inbetween_frames(truth, keys, timing, options);
  REQUIRE(frames.size() == 3u + 2u + 5u);
  int k = 0;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const AnimationFrame& f = frames[i];
    if (i > 0) CHECK(f.time > frames[i - 1].time);
    if (f.step == 0) {
      CHECK(f.key == k);
      CHECK(f.time == k);
      CHECK(f.pose.scale == keys[k].scale);
      for (int l = 0; l < truth.layer_count(); ++l) CHECK(f.pose.layers[l] == keys[k].layers[l]);  // bit for bit
      CHECK(f.repeat == (k == 0 ? 3 : 1));
      CHECK(f.steps == (k == 0 ? 2 : k == 1 ? 5 : 0));
      ++k;
    } else {
      CHECK(f.repeat == 1);
      CHECK(f.time - f.key == doctest::Approx(ease(timing[f.key].easing, double(f.step) / (f.steps + 1))));
    }
  }
  CHECK(frames[1].time == doctest::Approx(1.0 / 9));  // ease-in: (1/3)²
  // The pose at a time is the pose of the frame there.
  const Pose mid = interpolate_keys(truth, keys, frames[1].time, options);
  CHECK(mid.layers[0].isApprox(frames[1].pose.layers[0]));

  CHECK_THROWS_WITH_AS(inbetween_frames(truth, keys, std::vector<KeyTiming>(2), options),
                       doctest::Contains("2 key timings for 3 keys"), Error);
  std::vector<KeyTiming> bad(3);
  bad[2].hold = -1;
  CHECK_THROWS_WITH_AS(inbetween_frames(truth, keys, bad, options), doctest::Contains("key 2: hold -1"), Error);
  InbetweenOptions bad_options;
  bad_options.inbetweens = -2;
  CHECK_THROWS_AS(bad_options.validate(), Error);
  CHECK_THROWS_AS(inbetween_frames(truth, keys, {}, bad_options), Error);
  CHECK_THROWS_WITH_AS(inbetween_frames(truth, {}, {}, options), doctest::Contains("no key poses"), Error);
  Pose wrong = keys[0];
  wrong.layers.pop_back();
  CHECK_THROWS_WITH_AS(inbetween_frames(truth, {keys[0], wrong}, {}, options), doctest::Contains("key 1 does not fit"), Error);
  wrong = keys[0];
  wrong.scale = 0;
  CHECK_THROWS_WITH_AS(inbetween_frames(truth, {wrong, keys[1]}, {}, options), doctest::Contains("scale"), Error);
}

TEST_CASE("theta goes the shorter arc, and the scale and translations in between") {
  const Puppet& truth = test::character(CharacterKind::articulated, 3).truth;
  const int root = truth.root();
  Pose a = Pose::reference(truth), b = a;
  a.layers[root] << 3.0, 0, 0;
  b.layers[root] << -3.0 + 2 * kPi * 2, 10, -4;  // -3 rad, two turns on: 0.28 rad from a the short way
  a.scale = 1.0;
  b.scale = 1.21;
  InbetweenOptions o;
  o.follow_joints = false;
  const Pose m = interpolate_keys(truth, {a, b}, 0.5, o);
  CHECK(std::abs(wrap_angle(m.layers[root][0] - kPi)) < 1e-9);  // through π, not through 0
  CHECK(m.layers[root][1] == doctest::Approx(5));
  CHECK(m.layers[root][2] == doctest::Approx(-2));
  CHECK(m.scale == doctest::Approx(1.1));  // geometric mean: the scale interpolated in log
}

TEST_CASE("hinges hold along the in-betweens of true keys; the chord of each handle would open them") {
  for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::mixed}) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& truth = test::character(kind, 3).truth;
    const JointGaps gaps(truth);
    const std::vector<Pose> keys = poses_of(truth, random_keys(truth, 11, 4));
    double key_gap = 0;
    for (const Pose& k : keys) key_gap = std::max(key_gap, gaps.largest(k));
    CHECK(key_gap < 0.05);  // the generator's keys hold their joints
    for (Curve curve : {Curve::linear, Curve::smooth}) {
      InbetweenOptions o;
      o.inbetweens = 5;
      o.curve = curve;
      InbetweenOptions chord = o;
      chord.follow_joints = false;
      double held = 0, open = 0;
      for (const AnimationFrame& f : inbetween_frames(truth, keys, {}, o)) held = std::max(held, gaps.largest(f.pose));
      for (const AnimationFrame& f : inbetween_frames(truth, keys, {}, chord)) open = std::max(open, gaps.largest(f.pose));
      CAPTURE(to_string(curve));
      CHECK(held <= 1.0);
      CHECK(held <= key_gap + 1e-6);
      CHECK(open > 3.0);  // what following the joints prevents
    }
  }
}

TEST_CASE("in-betweens of fitted keys are within the keys' own error of the in-betweens of the true keys") {
  for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::mixed}) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& truth = test::character(kind, 3).truth;
    const Puppet& fitted = test::built(kind, 3);  // the puppet a fit works with
    const JointGaps gaps(fitted);
    const std::vector<PoseControls> controls = random_keys(truth, 21, 3);
    const std::vector<Pose> true_keys = poses_of(truth, controls);
    std::vector<Pose> fit_keys = fitted_keys(truth, controls, 7);
    fit_keys[1].layers[fitted.root()][0] += 2 * kPi;  // a fit may come back a turn away: the same drawing
    const auto pts = sample_points(fitted);
    double key_error = 0, key_gap = 0;
    for (std::size_t k = 0; k < true_keys.size(); ++k) {
      key_error = std::max(key_error, pose_distance(fitted, pts, fit_keys[k], true_keys[k]));
      key_gap = std::max(key_gap, gaps.largest(fit_keys[k]));
    }
    MESSAGE(kind_name << ": keys off by " << key_error << " px on average, joint gaps up to " << key_gap << " px");
    REQUIRE(key_error > 0.3);  // the test means something
    for (Curve curve : {Curve::linear, Curve::smooth}) {
      InbetweenOptions o;
      o.inbetweens = 5;
      o.curve = curve;
      const std::vector<AnimationFrame> from_fit = inbetween_frames(fitted, fit_keys, {}, o);
      const std::vector<AnimationFrame> from_truth = inbetween_frames(fitted, true_keys, {}, o);
      REQUIRE(from_fit.size() == from_truth.size());
      double worst = 0, gap = 0;
      for (std::size_t i = 0; i < from_fit.size(); ++i) {
        worst = std::max(worst, pose_distance(fitted, pts, from_fit[i].pose, from_truth[i].pose));
        gap = std::max(gap, gaps.largest(from_fit[i].pose));
      }
      CAPTURE(to_string(curve));
      // Linear: a convex blend of the keys' errors. Smooth: the spline's
      // weights sum to one but dip below zero, |w| summing to at most 1.25.
      CHECK(worst <= (curve == Curve::linear ? 1.1 : 1.25) * key_error);
      CHECK(gap <= std::max(1.0, key_gap));
    }
  }
}

TEST_CASE("the smooth curve passes through every key without a corner") {
  const Puppet& truth = test::character(CharacterKind::articulated, 3).truth;
  const std::vector<Pose> keys = poses_of(truth, random_keys(truth, 13, 4));
  const int root = truth.root();
  auto x_at = [&](const InbetweenOptions& o, double t) { return interpolate_keys(truth, keys, t, o).layers[root][1]; };
  InbetweenOptions smooth, linear;  // the root: no joint to follow
  smooth.curve = Curve::smooth;
  smooth.follow_joints = linear.follow_joints = false;
  const double h = 1e-4;
  for (int k = 1; k <= 2; ++k) {
    const double before_s = (x_at(smooth, k) - x_at(smooth, k - h)) / h, after_s = (x_at(smooth, k + h) - x_at(smooth, k)) / h;
    const double before_l = (x_at(linear, k) - x_at(linear, k - h)) / h, after_l = (x_at(linear, k + h) - x_at(linear, k)) / h;
    CHECK(std::abs(before_s - after_s) < 1e-2 * (1 + std::abs(after_s)));
    CHECK(std::abs(before_l - after_l) > 1e-3);  // the keys do change direction
    CHECK(x_at(smooth, k) == keys[k].layers[root][1]);
  }
}
