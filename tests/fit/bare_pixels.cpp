// E_bare's pairs (fit/bare_pixels.hpp) on hand-built layers: which pixels
// pair, with what, at what weight; and what the term does in a registration.
#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/fit/bare_pixels.hpp>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/fit/dense_registration.hpp>

#include "../support/hand_puppet.hpp"

using namespace lpuppet;

namespace {
// A 100 × 80 frame and one layer over [30, 70) × [20, 60): bendable (two
// handles) or rigid (one), of one flat colour.
Puppet box_puppet(bool bendable) {
  Puppet p;
  p.width = 100;
  p.height = 80;
  std::vector<Vec2d> handles = bendable ? std::vector<Vec2d>{Vec2d(36, 40), Vec2d(64, 40)} : std::vector<Vec2d>{Vec2d(50, 40)};
  p.layers.push_back(test::rect_layer("box", 100, 80, 30, 20, 70, 60, 1, handles));
  for (float& c : p.layers[0].texture.data) c = 0.6f;
  p.centroid = opaque_centroid(p);
  return p;
}

// The character: [x0, x1) × [y0, y1).
Mask rect_mask(int x0, int y0, int x1, int y1) {
  Mask m(100, 80, 1, 0);
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) m(x, y) = 255;
  return m;
}

long bare_count(const Rendering& r, const Mask& mask) {
  long n = 0;
  for (std::size_t i = 0; i < mask.data.size(); ++i) n += mask.data[i] >= 128 && r.layer.data[i] < 0;
  return n;
}
}  // namespace

TEST_CASE("bare_pixel_pairs: each sampled bare pixel pairs with the nearest rendered pixel's reference point") {
  const Puppet p = box_puppet(true);
  const Rendering r = render(p, Pose::reference(p));
  const Mask mask = rect_mask(10, 20, 90, 70);  // 20 px more on each side, 10 px more below
  BarePixelOptions o;
  o.stride = 2;
  o.max_distance_px = 15;
  const std::vector<Correspondence> pairs = bare_pixel_pairs(p, r, mask, o);
  long sampled = 0, expected = 0;
  for (int y = 0; y < 80; y += 2)
    for (int x = 0; x < 100; x += 2) {
      if (mask(x, y) < 128) continue;
      ++sampled;
      if (r.layer(x, y) >= 0) continue;
      // The brute-force distance to the rendered box.
      double best = 1e9;
      for (int v = 0; v < 80; ++v)
        for (int u = 0; u < 100; ++u)
          if (r.layer(u, v) >= 0) best = std::min(best, std::hypot(u - x, v - y));
      expected += best <= o.max_distance_px;
    }
  REQUIRE(pairs.size() == static_cast<std::size_t>(expected));
  REQUIRE(expected > 100);
  for (const Correspondence& c : pairs) {
    CHECK(c.layer == 0);
    const int x = static_cast<int>(c.target.x()), y = static_cast<int>(c.target.y());
    CHECK(x % 2 == 0);
    CHECK(y % 2 == 0);
    CHECK(mask(x, y) == 255);
    CHECK(r.layer(x, y) < 0);
    // At the reference pose the inverse map is the identity: the reference
    // point is the nearest box pixel, the box being [30, 70) × [20, 60).
    const double nx = std::clamp(double(x), 30.0, 69.0), ny = std::clamp(double(y), 20.0, 59.0);
    CHECK(c.reference.x() == doctest::Approx(nx));
    CHECK(c.reference.y() == doctest::Approx(ny));
    CHECK((c.reference - c.target).norm() <= o.max_distance_px);
    // E_corrs's mean over the pairs is then the mean over the sampled character pixels.
    CHECK(c.weight == doctest::Approx(double(pairs.size()) / double(sampled)));
  }
  SUBCASE("a character the puppet covers leaves nothing bare") {
    CHECK(bare_pixel_pairs(p, r, rect_mask(30, 20, 70, 60), o).empty());
    CHECK(bare_pixel_pairs(p, r, rect_mask(35, 25, 60, 50), o).empty());
  }
  SUBCASE("judged pixels: only those may be bare") {
    Mask judged = mask;
    for (int y = 0; y < 80; ++y)
      for (int x = 0; x < 50; ++x) judged(x, y) = 0;  // the left half is not judged
    const std::vector<Correspondence> right = bare_pixel_pairs(p, r, mask, o, &judged);
    CHECK(!right.empty());
    CHECK(right.size() < pairs.size());
    for (const Correspondence& c : right) CHECK(c.target.x() >= 50);
  }
  SUBCASE("a rigid layer is not pulled unless asked") {
    const Puppet rigid = box_puppet(false);
    const Rendering rr = render(rigid, Pose::reference(rigid));
    CHECK(bare_pixel_pairs(rigid, rr, mask, o).empty());
    CHECK(!bare_pixels_can_pull(rigid, o));
    CHECK(bare_pixels_can_pull(p, o));
    o.bendable_layers_only = false;
    CHECK(bare_pixels_can_pull(rigid, o));
    CHECK(bare_pixel_pairs(rigid, rr, mask, o).size() == pairs.size());
  }
  SUBCASE("bad sizes") {
    CHECK_THROWS_AS(bare_pixel_pairs(p, r, Mask(99, 80, 1, 0), o), Error);
    const Mask small(10, 10, 1, 0);
    CHECK_THROWS_AS(bare_pixel_pairs(p, r, mask, o, &small), Error);
  }
}

