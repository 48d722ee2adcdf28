// Tests of model/weights.hpp: cotangent Laplacian, lumped mass and bounded
// biharmonic weights (docs/method.md §2, Jacobson et al. 2011).
#include <doctest/doctest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <vector>

#include "lpuppet/model/weights.hpp"

namespace {

struct TestMesh {
  Eigen::MatrixX2d V;
  Eigen::MatrixX3i F;
  int nx = 0, ny = 0;  // grid meshes: vertex (i, j) is j * (nx + 1) + i
  int index(int i, int j) const { return j * (nx + 1) + i; }
};

/// A regular nx by ny grid over [x0, x0 + w] × [y0, y0 + h], two CCW triangles
/// per cell; the diagonals alternate with (i + j) so that, for an even nx, the
/// mesh is mirror-symmetric about x = x0 + w / 2.
TestMesh grid(int nx, int ny, double w, double h, double x0 = 0, double y0 = 0) {
  TestMesh m;
  m.nx = nx;
  m.ny = ny;
  m.V.resize((nx + 1) * (ny + 1), 2);
  for (int j = 0; j <= ny; ++j)
    for (int i = 0; i <= nx; ++i) m.V.row(m.index(i, j)) << x0 + w * i / nx, y0 + h * j / ny;
  m.F.resize(2 * nx * ny, 3);
  int f = 0;
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const int a = m.index(i, j), b = m.index(i + 1, j), c = m.index(i + 1, j + 1), d = m.index(i, j + 1);
      if ((i + j) % 2 == 0) {
        m.F.row(f++) << a, b, c;
        m.F.row(f++) << a, c, d;
      } else {
        m.F.row(f++) << a, b, d;
        m.F.row(f++) << b, c, d;
      }
    }
  return m;
}

/// A disc of radius r: a centre vertex 0 and `rings` rings of `sectors`
/// vertices (ring k, sector s at 1 + (k − 1) sectors + s), CCW faces. It is
/// invariant under the rotation by 2π / sectors (a shift of s).
TestMesh disc(int rings, int sectors, double r) {
  TestMesh m;
  const double pi = 3.14159265358979323846;
  m.V.resize(1 + rings * sectors, 2);
  m.V.row(0) << 0, 0;
  auto vid = [&](int k, int s) { return 1 + (k - 1) * sectors + (s % sectors); };
  for (int k = 1; k <= rings; ++k)
    for (int s = 0; s < sectors; ++s) {
      const double a = 2 * pi * s / sectors, rr = r * k / rings;
      m.V.row(vid(k, s)) << rr * std::cos(a), rr * std::sin(a);
    }
  m.F.resize(sectors + 2 * sectors * (rings - 1), 3);
  int f = 0;
  for (int s = 0; s < sectors; ++s) m.F.row(f++) << 0, vid(1, s), vid(1, s + 1);
  for (int k = 1; k < rings; ++k)
    for (int s = 0; s < sectors; ++s) {
      m.F.row(f++) << vid(k, s), vid(k + 1, s), vid(k + 1, s + 1);
      m.F.row(f++) << vid(k, s), vid(k + 1, s + 1), vid(k, s + 1);
    }
  return m;
}

/// Several meshes side by side as one (disconnected) mesh.
TestMesh concat(const std::vector<TestMesh>& parts) {
  TestMesh m;
  Eigen::Index nv = 0, nf = 0;
  for (const TestMesh& p : parts) nv += p.V.rows(), nf += p.F.rows();
  m.V.resize(nv, 2);
  m.F.resize(nf, 3);
  nv = nf = 0;
  for (const TestMesh& p : parts) {
    m.V.middleRows(nv, p.V.rows()) = p.V;
    m.F.middleRows(nf, p.F.rows()) = p.F.array() + static_cast<int>(nv);
    nv += p.V.rows();
    nf += p.F.rows();
  }
  return m;
}

double orient(const TestMesh& m, int f) {
  const Eigen::Vector2d a = m.V.row(m.F(f, 0)), b = m.V.row(m.F(f, 1)), c = m.V.row(m.F(f, 2));
  return (b.x() - a.x()) * (c.y() - a.y()) - (b.y() - a.y()) * (c.x() - a.x());
}

double area(const TestMesh& m) {
  double s = 0;
  for (int f = 0; f < m.F.rows(); ++f) s += 0.5 * orient(m, f);
  return s;
}

