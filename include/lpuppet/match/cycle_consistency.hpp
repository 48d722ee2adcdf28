#pragma once
/// @file cycle_consistency.hpp
/// Cycle consistency over many frames (docs/method.md §8, paper §5 "Synchronization for
/// cycle-consistency"): the pairwise ω of many frame pairs, stacked into one
/// symmetric Ω ∈ R^{|Q|×|Q|} (Q = the keypoints of all images), are projected
/// onto a non-negative low-rank A Aᵀ ≈ Ω (symmetric NMF); the improved ω of a
/// pair is the matching block of A Aᵀ, read at the pair's compatible
/// candidates only.
///
/// Why it helps: a column of A acts as one "universe" point seen in many
/// images; A Aᵀ is large for two keypoints that load on the same columns,
/// that is, that are linked by many consistent paths through other images,
/// and small for a match that no cycle confirms.
///
/// Symmetric NMF, min_{A ≥ 0} ‖Ω − A Aᵀ‖_F², two proven algorithms:
/// - exact cyclic coordinate descent (Vandaele, Gillis, Lei, Zhong & Dhillon
///   2016, "Efficient and non-convex coordinate descent for symmetric NMF"):
///   each entry A(i,k) in turn is set to the minimiser over x ≥ 0 of the
///   objective in that entry, a quartic (the largest root of a cubic, or 0).
///   A stays sparse (entries become exactly 0), and the work per sweep is
///   about nnz(Ω)·s + n·r·s for s non-zeros per row of A. Sequential;
/// - the damped multiplicative update of Ding, He & Simon 2005,
///   A ← A ∘ (1 − β + β (ΩA) ⊘ (A AᵀA)), β = ½: dense (n·r² per iteration),
///   parallel, slower to converge.
/// Neither forms the dense n × n product A Aᵀ. The random start is that of
/// Kuang, Ding & Park 2012 (uniform, so that the mean of A Aᵀ is the mean of
/// Ω); any start is first scaled by the α minimising ‖Ω − α² A Aᵀ‖.
/// ‖Ω − AAᵀ‖² is evaluated as ‖Ω‖² − 2 tr(AᵀΩA) + ‖AᵀA‖². On an exact
/// rank-10 Ω of size 200, coordinate descent reaches a relative residual of
/// 1e-8 in 47 sweeps, the multiplicative update 2e-3 in 1000.
///
/// Many frames with few pairs: cycle_consistent_matches fits only the blocks
/// of Ω that pairs observed (detail::cycle::Blocks), so that a pair not
/// matched counts as unknown rather than as "no match"; both algorithms then
/// use, for the rows of image I, the Gram matrix Σ_{J observed with I} A_Jᵀ A_J.
/// Memory: the sparse rows of A plus one r × r Gram matrix per image.
///
/// Determinism: the result depends on the inputs and the seed only. Parallel
/// passes cut the rows into a fixed number of chunks (independent of the
/// thread count) and sum their partial results in order.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <Eigen/Sparse>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "voting.hpp"

namespace lpuppet {

/// The algorithm of symmetric_nmf.
enum class SymmetricNmfMethod {
  coordinate_descent,  ///< Vandaele et al. 2016: exact cyclic coordinate descent, sparse A, sequential
  multiplicative,      ///< Ding, He & Simon 2005, β = ½: dense, parallel
};

struct SymmetricNmfOptions {
  int rank = 10;              ///< r, columns of A (at least 1)
  int max_iterations = 300;   ///< sweeps (coordinate descent) or updates (multiplicative), at most; 0: the start only
  /// Stop when an iteration lowers the relative residual ‖Ω − AAᵀ‖_F/‖Ω‖_F by
  /// less than tolerance times its value (or the residual is below tolerance²).
  double tolerance = 1e-4;
  SymmetricNmfMethod method = SymmetricNmfMethod::coordinate_descent;
  /// false: the diagonal of Ω is not fitted (the objective sums over i ≠ j only).
  bool fit_diagonal = true;
  std::uint64_t seed = 0;     ///< seed of the random start
  /// Threads of the parallel passes (the multiplicative update; the residual
  /// and Gram passes of coordinate descent, whose sweeps are sequential).
  /// Does not change the result.
  int threads = 1;

