#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/energy/color.hpp>

#include "../support/finite_differences.hpp"
#include "../support/hand_puppet.hpp"

using namespace lpuppet;

namespace {
// A smooth target: a colour ramp with a circular character mask.
ColorTarget ramp_target(int W, int H, int levels = 1) {
  ImageF rgb(W, H, 3);
  Mask m(W, H, 1, 0);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      rgb(x, y, 0) = static_cast<float>(x) / W;
      rgb(x, y, 1) = static_cast<float>(y) / H;
      rgb(x, y, 2) = static_cast<float>(0.5 + 0.4 * std::sin(0.1 * x + 0.07 * y));
      if ((x - W / 2) * (x - W / 2) + (y - H / 2) * (y - H / 2) < (W / 3) * (W / 3)) m(x, y) = 255;
    }
  return make_color_target(rgb, m, levels);
}
}  // namespace

TEST_CASE("E_pixel by hand: colour difference on the mask, the penalty off it, zero off the frame") {
  const ColorTarget t = ramp_target(60, 40);
  const std::array<float, 3> c = {0.5f, 0.5f, 0.5f};
  // Centre (30, 20) is on the mask: m = 1.
  double f[3];
  sample_bilinear<double>(t.rgb[0], 30.0, 20.0, f);
  const double want = ((0.5 - f[0]) * (0.5 - f[0]) + (0.5 - f[1]) * (0.5 - f[1]) + (0.5 - f[2]) * (0.5 - f[2])) / 3;
  CHECK(color_pixel_energy(t, 0, c, Vec2d(30, 20)) == doctest::Approx(want));
  CHECK(color_pixel_energy(t, 0, c, Vec2d(1, 1)) == doctest::Approx(1.0));  // m = 0: the full penalty
  CHECK(color_pixel_energy(t, 0, c, Vec2d(-3, 10)) == 0.0);               // off the frame
  ColorElement e;
  e.rgb = &t.rgb[0];
  e.mask = &t.mask[0];
  e.colour = c;
  double q[3] = {30, 20, 0}, r[4];
  REQUIRE(e(q, r));
  CHECK(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3] == doctest::Approx(want));
  q[0] = 100;
  REQUIRE(e(q, r));
  CHECK(r[0] == 0.0);
  CHECK(r[3] == 0.0);
}

TEST_CASE("E_color gradients against finite differences, through bilinear sampling and the scale") {
  const ColorTarget t = ramp_target(100, 80, 3);
  const Layer l = test::rect_layer("a", 100, 80, 20, 20, 80, 60, 1, {Vec2d(30, 30), Vec2d(70, 50)});
  const MeshLocator loc(l.mesh);
  for (int level = 0; level < 3; ++level) {
    ColorElement e;
    e.rgb = &t.rgb[level];
    e.mask = &t.mask[level];
    e.colour = {0.3f, 0.6f, 0.2f};
    e.sqrt_weight = 1.3;
    // Points placed away from pixel-cell borders (bilinear sampling has kinks there).
    for (const Vec2d& x : {Vec2d(40.3, 33.6), Vec2d(61.7, 45.2), Vec2d(25.4, 57.3)}) {
      const ChainedCost<ColorElement, 1, 4> cost(e, {make_skinned_point(l, loc, x)}, {LayerBlock{&l.handles}}, true,
                                                 Vec2d(50, 40));
      CHECK(test::jacobian_error(cost, {{0.05, 0.13, 0.21, -0.04, 0.37, -0.18}, {1.02}}, 1e-7) < 1e-4);
    }
  }
}

TEST_CASE("E_color is lowest at the true shift of a layer over a rendered target") {
  Puppet p;
  p.width = 100;
  p.height = 80;
  p.layers.push_back(test::rect_layer("a", 100, 80, 30, 20, 70, 60, 1, {Vec2d(50, 40)}));
  // Smooth texture so the basin is wide.
  for (int y = 0; y < 80; ++y)
    for (int x = 0; x < 100; ++x) {
      p.layers[0].texture(x, y, 0) = static_cast<float>(0.5 + 0.5 * std::sin(0.2 * x));
      p.layers[0].texture(x, y, 1) = static_cast<float>(0.5 + 0.5 * std::cos(0.15 * y));
    }
  p.centroid = opaque_centroid(p);
  Pose truth = Pose::reference(p);
  truth.layers[0] << 0.0, 3, -2;
  const Rendering target = render(p, truth);
  const ColorTarget t = make_color_target(target.color, target.alpha);
  const MeshLocator loc(p.layers[0].mesh);
  const std::vector<Vec2d> px = visible_reference_pixels(p, Pose::reference(p), 0, render(p, Pose::reference(p)), loc);
  CHECK(px.size() == 40 * 40);
  const double at_truth = color_energy(p, truth, 0, px, t);
  CHECK(at_truth < 1e-4);
  for (const Vec2d& d : {Vec2d(1, 0), Vec2d(0, 1), Vec2d(-2, 1)}) {
    Pose off = truth;
    off.layers[0][1] += d.x();
    off.layers[0][2] += d.y();
    CHECK(color_energy(p, off, 0, px, t) > at_truth + 1e-3);
  }
}
