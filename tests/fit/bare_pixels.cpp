// E_bare's pairs (fit/bare_pixels.hpp) on hand-built layers: which pixels
// pair, with what, at what weight; and what the term does in a registration.
#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/fit/bare_pixels.hpp>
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
    o.bendable_layers_only = false;
    CHECK(bare_pixel_pairs(rigid, rr, mask, o).size() == pairs.size());
  }
  SUBCASE("bad sizes") {
    CHECK_THROWS_AS(bare_pixel_pairs(p, r, Mask(99, 80, 1, 0), o), Error);
    const Mask small(10, 10, 1, 0);
    CHECK_THROWS_AS(bare_pixel_pairs(p, r, mask, o, &small), Error);
  }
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