  void validate() const {
    if (rank < 1) throw Error("SymmetricNmfOptions", "rank is " + std::to_string(rank) + "; it must be at least 1");
    if (max_iterations < 0)
      throw Error("SymmetricNmfOptions", "max_iterations is " + std::to_string(max_iterations) + "; it must be at least 0");
    if (!(tolerance >= 0) || !std::isfinite(tolerance))
      throw Error("SymmetricNmfOptions", "tolerance is " + std::to_string(tolerance) + "; it must be finite and at least 0");
    if (method != SymmetricNmfMethod::coordinate_descent && method != SymmetricNmfMethod::multiplicative)
      throw Error("SymmetricNmfOptions", "unknown method");
    if (threads < 1 || threads > 1024)
      throw Error("SymmetricNmfOptions", "threads is " + std::to_string(threads) + "; it must be 1 to 1024");
  }
};

struct SymmetricNmfSummary {
  int iterations = 0;             ///< sweeps or updates made
  double initial_residual = 0;    ///< ‖Ω − AAᵀ‖_F/‖Ω‖_F at the (scaled) start
  double relative_residual = 0;   ///< ‖Ω − AAᵀ‖_F/‖Ω‖_F of the returned A (0 when Ω = 0)
  bool converged = false;         ///< stopped by the tolerance rather than max_iterations
  double nonzero_share = 0;       ///< share of the entries of A that are not 0
  double seconds = 0;             ///< wall time
};

namespace detail {
namespace cycle {

/// A sparse row of A: (column, value > 0), by increasing column.
using Row = std::vector<std::pair<int, double>>;
using Rows = std::vector<Row>;

/// Uniform in (0, 1] from one draw (the same on every platform).
template <class Deferred = void>
inline double unit_draw(std::mt19937_64& rng) { return static_cast<double>((rng() >> 11) + 1) * 0x1.0p-53; }

template <class Deferred = void>
inline Rows to_rows(const Eigen::MatrixXd& A) {
  Rows rows(static_cast<std::size_t>(A.rows()));
  for (Eigen::Index i = 0; i < A.rows(); ++i)
    for (Eigen::Index k = 0; k < A.cols(); ++k)
      if (A(i, k) > 0) rows[static_cast<std::size_t>(i)].emplace_back(static_cast<int>(k), A(i, k));
  return rows;
}

template <class Deferred = void>
inline Eigen::MatrixXd to_dense(const Rows& rows, Eigen::Index r) {
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(rows.size()), r);
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (const auto& kv : rows[i]) A(static_cast<Eigen::Index>(i), kv.first) = kv.second;
  return A;
}

/// Dot product of two sparse rows.
template <class Deferred = void>
inline double dot(const Row& a, const Row& b) {
  double s = 0;
  std::size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (a[i].first < b[j].first) ++i;
    else if (b[j].first < a[i].first) ++j;
    else s += a[i++].second * b[j++].second;
  }
  return s;
}

/// Throws unless Ω is square, finite, non-negative and symmetric (to 1e-10 of its largest entry).
template <class Deferred = void>
inline void check_symmetric_nonnegative(const Eigen::SparseMatrix<double>& Omega) {
  const char* where = "symmetric_nmf";
  if (Omega.rows() != Omega.cols())
    throw Error(where, "Ω is " + std::to_string(Omega.rows()) + " by " + std::to_string(Omega.cols()) + "; it must be square");
  double largest = 0;
  for (Eigen::Index c = 0; c < Omega.outerSize(); ++c)
    for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, c); it; ++it) {
      if (!std::isfinite(it.value())) throw Error(where, "Ω has a non-finite entry");
      if (it.value() < 0) throw Error(where, "Ω has a negative entry");
      largest = std::max(largest, it.value());
    }
  // Walk the columns of Ω and of Ωᵀ together (both have sorted inner indices).
  const Eigen::SparseMatrix<double> T = Omega.transpose();
  const double tol = 1e-10 * largest;
  for (Eigen::Index c = 0; c < Omega.outerSize(); ++c) {
    Eigen::SparseMatrix<double>::InnerIterator a(Omega, c), b(T, c);
    while (a || b) {
      double d;
      if (a && (!b || a.index() < b.index())) {
        d = a.value();
        ++a;
      } else if (b && (!a || b.index() < a.index())) {
        d = b.value();
        ++b;
      } else {
        d = a.value() - b.value();
        ++a;
        ++b;
      }
      if (std::abs(d) > tol) throw Error(where, "Ω is not symmetric");
    }
  }
}

/// Blocks of rows (the images) and the pairs of blocks that the objective
/// counts: Σ over counted block pairs (I, J) of ‖Ω_IJ − A_I A_Jᵀ‖². The
/// counted pairs are symmetric and include every (I, I); one block is the
/// plain ‖Ω − AAᵀ‖².
struct Blocks {
  std::vector<Eigen::Index> offset;  ///< #blocks + 1 row offsets, from 0 to n
  std::vector<char> counted;         ///< #blocks², row-major: (I, J) counted
  int count() const { return static_cast<int>(offset.size()) - 1; }
  bool pair(int I, int J) const { return counted[static_cast<std::size_t>(I) * static_cast<std::size_t>(count()) + static_cast<std::size_t>(J)] != 0; }
  static Blocks single(Eigen::Index n) {
    Blocks b;
    b.offset = {0, n};
    b.counted = {1};
    return b;
  }
};

/// Work units of the parallel passes: fixed sub-ranges of each block, the
/// split depending on the blocks only (never on the thread count).
struct Unit {
  int block;
  Eigen::Index begin, end;
};
template <class Deferred = void>
inline std::vector<Unit> units_of(const Blocks& blocks) {
  const int B = blocks.count(), sub = std::max(1, 32 / std::max(1, B));
  std::vector<Unit> u;
  for (int I = 0; I < B; ++I) {
    const Eigen::Index a = blocks.offset[static_cast<std::size_t>(I)], len = blocks.offset[static_cast<std::size_t>(I) + 1] - a;
    for (int c = 0; c < sub; ++c) u.push_back({I, a + len * c / sub, a + len * (c + 1) / sub});
  }
  return u;
}

/// H = Σ_{J counted with I} G_J, from the total of all G_J when that is shorter.
template <class Deferred = void>
inline void counted_gram(const Blocks& blocks, const std::vector<Eigen::MatrixXd>& G, const Eigen::MatrixXd& total, int I,
                         Eigen::MatrixXd& H) {
  const int B = blocks.count();
  int counted = 0;
  for (int J = 0; J < B; ++J) counted += blocks.pair(I, J) ? 1 : 0;
  if (2 * counted <= B) {
    H.setZero(total.rows(), total.cols());
    for (int J = 0; J < B; ++J)
      if (blocks.pair(I, J)) H += G[static_cast<std::size_t>(J)];
  } else {
    H = total;
    for (int J = 0; J < B; ++J)
      if (!blocks.pair(I, J)) H -= G[static_cast<std::size_t>(J)];
  }
}

/// Σ over counted (I, J) of ‖A_I A_Jᵀ‖² = Σ_I ⟨G_I, H_I⟩.
template <class Deferred = void>
inline double counted_gram_norm(const Blocks& blocks, const std::vector<Eigen::MatrixXd>& G, const Eigen::MatrixXd& total) {
  double s = 0;
  Eigen::MatrixXd H;
  for (int I = 0; I < blocks.count(); ++I) {
    counted_gram(blocks, G, total, I, H);
    s += (G[static_cast<std::size_t>(I)].array() * H.array()).sum();
  }
  return s;
}

