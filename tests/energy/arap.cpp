#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/energy/arap.hpp>
#include <random>

#include "../support/finite_differences.hpp"
#include "../support/hand_puppet.hpp"

using namespace lpuppet;

namespace {
Eigen::VectorXd rigid_motion_params(const Layer& l, double th, const Vec2d& b) {
  Eigen::VectorXd p(l.parameter_count());
  for (int i = 0; i < l.handle_count(); ++i) {
    const Vec2d t = rotate<double>(th, l.handles[i]) + b - l.handles[i];
    p.segment<3>(3 * i) << th, t.x(), t.y();
  }
  return p;
}
Eigen::MatrixX2d posed(const Layer& l, const Eigen::VectorXd& p) {
  Eigen::Matrix<double, Eigen::Dynamic, 2> V;
  skin_vertices<double>(l, p.data(), V);
  return V;
}
}  // namespace

TEST_CASE_TEMPLATE("E_f on hand-computed deformation gradients", T, float, double, Dual<double, 4>) {
  auto E = [](double a, double b, double c, double d) {
    Eigen::Matrix<T, 2, 2> F;
    F << T(a), T(b), T(c), T(d);
    return value_of(arap_face_energy<T>(F));
  };
  CHECK(E(1, 0, 0, 1) == doctest::Approx(4.0));
  const double c = std::cos(0.7), s = std::sin(0.7);
  CHECK(E(c, -s, s, c) == doctest::Approx(4.0).epsilon(1e-6));
  CHECK(E(2, 0, 0, 1) == doctest::Approx(5.0 * 1.25));  // ‖F‖² (1 + 1/det²)
  CHECK(E(1, 0.5, 0, 1) == doctest::Approx(2.25 * 2.0));
  CHECK(std::isinf(E(-1, 0, 0, 1)));  // inverted
  CHECK(std::isinf(E(1, 1, 1, 1)));   // degenerate
}

TEST_CASE("the ARAP residuals' squares sum to w (E_f − 4)") {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  const ArapElement e = ArapElement::from_rest(Vec2d(0, 0), Vec2d(3, 0), Vec2d(1, 2), 0.7);
  for (int t = 0; t < 200; ++t) {
    double q[9] = {u(rng), u(rng), 0, 3 + u(rng), u(rng), 0, 1 + u(rng), 2 + u(rng), 0};
    double r[3] = {0, 0, 0};
    const Eigen::Matrix2d F = deformation_gradient<double>(q, q + 3, q + 6, e.rest_inverse);
    if (F.determinant() <= 0) {
      CHECK_FALSE(e(q, r));
      continue;
    }
    REQUIRE(e(q, r));
    CHECK(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] == doctest::Approx(0.7 * (arap_face_energy<double>(F) - 4.0)));
  }
}

TEST_CASE("E_arap is minimal (4) for any rotation and translation of a layer, grows under stretch and shear") {
  const Layer l = test::rect_layer("a", 80, 60, 10, 10, 60, 50, 1, {Vec2d(15, 15), Vec2d(55, 45), Vec2d(20, 45)});
  CHECK(arap_energy(l, posed(l, Eigen::VectorXd::Zero(9))) == doctest::Approx(4.0));
  for (double th : {-2.0, 0.3, 1.5})
    CHECK(arap_energy(l, posed(l, rigid_motion_params(l, th, Vec2d(7, -30)))) == doctest::Approx(4.0).epsilon(1e-9));
  Eigen::VectorXd p = Eigen::VectorXd::Zero(9);
  p[4] = 10;  // pull handle 1 right: stretch
  const double stretched = arap_energy(l, posed(l, p));
  p[4] = 20;
  const double more = arap_energy(l, posed(l, p));
  CHECK(stretched > 4.001);
  CHECK(more > stretched);
  Eigen::VectorXd shear = Eigen::VectorXd::Zero(9);
  shear[7] = 8;  // handle 2 sideways
  CHECK(arap_energy(l, posed(l, shear)) > 4.001);
}

