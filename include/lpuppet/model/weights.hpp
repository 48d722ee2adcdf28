#pragma once
/// @file weights.hpp
/// Skinning weights of a layer (docs/method.md §2): bounded biharmonic weights
/// (Jacobson, Baran, Popović, Sorkine: "Bounded Biharmonic Weights for
/// Real-Time Deformation", SIGGRAPH 2011) on a 2-D triangle mesh, with the
/// cotangent Laplacian and lumped mass they are built from. libigl layout:
/// V #V by 2 positions, F #F by 3 vertex indices.
#include <Eigen/Core>
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <numeric>
#include <vector>

namespace lpuppet {

namespace bbw_detail {

/// Whether face f is too thin to carry cotangent weights: twice its area is
/// below 1e-12 times its longest squared edge (a 20°-quality mesh never is).
/// @param cross  twice the signed area of the face
inline bool degenerate_face(double cross, double e0, double e1, double e2) {
  return !(std::abs(cross) > 1e-12 * std::max({e0, e1, e2}));
}

/// The corners of face f of V and its doubled area, for the functions below.
template <class DV, class DF>
bool face_geometry(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F, Eigen::Index f,
                   int idx[3], double p[3][2], double& cross) {
  for (int k = 0; k < 3; ++k) {
    idx[k] = static_cast<int>(F(f, k));
    p[k][0] = static_cast<double>(V(idx[k], 0));
    p[k][1] = static_cast<double>(V(idx[k], 1));
  }
  cross = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]);
  auto sq = [&](int a, int b) {
    const double dx = p[a][0] - p[b][0], dy = p[a][1] - p[b][1];
    return dx * dx + dy * dy;
  };
  return !degenerate_face(cross, sq(0, 1), sq(1, 2), sq(2, 0));
}

/// Union-find with path halving; the representative of a set is its smallest
/// element, so labels are deterministic.
struct DisjointSets {
  std::vector<int> parent;
  explicit DisjointSets(int n) : parent(static_cast<std::size_t>(n)) { std::iota(parent.begin(), parent.end(), 0); }
  int find(int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  void unite(int a, int b) {
    a = find(a);
    b = find(b);
    if (a == b) return;
    if (a < b) std::swap(a, b);
    parent[a] = b;
  }
};

}  // namespace bbw_detail

/// Cotangent Laplacian of a 2-D triangle mesh (libigl's sign convention):
/// L_ij = ½ (cot α_ij + cot β_ij) for an edge ij (α, β the angles opposite it),
/// L_ii = −Σ_j L_ij. L is symmetric and NEGATIVE semi-definite (−L is the P1
/// finite-element stiffness matrix), its rows sum to zero and L·(any affine
/// function) vanishes at interior vertices. Degenerate faces (see
/// bbw_detail::degenerate_face) contribute nothing; face orientation does not matter.
/// @param V  #V by 2 vertex positions
/// @param F  #F by 3 vertex indices into V
/// @param L  output: #V by #V
template <class DV, class DF>
void cotangent_laplacian(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F,
                         Eigen::SparseMatrix<double>& L) {
  const Eigen::Index nv = V.rows();
  std::vector<Eigen::Triplet<double>> t;
  t.reserve(static_cast<std::size_t>(F.rows()) * 12);
  for (Eigen::Index f = 0; f < F.rows(); ++f) {
    int idx[3];
    double p[3][2], cross;
    if (!bbw_detail::face_geometry(V, F, f, idx, p, cross)) continue;
    const double inv2a = 1.0 / std::abs(cross);
    for (int k = 0; k < 3; ++k) {
      // Corner k, opposite edge (i, j): cot = (e_ki · e_kj) / |e_ki × e_kj|.
      const int i = (k + 1) % 3, j = (k + 2) % 3;
      const double ax = p[i][0] - p[k][0], ay = p[i][1] - p[k][1];
      const double bx = p[j][0] - p[k][0], by = p[j][1] - p[k][1];
      const double w = 0.5 * (ax * bx + ay * by) * inv2a;
      t.emplace_back(idx[i], idx[j], w);
      t.emplace_back(idx[j], idx[i], w);
      t.emplace_back(idx[i], idx[i], -w);
      t.emplace_back(idx[j], idx[j], -w);
    }
  }
  L.resize(nv, nv);
  L.setFromTriplets(t.begin(), t.end());
}