/// Per block G_I = A_Iᵀ A_I (r by r), their total, tr(AᵀΩA) and Σ_i ‖A_i‖⁴, of sparse rows.
template <class Deferred = void>
inline void gram_and_trace(const Eigen::SparseMatrix<double>& Omega, const Rows& rows, Eigen::Index r, int threads,
                           const Blocks& blocks, std::vector<Eigen::MatrixXd>& G, Eigen::MatrixXd& total, double& trace,
                           double& diag4) {
  const std::vector<Unit> units = units_of(blocks);
  const bool whole = units.size() == static_cast<std::size_t>(blocks.count());  // a unit per block: no partial sums
  std::vector<Eigen::MatrixXd> partial_gram(whole ? 0 : units.size());
  std::vector<double> partial_trace(units.size(), 0.0), partial_diag4(units.size(), 0.0);
  G.resize(static_cast<std::size_t>(blocks.count()));
  parallel_for_chunks(static_cast<int>(units.size()), threads, [&](int c) {
    const Unit& u = units[static_cast<std::size_t>(c)];
    Eigen::MatrixXd& g = whole ? G[static_cast<std::size_t>(u.block)] : partial_gram[static_cast<std::size_t>(c)];
    g = Eigen::MatrixXd::Zero(r, r);
    std::vector<double> dense(static_cast<std::size_t>(r), 0.0);
    double t = 0, d4 = 0;
    for (Eigen::Index i = u.begin; i < u.end; ++i) {
      const Row& row = rows[static_cast<std::size_t>(i)];
      double norm2 = 0;
      for (const auto& x : row) {
        dense[static_cast<std::size_t>(x.first)] = x.second;
        norm2 += x.second * x.second;
        for (const auto& y : row) g(y.first, x.first) += x.second * y.second;
      }
      d4 += norm2 * norm2;
      // A_i · (ΩA)_i = Σ_j Ω_ij A_i · A_j (Ω symmetric: its column i is its row i).
      for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, i); it; ++it) {
        double d = 0;
        for (const auto& y : rows[static_cast<std::size_t>(it.index())]) d += dense[static_cast<std::size_t>(y.first)] * y.second;
        t += it.value() * d;
      }
      for (const auto& x : row) dense[static_cast<std::size_t>(x.first)] = 0.0;
    }
    partial_trace[static_cast<std::size_t>(c)] = t;
    partial_diag4[static_cast<std::size_t>(c)] = d4;
  });
  if (!whole) {
    for (Eigen::MatrixXd& g : G) g = Eigen::MatrixXd::Zero(r, r);
    for (std::size_t c = 0; c < units.size(); ++c) G[static_cast<std::size_t>(units[c].block)] += partial_gram[c];
  }
  total = Eigen::MatrixXd::Zero(r, r);
  trace = diag4 = 0;
  for (std::size_t c = 0; c < units.size(); ++c) {
    trace += partial_trace[c];
    diag4 += partial_diag4[c];
  }
  for (const Eigen::MatrixXd& g : G) total += g;
}

/// argmin_{x ≥ 0} x⁴/4 + a x²/2 + b x: 0 or the largest real root of
/// x³ + a x + b (Cardano), whichever is lower (Vandaele et al. 2016, §3).
template <class Deferred = void>
inline double quartic_argmin(double a, double b) {
  const double p3 = a / 3.0, q2 = b / 2.0;
  const double disc = q2 * q2 + p3 * p3 * p3;
  double x;
  if (disc >= 0) {  // one real root: u + v with u v = −a/3, |u| the larger of the two
    const double u = std::cbrt(-q2 - std::copysign(std::sqrt(disc), q2));
    x = u != 0 ? u - p3 / u : 0.0;
  } else {  // three real roots (a < 0): the largest
    const double c = std::max(-1.0, std::min(1.0, -q2 / std::sqrt(-p3 * p3 * p3)));
    x = 2.0 * std::sqrt(-p3) * std::cos(std::acos(c) / 3.0);
  }
  const double curvature = 3.0 * x * x + a;  // one Newton step against rounding
  if (curvature > 0) x -= (x * x * x + a * x + b) / curvature;
  if (!(x > 0)) return 0.0;
  return x * x * (0.25 * x * x + 0.5 * a) + b * x < 0 ? x : 0.0;
}