TEST_CASE("ARAP: chained Jacobians match finite differences and the Ceres-style functor") {
  const Layer l = test::rect_layer("a", 80, 60, 10, 10, 60, 50, 1, {Vec2d(15, 15), Vec2d(55, 45), Vec2d(20, 45)});
  const ArapElement e = ArapElement::from_rest(l.mesh.vertex(l.mesh.F(5, 0)), l.mesh.vertex(l.mesh.F(5, 1)),
                                               l.mesh.vertex(l.mesh.F(5, 2)), 0.3);
  std::array<SkinnedPoint, 3> pts = {make_vertex_point(l, l.mesh.F(5, 0)), make_vertex_point(l, l.mesh.F(5, 1)),
                                     make_vertex_point(l, l.mesh.F(5, 2))};
  const ChainedCost<ArapElement, 3, 3> chained(e, pts, {LayerBlock{&l.handles}});
  std::vector<double> p = {0.2, 1, -2, -0.3, 4, 2, 0.1, -1, 3};
  CHECK(test::jacobian_error(chained, {p}) < 1e-6);
  // The same residual handed to AutoDiffCost as one functor over the layer's 9 parameters.
  const AutoDiffCost<ElementFunctor<ArapElement, 3>, 3, 9> full(ElementFunctor<ArapElement, 3>{e, pts, &l.handles});
  double r1[3], r2[3], j1[27], j2[27];
  const double* pp[1] = {p.data()};
  double* J1[1] = {j1};
  double* J2[1] = {j2};
  REQUIRE(chained.evaluate(pp, r1, J1));
  REQUIRE(full.evaluate(pp, r2, J2));
  for (int i = 0; i < 3; ++i) CHECK(r1[i] == doctest::Approx(r2[i]).epsilon(1e-12));
  for (int i = 0; i < 27; ++i) CHECK(j1[i] == doctest::Approx(j2[i]).epsilon(1e-10));
}

TEST_CASE("add_arap_residuals: the solver's cost is τ (E_arap − 4), and an inverted face is rejected") {
  const Layer l = test::rect_layer("a", 80, 60, 10, 10, 60, 50, 1, {Vec2d(15, 15), Vec2d(55, 45)});
  Eigen::VectorXd p = Eigen::VectorXd::Zero(6);
  p[4] = 9;
  Problem problem;
  add_arap_residuals(problem, l, p.data(), 2.5);
  CHECK(problem.cost() == doctest::Approx(2.5 * (arap_energy(l, posed(l, p)) - 4.0)));
  p[3] = 3.14159;  // turn one handle half round: faces between the handles invert
  CHECK_FALSE(no_inverted_face(l, posed(l, p)));
  CHECK(std::isinf(problem.cost()));
}

TEST_CASE("BatchedArapCost: the same residuals and Jacobian as one ChainedCost a face") {
  const Layer l = test::rect_layer("a", 80, 60, 10, 10, 60, 50, 1, {Vec2d(15, 15), Vec2d(55, 45), Vec2d(20, 45)});
  Eigen::VectorXd p(9);
  p << 0.2, 3, -2, -0.1, 5, 1, 0.05, -1, 2;
  Problem batched, per_face;
  add_arap_residuals(batched, l, p.data(), 1.7, true);
  add_arap_residuals(per_face, l, p.data(), 1.7, false);
  REQUIRE(batched.residual_blocks().size() == 1);
  REQUIRE(static_cast<int>(per_face.residual_blocks().size()) == l.mesh.face_count());
  CHECK(batched.cost() == doctest::Approx(per_face.cost()).epsilon(1e-12));
  // Jacobians, face by face.
  const CostFunction& big = *batched.residual_blocks()[0].cost;
  std::vector<double> rb(static_cast<std::size_t>(big.num_residuals())), jb(rb.size() * 9);
  const double* pp[1] = {p.data()};
  double* Jb[1] = {jb.data()};
  REQUIRE(big.evaluate(pp, rb.data(), Jb));
  double max_dr = 0, max_dj = 0;
  for (int f = 0; f < l.mesh.face_count(); ++f) {
    const CostFunction& one = *per_face.residual_blocks()[static_cast<std::size_t>(f)].cost;
    double r[3], j[27];
    double* J[1] = {j};
    REQUIRE(one.evaluate(pp, r, J));
    for (int i = 0; i < 3; ++i) max_dr = std::max(max_dr, std::abs(r[i] - rb[3 * f + i]));
    for (int i = 0; i < 27; ++i) max_dj = std::max(max_dj, std::abs(j[i] - jb[27 * f + i]));
  }
  CHECK(max_dr < 1e-12);
  CHECK(max_dj < 1e-10);
  // Without Jacobians, and an inverted face is rejected.
  REQUIRE(big.evaluate(pp, rb.data(), nullptr));
  p[3] = 3.14159;
  CHECK_FALSE(big.evaluate(pp, rb.data(), nullptr));
}