/// Lumped (barycentric) mass: each vertex gets one third of the area of every
/// face around it, so M sums to the mesh area. Degenerate faces count zero;
/// a vertex in no face gets zero.
/// @param V  #V by 2 vertex positions
/// @param F  #F by 3 vertex indices into V
/// @param M  output: #V masses (areas)
template <class DV, class DF>
void lumped_mass(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F, Eigen::VectorXd& M) {
  M = Eigen::VectorXd::Zero(V.rows());
  for (Eigen::Index f = 0; f < F.rows(); ++f) {
    int idx[3];
    double p[3][2], cross;
    if (!bbw_detail::face_geometry(V, F, f, idx, p, cross)) continue;
    const double third = std::abs(cross) / 6.0;
    for (int k = 0; k < 3; ++k) M(idx[k]) += third;
  }
}

/// Options of bounded_biharmonic_weights.
struct BBWOptions {
  int max_active_set_iterations = 60;  ///< per handle; then the iterate is clamped to [0, 1]
  double tolerance = 1e-9;             ///< bound violation (and relative multiplier sign) tolerance
};

namespace bbw_detail {
/// Active-set solve of min ½ xᵀKx − rᵀx subject to 0 ≤ x ≤ 1 (Jacobson et al.
/// 2011 solve the same QP with MOSEK; this follows libigl's active_set): solve
/// with the active bounds as equalities, add the violated bounds, release the
/// active bounds whose multiplier has the wrong sign, until nothing changes.
/// K is symmetric positive definite. Each subproblem is the principal block
/// K_II of the inactive variables, eliminated in `order` (the fill-reducing
/// order of all of K, computed once: the order it induces on a subset fills
/// no more than K's own factor restricted to it, so no per-iteration AMD).
/// @param order  the variables in elimination order (a permutation of 0..n−1)
/// @param fixed  n flags: variables held at 0 throughout (other mesh components,
///               decoupled from this problem since K is block-diagonal)
/// @param x      in: the unconstrained minimiser (warm start: its bound
///               violations are the first active set); out: the solution,
///               clamped to [0, 1]
/// @return false if a factorisation fails
inline bool bounded_qp(const Eigen::SparseMatrix<double>& K, const Eigen::VectorXd& r, const std::vector<int>& order,
                       const std::vector<char>& fixed, const BBWOptions& options, Eigen::VectorXd& x) {
  using SpMat = Eigen::SparseMatrix<double>;
  const int n = static_cast<int>(K.rows());
  const double tol = options.tolerance;
  // Multipliers are gradients of the quadratic: compare them on K's scale.
  const double gtol = tol * std::max(1e-300, K.diagonal().cwiseAbs().maxCoeff());
  // −1 at 0, +1 at 1, 0 free, 2 fixed at 0
  std::vector<signed char> state(static_cast<std::size_t>(n), 0);
  bool any = false;
  for (int k = 0; k < n; ++k) {
    if (fixed[k]) state[k] = 2, x(k) = 0.0;
    else if (x(k) < -tol) state[k] = -1, any = true;
    else if (x(k) > 1 + tol) state[k] = 1, any = true;
  }
  Eigen::SimplicialLDLT<SpMat, Eigen::Upper, Eigen::NaturalOrdering<int>> solver;
  std::vector<int> sub(static_cast<std::size_t>(n), -1), inactive, outer;
  SpMat A;
  Eigen::VectorXd b, y, g(n);
  for (int it = 0; any && it < options.max_active_set_iterations; ++it) {
    // Equality-constrained subproblem: K_II x_I = r_I − K_IU 1 (U: active at 1).
    inactive.clear();
    for (int v : order)
      if (state[v] == 0) sub[v] = static_cast<int>(inactive.size()), inactive.push_back(v);
      else sub[v] = -1;
    const int m = static_cast<int>(inactive.size());
    if (m > 0) {
      // Upper triangle of K_II in compressed columns, assembled directly: entry
      // (c, j), c ≤ j, is appended to column j while c ascends, so rows come sorted.
      outer.assign(static_cast<std::size_t>(m) + 1, 0);
      for (int c = 0; c < m; ++c)
        for (SpMat::InnerIterator e(K, inactive[c]); e; ++e)
          if (sub[e.row()] >= c) ++outer[static_cast<std::size_t>(sub[e.row()]) + 1];
      for (int j = 0; j < m; ++j) outer[j + 1] += outer[j];
      A.resize(m, m);
      A.resizeNonZeros(outer[m]);
      std::copy(outer.begin(), outer.end(), A.outerIndexPtr());
      b.resize(m);
      for (int c = 0; c < m; ++c) {
        b(c) = r(inactive[c]);
        for (SpMat::InnerIterator e(K, inactive[c]); e; ++e) {
          const int i = static_cast<int>(e.row());
          if (sub[i] >= c) {
            const int q = outer[sub[i]]++;
            A.innerIndexPtr()[q] = c;
            A.valuePtr()[q] = e.value();
          } else if (state[i] == 1) {
            b(c) -= e.value();
          }
        }
      }
      solver.compute(A);  // natural (pre-applied) order: a cheap symbolic pass
      if (solver.info() != Eigen::Success) return false;
      y = solver.solve(b);
      if (solver.info() != Eigen::Success || !y.allFinite()) return false;
    }
    for (int v = 0; v < n; ++v) x(v) = state[v] == 0 ? y(sub[v]) : (state[v] == 1 ? 1.0 : 0.0);
    g.noalias() = K * x - r;  // gradient; at an active bound it is the multiplier
    bool changed = false;
    for (int k = 0; k < n; ++k) {
      signed char& s = state[k];
      if (s == 0) {
        if (x(k) < -tol) s = -1, changed = true;         // add violated lower bound
        else if (x(k) > 1 + tol) s = 1, changed = true;  // add violated upper bound
      } else if ((s == -1 && g(k) < -gtol) || (s == 1 && g(k) > gtol)) {
        s = 0, changed = true;  // wrong-sign multiplier: the bound holds x back, release it
      }
    }
    if (!changed) break;
  }
  x = x.cwiseMax(0.0).cwiseMin(1.0);
  return true;
}

}  // namespace bbw_detail