/// Checks the three properties every BBW result must have.
void check_valid_weights(const Eigen::MatrixXd& W, const std::vector<int>& handles, Eigen::Index nv) {
  REQUIRE(W.rows() == nv);
  REQUIRE(W.cols() == static_cast<Eigen::Index>(handles.size()));
  CHECK(W.allFinite());
  CHECK(W.minCoeff() >= 0.0);
  CHECK(W.maxCoeff() <= 1.0);
  CHECK((W.rowwise().sum().array() - 1.0).abs().maxCoeff() < 1e-12);
  for (std::size_t j = 0; j < handles.size(); ++j)
    for (std::size_t i = 0; i < handles.size(); ++i)
      CHECK(W(handles[j], static_cast<Eigen::Index>(i)) == (i == j ? 1.0 : 0.0));
}

Eigen::SparseMatrix<double> biharmonic_matrix(const TestMesh& m) {
  Eigen::SparseMatrix<double> L;
  Eigen::VectorXd M;
  lpuppet::cotangent_laplacian(m.V, m.F, L);
  lpuppet::lumped_mass(m.V, m.F, M);
  return L * M.cwiseInverse().asDiagonal() * L;
}

/// The unconstrained biharmonic weight of handle i (w(h_j) = δ_ij only), for
/// comparison; solved independently of the library's active-set code.
Eigen::VectorXd unconstrained_biharmonic(const TestMesh& m, const std::vector<int>& handles, int i) {
  const Eigen::SparseMatrix<double> Q = biharmonic_matrix(m);
  const int nv = static_cast<int>(m.V.rows());
  std::vector<int> idx(nv, -1);
  int nf = 0;
  for (int v = 0; v < nv; ++v)
    if (std::find(handles.begin(), handles.end(), v) == handles.end()) idx[v] = nf++;
  Eigen::MatrixXd Qd(Q);
  Eigen::MatrixXd K(nf, nf);
  Eigen::VectorXd rhs(nf);
  for (int a = 0; a < nv; ++a) {
    if (idx[a] < 0) continue;
    rhs(idx[a]) = -Qd(a, handles[i]);
    for (int b = 0; b < nv; ++b)
      if (idx[b] >= 0) K(idx[a], idx[b]) = Qd(a, b);
  }
  const Eigen::VectorXd x = K.ldlt().solve(rhs);
  Eigen::VectorXd w = Eigen::VectorXd::Zero(nv);
  for (int v = 0; v < nv; ++v) w(v) = idx[v] >= 0 ? x(idx[v]) : (v == handles[i] ? 1.0 : 0.0);
  return w;
}

}  // namespace

TEST_CASE("test meshes are CCW") {
  for (const TestMesh& m : {grid(6, 4, 3, 2), disc(4, 12, 5)})
    for (int f = 0; f < m.F.rows(); ++f) CHECK(orient(m, f) > 0);
}

TEST_CASE("cotangent Laplacian: symmetric, rows sum to zero, kills linear functions inside") {
  const TestMesh g = grid(8, 6, 4.0, 3.0), d = disc(5, 16, 10.0);
  for (const TestMesh* m : {&g, &d}) {
    Eigen::SparseMatrix<double> L;
    lpuppet::cotangent_laplacian(m->V, m->F, L);
    const Eigen::Index nv = m->V.rows();
    REQUIRE(L.rows() == nv);
    REQUIRE(L.cols() == nv);
    const Eigen::MatrixXd Ld(L);
    CHECK((Ld - Ld.transpose()).cwiseAbs().maxCoeff() < 1e-12);
    CHECK((Ld * Eigen::VectorXd::Ones(nv)).cwiseAbs().maxCoeff() < 1e-12);
    // Negative semi-definite: every eigenvalue <= 0, exactly one zero (connected).
    const Eigen::VectorXd ev = Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(Ld).eigenvalues();
    CHECK(ev.maxCoeff() < 1e-10);
    CHECK(ev(nv - 2) < -1e-6);
    // L · (affine function) = 0 at interior vertices, not at the boundary.
    const Eigen::VectorXd u = 2.0 * m->V.col(0) - 0.5 * m->V.col(1) + Eigen::VectorXd::Constant(nv, 3.0);
    const Eigen::VectorXd Lu = L * u;
    double interior = 0, boundary = 0;
    for (Eigen::Index v = 0; v < nv; ++v) {
      bool on_boundary;
      if (m == &g) {
        const int i = static_cast<int>(v) % (g.nx + 1), j = static_cast<int>(v) / (g.nx + 1);
        on_boundary = i == 0 || j == 0 || i == g.nx || j == g.ny;
      } else {
        on_boundary = v > nv - 1 - 16;
      }
      (on_boundary ? boundary : interior) = std::max(on_boundary ? boundary : interior, std::abs(Lu(v)));
    }
    CHECK(interior < 1e-10);
    CHECK(boundary > 1e-3);
    // Dirichlet energy of u = x is ½ area |∇u|²: −xᵀ L x = area.
    const Eigen::VectorXd x = m->V.col(0);
    CHECK(-x.dot(L * x) == doctest::Approx(area(*m)).epsilon(1e-12));
  }
}