/// One cyclic sweep of exact coordinate descent over the rows of A, block by
/// block. For row i of block I: H = the counted Gram matrix of I without row
/// i's own share (fixed while row i is updated), W = Σ_{j≠i} Ω_ij A_j,
/// h = A_i H; for x = A(i,k) (old value x0, q = ‖A_i‖² − x0²) the counted
/// objective is 4 (x⁴/4 + a x²/2 + b x) + const with
/// a = H_kk + q − Ω_ii,  b = h_k − x0 H_kk − W_k.
/// Without the diagonal (fit_diagonal false) the x⁴ term and q − Ω_ii drop:
/// x = max(0, −b/H_kk). G and total are brought up to date block by block.
template <class Deferred = void>
inline void coordinate_sweep(const Eigen::SparseMatrix<double>& Omega, Rows& rows, const Blocks& blocks,
                             std::vector<Eigen::MatrixXd>& G, Eigen::MatrixXd& total, bool fit_diagonal) {
  const Eigen::Index r = total.rows();
  std::vector<double> W(static_cast<std::size_t>(r), 0.0), h(static_cast<std::size_t>(r), 0.0), x(static_cast<std::size_t>(r), 0.0);
  Eigen::MatrixXd H;
  auto outer = [&](const Row& row, double sign) {  // H += sign · A_iᵀ A_i
    for (const auto& u : row)
      for (const auto& v : row) H(v.first, u.first) += sign * u.second * v.second;
  };
  for (int I = 0; I < blocks.count(); ++I) {
    counted_gram(blocks, G, total, I, H);
    const Eigen::Index begin = blocks.offset[static_cast<std::size_t>(I)], end = blocks.offset[static_cast<std::size_t>(I) + 1];
    for (Eigen::Index i = begin; i < end; ++i) {
      double dii = 0;
      for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, i); it; ++it) {
        if (it.index() == i) {
          dii = it.value();
          continue;
        }
        const double w = it.value();
        for (const auto& v : rows[static_cast<std::size_t>(it.index())]) W[static_cast<std::size_t>(v.first)] += w * v.second;
      }
      Row& row = rows[static_cast<std::size_t>(i)];
      outer(row, -1.0);
      double norm2 = 0;
      std::fill(h.begin(), h.end(), 0.0);
      Eigen::Map<Eigen::VectorXd> hv(h.data(), r);
      for (const auto& u : row) {
        x[static_cast<std::size_t>(u.first)] = u.second;
        norm2 += u.second * u.second;
        hv.noalias() += u.second * H.col(u.first);
      }
      for (Eigen::Index k = 0; k < r; ++k) {
        const std::size_t ks = static_cast<std::size_t>(k);
        const double x0 = x[ks], hkk = H(k, k);
        const double b = h[ks] - x0 * hkk - W[ks];
        double x1;
        if (fit_diagonal) {
          const double a = hkk + std::max(0.0, norm2 - x0 * x0) - dii;
          if (x0 == 0 && a >= 0 && b >= 0) continue;  // the quartic rises from 0
          x1 = quartic_argmin(a, b);
        } else {
          if ((x0 == 0 && b >= 0) || !(hkk > 0)) continue;
          x1 = std::max(0.0, -b / hkk);
        }
        if (x1 == x0) continue;
        hv.noalias() += (x1 - x0) * H.col(k);
        norm2 += x1 * x1 - x0 * x0;
        x[ks] = x1;
      }
      row.clear();
      for (Eigen::Index k = 0; k < r; ++k) {
        const std::size_t ks = static_cast<std::size_t>(k);
        if (x[ks] > 0) row.emplace_back(static_cast<int>(k), x[ks]);
        x[ks] = 0.0;
        W[ks] = 0.0;
      }
      outer(row, 1.0);
    }
    // The block's Gram matrix afresh from its new rows, and the total.
    Eigen::MatrixXd g = Eigen::MatrixXd::Zero(r, r);
    for (Eigen::Index i = begin; i < end; ++i)
      for (const auto& u : rows[static_cast<std::size_t>(i)])
        for (const auto& v : rows[static_cast<std::size_t>(i)]) g(v.first, u.first) += u.second * v.second;
    total += g - G[static_cast<std::size_t>(I)];
    G[static_cast<std::size_t>(I)].swap(g);
  }
}

/// Stopping rule shared by both methods.
template <class Deferred = void>
inline bool stalled(double e, double previous, int it, double tolerance) {
  return e <= tolerance * tolerance || (it > 0 && previous - e <= tolerance * previous);
}

/// Coordinate descent from rows (scaled first); the result replaces rows.
template <class Deferred = void>
inline void factorize_coordinate(const Eigen::SparseMatrix<double>& Omega, const SymmetricNmfOptions& o, double omega2,
                                 const Blocks& blocks, Rows& rows, SymmetricNmfSummary& s) {
  const Eigen::Index r = o.rank;
  std::vector<Eigen::MatrixXd> G;
  Eigen::MatrixXd total;
  double trace = 0, diag4 = 0;
  gram_and_trace(Omega, rows, r, o.threads, blocks, G, total, trace, diag4);
  // ‖A Aᵀ‖² over the counted entries (without the diagonal: less Σ_i ‖A_i‖⁴).
  auto fitted_norm = [&] { return counted_gram_norm(blocks, G, total) - (o.fit_diagonal ? 0.0 : diag4); };
  double g2 = fitted_norm();
  if (trace > 0 && g2 > 0) {  // A ← α A, α² = tr(AᵀΩA)/‖AAᵀ‖² (counted entries)
    const double alpha2 = trace / g2, alpha = std::sqrt(alpha2);
    for (Row& row : rows)
      for (auto& v : row) v.second *= alpha;
    for (Eigen::MatrixXd& g : G) g *= alpha2;
    total *= alpha2;
    trace *= alpha2;
    g2 *= alpha2 * alpha2;
  }
  auto residual = [&] { return std::sqrt(std::max(0.0, omega2 - 2.0 * trace + g2) / omega2); };
  double previous = residual();
  s.initial_residual = s.relative_residual = previous;
  for (int it = 0; it < o.max_iterations; ++it) {
    coordinate_sweep(Omega, rows, blocks, G, total, o.fit_diagonal);
    gram_and_trace(Omega, rows, r, o.threads, blocks, G, total, trace, diag4);  // afresh, against drift
    g2 = fitted_norm();
    const double e = residual();
    s.iterations = it + 1;
    s.relative_residual = e;
    if (stalled(e, previous, 1, o.tolerance)) {
      s.converged = true;
      break;
    }
    previous = e;
  }
  if (s.relative_residual <= o.tolerance * o.tolerance) s.converged = true;
}