/// Bounded biharmonic weights (Jacobson et al. 2011; docs/method.md §2): for each handle i,
/// w_i minimises ½ wᵀ L M⁻¹ L w (L: cotangent_laplacian, M: lumped_mass) subject
/// to w_i(h_j) = δ_ij and 0 ≤ w_i ≤ 1, by an active-set QP warm-started from the
/// unconstrained biharmonic solution; then every row is normalised to sum to one.
/// Per connected component of the mesh (vertices joined by non-degenerate faces):
/// with two or more handles, the QP above; with exactly one handle, w = 1 for it
/// (rigid); with none, w = 1 for the Euclidean-nearest handle (lowest index on a
/// tie) — there the QP would be singular. One handle: W ≡ 1. Deterministic.
/// @param V                #V by 2 rest positions
/// @param F                #F by 3 vertex indices into V
/// @param handle_vertices  #H distinct vertex indices, the handles
/// @param W                output: #V by #H weights, 0 ≤ w ≤ 1, rows summing to one,
///                         W(handle_vertices[j], i) = δ_ij
/// @param options          active-set iteration limit and tolerance
/// @return false if it cannot produce valid weights: no handle, a handle or face
///         index out of range, two handles on one vertex, non-finite positions,
///         or a failed factorisation
template <class DV, class DF, class DW>
bool bounded_biharmonic_weights(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F,
                                const std::vector<int>& handle_vertices, Eigen::PlainObjectBase<DW>& W,
                                const BBWOptions& options = {}) {
  using SpMat = Eigen::SparseMatrix<double>;
  const int nv = static_cast<int>(V.rows());
  const int nh = static_cast<int>(handle_vertices.size());
  if (nh == 0 || V.cols() < 2 || F.cols() != 3) return false;
  for (Eigen::Index f = 0; f < F.rows(); ++f)
    for (int k = 0; k < 3; ++k)
      if (F(f, k) < 0 || F(f, k) >= nv) return false;
  for (int i = 0; i < nv; ++i)
    if (!std::isfinite(static_cast<double>(V(i, 0))) || !std::isfinite(static_cast<double>(V(i, 1)))) return false;
  std::vector<int> handle_of(static_cast<std::size_t>(nv), -1);  // vertex -> handle, or −1
  for (int j = 0; j < nh; ++j) {
    const int h = handle_vertices[j];
    if (h < 0 || h >= nv || handle_of[h] >= 0) return false;
    handle_of[h] = j;
  }
  W.setZero(nv, nh);
  if (nh == 1) {
    W.setOnes(nv, 1);
    return true;
  }

  // Components through the faces the Laplacian sees (non-degenerate ones): on
  // each, L's null space is the constants, so Q_ff below is definite once a
  // component holds a fixed value.
  bbw_detail::DisjointSets sets(nv);
  for (Eigen::Index f = 0; f < F.rows(); ++f) {
    int idx[3];
    double p[3][2], cross;
    if (!bbw_detail::face_geometry(V, F, f, idx, p, cross)) continue;
    sets.unite(idx[0], idx[1]);
    sets.unite(idx[1], idx[2]);
  }
  std::vector<int> handles_in(static_cast<std::size_t>(nv), 0), first_handle(static_cast<std::size_t>(nv), -1);
  for (int j = 0; j < nh; ++j) {
    const int c = sets.find(handle_vertices[j]);
    if (handles_in[c]++ == 0) first_handle[c] = j;
  }
  // The Euclidean-nearest handle (lowest index on a tie), if `component` >= 0 among its handles.
  auto nearest_handle = [&](int v, int component) {
    int best = 0;
    double bd = std::numeric_limits<double>::infinity();
    for (int j = 0; j < nh; ++j) {
      if (component >= 0 && sets.find(handle_vertices[j]) != component) continue;
      const double dx = static_cast<double>(V(v, 0)) - static_cast<double>(V(handle_vertices[j], 0));
      const double dy = static_cast<double>(V(v, 1)) - static_cast<double>(V(handle_vertices[j], 1));
      const double d = dx * dx + dy * dy;
      if (d < bd) bd = d, best = j;
    }
    return best;
  };

  // QP variables: the non-handle vertices of components with ≥ 2 handles.
  std::vector<int> free_index(static_cast<std::size_t>(nv), -1), free_vertex;
  bool qp_needed = false;
  for (int v = 0; v < nv; ++v) {
    const int c = sets.find(v);
    if (handle_of[v] >= 0) {
      W(v, handle_of[v]) = 1.0;
      qp_needed = qp_needed || handles_in[c] >= 2;
    } else if (handles_in[c] == 0) {
      W(v, nearest_handle(v, -1)) = 1.0;
    } else if (handles_in[c] == 1) {
      W(v, first_handle[c]) = 1.0;
    } else {
      free_index[v] = static_cast<int>(free_vertex.size());
      free_vertex.push_back(v);
    }
  }
  const int nf = static_cast<int>(free_vertex.size());
  if (!qp_needed || nf == 0) return true;

  // Q = L M⁻¹ L (Jacobson et al. 2011 Eq. 4, the discrete biharmonic energy).
  SpMat L;
  cotangent_laplacian(V, F, L);
  Eigen::VectorXd M;
  lumped_mass(V, F, M);
  Eigen::VectorXd Minv(nv);
  for (int v = 0; v < nv; ++v) Minv(v) = M(v) > 0 ? 1.0 / M(v) : 0.0;  // M = 0 only where L's row is 0
  const SpMat Q = (L * Minv.asDiagonal() * L).pruned();

  // Split Q into K = Q_ff and, per handle, r_i = −Q(free, h_i) (w_b = e_i).
  std::vector<Eigen::Triplet<double>> kt;
  kt.reserve(static_cast<std::size_t>(Q.nonZeros()));
  Eigen::MatrixXd R = Eigen::MatrixXd::Zero(nf, nh);
  for (int v = 0; v < nv; ++v) {
    for (SpMat::InnerIterator it(Q, v); it; ++it) {
      const int fi = free_index[it.row()];
      if (fi < 0) continue;
      if (free_index[v] >= 0) kt.emplace_back(fi, free_index[v], it.value());
      else if (handle_of[v] >= 0) R(fi, handle_of[v]) = -it.value();
    }
  }
  SpMat K(nf, nf);
  K.setFromTriplets(kt.begin(), kt.end());
  K.makeCompressed();

  // One fill-reducing (AMD) ordering for every solve: the unconstrained
  // biharmonic solutions (the warm starts) use it directly, the active-set
  // subproblems the order it induces on their free variables.
  Eigen::SimplicialLDLT<SpMat> solver;
  solver.analyzePattern(K);
  solver.factorize(K);
  if (solver.info() != Eigen::Success) return false;
  Eigen::MatrixXd X = solver.solve(R);
  if (solver.info() != Eigen::Success || !X.allFinite()) return false;

  // Elimination order of K for the active-set subproblems (P maps a variable to its position).
  std::vector<int> order(static_cast<std::size_t>(nf));
  for (int k = 0; k < nf; ++k) order[solver.permutationP().indices()(k)] = k;

  Eigen::VectorXd x, r;
  std::vector<char> fixed(static_cast<std::size_t>(nf));
  for (int i = 0; i < nh; ++i) {
    const int c = sets.find(handle_vertices[i]);
    if (handles_in[c] < 2) continue;  // rigid component: done above, zero elsewhere
    for (int k = 0; k < nf; ++k) fixed[k] = sets.find(free_vertex[k]) != c;
    x = X.col(i);
    r = R.col(i);
    if (!bbw_detail::bounded_qp(K, r, order, fixed, options, x)) return false;
    for (int k = 0; k < nf; ++k) W(free_vertex[k], i) = x(k);
  }

  // Partition of unity (docs/method.md §2: normalised after the QP). A row clamped to all
  // zeros (not seen in practice) falls back to the nearest handle of its component.
  for (int k = 0; k < nf; ++k) {
    const int v = free_vertex[k];
    const double s = W.row(v).sum();
    if (s > 1e-12) {
      W.row(v) /= s;
    } else {
      W.row(v).setZero();
      W(v, nearest_handle(v, sets.find(v))) = 1.0;
    }
  }
  return true;
}

}  // namespace lpuppet
