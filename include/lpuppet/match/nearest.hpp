#pragma once
/// @file nearest.hpp
/// Nearest neighbours in descriptor space (docs/method.md §5): the K nearest target
/// keypoints N(q) of every reference keypoint and the mutual nearest
/// neighbours, with nanoflann KD-trees.
///
/// An exact KD-tree in 298 dimensions degrades to brute force, so the tree is
/// built over a low-dimensional embedding whose distances are LOWER BOUNDS of
/// the true ones, and true distances are computed only for the points the
/// embedding cannot rule out:
///
///     e(x) = ( Bᵀ(x − μ),  ‖(I − BBᵀ)(x − μ)‖ )      (d + 1 values)
///
/// with B a D by d orthonormal basis of the descriptors' leading principal
/// directions (fitted on a sample). As (x − y) splits into orthogonal parts in
/// and out of span(B), and ‖r_x − r_y‖ ≥ |‖r_x‖ − ‖r_y‖| for the residuals,
/// ‖e(x) − e(y)‖ ≤ ‖x − y‖ for every pair.
///
/// Two search modes (NearestOptions::exact):
/// - near-exact (default): the `candidates` nearest points in the embedding
///   (a nanoflann kNN search, with nanoflann's eps) are re-ranked by their
///   true distance. Recall against brute force is measured in
///   tests/match/nearest.cpp and bench/bench_match.cpp: on 2,000 × 2,000 real
///   descriptors about 0.97 for the nearest neighbour, 0.7 for the 5th, 0.995
///   for the mutual nearest neighbours, at a quarter of brute force's time.
/// - exact: a branch-and-bound search in the embedding that prunes with the
///   k-th best TRUE distance found so far and computes true distances for
///   every point it cannot prune: the result is the exact k nearest (up to
///   float rounding and the order of ties), at a higher cost.
///
/// Distances are squared Euclidean distances. Ties are broken arbitrarily
/// (nanoflann's order): compare distances, not indices.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <utility>
#include <vector>

#include <nanoflann.hpp>

#include "../core/error.hpp"