TEST_CASE("bare_pixel_pairs at a posed layer: the reference point under the nearest rendered pixel") {
  const Puppet p = box_puppet(true);
  Pose pose = Pose::reference(p);
  for (int h = 0; h < 2; ++h) pose.layers[0][3 * h + 1] = 5, pose.layers[0][3 * h + 2] = 3;  // the box moved by (5, 3)
  const Rendering r = render(p, pose, RenderOptions{100, 80});
  const std::vector<Correspondence> pairs = bare_pixel_pairs(p, r, rect_mask(10, 23, 95, 63));
  REQUIRE(pairs.size() > 100);
  for (const Correspondence& c : pairs) {
    // The box now covers [35, 75) × [23, 63); the pixel nearest (x, y) is the
    // clamped one, and the reference point under it is 5 px left, 3 px up.
    const double nx = std::clamp(c.target.x(), 35.0, 74.0), ny = std::clamp(c.target.y(), 23.0, 62.0);
    CHECK(c.reference.x() == doctest::Approx(nx - 5).epsilon(1e-6));
    CHECK(c.reference.y() == doctest::Approx(ny - 3).epsilon(1e-6));
  }
  BarePixelOptions none;
  none.max_distance_px = 0;
  CHECK(bare_pixel_pairs(p, r, rect_mask(10, 23, 95, 63), none).empty());
}

TEST_CASE("bare_pixel_pairs: a bare pixel nearer to a rigid layer than to a bendable one pulls nothing") {
  // A bendable box over [30, 70) and a rigid one over [75, 90), both rows
  // [20, 60); the character spans [10, 95): bare on the left, in the gap
  // [70, 75) and right of the rigid box.
  Puppet p = box_puppet(true);
  p.layers.push_back(test::rect_layer("rigid", 100, 80, 75, 20, 90, 60, 2, {Vec2d(82, 40)}));
  p.layers[1].parent = 0;
  p.centroid = opaque_centroid(p);
  const Rendering r = render(p, Pose::reference(p));
  const Mask mask = rect_mask(10, 20, 95, 60);
  BarePixelOptions o;
  o.stride = 1;
  const std::vector<Correspondence> pairs = bare_pixel_pairs(p, r, mask, o);
  REQUIRE(!pairs.empty());
  int gap = 0;
  for (const Correspondence& c : pairs) {
    CHECK(c.layer == 0);
    // 72 is as near to the rigid box (75) as to the bendable one (69): it pulls; 73 and 74 do not.
    CHECK(c.target.x() <= 72);
    gap += c.target.x() >= 70;
  }
  CHECK(gap == 3 * 40);
  o.skip_beside_rigid_layers = false;
  int beyond = 0;
  for (const Correspondence& c : bare_pixel_pairs(p, r, mask, o)) beyond += c.target.x() >= 90;
  CHECK(beyond == 5 * 40);  // 21–25 px from the bendable box, within 40
}