TEST_CASE("cotangent Laplacian of a square grid is the 5-point stencil") {
  const TestMesh g = grid(4, 4, 4.0, 4.0);
  Eigen::SparseMatrix<double> L;
  lpuppet::cotangent_laplacian(g.V, g.F, L);
  const int c = g.index(2, 2);
  CHECK(L.coeff(c, c) == doctest::Approx(-4.0));
  CHECK(L.coeff(c, g.index(1, 2)) == doctest::Approx(1.0));
  CHECK(L.coeff(c, g.index(2, 3)) == doctest::Approx(1.0));
  CHECK(std::abs(L.coeff(c, g.index(3, 3))) < 1e-12);  // diagonal edge: opposite angles are 90°
}

TEST_CASE("lumped mass sums to the area, a third of each face per corner") {
  const TestMesh g = grid(7, 5, 3.5, 2.0), d = disc(4, 10, 2.0);
  for (const TestMesh* m : {&g, &d}) {
    Eigen::VectorXd M;
    lpuppet::lumped_mass(m->V, m->F, M);
    REQUIRE(M.size() == m->V.rows());
    CHECK(M.minCoeff() > 0);
    CHECK(M.sum() == doctest::Approx(area(*m)).epsilon(1e-12));
  }
  // A single triangle of area 6.
  Eigen::MatrixX2d V(4, 2);
  V << 0, 0, 4, 0, 0, 3, 9, 9;  // vertex 3 is in no face
  Eigen::MatrixX3i F(1, 3);
  F << 0, 1, 2;
  Eigen::VectorXd M;
  lpuppet::lumped_mass(V, F, M);
  CHECK(M(0) == doctest::Approx(2.0));
  CHECK(M(1) == doctest::Approx(2.0));
  CHECK(M(2) == doctest::Approx(2.0));
  CHECK(M(3) == 0.0);
}

TEST_CASE("one handle: W is all ones") {
  const TestMesh g = grid(5, 3, 5, 3);
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(g.V, g.F, {7}, W));
  REQUIRE(W.rows() == g.V.rows());
  REQUIRE(W.cols() == 1);
  CHECK((W.array() == 1.0).all());
}

TEST_CASE("BBW on a strip: valid, KKT-optimal with active bounds, monotone, smooth") {
  // 40 × 4 strip, handles on the centre line at x = 10 and x = 30: the
  // unconstrained biharmonic weights overshoot [0, 1] beyond the handles.
  const TestMesh g = grid(40, 4, 40.0, 4.0);
  const std::vector<int> handles = {g.index(10, 2), g.index(30, 2)};
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(g.V, g.F, handles, W));
  check_valid_weights(W, handles, g.V.rows());

  const Eigen::VectorXd u = unconstrained_biharmonic(g, handles, 1);
  CHECK(u.minCoeff() < -1e-2);  // so the bounds matter
  CHECK(u.maxCoeff() > 1 + 1e-2);

  // Two handles: w_0 = 1 − w_1 is exactly the QP solution (E(1 − w) = E(w)),
  // so normalisation leaves it alone and its KKT conditions can be checked:
  // gradient Qw is 0 where 0 < w < 1, ≥ 0 at w = 0, ≤ 0 at w = 1.
  const Eigen::SparseMatrix<double> Q = biharmonic_matrix(g);
  const Eigen::VectorXd w = W.col(1);
  const Eigen::VectorXd grad = Q * w;
  int at0 = 0, at1 = 0;
  double worst = 0;
  for (Eigen::Index v = 0; v < w.size(); ++v) {
    if (v == handles[0] || v == handles[1]) continue;
    if (w(v) == 0.0) ++at0, worst = std::max(worst, -grad(v));
    else if (w(v) == 1.0) ++at1, worst = std::max(worst, grad(v));
    else worst = std::max(worst, std::abs(grad(v)));
  }
  CHECK(at0 > 10);
  CHECK(at1 > 10);
  CHECK(worst < 1e-7);
  // Feasible and optimal: no higher energy than the clamped unconstrained weight.
  const Eigen::VectorXd uc = u.cwiseMax(0.0).cwiseMin(1.0);
  CHECK(w.dot(Q * w) <= uc.dot(Q * uc));
  CHECK(w.dot(Q * w) >= u.dot(Q * u));

  // w_0 falls monotonically from its handle towards the other along each row,
  // and neighbours differ little (bounded slope, no spikes).
  for (int j = 0; j <= 4; ++j)
    for (int i = 10; i < 30; ++i) CHECK(W(g.index(i + 1, j), 0) <= W(g.index(i, j), 0) + 1e-12);
  double max_step = 0;
  for (int f = 0; f < g.F.rows(); ++f)
    for (int k = 0; k < 3; ++k)
      max_step = std::max(max_step, std::abs(W(g.F(f, k), 0) - W(g.F(f, (k + 1) % 3), 0)));
  CHECK(max_step < 0.15);  // a linear ramp over 20 cells would step 0.05 per cell
  CHECK(max_step > 0.0);
}