namespace lpuppet {

struct NearestOptions {
  int projection_dims = 24;  ///< d, dimension of the embedding's principal part (≤ the descriptor size)
  int candidates = 24;       ///< near-exact mode: points retrieved in the embedding and re-ranked (≥ k)
  bool exact = false;        ///< exact branch-and-bound search instead
  float tree_eps = 4;        ///< near-exact mode: nanoflann's eps (prunes nodes with (1 + eps)·bound² > worst²)
  /// Mutual nearest neighbours: also check with a KD-tree search over the
  /// reference keypoints (with tree_eps unless `exact`) that no other
  /// reference keypoint is closer to the target. Otherwise only those whose
  /// `candidates` re-ranked targets include it are compared: about 40 % faster
  /// in all; on real descriptors (bench_match) under 1 % of the reported pairs
  /// are then not mutual. Always done in `exact` mode.
  bool verify_mutual = false;
  int leaf_size = 32;        ///< nanoflann leaf_max_size
  int pca_sample = 192;      ///< rows (evenly spaced) the principal directions are fitted on
  int pca_iterations = 3;    ///< subspace iterations of the fit
};

/// Row-major float matrix (one point a row, contiguous).
using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// The lower-bound embedding e(x) (see the file comment).
struct Projection {
  Eigen::RowVectorXf mean;  ///< 1 by D
  Eigen::MatrixXf basis;    ///< D by d, orthonormal columns
  int dims() const { return static_cast<int>(basis.cols()); }
  /// @param X  #N by D
  /// @return   #N by d+1: Bᵀ(x − μ) then the residual norm
  RowMatrixXf embed(const Eigen::MatrixXf& X) const {
    if (X.cols() != mean.cols()) throw Error("", "nearest: embedding of points of another dimension");
    const Eigen::Index d = basis.cols();
    RowMatrixXf E(X.rows(), d + 1);
    // Bᵀ(x − μ) = Bᵀx − Bᵀμ, without a centred copy of X.
    E.leftCols(d).noalias() = X * basis;
    E.leftCols(d).rowwise() -= mean * basis;
    // ‖x − μ‖², one column at a time (vectorised over the rows).
    Eigen::VectorXf total = Eigen::VectorXf::Zero(X.rows());
    for (Eigen::Index j = 0; j < X.cols(); ++j) total.array() += (X.col(j).array() - mean(j)).square();
    for (Eigen::Index i = 0; i < X.rows(); ++i) {
      const float in = E.row(i).head(d).squaredNorm();
      E(i, d) = std::sqrt(std::max(0.f, total(i) - in));
    }
    return E;
  }
};

/// Fits the embedding's basis: the d leading principal directions of the
/// rows of all sets (an evenly spaced sample of `sample` rows), by subspace
/// iteration from a fixed start (deterministic).
/// @param sets  #N_i by D matrices
template <class Deferred = void>
inline Projection fit_projection(const std::vector<const Eigen::MatrixXf*>& sets, int dims, int sample = 256,
                                 int iterations = 3) {
  Eigen::Index D = -1, N = 0;
  for (const Eigen::MatrixXf* s : sets) {
    if (D >= 0 && s->cols() != D) throw Error("", "nearest: the sets have different dimensions");
    D = s->cols();
    N += s->rows();
  }
  if (D <= 0) throw Error("", "nearest: no descriptor dimension");
  Projection p;
  const int d = std::clamp(dims, 1, static_cast<int>(D));
  const Eigen::Index m = std::max<Eigen::Index>(1, std::min<Eigen::Index>(N, std::max(sample, d)));
  Eigen::MatrixXf S(m, D);
  for (Eigen::Index r = 0; r < m; ++r) {
    Eigen::Index g = N > 0 ? (r * N) / m : 0, k = 0;  // global row → set
    while (k + 1 < static_cast<Eigen::Index>(sets.size()) && g >= sets[static_cast<std::size_t>(k)]->rows())
      g -= sets[static_cast<std::size_t>(k++)]->rows();
    S.row(r) = N > 0 ? Eigen::RowVectorXf(sets[static_cast<std::size_t>(k)]->row(g)) : Eigen::RowVectorXf::Zero(D);
  }
  p.mean = S.colwise().mean();
  S.rowwise() -= p.mean;
  // Subspace iteration on SᵀS with a few extra columns, then Rayleigh–Ritz.
  const int w = std::min(static_cast<int>(D), d + 8);
  Eigen::MatrixXf Q(D, w);
  for (Eigen::Index i = 0; i < D; ++i)
    for (int j = 0; j < w; ++j) {
      // A fixed pseudo-random start (splitmix64 of the entry's index), the same on every platform.
      std::uint64_t z = 0x9E3779B97F4A7C15ULL * static_cast<std::uint64_t>(i * w + j + 1);
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
      z ^= z >> 31;
      Q(i, j) = static_cast<float>(static_cast<double>(z >> 11) * (2.0 / 9007199254740992.0) - 1.0);
    }
  for (int it = 0; it < std::max(1, iterations); ++it) {
    const Eigen::MatrixXf Y = S.transpose() * (S * Q);
    Eigen::HouseholderQR<Eigen::MatrixXf> qr(Y);
    Q = qr.householderQ() * Eigen::MatrixXf::Identity(D, w);
  }
  const Eigen::MatrixXf SQ = S * Q;
  const Eigen::MatrixXf small = SQ.transpose() * SQ;  // w by w
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXf> es(small);
  // Eigenvalues ascending: the last d columns, largest first.
  p.basis = Q * es.eigenvectors().rightCols(d).rowwise().reverse();
  // Re-orthonormalise (float rounding) so that the bound holds tightly.
  Eigen::HouseholderQR<Eigen::MatrixXf> qr(p.basis);
  p.basis = qr.householderQ() * Eigen::MatrixXf::Identity(D, d);
  return p;
}

/// The k nearest neighbours of each query: index (−1 when fewer than k
/// points) and squared distance (ascending; +∞ for missing ones).
struct Neighbors {
  Eigen::MatrixXi index;     ///< #Q by k
  Eigen::MatrixXf distance;  ///< #Q by k, squared Euclidean
  Eigen::Index rows() const { return index.rows(); }
};

/// Work done by a search: queries answered and true (full-dimension)
/// distances computed (brute force computes #queries × #data).
struct NearestStatistics {
  std::size_t queries = 0;
  std::size_t evaluations = 0;
};

namespace detail {
namespace match {

/// nanoflann dataset over the rows of a row-major matrix.
struct RowsAdaptor {
  const RowMatrixXf* m = nullptr;
  std::size_t kdtree_get_point_count() const { return static_cast<std::size_t>(m->rows()); }
  float kdtree_get_pt(std::size_t i, std::size_t d) const {
    return (*m)(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(d));
  }
  template <class BBOX>
  bool kdtree_get_bbox(BBOX&) const { return false; }
};

template <class Deferred = void>
inline float squared_distance(const float* a, const float* b, Eigen::Index D) {
  return (Eigen::Map<const Eigen::VectorXf>(a, D) - Eigen::Map<const Eigen::VectorXf>(b, D)).squaredNorm();
}

/// nanoflann's L2_Simple_Adaptor, reading the rows through a raw pointer so
/// that the leaf distances vectorise.
struct RowsL2 {
  using ElementType = float;
  using DistanceType = float;
  const float* base;
  std::size_t stride;
  explicit RowsL2(const RowsAdaptor& a) : base(a.m->data()), stride(static_cast<std::size_t>(a.m->cols())) {}
  float evalMetric(const float* a, std::uint32_t b, std::size_t size) const {
    return squared_distance(a, base + b * stride, static_cast<Eigen::Index>(size));
  }
  template <typename U, typename V>
  float accum_dist(const U a, const V b, const std::size_t) const {
    return (a - b) * (a - b);
  }
};

using EmbeddingTree = nanoflann::KDTreeSingleIndexAdaptor<RowsL2, RowsAdaptor, -1, std::uint32_t>;

/// Result set of the exact search: offered points (embedded distance, a lower
/// bound) get their true distance computed; the worst distance used for
/// pruning is the k-th best TRUE distance.
struct RefiningResultSet {
  using DistanceType = float;
  const RowMatrixXf* data = nullptr;
  const float* query = nullptr;
  int k = 1;
  std::vector<std::pair<float, std::uint32_t>> best;  // sorted ascending, size ≤ k
  std::size_t evaluations = 0;
  std::size_t size() const { return best.size(); }
  bool full_set() const { return static_cast<int>(best.size()) == k; }
  bool full() const { return full_set(); }
  float worstDist() const {
    return full_set() ? best.back().first : std::numeric_limits<float>::max();
  }
  bool addPoint(float lower_bound, std::uint32_t index) {
    if (full_set() && lower_bound >= best.back().first) return true;  // stale worst distance in a leaf
    ++evaluations;
    const float d = squared_distance(query, data->row(index).data(), data->cols());
    if (full_set() && d >= best.back().first) return true;
    auto it = std::upper_bound(best.begin(), best.end(), std::make_pair(d, index),
                               [](const std::pair<float, std::uint32_t>& a, const std::pair<float, std::uint32_t>& b) {
                                 return a.first < b.first;
                               });
    best.insert(it, std::make_pair(d, index));
    if (static_cast<int>(best.size()) > k) best.pop_back();
    return true;
  }
};

/// Result set of the exact "is any point closer than r?" query: true
/// distances for the points whose lower bound is below r, stopping at the
/// first one closer than r (other than `exclude`).
struct CloserResultSet {
  using DistanceType = float;
  const RowMatrixXf* data = nullptr;
  const float* query = nullptr;
  float radius = 0;  // squared
  std::uint32_t exclude = std::numeric_limits<std::uint32_t>::max();
  bool found = false;
  std::size_t evaluations = 0;
  std::size_t size() const { return found ? 1 : 0; }
  bool full() const { return true; }
  float worstDist() const { return radius; }
  bool addPoint(float lower_bound, std::uint32_t index) {
    if (index == exclude || lower_bound >= radius) return true;
    ++evaluations;
    if (squared_distance(query, data->row(index).data(), data->cols()) < radius) {
      found = true;
      return false;  // answered: stop the search
    }
    return true;
  }
};

}  // namespace match
}  // namespace detail

/// Descriptors ready for searching: the rows (row-major, contiguous) and
/// their embeddings.
struct EmbeddedPoints {
  RowMatrixXf full;      ///< #N by D
  RowMatrixXf embedded;  ///< #N by d+1 (Projection::embed)
  Eigen::Index size() const { return full.rows(); }
};

template <class Deferred = void>
inline EmbeddedPoints embed_points(const Eigen::MatrixXf& X, const Projection& projection) {
  EmbeddedPoints e;
  e.full = X;
  e.embedded = projection.embed(X);
  return e;
}

/// A searchable set of descriptors (the data rows), with its KD-tree over the
/// lower-bound embedding.
class NearestIndex {
 public:
  /// @param points  the data rows and their embeddings; must outlive the index
  NearestIndex(const EmbeddedPoints& points, const NearestOptions& options = {}) : options_(options), points_(points) {
    adaptor_.m = &points_.embedded;
    if (points_.size() > 0) {
      tree_ = std::make_unique<detail::match::EmbeddingTree>(
          static_cast<int>(points_.embedded.cols()), adaptor_,
          nanoflann::KDTreeSingleIndexAdaptorParams(static_cast<std::size_t>(std::max(1, options.leaf_size))));
      tree_->buildIndex();
    }
  }
  NearestIndex(const NearestIndex&) = delete;
  NearestIndex& operator=(const NearestIndex&) = delete;

