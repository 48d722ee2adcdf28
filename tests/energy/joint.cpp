#include <doctest/doctest.h>

#include <lpuppet/energy/joint.hpp>

#include "../support/finite_differences.hpp"
#include "../support/hand_puppet.hpp"

using namespace lpuppet;

namespace {
// Torso with an arm hinged at (50, 30) and a hat welded at (30, 10).
Puppet jointed() {
  Puppet p;
  p.width = 100;
  p.height = 80;
  p.layers.push_back(test::rect_layer("torso", 100, 80, 10, 10, 50, 70, 2, {Vec2d(30, 40)}));
  p.layers.push_back(test::rect_layer("arm", 100, 80, 49, 25, 90, 35, 1, {Vec2d(70, 30), Vec2d(85, 30)}));
  p.layers.push_back(test::rect_layer("hat", 100, 80, 20, 2, 40, 11, 1, {Vec2d(30, 6)}));
  p.layers[1].parent = 0;
  p.layers[1].joints = {Joint{Vec2d(50, 30), JointType::hinge}};
  p.layers[2].parent = 0;
  p.layers[2].joints = {Joint{Vec2d(30, 10), JointType::welded}};
  p.centroid = opaque_centroid(p);
  return p;
}
// Parameters of a rigid motion (θ, b) for every handle of a layer.
void rigid(const Layer& l, double th, const Vec2d& b, Eigen::VectorXd& p) {
  for (int i = 0; i < l.handle_count(); ++i) {
    const Vec2d t = rotate<double>(th, l.handles[i]) + b - l.handles[i];
    p.segment<3>(3 * i) << th, t.x(), t.y();
  }
}
}  // namespace

TEST_CASE("E_joint is zero when the joints hold and invariant to a common motion") {
  const Puppet p = jointed();
  Pose pose = Pose::reference(p);
  CHECK(joint_energy(p, pose, 1) == doctest::Approx(0.0));
  CHECK(joint_energy(p, pose, 2) == doctest::Approx(0.0));
  CHECK(joint_energy(p, pose, 0) == 0.0);  // the root has no joint
  // A common rigid motion of everything keeps them at zero.
  for (int l = 0; l < 3; ++l) rigid(p.layers[l], 0.8, Vec2d(12, -5), pose.layers[l]);
  CHECK(joint_energy(p, pose, 1) == doctest::Approx(0.0).scale(1e-9));
  CHECK(joint_energy(p, pose, 2) == doctest::Approx(0.0).scale(1e-9));
  // The arm turning about its hinge point keeps the hinge; the hat turning breaks the weld.
  const Vec2d j(50, 30);
  const double th = 0.5;
  rigid(p.layers[1], 0.8 + th, rotate<double>(0.8, j) + Vec2d(12, -5) - rotate<double>(0.8 + th, j), pose.layers[1]);
  CHECK(joint_energy(p, pose, 1) == doctest::Approx(0.0).scale(1e-9));
  const Vec2d w(30, 10);
  rigid(p.layers[2], 0.8 + th, rotate<double>(0.8, w) + Vec2d(12, -5) - rotate<double>(0.8 + th, w), pose.layers[2]);
  const double r = 0.1 * opaque_diagonal(p.layers[2]);
  CHECK(joint_energy(p, pose, 2) == doctest::Approx(r * r * th * th));
}

TEST_CASE("E_joint by hand: a hinge pulled apart by (3, 4) costs 25") {
  const Puppet p = jointed();
  Pose pose = Pose::reference(p);
  pose.layers[1] << 0, 3, 4, 0, 3, 4;
  CHECK(joint_energy(p, pose, 1) == doctest::Approx(25.0));
  Problem problem;
  add_joint_residuals(problem, p, 1, pose.layers[0].data(), pose.layers[1].data(), 2.0);
  CHECK(problem.cost() == doctest::Approx(2.0 * 25.0));
}

TEST_CASE("E_joint gradients against finite differences (both layers, hinge and weld)") {
  const Puppet p = jointed();
  for (int child : {1, 2}) {
    const std::vector<JointTerm> terms = joint_terms(p, child, 0.7);
    REQUIRE(terms.size() == 1);
    const ChainedCost<JointElement, 2, 3> cost(terms[0].element, terms[0].points,
                                              {LayerBlock{&p.layers[0].handles}, LayerBlock{&p.layers[child].handles}});
    std::vector<double> parent = {0.3, 2, -1};
    std::vector<double> mine(static_cast<std::size_t>(p.layers[child].parameter_count()));
    for (std::size_t i = 0; i < mine.size(); ++i) mine[i] = 0.1 * static_cast<double>(i) - 0.2;
    CHECK(test::jacobian_error(cost, {parent, mine}) < 1e-6);
  }
}
