#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/render/rasterize.hpp>

#include "../support/hand_puppet.hpp"

using namespace lpuppet;

namespace {
// Three overlapping rectangular layers; the middle one semi-transparent in a band.
Puppet three_layers() {
  Puppet p;
  p.width = 80;
  p.height = 60;
  p.layers.push_back(test::rect_layer("back", 80, 60, 5, 5, 50, 40, 3, {Vec2d(20, 20)}));
  p.layers.push_back(test::rect_layer("mid", 80, 60, 30, 20, 70, 55, 2, {Vec2d(40, 30), Vec2d(60, 50)}));
  p.layers.push_back(test::rect_layer("front", 80, 60, 10, 30, 35, 58, 1, {Vec2d(20, 40)}));
  for (int y = 20; y < 55; ++y)
    for (int x = 30; x < 36; ++x) p.layers[1].alpha(x, y) = 100;  // a translucent strip
  p.layers[1].parent = 0;
  p.layers[2].parent = 0;
  p.centroid = opaque_centroid(p);
  return p;
}
}  // namespace

TEST_CASE("the reference pose reproduces the composited layers exactly") {
  const Puppet p = three_layers();
  const Rendering r = render(p, Pose::reference(p));
  const Rendering c = composite_reference(p);
  double max_diff = 0;
  int alpha_diff = 0;
  for (int y = 0; y < p.height; ++y)
    for (int x = 0; x < p.width; ++x) {
      for (int ch = 0; ch < 3; ++ch) max_diff = std::max(max_diff, double(std::abs(r.color(x, y, ch) - c.color(x, y, ch))));
      alpha_diff = std::max(alpha_diff, std::abs(int(r.alpha(x, y)) - int(c.alpha(x, y))));
      CHECK(r.layer(x, y) == c.layer(x, y));
      if (c.layer(x, y) >= 0) {
        CHECK(r.reference(x, y, 0) == doctest::Approx(x).epsilon(1e-5));
        CHECK(r.reference(x, y, 1) == doctest::Approx(y).epsilon(1e-5));
      } else {
        CHECK(std::isnan(r.reference(x, y, 0)));
      }
    }
  CHECK(max_diff < 1e-5);
  CHECK(alpha_diff == 0);
  // The front layer hides the back one where they overlap.
  CHECK(r.layer(20, 35) == 2);
  CHECK(r.layer(20, 10) == 0);
  // The translucent strip of "mid" over "back" is not opaque enough to be "mid".
  CHECK(r.layer(32, 25) == 0);
  CHECK(r.layer(40, 25) == 1);
}

TEST_CASE("an integer translation of every handle shifts the rendering exactly") {
  const Puppet p = three_layers();
  Pose pose = Pose::reference(p);
  for (Eigen::VectorXd& v : pose.layers)
    for (int i = 0; i < v.size(); i += 3) {
      v[i + 1] = 7;
      v[i + 2] = -3;
    }
  const Rendering r0 = render(p, Pose::reference(p));
  const Rendering r1 = render(p, pose);
  for (int y = 0; y < p.height - 0; ++y)
    for (int x = 0; x < p.width; ++x) {
      const int sx = x - 7, sy = y + 3;
      if (!r0.color.contains(sx, sy)) continue;
      CHECK(r1.layer(x, y) == r0.layer(sx, sy));
      for (int ch = 0; ch < 3; ++ch) CHECK(r1.color(x, y, ch) == doctest::Approx(r0.color(sx, sy, ch)).epsilon(1e-5));
      if (r0.layer(sx, sy) >= 0) CHECK(r1.reference(x, y, 0) == doctest::Approx(sx).epsilon(1e-5));
    }
}

TEST_CASE("a rotated layer is covered without holes and its inverse map is consistent") {
  Puppet p;
  p.width = p.height = 100;
  p.layers.push_back(test::rect_layer("box", 100, 100, 30, 30, 70, 70, 1, {Vec2d(50, 50)}));
  p.centroid = opaque_centroid(p);
  Pose pose = Pose::reference(p);
  pose.layers[0] << 0.5, 2.5, -1.25;
  const Rendering r = render(p, pose);
  int covered = 0;
  for (int y = 0; y < 100; ++y)
    for (int x = 0; x < 100; ++x) {
      if (r.layer(x, y) < 0) continue;
      ++covered;
      // Forward map of the reference point lands back on this pixel.
      const Vec2d ref(r.reference(x, y, 0), r.reference(x, y, 1));
      const Vec2d fwd = handle_transform<double>(pose.layers[0].data(), p.layers[0].handles[0], ref);
      CHECK((fwd - Vec2d(x, y)).norm() < 1e-3);
    }
  // The rigidly moved 40×40 square keeps its area up to the edge pixels.
  CHECK(std::abs(covered - 1600) < 4 * 40 * 1.5);
  // The square's centre pixel is inside (no holes from triangle edges).
  for (int y = 40; y < 60; ++y)
    for (int x = 40; x < 60; ++x) CHECK(r.layer(x, y) == 0);
}

TEST_CASE("global scale enlarges the rendering about the centroid") {
  Puppet p;
  p.width = p.height = 100;
  p.layers.push_back(test::rect_layer("box", 100, 100, 40, 40, 60, 60, 1, {Vec2d(50, 50)}));
  p.centroid = opaque_centroid(p);
  Pose pose = Pose::reference(p);
  pose.scale = 2.0;
  const Rendering r = render(p, pose);
  int covered = 0;
  for (int v : r.layer.data) covered += v == 0;
  CHECK(std::abs(covered - 1600) < 170);
}