TEST_CASE("BBW: mirror symmetry on a symmetric grid with mirrored handles") {
  const TestMesh g = grid(20, 12, 20.0, 12.0);  // symmetric about x = 10
  const std::vector<int> handles = {g.index(4, 3), g.index(16, 3), g.index(10, 9)};
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(g.V, g.F, handles, W));
  check_valid_weights(W, handles, g.V.rows());
  double err = 0;
  for (int j = 0; j <= g.ny; ++j)
    for (int i = 0; i <= g.nx; ++i) {
      const int v = g.index(i, j), mv = g.index(g.nx - i, j);
      err = std::max(err, std::abs(W(v, 0) - W(mv, 1)));
      err = std::max(err, std::abs(W(v, 2) - W(mv, 2)));
    }
  CHECK(err < 1e-6);
  // Each weight is largest near its own handle: at the far corner of the other side it is small.
  CHECK(W(g.index(20, 0), 0) < 0.05);
  CHECK(W(g.index(0, 0), 0) > 0.9);
}

TEST_CASE("BBW: rotational symmetry on a disc with three handles") {
  const int sectors = 24, rings = 8;
  const TestMesh d = disc(rings, sectors, 10.0);
  auto vid = [&](int k, int s) { return 1 + (k - 1) * sectors + (s % sectors); };
  const std::vector<int> handles = {vid(5, 0), vid(5, 8), vid(5, 16)};
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(d.V, d.F, handles, W));
  check_valid_weights(W, handles, d.V.rows());
  CHECK(W.row(0).isApproxToConstant(1.0 / 3, 1e-6));  // centre
  double err = 0;
  for (int k = 1; k <= rings; ++k)
    for (int s = 0; s < sectors; ++s)
      for (int i = 0; i < 3; ++i)
        err = std::max(err, std::abs(W(vid(k, s), i) - W(vid(k, s + 8), (i + 1) % 3)));
  CHECK(err < 1e-6);
}

TEST_CASE("BBW: components with two, one and no handles, and a lone vertex") {
  // A: [0,10]×[0,4] with two handles; B: [30,40]×[0,4] none; C: [0,10]×[20,24] one.
  TestMesh m = concat({grid(10, 4, 10, 4), grid(10, 4, 10, 4, 30, 0), grid(10, 4, 10, 4, 0, 20)});
  const int per = 11 * 5;
  m.V.conservativeResize(m.V.rows() + 1, 2);
  m.V.row(m.V.rows() - 1) << 5, 12;  // in no face
  const std::vector<int> handles = {2 * 11 + 2, 2 * 11 + 8, 2 * per + 2 * 11 + 5};  // (2,2), (8,2), (5,22)
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(m.V, m.F, handles, W));
  check_valid_weights(W, handles, m.V.rows());
  // A: a genuine blend, no weight of handle 2.
  CHECK(W.block(0, 2, per, 1).cwiseAbs().maxCoeff() == 0.0);
  CHECK(W(5, 0) > 0.05);
  CHECK(W(5, 1) > 0.05);
  CHECK(W(2 * 11 + 5, 0) == doctest::Approx(0.5).epsilon(1e-6));  // midway, by symmetry
  // B: each vertex rigidly follows the nearest handle (handle 1, at x = 8, for all of it).
  for (int v = per; v < 2 * per; ++v) CHECK(W(v, 1) == 1.0);
  // C: one handle, rigid.
  for (int v = 2 * per; v < 3 * per; ++v) CHECK(W(v, 2) == 1.0);
  // The lone vertex (5, 12): handle 2 at (5, 22) is 10 away, handle 0 at (2, 2) ~10.4.
  CHECK(W(m.V.rows() - 1, 2) == 1.0);
}