/// The multiplicative update from A (scaled first); the result replaces A.
/// With blocks, A AᵀA becomes A_I H_I row block by row block; without the
/// diagonal, less ‖A_i‖² A_i.
template <class Deferred = void>
inline void factorize_multiplicative(const Eigen::SparseMatrix<double>& Omega, const SymmetricNmfOptions& o,
                                     double omega2, const Blocks& blocks, Eigen::MatrixXd& A, SymmetricNmfSummary& s) {
  const Eigen::Index n = A.rows(), r = A.cols();
  const int B = blocks.count();
  const std::vector<Unit> units = units_of(blocks);
  Eigen::MatrixXd B1(n, r);  // the update
  std::vector<Eigen::MatrixXd> partial_gram(units.size()), G(static_cast<std::size_t>(B)), H(static_cast<std::size_t>(B));
  std::vector<double> partial_trace(units.size()), partial_diag4(units.size());
  const double beta = 0.5;
  double g2 = 0;
  // One pass: the Gram matrices, then per unit ΩA (rows of ΩA are columns of
  // the symmetric Ω, transposed), its share of tr(AᵀΩA) and, if update,
  // B1 = A ∘ (1 − β + β (ΩA) ⊘ (A_I H_I)). Returns tr(AᵀΩA).
  auto pass = [&](bool update) {
    parallel_for_chunks(static_cast<int>(units.size()), o.threads, [&](int c) {
      const Unit& u = units[static_cast<std::size_t>(c)];
      Eigen::MatrixXd& g = partial_gram[static_cast<std::size_t>(c)];
      g = Eigen::MatrixXd::Zero(r, r);
      g.selfadjointView<Eigen::Lower>().rankUpdate(A.middleRows(u.begin, u.end - u.begin).transpose());
    });
    for (int I = 0; I < B; ++I) G[static_cast<std::size_t>(I)] = Eigen::MatrixXd::Zero(r, r);
    for (std::size_t c = 0; c < units.size(); ++c) G[static_cast<std::size_t>(units[c].block)] += partial_gram[c];
    Eigen::MatrixXd total = Eigen::MatrixXd::Zero(r, r);
    for (Eigen::MatrixXd& g : G) {
      g = g.selfadjointView<Eigen::Lower>();
      total += g;
    }
    for (int I = 0; I < B; ++I) counted_gram(blocks, G, total, I, H[static_cast<std::size_t>(I)]);
    g2 = 0;
    for (int I = 0; I < B; ++I) g2 += (G[static_cast<std::size_t>(I)].array() * H[static_cast<std::size_t>(I)].array()).sum();
    parallel_for_chunks(static_cast<int>(units.size()), o.threads, [&](int c) {
      const Unit& u = units[static_cast<std::size_t>(c)];
      const Eigen::Index a = u.begin, len = u.end - u.begin;
      const Eigen::MatrixXd WA = Omega.middleCols(a, len).transpose() * A;
      partial_trace[static_cast<std::size_t>(c)] = (A.middleRows(a, len).array() * WA.array()).sum();
      const Eigen::VectorXd norm2 = A.middleRows(a, len).rowwise().squaredNorm();
      partial_diag4[static_cast<std::size_t>(c)] = norm2.squaredNorm();
      if (!update) return;
      const Eigen::MatrixXd AG = A.middleRows(a, len) * H[static_cast<std::size_t>(u.block)];
      for (Eigen::Index k = 0; k < r; ++k)
        for (Eigen::Index i = 0; i < len; ++i) {
          const double den = o.fit_diagonal ? AG(i, k) : AG(i, k) - norm2(i) * A(a + i, k);
          B1(a + i, k) = A(a + i, k) * (1.0 - beta + beta * (den > 0 ? WA(i, k) / den : 0.0));
        }
    });
    double trace = 0;
    for (std::size_t c = 0; c < units.size(); ++c) {
      trace += partial_trace[c];
      if (!o.fit_diagonal) g2 -= partial_diag4[c];
    }
    return trace;
  };
  {
    const double trace = pass(false);
    if (trace > 0 && g2 > 0) A *= std::sqrt(std::sqrt(trace / g2));
  }
  double previous = std::numeric_limits<double>::infinity();
  for (int it = 0;; ++it) {
    const bool last = it == o.max_iterations;
    const double trace = pass(!last);
    const double e = std::sqrt(std::max(0.0, omega2 - 2.0 * trace + g2) / omega2);
    if (it == 0) s.initial_residual = e;
    s.relative_residual = e;
    if (stalled(e, previous, it, o.tolerance)) {
      s.converged = true;
      break;  // A is returned; the update in B1 is dropped
    }
    if (last) break;
    previous = e;
    A.swap(B1);
    s.iterations = it + 1;
  }
}

/// symmetric_nmf on sparse rows (see there), fitting the counted blocks of Ω
/// only; `initial` may be null. The entries of Ω outside counted blocks are
/// dropped.
template <class Deferred = void>
inline Rows factorize(const Eigen::SparseMatrix<double>& Omega_in, const SymmetricNmfOptions& options,
                      SymmetricNmfSummary* summary, const Eigen::MatrixXd* initial, const Blocks& blocks) {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  const char* where = "symmetric_nmf";
  options.validate();
  check_symmetric_nonnegative(Omega_in);
  const Eigen::Index n = Omega_in.rows(), r = options.rank;
  const int B = blocks.count();
  if (B < 1 || blocks.offset.front() != 0 || blocks.offset.back() != n ||
      blocks.counted.size() != static_cast<std::size_t>(B) * static_cast<std::size_t>(B))
    throw Error(where, "inconsistent blocks");
  std::vector<int> block_of(static_cast<std::size_t>(n));
  bool all = true;
  for (int I = 0; I < B; ++I) {
    if (blocks.offset[static_cast<std::size_t>(I) + 1] < blocks.offset[static_cast<std::size_t>(I)] || !blocks.pair(I, I))
      throw Error(where, "inconsistent blocks");
    for (Eigen::Index i = blocks.offset[static_cast<std::size_t>(I)]; i < blocks.offset[static_cast<std::size_t>(I) + 1]; ++i)
      block_of[static_cast<std::size_t>(i)] = I;
    for (int J = 0; J < B; ++J) {
      if (blocks.pair(I, J) != blocks.pair(J, I)) throw Error(where, "inconsistent blocks");
      all = all && blocks.pair(I, J);
    }
  }
  // Ω without the entries that are not fitted.
  Eigen::SparseMatrix<double> masked;
  const bool keep_all = all && options.fit_diagonal;
  if (!keep_all) {
    masked = Omega_in;
    masked.prune([&](Eigen::Index i, Eigen::Index j, double) {
      return (options.fit_diagonal || i != j) &&
             blocks.pair(block_of[static_cast<std::size_t>(i)], block_of[static_cast<std::size_t>(j)]);
    });
  }
  const Eigen::SparseMatrix<double>& Omega = keep_all ? Omega_in : masked;
  if (initial) {
    if (initial->rows() != n || initial->cols() != r)
      throw Error(where, "the initial A is " + std::to_string(initial->rows()) + " by " + std::to_string(initial->cols()) +
                             "; it must be " + std::to_string(n) + " by " + std::to_string(r));
    if (!initial->allFinite() || (initial->size() > 0 && initial->minCoeff() < 0))
      throw Error(where, "the initial A must be finite and non-negative");
  }
  SymmetricNmfSummary s;
  Rows rows(static_cast<std::size_t>(n));
  const double omega2 = n > 0 ? Omega.squaredNorm() : 0.0;
  if (omega2 > 0) {
    Eigen::MatrixXd A;
    if (initial) {
      A = *initial;
    } else {
      // Kuang, Ding & Park 2012: uniform in (0, 2 √(mean Ω / r)], row by row.
      const double mean = Omega.sum() / (static_cast<double>(n) * static_cast<double>(n));
      const double scale = 2.0 * std::sqrt(mean / static_cast<double>(r));
      std::mt19937_64 rng(detail::match::mix_seed(options.seed, 0));
      A.resize(n, r);
      for (Eigen::Index i = 0; i < n; ++i)
        for (Eigen::Index k = 0; k < r; ++k) A(i, k) = scale * unit_draw(rng);
    }
    if (options.method == SymmetricNmfMethod::multiplicative) {
      factorize_multiplicative(Omega, options, omega2, blocks, A, s);
      rows = to_rows(A);
    } else {
      rows = to_rows(A);
      A = Eigen::MatrixXd();
      factorize_coordinate(Omega, options, omega2, blocks, rows, s);
    }
    std::size_t nz = 0;
    for (const Row& row : rows) nz += row.size();
    s.nonzero_share = static_cast<double>(nz) / (static_cast<double>(n) * static_cast<double>(r));
  } else {
    s.converged = true;
  }
  s.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  if (summary) *summary = s;
  return rows;
}

}  // namespace cycle
}  // namespace detail