  Eigen::Index size() const { return points_.size(); }

  /// The k nearest data rows of every query row (see the file comment for the
  /// two modes).
  /// @param queries  #Q query rows, embedded with the same Projection
  /// @param k        neighbours per query
  /// @return #Q by k neighbours (indices into the data rows), nearest first
  Neighbors search(const EmbeddedPoints& queries, int k) const {
    const RowMatrixXf& full = points_.full;
    if (queries.full.cols() != full.cols() || queries.embedded.cols() != points_.embedded.cols())
      throw Error("", "nearest: queries of another dimension");
    k = std::max(0, k);
    const Eigen::Index Q = queries.size();
    Neighbors out;
    out.index = Eigen::MatrixXi::Constant(Q, k, -1);
    out.distance = Eigen::MatrixXf::Constant(Q, k, std::numeric_limits<float>::infinity());
    evaluations_ = 0;
    if (k == 0 || full.rows() == 0) return out;
    const int kk = std::min<int>(k, static_cast<int>(full.rows()));
    const int m = std::min<int>(std::max(kk, options_.candidates), static_cast<int>(full.rows()));
    std::vector<std::uint32_t> idx(static_cast<std::size_t>(m));
    std::vector<float> dist(static_cast<std::size_t>(m));
    std::vector<std::pair<float, std::uint32_t>> cand(static_cast<std::size_t>(m));
    detail::match::RefiningResultSet rs;
    rs.data = &full;
    rs.k = kk;
    for (Eigen::Index q = 0; q < Q; ++q) {
      const float* qf = queries.full.row(q).data();
      const float* qe = queries.embedded.row(q).data();
      if (options_.exact) {
        rs.query = qf;
        rs.best.clear();
        tree_->findNeighbors(rs, qe, nanoflann::SearchParams());
        evaluations_ += rs.evaluations;
        rs.evaluations = 0;
        for (int j = 0; j < static_cast<int>(rs.best.size()); ++j) {
          out.index(q, j) = static_cast<int>(rs.best[static_cast<std::size_t>(j)].second);
          out.distance(q, j) = rs.best[static_cast<std::size_t>(j)].first;
        }
      } else {
        // The m nearest in the embedding, re-ranked by their true distance.
        nanoflann::KNNResultSet<float, std::uint32_t> knn(static_cast<std::size_t>(m));
        knn.init(idx.data(), dist.data());
        tree_->findNeighbors(knn, qe, nanoflann::SearchParams(32, options_.tree_eps));
        const std::size_t got = knn.size();
        for (std::size_t j = 0; j < got; ++j)
          cand[j] = {detail::match::squared_distance(qf, full.row(idx[j]).data(), full.cols()), idx[j]};
        evaluations_ += got;
        const std::size_t take = std::min<std::size_t>(got, static_cast<std::size_t>(kk));
        std::partial_sort(cand.begin(), cand.begin() + static_cast<std::ptrdiff_t>(take),
                          cand.begin() + static_cast<std::ptrdiff_t>(got));
        for (std::size_t j = 0; j < take; ++j) {
          out.index(q, static_cast<Eigen::Index>(j)) = static_cast<int>(cand[j].second);
          out.distance(q, static_cast<Eigen::Index>(j)) = cand[j].first;
        }
      }
    }
    return out;
  }

