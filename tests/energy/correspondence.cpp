#include <doctest/doctest.h>

#include <lpuppet/energy/correspondence.hpp>

#include "../support/finite_differences.hpp"
#include "../support/hand_puppet.hpp"

using namespace lpuppet;

TEST_CASE("E_corrs by hand, with the global scale") {
  Puppet p;
  p.width = p.height = 100;
  p.layers.push_back(test::rect_layer("a", 100, 100, 20, 20, 80, 80, 1, {Vec2d(50, 50)}));
  p.centroid = opaque_centroid(p);  // (49.5, 49.5)
  Pose pose = Pose::reference(p);
  std::vector<Correspondence> corrs = {{0, Vec2d(30, 40), Vec2d(33, 44), 1.0}, {0, Vec2d(60, 60), Vec2d(60, 60), 0.5}};
  CHECK(correspondence_energy(p, pose, corrs) == doctest::Approx((25.0 + 0.0) / 2));
  pose.layers[0] << 0, 3, 4;
  // Now the first point is exact and the second one off by (3, 4) with weight 0.5.
  CHECK(correspondence_energy(p, pose, corrs) == doctest::Approx((0.0 + 0.5 * 25.0) / 2));
  pose.layers[0].setZero();
  pose.scale = 2.0;  // (30, 40) → c + 2 ((30, 40) − c) = (10.5, 30.5)
  const Vec2d c = p.centroid;
  const Vec2d q = c + 2.0 * (Vec2d(30, 40) - c), r = c + 2.0 * (Vec2d(60, 60) - c);
  CHECK(correspondence_energy(p, pose, corrs) ==
        doctest::Approx(((q - Vec2d(33, 44)).squaredNorm() + 0.5 * (r - Vec2d(60, 60)).squaredNorm()) / 2));
  double s = 2.0;
  Problem problem;
  const MeshLocator loc(p.layers[0].mesh);
  add_correspondence_residuals(problem, p, 0, loc, pose.layers[0].data(), &s, corrs, 3.0);
  CHECK(problem.cost() == doctest::Approx(3.0 * correspondence_energy(p, pose, corrs)));
}

TEST_CASE("E_corrs gradients against finite differences, scale included") {
  const Layer l = test::rect_layer("a", 100, 100, 20, 20, 80, 80, 1, {Vec2d(30, 30), Vec2d(70, 70), Vec2d(30, 70)});
  const MeshLocator loc(l.mesh);
  CorrespondenceElement e;
  e.target = Vec2d(41, 52);
  e.sqrt_weight = 0.8;
  const ChainedCost<CorrespondenceElement, 1, 2> cost(e, {make_skinned_point(l, loc, Vec2d(45.3, 50.7))},
                                                      {LayerBlock{&l.handles}}, true, Vec2d(50, 48));
  CHECK(test::jacobian_error(cost, {{0.2, 1, 2, -0.1, -3, 1, 0.4, 0, 2}, {1.1}}) < 1e-6);
}