/// Symmetric non-negative matrix factorisation (docs/method.md §8): A ≥ 0 minimising
/// ‖Ω − A Aᵀ‖_F² for a symmetric non-negative Ω.
/// @param Omega    n by n, symmetric (checked), non-negative, sparse
/// @param options  rank r, method, iterations, tolerance, seed, threads (validated)
/// @param summary  optional: iterations, relative residuals, sparsity, seconds
/// @param initial  optional: the start, n by r, non-negative (with the
///                 multiplicative update an entry that is 0 stays 0); null:
///                 the seeded random start of Kuang, Ding & Park 2012
/// @return A, n by r, non-negative
template <class Deferred = void>
inline Eigen::MatrixXd symmetric_nmf(const Eigen::SparseMatrix<double>& Omega, const SymmetricNmfOptions& options,
                                     SymmetricNmfSummary* summary = nullptr, const Eigen::MatrixXd* initial = nullptr) {
  return detail::cycle::to_dense(
      detail::cycle::factorize(Omega, options, summary, initial, detail::cycle::Blocks::single(Omega.rows())), options.rank);
}

/// One pairwise match of a multi-image problem.
struct PairMatch {
  int ref_image = 0;  ///< image of the reference keypoints (rows of match)
  int tgt_image = 0;  ///< image of the target keypoints (entries of match.compatible)
  MatchResult match;  ///< voting's result (docs/method.md §5); compatible and omega are read
};

/// How cycle_consistent_matches chooses the rank of A.
enum class CycleRank {
  /// [choice] ceil(rank_scale · the largest keypoint count of one image), at
  /// most |Q|: the keypoints of one image are distinct points, so the number
  /// of "universe" points is at least that.
  largest_image,
  /// nmf.rank as given.
  given,
};

struct CycleConsistencyOptions {
  /// The factorisation; its rank is used with CycleRank::given only.
  /// [choice] tolerance 1e-3 and at most 100 sweeps: the matches settle long
  /// before the residual does (tests/match/cycle_consistency.cpp).
  SymmetricNmfOptions nmf = [] {
    SymmetricNmfOptions o;
    o.tolerance = 1e-3;
    o.max_iterations = 100;
    return o;
  }();
  CycleRank rank_rule = CycleRank::largest_image; ///< the rank of A
  /// CycleRank::largest_image: rank = ceil(rank_scale · max_i #Q_i).
  /// [choice] 1.5: one image sees only part of the points seen over all
  /// images; measured on synthetic problems, a rank below the number of
  /// distinct points costs much precision, a rank above it little.
  double rank_scale = 1.5;
  /// [choice] Ω's diagonal: ω of a keypoint with itself, on the scale of the
  /// pair blocks (each divided by its largest ω, so 1 = a pair's best match).
  /// Measured on the synthetic tests: 0 (fitted) gives 1–4 points more
  /// precision than 1; not fitting the diagonal (nmf.fit_diagonal) much less.
  double self_weight = 1.0;
  /// [choice] Start the factorisation from columns of Ω (see
  /// cycle_consistent_matches) rather than from symmetric_nmf's random start.
  bool start_from_matches = true;
  /// With start_from_matches: uniform (0, start_floor] added to every entry of
  /// the start. 0 keeps it sparse (coordinate descent grows entries itself);
  /// the multiplicative update never grows an exact 0, give it e.g. 0.01.
  double start_floor = 0.0;
  /// [choice] Fit only the blocks of Ω that some pair observed (both
  /// orientations) and each image with itself, so that pairs not given are
  /// unknown rather than "no match"; the same as false when all pairs are given.
  bool observed_only = true;

