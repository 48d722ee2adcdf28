#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/solve/levenberg_marquardt.hpp>
#include <random>

using namespace lpuppet;

namespace {
// Rosenbrock as two residuals: 10 (y − x²), 1 − x.
struct Rosenbrock {
  template <class T>
  bool operator()(const T* x, T* r) const {
    r[0] = T(10) * (x[1] - x[0] * x[0]);
    r[1] = T(1) - x[0];
    return true;
  }
};
// Powell's singular function, over four scalar blocks (as Ceres' powell.cc).
struct F1 { template <class T> bool operator()(const T* x1, const T* x2, T* r) const { r[0] = x1[0] + T(10) * x2[0]; return true; } };
struct F2 { template <class T> bool operator()(const T* x3, const T* x4, T* r) const { r[0] = std::sqrt(5.0) * (x3[0] - x4[0]); return true; } };
struct F3 { template <class T> bool operator()(const T* x2, const T* x3, T* r) const { r[0] = (x2[0] - T(2) * x3[0]) * (x2[0] - T(2) * x3[0]); return true; } };
struct F4 { template <class T> bool operator()(const T* x1, const T* x4, T* r) const { r[0] = std::sqrt(10.0) * (x1[0] - x4[0]) * (x1[0] - x4[0]); return true; } };
// Wood's function as six residuals.
struct Wood {
  template <class T>
  bool operator()(const T* x, T* r) const {
    r[0] = T(10) * (x[1] - x[0] * x[0]);
    r[1] = T(1) - x[0];
    r[2] = std::sqrt(90.0) * (x[3] - x[2] * x[2]);
    r[3] = T(1) - x[2];
    r[4] = std::sqrt(10.0) * (x[1] + x[3] - T(2));
    r[5] = (x[1] - x[3]) / std::sqrt(10.0);
    return true;
  }
};
// Fit y = exp(m x + c) to noisy data, with outliers.
struct ExpResidual {
  double x, y;
  template <class T>
  bool operator()(const T* m, const T* c, T* r) const {
    using std::exp;
    r[0] = T(y) - exp(m[0] * T(x) + c[0]);
    return true;
  }
};
struct SqrtResidual {  // √x − 2: NaN for x < 0
  template <class T>
  bool operator()(const T* x, T* r) const {
    using std::sqrt;
    r[0] = sqrt(x[0]) - T(2);
    return true;
  }
};
struct Dyn {
  template <class T>
  bool operator()(T const* const* b, T* r) const {
    return Rosenbrock{}(b[0], r);
  }
};
}  // namespace

TEST_CASE("Rosenbrock from (−1.2, 1)") {
  double x[2] = {-1.2, 1.0};
  Problem p;
  p.add_residual_block(make_autodiff<2, 2>(Rosenbrock{}), nullptr, x);
  SolverOptions o;
  o.max_iterations = 200;
  o.function_tolerance = o.parameter_tolerance = 1e-15;
  const SolverSummary s = solve(o, p);
  CHECK(s.converged());
  CHECK(x[0] == doctest::Approx(1.0).epsilon(1e-8));
  CHECK(x[1] == doctest::Approx(1.0).epsilon(1e-8));
  CHECK(s.final_cost < 1e-20);
  // ½ (10 (1 − 1.44))² + ½ (2.2)²
  CHECK(s.initial_cost == doctest::Approx(0.5 * 19.36 + 0.5 * 4.84));
}

TEST_CASE("Powell's singular function, sparse and dense agree") {
  for (auto solver : {SolverOptions::LinearSolver::dense, SolverOptions::LinearSolver::sparse}) {
    double x1 = 3, x2 = -1, x3 = 0, x4 = 1;
    Problem p;
    p.add_residual_block(make_autodiff<1, 1, 1>(F1{}), nullptr, &x1, &x2);
    p.add_residual_block(make_autodiff<1, 1, 1>(F2{}), nullptr, &x3, &x4);
    p.add_residual_block(make_autodiff<1, 1, 1>(F3{}), nullptr, &x2, &x3);
    p.add_residual_block(make_autodiff<1, 1, 1>(F4{}), nullptr, &x1, &x4);
    SolverOptions o;
    o.linear_solver = solver;
    o.max_iterations = 100;
    const SolverSummary s = solve(o, p);
    CHECK(s.dense == (solver == SolverOptions::LinearSolver::dense));
    CHECK(s.final_cost < 1e-12);
    CHECK(std::abs(x1) + std::abs(x2) + std::abs(x3) + std::abs(x4) < 1e-2);
    CHECK(s.final_cost < s.initial_cost);
  }
}

TEST_CASE("Wood's function from (−3, −1, −3, −1), Gauss–Newton and LM") {
  for (auto method : {SolverOptions::Method::levenberg_marquardt, SolverOptions::Method::gauss_newton}) {
    double x[4] = {-3, -1, -3, -1};
    Problem p;
    p.add_residual_block(make_autodiff<6, 4>(Wood{}), nullptr, x);
    SolverOptions o;
    o.method = method;
    o.max_iterations = 500;
    o.function_tolerance = o.parameter_tolerance = 1e-14;
    const SolverSummary s = solve(o, p);
    CHECK(s.final_cost < 1e-12);
    for (double v : x) CHECK(v == doctest::Approx(1.0).epsilon(1e-5));
  }
}