TEST_CASE("E_bare stretches a flat bendable layer over a character drawn wider, where colour alone keeps it") {
  // The character is the box drawn 1.5 times as wide, in the box's colour:
  // every pixel of the unstretched box matches it, so E_color is at its
  // minimum there and asks for nothing more.
  const Puppet p = box_puppet(true);
  const Mask mask = rect_mask(20, 20, 80, 60);
  ImageF rgb(100, 80, 3, 1.f);
  for (std::size_t i = 0; i < mask.data.size(); ++i)
    if (mask.data[i]) rgb.data[3 * i] = rgb.data[3 * i + 1] = rgb.data[3 * i + 2] = 0.6f;
  const ColorTarget target = make_color_target(rgb, mask, 1);
  DenseRegistrationOptions o;
  o.solve_scale = false;
  o.rotation_range = o.root_rotation_range = 0;
  const long bare_at_start = bare_count(render(p, Pose::reference(p)), mask);
  REQUIRE(bare_at_start == 20 * 40);
  // Rounds as capture_pose makes them: the pairs of the last fit, then a registration.
  auto rounds = [&](double tau_bare) {
    Pose pose = Pose::reference(p);
    for (int round = 0; round < 8; ++round) {
      o.tau_bare = tau_bare;
      o.bare_pairs = bare_pixel_pairs(p, render(p, pose, RenderOptions{100, 80}), mask);
      pose = register_dense(p, pose, target, {}, o);
    }
    return bare_count(render(p, pose, RenderOptions{100, 80}), mask);
  };
  // ARAP holds the stretch back: the more weight E_bare has, the less is left bare.
  const long without = rounds(0), with = rounds(0.3), with_more = rounds(1);
  MESSAGE("bare pixels: " << bare_at_start << " at the start, " << without << " without E_bare, " << with
                          << " at tau_bare 0.3, " << with_more << " at 1");
  CHECK(10 * without >= 9 * bare_at_start);  // colour alone leaves the box compact
  CHECK(2 * with < bare_at_start);
  CHECK(with_more < with);
}

TEST_CASE("capture_pose: E_bare from the second iteration, tau_bare 0 turns it off") {
  const Puppet p = box_puppet(true);
  const Mask mask = rect_mask(20, 20, 80, 60);
  TargetFrame frame{ImageF(100, 80, 3, 1.f), mask};
  for (std::size_t i = 0; i < mask.data.size(); ++i)
    if (mask.data[i]) frame.rgb.data[3 * i] = frame.rgb.data[3 * i + 1] = frame.rgb.data[3 * i + 2] = 0.6f;
  CaptureOptions o;
  o.retry_below_confidence = o.restart_below_confidence = 0;
  o.max_iterations = 6;
  o.convergence_px = o.settled_px = o.settled_mean_px = 0;  // all 6 iterations
  const CaptureResult with = capture_pose(p, Pose::reference(p), frame, o);
  CHECK(with.energy.tau_bare == doctest::Approx(0.3));
  o.tau_bare = 0;
  const CaptureResult without = capture_pose(p, Pose::reference(p), frame, o);
  CHECK(without.energy.tau_bare == 0);
  CHECK(without.energy.bare == 0);
  const long bare_with = bare_count(with.rendering, mask), bare_without = bare_count(without.rendering, mask);
  MESSAGE("bare pixels after capture_pose: " << bare_with << " with E_bare, " << bare_without << " without");
  CHECK(2 * bare_with < bare_without);
  CHECK(with.overlap > without.overlap);
  // One iteration: no pairs yet (they come from the last fit).
  o.tau_bare = 0.3;
  o.max_iterations = 1;
  const CaptureResult one = capture_pose(p, Pose::reference(p), frame, o);
  CHECK(one.energy.tau_bare == 0);
  CHECK(one.energy.bare == 0);
}