  void validate() const {
    SymmetricNmfOptions o = nmf;
    if (rank_rule == CycleRank::largest_image) o.rank = 1;  // not used
    o.validate();
    if (rank_rule != CycleRank::largest_image && rank_rule != CycleRank::given)
      throw Error("CycleConsistencyOptions", "unknown rank_rule");
    if (!(rank_scale > 0) || !std::isfinite(rank_scale))
      throw Error("CycleConsistencyOptions", "rank_scale is " + std::to_string(rank_scale) + "; it must be positive");
    if (!(self_weight >= 0) || !std::isfinite(self_weight))
      throw Error("CycleConsistencyOptions", "self_weight is " + std::to_string(self_weight) + "; it must be at least 0");
    if (!(start_floor >= 0) || !std::isfinite(start_floor))
      throw Error("CycleConsistencyOptions", "start_floor is " + std::to_string(start_floor) + "; it must be at least 0");
  }
};

struct CycleConsistencySummary {
  Eigen::Index keypoints = 0;   ///< |Q|, rows of Ω
  Eigen::Index nonzeros = 0;    ///< stored entries of Ω
  int rank = 0;                 ///< columns of A
  SymmetricNmfSummary nmf;      ///< the factorisation
  double seconds = 0;           ///< wall time, all of it
};