TEST_CASE("constant parameter blocks are held; weights scale the cost") {
  double a[1] = {0.5}, b[1] = {2.0};
  Problem p;
  p.add_residual_block(make_autodiff<1, 1, 1>(F1{}), nullptr, a, b);  // a + 10 b
  p.set_parameter_block_constant(b);
  SolverOptions o;
  const SolverSummary s = solve(o, p);
  CHECK(b[0] == 2.0);
  CHECK(a[0] == doctest::Approx(-20.0).epsilon(1e-6));
  CHECK(s.final_cost < 1e-12);
  double c[1] = {1.0}, d[1] = {1.0};
  Problem q;
  q.add_residual_block(make_autodiff<1, 1, 1>(F1{}), nullptr, std::vector<double*>{c, d}, 4.0);
  CHECK(q.cost() == doctest::Approx(0.5 * 4.0 * 121.0));
}

TEST_CASE("robust losses resist outliers") {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> noise(0, 0.02);
  std::vector<std::pair<double, double>> data;
  for (int i = 0; i < 60; ++i) {
    const double x = i / 20.0;
    double y = std::exp(0.3 * x + 0.1) + noise(rng);
    if (i % 10 == 3) y += 5.0;  // outliers
    data.push_back({x, y});
  }
  double plain_err = 0, robust_err = 0;
  for (int robust = 0; robust < 2; ++robust) {
    double m = 0, c = 0;
    Problem p;
    std::shared_ptr<const LossFunction> loss;
    if (robust == 1) loss = std::make_shared<CauchyLoss>(0.1);
    for (auto [x, y] : data) p.add_residual_block(make_autodiff<1, 1, 1>(ExpResidual{x, y}), loss, &m, &c);
    SolverOptions o;
    o.max_iterations = 100;
    solve(o, p);
    (robust ? robust_err : plain_err) = std::abs(m - 0.3) + std::abs(c - 0.1);
  }
  CHECK(robust_err < 0.02);
  CHECK(plain_err > 5 * robust_err);
  // Huber: ρ is continuous with a continuous first derivative at δ².
  const HuberLoss h(2.0);
  double lo[3], hi[3];
  h.evaluate(4.0 - 1e-9, lo);
  h.evaluate(4.0 + 1e-9, hi);
  CHECK(lo[0] == doctest::Approx(hi[0]));
  CHECK(lo[1] == doctest::Approx(hi[1]));
}

TEST_CASE("a step check or a NaN residual rejects steps; the solver never returns NaN") {
  double x[1] = {25.0};  // the Gauss–Newton step 4√x − x lands at −5
  Problem p;
  p.add_residual_block(make_autodiff<1, 1>(SqrtResidual{}), nullptr, x);
  SolverOptions o;
  o.max_iterations = 100;
  const SolverSummary s = solve(o, p);
  CHECK(std::isfinite(x[0]));
  CHECK(x[0] == doctest::Approx(4.0).epsilon(1e-6));
  CHECK(s.rejected_steps > 0);

  double z[2] = {-1.2, 1.0};
  Problem rp;
  rp.add_residual_block(make_autodiff<2, 2>(Rosenbrock{}), nullptr, z);
  SolverOptions bounded;
  bounded.max_iterations = 200;
  bounded.step_check = [&] { return z[0] <= 0.5; };  // a feasible region
  const SolverSummary sb = solve(bounded, rp);
  CHECK(z[0] <= 0.5);
  CHECK(sb.rejected_steps > 0);
  CHECK(std::isfinite(sb.final_cost));
}

TEST_CASE("results do not depend on the thread count") {
  std::vector<std::pair<double, double>> data;
  for (int i = 0; i < 2000; ++i) data.push_back({i / 500.0, std::exp(0.7 * i / 500.0 - 0.2) + 0.01 * std::sin(i)});
  double ref_m = 0, ref_c = 0;
  for (int threads : {1, 2, 4}) {
    double m = 0, c = 0;
    Problem p;
    for (auto [x, y] : data) p.add_residual_block(make_autodiff<1, 1, 1>(ExpResidual{x, y}), nullptr, &m, &c);
    SolverOptions o;
    o.num_threads = threads;
    solve(o, p);
    if (threads == 1) {
      ref_m = m;
      ref_c = c;
    } else {
      CHECK(m == ref_m);  // bitwise
      CHECK(c == ref_c);
    }
  }
}

TEST_CASE("dynamic-size autodiff matches fixed-size autodiff") {
  const double x0[2] = {0.3, -0.7};
  const DynamicAutoDiffCost<Dyn> dyn(Dyn{}, 2, {2});
  const AutoDiffCost<Rosenbrock, 2, 2> fixed(Rosenbrock{});
  const double* params[1] = {x0};
  double r1[2], r2[2], j1[4], j2[4];
  double* J1[1] = {j1};
  double* J2[1] = {j2};
  REQUIRE(dyn.evaluate(params, r1, J1));
  REQUIRE(fixed.evaluate(params, r2, J2));
  for (int i = 0; i < 2; ++i) CHECK(r1[i] == r2[i]);
  for (int i = 0; i < 4; ++i) CHECK(j1[i] == j2[i]);
  CHECK(j2[0] == doctest::Approx(-20 * 0.3));  // ∂r0/∂x0 = −20 x0
  CHECK(j2[1] == doctest::Approx(10));
}