  /// Whether some data row other than `exclude` is strictly closer to query
  /// row `q` than `radius2` (a squared distance). Exact: true distances are
  /// computed for every row the embedding cannot rule out, up to the first
  /// closer one.
  bool any_closer(const EmbeddedPoints& queries, Eigen::Index q, float radius2, int exclude = -1) const {
    if (points_.size() == 0) return false;
    detail::match::CloserResultSet rs;
    rs.data = &points_.full;
    rs.query = queries.full.row(q).data();
    rs.radius = radius2;
    if (exclude >= 0) rs.exclude = static_cast<std::uint32_t>(exclude);
    tree_->findNeighbors(rs, queries.embedded.row(q).data(), nanoflann::SearchParams(32, options_.exact ? 0.f : options_.tree_eps));
    evaluations_ += rs.evaluations;
    return rs.found;
  }

  /// Number of true (full-dimension) distances computed since the last search started.
  std::size_t evaluations() const { return evaluations_; }

 private:
  NearestOptions options_;
  const EmbeddedPoints& points_;
  detail::match::RowsAdaptor adaptor_;
  std::unique_ptr<detail::match::EmbeddingTree> tree_;
  mutable std::size_t evaluations_ = 0;
};

/// The k nearest rows of `data` for every row of `queries` (a projection
/// fitted on both, a KD-tree over the data).
/// @param data     #N by D
/// @param queries  #Q by D
/// @return #Q by k
template <class Deferred = void>
inline Neighbors knn_search(const Eigen::MatrixXf& data, const Eigen::MatrixXf& queries, int k,
                            const NearestOptions& options = {}) {
  if (queries.cols() != data.cols()) throw Error("", "nearest: queries of another dimension");
  if (data.rows() == 0 || queries.rows() == 0) {
    Neighbors out;
    out.index = Eigen::MatrixXi::Constant(queries.rows(), std::max(0, k), -1);
    out.distance = Eigen::MatrixXf::Constant(queries.rows(), std::max(0, k), std::numeric_limits<float>::infinity());
    return out;
  }
  const Projection p = fit_projection({&data, &queries}, options.projection_dims, options.pca_sample, options.pca_iterations);
  const EmbeddedPoints d = embed_points(data, p), q = embed_points(queries, p);
  return NearestIndex(d, options).search(q, k);
}

namespace detail {
namespace match {

/// Both sets minus their common mean: the same distances, smaller norms (less
/// cancellation in ‖a‖² + ‖b‖² − 2 aᵀb).
template <class Deferred = void>
inline std::pair<Eigen::MatrixXf, Eigen::MatrixXf> centred(const Eigen::MatrixXf& a, const Eigen::MatrixXf& b) {
  const Eigen::Index n = a.rows() + b.rows();
  Eigen::RowVectorXd mean = Eigen::RowVectorXd::Zero(a.cols());
  if (n > 0) mean = (a.cast<double>().colwise().sum() + b.cast<double>().colwise().sum()) / double(n);
  const Eigen::RowVectorXf m = mean.cast<float>();
  return {a.rowwise() - m, b.rowwise() - m};
}

}  // namespace match
}  // namespace detail

/// Exact k nearest neighbours by brute force: all squared distances from one
/// matrix product, ‖a‖² + ‖b‖² − 2 aᵀb (after subtracting the common mean),
/// then the distances of the k chosen recomputed directly (the reference the
/// KD-tree is tested against; near-ties may be ordered by the product's
/// rounding).
/// @param data     #N by D
/// @param queries  #Q by D
/// @return #Q by k
template <class Deferred = void>
inline Neighbors knn_brute_force(const Eigen::MatrixXf& data, const Eigen::MatrixXf& queries, int k) {
  if (queries.cols() != data.cols()) throw Error("", "nearest: queries of another dimension");
  k = std::max(0, k);
  Neighbors out;
  out.index = Eigen::MatrixXi::Constant(queries.rows(), k, -1);
  out.distance = Eigen::MatrixXf::Constant(queries.rows(), k, std::numeric_limits<float>::infinity());
  if (k == 0 || data.rows() == 0) return out;
  const auto [X, Q] = detail::match::centred(data, queries);
  Eigen::MatrixXf G = -2.f * (X * Q.transpose());  // #N by #Q: one column per query
  G.colwise() += X.rowwise().squaredNorm();
  const Eigen::VectorXf qn = Q.rowwise().squaredNorm();
  const int kk = std::min<int>(k, static_cast<int>(data.rows()));
  std::vector<std::pair<float, int>> col(static_cast<std::size_t>(data.rows()));
  for (Eigen::Index q = 0; q < queries.rows(); ++q) {
    for (Eigen::Index i = 0; i < data.rows(); ++i)
      col[static_cast<std::size_t>(i)] = {G(i, q) + qn(q), static_cast<int>(i)};
    std::partial_sort(col.begin(), col.begin() + kk, col.end());
    for (int j = 0; j < kk; ++j) col[static_cast<std::size_t>(j)].first = (X.row(col[static_cast<std::size_t>(j)].second) - Q.row(q)).squaredNorm();
    std::sort(col.begin(), col.begin() + kk);
    for (int j = 0; j < kk; ++j) {
      out.index(q, j) = col[static_cast<std::size_t>(j)].second;
      out.distance(q, j) = col[static_cast<std::size_t>(j)].first;
    }
  }
  return out;
}

/// What the voting needs from descriptor space (docs/method.md §5).
struct NearestSets {
  Neighbors forward;                       ///< #ref by K: N(q), the K nearest targets of each reference keypoint
  std::vector<std::pair<int, int>> mutual; ///< (reference, target) mutual nearest neighbours, by reference index
};

/// N(q) for every reference keypoint (NearestIndex::search over the targets)
/// and the mutual nearest neighbours: q and its nearest target t = N(q)₀ are
/// mutual when no other reference keypoint is closer to t than q. That is
/// checked among the reference keypoints whose re-ranked candidates include t
/// (a closer one missing there would need `candidates` targets nearer to it
/// than t, in the embedding), and with `exact` or `verify_mutual` also by
/// NearestIndex::any_closer.
/// @param ref  #R by D reference descriptors
/// @param tgt  #T by D target descriptors
/// @param K    size of the compatible sets N(q)
/// @param stats  optional: work done (forward searches and mutual checks)
template <class Deferred = void>
inline NearestSets nearest_sets(const Eigen::MatrixXf& ref, const Eigen::MatrixXf& tgt, int K,
                                const NearestOptions& options = {}, NearestStatistics* stats = nullptr) {
  if (ref.cols() != tgt.cols()) throw Error("", "nearest: the sets have different dimensions");
  NearestSets s;
  K = std::max(1, K);
  if (ref.rows() == 0 || tgt.rows() == 0) {
    s.forward.index = Eigen::MatrixXi::Constant(ref.rows(), K, -1);
    s.forward.distance = Eigen::MatrixXf::Constant(ref.rows(), K, std::numeric_limits<float>::infinity());
    return s;
  }
  const Projection p =
      fit_projection({&ref, &tgt}, options.projection_dims, options.pca_sample, options.pca_iterations);
  const EmbeddedPoints R = embed_points(ref, p), T = embed_points(tgt, p);
  Neighbors wide;
  {
    const NearestIndex targets(T, options);
    // All re-ranked candidates: N(q) is the first K; the rest serve the mutual check.
    const Neighbors all = targets.search(R, options.exact ? K : std::max(K, options.candidates));
    wide = all;
    s.forward.index = all.index.leftCols(K);
    s.forward.distance = all.distance.leftCols(K);
    if (stats) {
      stats->queries += static_cast<std::size_t>(R.size());
      stats->evaluations += targets.evaluations();
    }
  }
  // Per target t, the closest reference keypoint q among those that list t in
  // their N(·): a mutual pair when t is q's nearest and (checked exactly, or
  // within the lists) no other reference keypoint is closer to t.
  std::vector<int> owner(static_cast<std::size_t>(tgt.rows()), -1);
  std::vector<float> owner_distance(static_cast<std::size_t>(tgt.rows()), std::numeric_limits<float>::infinity());
  for (Eigen::Index q = 0; q < ref.rows(); ++q)
    for (Eigen::Index j = 0; j < wide.index.cols(); ++j) {
      const int t = wide.index(q, j);
      if (t < 0) continue;
      if (wide.distance(q, j) < owner_distance[static_cast<std::size_t>(t)]) {
        owner_distance[static_cast<std::size_t>(t)] = wide.distance(q, j);
        owner[static_cast<std::size_t>(t)] = static_cast<int>(q);
      }
    }
  std::unique_ptr<NearestIndex> refs;
  if (options.exact || options.verify_mutual) refs = std::make_unique<NearestIndex>(R, options);
  for (Eigen::Index t = 0; t < tgt.rows(); ++t) {
    const int q = owner[static_cast<std::size_t>(t)];
    if (q < 0 || s.forward.index(q, 0) != static_cast<int>(t)) continue;
    if (refs && refs->any_closer(T, t, s.forward.distance(q, 0), q)) continue;
    s.mutual.emplace_back(q, static_cast<int>(t));
  }
  if (stats && refs) {
    stats->queries += static_cast<std::size_t>(T.size());
    stats->evaluations += refs->evaluations();
  }
  std::sort(s.mutual.begin(), s.mutual.end());
  return s;
}

/// nearest_sets by brute force (the reference of the tests and benchmark):
/// all squared distances from ONE matrix product, ‖q‖² + ‖p‖² − 2 qᵀp (after
/// subtracting the common mean), N(q) per reference and the nearest reference
/// per target; the distances of N(q) are then recomputed directly.
template <class Deferred = void>
inline NearestSets nearest_sets_brute_force(const Eigen::MatrixXf& ref, const Eigen::MatrixXf& tgt, int K) {
  if (ref.cols() != tgt.cols()) throw Error("", "nearest: the sets have different dimensions");
  NearestSets s;
  K = std::max(1, K);
  const Eigen::Index R = ref.rows(), T = tgt.rows();
  s.forward.index = Eigen::MatrixXi::Constant(R, K, -1);
  s.forward.distance = Eigen::MatrixXf::Constant(R, K, std::numeric_limits<float>::infinity());
  Eigen::VectorXi back_index = Eigen::VectorXi::Constant(T, -1);
  Eigen::VectorXf back_distance = Eigen::VectorXf::Constant(T, std::numeric_limits<float>::infinity());
  if (R == 0 || T == 0) return s;
  const auto [A, B] = detail::match::centred(ref, tgt);
  Eigen::MatrixXf G = -2.f * (B * A.transpose());  // #T by #R: one column per reference keypoint
  G.colwise() += B.rowwise().squaredNorm();
  G.rowwise() += A.rowwise().squaredNorm().transpose();
  const int kk = std::min<int>(K, static_cast<int>(T));
  std::vector<std::pair<float, int>> col(static_cast<std::size_t>(T));
  for (Eigen::Index q = 0; q < R; ++q) {
    const float* g = G.col(q).data();
    for (Eigen::Index t = 0; t < T; ++t) {
      col[static_cast<std::size_t>(t)] = {g[t], static_cast<int>(t)};
      if (g[t] < back_distance(t)) {
        back_distance(t) = g[t];
        back_index(t) = static_cast<int>(q);
      }
    }
    std::partial_sort(col.begin(), col.begin() + kk, col.end());
    for (int j = 0; j < kk; ++j) {
      s.forward.index(q, j) = col[static_cast<std::size_t>(j)].second;
      s.forward.distance(q, j) = (A.row(q) - B.row(col[static_cast<std::size_t>(j)].second)).squaredNorm();
    }
  }
  for (Eigen::Index q = 0; q < R; ++q) {
    const int t = s.forward.index(q, 0);
    if (t >= 0 && back_index(t) == static_cast<int>(q)) s.mutual.emplace_back(static_cast<int>(q), t);
  }
  return s;
}

}  // namespace lpuppet