/// Cycle-consistent pairwise matches (docs/method.md §8, paper §5).
///
/// Ω, |Q| by |Q| with Q the keypoints of all images in order (image i's
/// keypoints at offset_i = Σ_{j<i} #Q_j): each pair's ω(q, p) is divided by
/// the pair's largest ω (so that pairs are on one scale) and placed at
/// (offset_ref + q, offset_tgt + p) and at its transpose; where both
/// directions of a pair hold an entry, Ω has their mean [choice]; the diagonal
/// is self_weight (every keypoint matches itself) [choice]; keypoints of one
/// image are not linked (a block of zeros, fitted). Ω ≈ A Aᵀ (symmetric_nmf,
/// over the observed blocks with observed_only), and each pair gets
/// ω'(q, N(q)_j) = (A Aᵀ)(offset_ref + q, offset_tgt + N(q)_j), on the scale
/// of the normalised Ω.
///
/// Start [choice, with start_from_matches]: column k of A is the column of Ω
/// of one keypoint (that keypoint and its matches), taking every keypoint of
/// the largest image first (distinct points, in a seeded order), then
/// keypoints of the other images in a seeded random order.
/// @param keypoints_per_image  #images, #Q_i of each image
/// @param pairs    the pairwise matches; match.compatible #Q_ref by K (−1 where
///                 fewer), match.omega the same shape, ω ≥ 0; each ordered
///                 pair at most once, never an image with itself
/// @param options  rank rule, diagonal, start, factorisation (validated)
/// @param summary  optional: |Q|, nonzeros, rank, the factorisation's summary, seconds
/// @return per pair, in the order of pairs: the same compatible,
///         feature_distance, mutual and rounds_cast; omega from A Aᵀ (0 where
///         compatible is −1); corr and confidence recomputed from it as
///         voting does (argmax over N(q), ω(q, corr q) / the pair's max ω)
template <class Deferred = void>
inline std::vector<MatchResult> cycle_consistent_matches(const std::vector<int>& keypoints_per_image,
                                                         const std::vector<PairMatch>& pairs,
                                                         const CycleConsistencyOptions& options,
                                                         CycleConsistencySummary* summary = nullptr) {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  const char* where = "cycle_consistent_matches";
  options.validate();
  const int M = static_cast<int>(keypoints_per_image.size());
  std::vector<Eigen::Index> offset(static_cast<std::size_t>(M) + 1, 0);
  int largest = 0;
  for (int i = 0; i < M; ++i) {
    const int c = keypoints_per_image[static_cast<std::size_t>(i)];
    if (c < 0) throw Error(where, "image " + std::to_string(i) + " has a negative keypoint count");
    offset[static_cast<std::size_t>(i) + 1] = offset[static_cast<std::size_t>(i)] + c;
    largest = std::max(largest, c);
  }
  const Eigen::Index n = offset[static_cast<std::size_t>(M)];
  if (n > std::numeric_limits<int>::max()) throw Error(where, "too many keypoints");

  // Check every pair before any work.
  std::set<std::pair<int, int>> seen;
  std::size_t entries = 0;
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const PairMatch& pm = pairs[k];
    const std::string name = "pair " + std::to_string(k) + " (image " + std::to_string(pm.ref_image) + " to image " +
                             std::to_string(pm.tgt_image) + ")";
    if (pm.ref_image < 0 || pm.ref_image >= M || pm.tgt_image < 0 || pm.tgt_image >= M)
      throw Error(where, name + ": an image index out of 0.." + std::to_string(M - 1));
    if (pm.ref_image == pm.tgt_image) throw Error(where, name + ": an image matched with itself");
    if (!seen.emplace(pm.ref_image, pm.tgt_image).second) throw Error(where, name + ": the pair is given twice");
    const MatchResult& m = pm.match;
    const int R = keypoints_per_image[static_cast<std::size_t>(pm.ref_image)];
    const int T = keypoints_per_image[static_cast<std::size_t>(pm.tgt_image)];
    if (m.compatible.rows() != R)
      throw Error(where, name + ": compatible has " + std::to_string(m.compatible.rows()) + " rows, the image has " +
                             std::to_string(R) + " keypoints");
    if (m.omega.rows() != m.compatible.rows() || m.omega.cols() != m.compatible.cols())
      throw Error(where, name + ": omega and compatible differ in shape");
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j) {
        const int p = m.compatible(q, j);
        if (p < -1 || p >= T)
          throw Error(where, name + ": candidate " + std::to_string(p) + " is not a keypoint of the target (" +
                                 std::to_string(T) + ")");
        const double w = m.omega(q, j);
        if (!std::isfinite(w) || w < 0) throw Error(where, name + ": ω must be finite and non-negative");
      }
    entries += static_cast<std::size_t>(m.compatible.size());
  }

  CycleConsistencySummary cs;
  cs.keypoints = n;
  cs.rank = options.rank_rule == CycleRank::given
                ? options.nmf.rank
                : static_cast<int>(std::min<double>(
                      static_cast<double>(std::max<Eigen::Index>(1, n)),
                      std::max(1.0, std::ceil(options.rank_scale * static_cast<double>(largest) - 1e-9))));

  // Ω: both orientations of every pair entry, the mean where the two
  // directions of a pair meet (at most two values per entry: candidates are
  // deduplicated per row and each ordered pair is given once), the diagonal.
  std::vector<Eigen::Triplet<double>> triplets;
  triplets.reserve(2 * entries + static_cast<std::size_t>(n));
  std::vector<char> observed(pairs.size(), 0);
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const PairMatch& pm = pairs[k];
    const MatchResult& m = pm.match;
    double top = 0;
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j)
        if (m.compatible(q, j) >= 0) top = std::max(top, m.omega(q, j));
    if (!(top > 0)) continue;  // no votes: the pair says nothing
    observed[k] = 1;
    const Eigen::Index oref = offset[static_cast<std::size_t>(pm.ref_image)];
    const Eigen::Index otgt = offset[static_cast<std::size_t>(pm.tgt_image)];
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j) {
        const int p = m.compatible(q, j);
        if (p < 0) continue;
        bool repeated = false;
        for (Eigen::Index jj = 0; jj < j; ++jj) repeated = repeated || m.compatible(q, jj) == p;
        if (repeated) continue;
        const double w = m.omega(q, j) / top;
        const int a = static_cast<int>(oref + q), b = static_cast<int>(otgt + p);
        triplets.emplace_back(a, b, w);
        triplets.emplace_back(b, a, w);
      }
  }
  if (options.self_weight > 0)
    for (Eigen::Index i = 0; i < n; ++i) triplets.emplace_back(static_cast<int>(i), static_cast<int>(i), options.self_weight);
  Eigen::SparseMatrix<double> Omega(n, n);
  Omega.setFromTriplets(triplets.begin(), triplets.end(), [](double x, double y) { return 0.5 * (x + y); });
  std::vector<Eigen::Triplet<double>>().swap(triplets);
  Omega.prune(0.0);
  cs.nonzeros = Omega.nonZeros();

  SymmetricNmfOptions no = options.nmf;
  no.rank = std::max(1, cs.rank);
  Eigen::MatrixXd A0;
  if (options.start_from_matches && n > 0) {
    std::mt19937_64 rng(detail::match::mix_seed(no.seed, 1));
    const int big = static_cast<int>(std::max_element(keypoints_per_image.begin(), keypoints_per_image.end()) -
                                     keypoints_per_image.begin());
    std::vector<Eigen::Index> first, rest;
    for (Eigen::Index i = 0; i < n; ++i)
      (i >= offset[static_cast<std::size_t>(big)] && i < offset[static_cast<std::size_t>(big) + 1] ? first : rest).push_back(i);
    for (std::size_t i = first.size(); i > 1; --i) std::swap(first[i - 1], first[detail::match::draw_below(rng, i)]);
    for (std::size_t i = rest.size(); i > 1; --i) std::swap(rest[i - 1], rest[detail::match::draw_below(rng, i)]);
    first.insert(first.end(), rest.begin(), rest.end());
    A0 = Eigen::MatrixXd::Zero(n, no.rank);
    for (Eigen::Index k = 0; k < no.rank; ++k) {
      if (options.start_floor > 0)
        for (Eigen::Index i = 0; i < n; ++i) A0(i, k) = options.start_floor * detail::cycle::unit_draw(rng);
      const Eigen::Index c = first[static_cast<std::size_t>(k % n)];
      for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, c); it; ++it)
        if (it.index() != c) A0(it.index(), k) += it.value();
      A0(c, k) += 1.0;  // the keypoint itself, on the scale of a pair's best match
    }
  }
  detail::cycle::Blocks blocks = detail::cycle::Blocks::single(n);
  if (options.observed_only && M > 0) {
    blocks.offset = offset;
    blocks.counted.assign(static_cast<std::size_t>(M) * static_cast<std::size_t>(M), 0);
    for (int i = 0; i < M; ++i) blocks.counted[static_cast<std::size_t>(i) * static_cast<std::size_t>(M + 1)] = 1;
    for (std::size_t k = 0; k < pairs.size(); ++k)
      if (observed[k]) {
        const std::size_t a = static_cast<std::size_t>(pairs[k].ref_image), b = static_cast<std::size_t>(pairs[k].tgt_image);
        blocks.counted[a * static_cast<std::size_t>(M) + b] = blocks.counted[b * static_cast<std::size_t>(M) + a] = 1;
      }
  }
  const detail::cycle::Rows A = detail::cycle::factorize(Omega, no, &cs.nmf, A0.size() > 0 ? &A0 : nullptr, blocks);
  A0 = Eigen::MatrixXd();

  // ω' at the candidates: dot products of rows of A.
  std::vector<MatchResult> out(pairs.size());
  parallel_for_chunks(static_cast<int>(pairs.size()), options.nmf.threads, [&](int k) {
    const PairMatch& pm = pairs[static_cast<std::size_t>(k)];
    const Eigen::Index oref = offset[static_cast<std::size_t>(pm.ref_image)];
    const Eigen::Index otgt = offset[static_cast<std::size_t>(pm.tgt_image)];
    MatchResult m;
    m.compatible = pm.match.compatible;
    m.feature_distance = pm.match.feature_distance;
    m.mutual = pm.match.mutual;
    m.rounds_cast = pm.match.rounds_cast;
    m.omega = Eigen::MatrixXd::Zero(m.compatible.rows(), m.compatible.cols());
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j) {
        const int p = m.compatible(q, j);
        if (p >= 0)
          m.omega(q, j) = detail::cycle::dot(A[static_cast<std::size_t>(oref + q)], A[static_cast<std::size_t>(otgt + p)]);
      }
    detail::match::finish_result(m);
    out[static_cast<std::size_t>(k)] = std::move(m);
  });
  cs.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  if (summary) *summary = cs;
  return out;
}

}  // namespace lpuppet