TEST_CASE("BBW: two components with two handles each are solved independently") {
  const TestMesh a = grid(12, 6, 12, 6), b = grid(8, 8, 8, 8, 20, 0);
  const TestMesh m = concat({a, b});
  const int na = static_cast<int>(a.V.rows());
  const std::vector<int> ha = {a.index(2, 3), a.index(10, 2)}, hb = {b.index(1, 1), b.index(7, 6)};
  const std::vector<int> handles = {ha[0], na + hb[0], ha[1], na + hb[1]};  // interleaved
  Eigen::MatrixXd W, Wa, Wb;
  REQUIRE(lpuppet::bounded_biharmonic_weights(m.V, m.F, handles, W));
  REQUIRE(lpuppet::bounded_biharmonic_weights(a.V, a.F, ha, Wa));
  REQUIRE(lpuppet::bounded_biharmonic_weights(b.V, b.F, hb, Wb));
  check_valid_weights(W, handles, m.V.rows());
  CHECK((W.block(0, 0, na, 1) - Wa.col(0)).cwiseAbs().maxCoeff() < 1e-12);
  CHECK((W.block(0, 2, na, 1) - Wa.col(1)).cwiseAbs().maxCoeff() < 1e-12);
  CHECK((W.block(na, 1, b.V.rows(), 1) - Wb.col(0)).cwiseAbs().maxCoeff() < 1e-12);
  CHECK((W.block(na, 3, b.V.rows(), 1) - Wb.col(1)).cwiseAbs().maxCoeff() < 1e-12);
  CHECK(W.block(0, 1, na, 1).cwiseAbs().maxCoeff() == 0.0);
  CHECK(W.block(na, 0, b.V.rows(), 1).cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("BBW: a component with a single face and two handles still blends") {
  Eigen::MatrixX2d V(3, 2);
  V << 0, 0, 4, 0, 0, 3;
  Eigen::MatrixX3i F(1, 3);
  F << 0, 1, 2;
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(V, F, {0, 1}, W));
  check_valid_weights(W, {0, 1}, 3);
}

TEST_CASE("BBW: invalid input gives false") {
  const TestMesh g = grid(4, 4, 4, 4);
  Eigen::MatrixXd W;
  CHECK_FALSE(lpuppet::bounded_biharmonic_weights(g.V, g.F, {}, W));
  CHECK_FALSE(lpuppet::bounded_biharmonic_weights(g.V, g.F, {3, 3}, W));
  CHECK_FALSE(lpuppet::bounded_biharmonic_weights(g.V, g.F, {3, 1000}, W));
  CHECK_FALSE(lpuppet::bounded_biharmonic_weights(g.V, g.F, {-1, 2}, W));
  TestMesh bad = g;
  bad.F(0, 1) = 99;
  CHECK_FALSE(lpuppet::bounded_biharmonic_weights(bad.V, bad.F, {0, 24}, W));
  bad = g;
  bad.V(3, 0) = std::nan("");
  CHECK_FALSE(lpuppet::bounded_biharmonic_weights(bad.V, bad.F, {0, 24}, W));
}

TEST_CASE("BBW: still valid when the active set is cut short") {
  const TestMesh g = grid(30, 10, 30, 10);
  const std::vector<int> handles = {g.index(3, 5), g.index(15, 2), g.index(27, 8), g.index(15, 9)};
  for (int iterations : {0, 1, 2}) {
    lpuppet::BBWOptions options;
    options.max_active_set_iterations = iterations;
    Eigen::MatrixXd W;
    REQUIRE(lpuppet::bounded_biharmonic_weights(g.V, g.F, handles, W, options));
    check_valid_weights(W, handles, g.V.rows());
  }
}

TEST_CASE("BBW: irregular mesh, two handles: KKT conditions of the QP") {
  // Jittered vertices give obtuse triangles (negative cotangent weights): Q is
  // no M-matrix and the active set takes longer to settle.
  TestMesh g = grid(24, 8, 24.0, 8.0);
  for (Eigen::Index v = 0; v < g.V.rows(); ++v) {
    const int i = static_cast<int>(v) % 25, j = static_cast<int>(v) / 25;
    if (i == 0 || j == 0 || i == 24 || j == 8) continue;
    g.V(v, 0) += 0.25 * std::sin(1.7 * j + i);
    g.V(v, 1) += 0.25 * std::cos(2.3 * i + j);
  }
  for (int f = 0; f < g.F.rows(); ++f) REQUIRE(orient(g, f) > 0);
  const std::vector<int> handles = {g.index(6, 4), g.index(18, 4)};
  lpuppet::BBWOptions options;
  options.max_active_set_iterations = 1000;
  Eigen::MatrixXd W;
  REQUIRE(lpuppet::bounded_biharmonic_weights(g.V, g.F, handles, W, options));
  check_valid_weights(W, handles, g.V.rows());
  const Eigen::SparseMatrix<double> Q = biharmonic_matrix(g);
  const double scale = Eigen::MatrixXd(Q).diagonal().maxCoeff();
  const Eigen::VectorXd w = W.col(1), grad = Q * w;
  double worst = 0;
  for (Eigen::Index v = 0; v < w.size(); ++v) {
    if (v == handles[0] || v == handles[1]) continue;
    if (w(v) == 0.0) worst = std::max(worst, -grad(v));
    else if (w(v) == 1.0) worst = std::max(worst, grad(v));
    else worst = std::max(worst, std::abs(grad(v)));
  }
  CHECK(worst < 1e-6 * scale);
  CHECK((W.col(0) + W.col(1) - Eigen::VectorXd::Ones(w.size())).cwiseAbs().maxCoeff() < 1e-12);
}

namespace {

/// Times BBW on a 50 × 40 grid (2,091 vertices, 10 px edges) with 10 handles;
/// `jitter` (in edge lengths) makes the mesh irregular.
/// @return the best wall-clock time in ms; `cpu_ms` the process CPU time of that run
double time_bbw(double jitter, int runs, Eigen::MatrixXd& W, double& cpu_ms) {
  TestMesh g = grid(50, 40, 500.0, 400.0);
  for (Eigen::Index v = 0; v < g.V.rows(); ++v) {
    const int i = static_cast<int>(v) % 51, j = static_cast<int>(v) / 51;
    g.V(v, 0) += 10 * jitter * std::sin(1.7 * j + i);
    g.V(v, 1) += 10 * jitter * std::cos(2.3 * i + j);
  }
  const std::vector<int> handles = {g.index(5, 5),   g.index(25, 4),  g.index(45, 6),  g.index(8, 20),
                                    g.index(24, 19), g.index(41, 22), g.index(4, 35),  g.index(18, 33),
                                    g.index(33, 36), g.index(47, 37)};
  double best = 1e300;
  for (int run = 0; run < runs; ++run) {
    Eigen::MatrixXd Wr;
    const std::clock_t c0 = std::clock();
    const auto t0 = std::chrono::steady_clock::now();
    REQUIRE(lpuppet::bounded_biharmonic_weights(g.V, g.F, handles, Wr));
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (ms < best) best = ms, cpu_ms = 1000.0 * static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC;
    if (run == 0) W = Wr;
    else CHECK((Wr.array() == W.array()).all());  // deterministic: bitwise identical
  }
  check_valid_weights(W, handles, g.V.rows());
  // Weights are local: each (nearly) vanishes on a good part of the mesh.
  for (int i = 0; i < 10; ++i) CHECK((W.col(i).array() < 1e-6).count() > g.V.rows() / 5);
  return best;
}

}  // namespace

TEST_CASE("BBW: deterministic, and 2,000 vertices with 10 handles (timing)") {
  Eigen::MatrixXd W;
  double cpu = 0;
  const double regular = time_bbw(0.0, 3, W, cpu);
  MESSAGE("BBW, 2091 vertices, 10 handles, regular grid: " << regular << " ms wall, " << cpu << " ms CPU (best of 3)");
  const double irregular = time_bbw(0.1, 1, W, cpu);
  MESSAGE("BBW, 2091 vertices, 10 handles, jittered grid: " << irregular << " ms wall, " << cpu << " ms CPU");
}
