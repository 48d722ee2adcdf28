#pragma once
/// @file voting.hpp
/// Correspondence voting (docs/method.md §5, paper §4.1 and Algorithm 1, after
/// Lipman & Funkhouser 2009): similarity transforms proposed by random pairs
/// of mutual nearest neighbours vote for every compatible pair they align.
///
/// For `rounds` rounds:
/// 1. draw q1, q2 ∈ Q_0 whose mutual-nearest partners are p1, p2 ∈ Q_i, with
///    δl < ‖q1 − q2‖ < δu (uniformly among all such ordered pairs);
/// 2. T = the similarity (rotation, uniform scale, translation) with p_k = T q_k;
/// 3. for every compatible pair q ∈ Q_0, p ∈ N(q) (the K nearest targets in
///    descriptor space): w_I(q,p) = clamp((δu − ‖Tq − p‖)/(δu − δl), 0, 1)   (paper eq. 1);
/// 4. D_I = (1/Z) Σ w_I ‖p − Tq‖, D_F = (1/Z) Σ w_I ‖F(p) − F(q)‖, Z = Σ w_I   (eqs. 2, 3),
///    w_T = exp(−D_I²/σ_I²) · exp(−D_F²/σ_F²)                                  (eq. 4);
/// 5. ω(q,p) += w_T · w_I(q,p) for every compatible pair.
///
/// Steps 4 and 5 as written are MatchOptions::paper(). The defaults differ in
/// two marked [choice]s (VoteScore::aligned_fraction, VoteKernel::sharpened)
/// that tests/match/voting.cpp and bench/bench_match.cpp measure against it:
/// the paper's words ("votes proportional to the fraction of the puppet that
/// aligned well") rather than its eq. 4, and votes that prefer the nearest of
/// several compatible targets within δl.
///
/// corr(q) = argmax_{p ∈ N(q)} ω(q,p) and its confidence ω(q, corr q) / max ω.
/// ω is sparse: only the #Q_0 × K compatible pairs are stored.
///
/// Determinism: the rounds are cut into `blocks` fixed blocks, block b drawing
/// from its own std::mt19937_64 seeded from (seed, b) and accumulating its own
/// ω; the blocks are summed in order. The output depends on the inputs and
/// the seed only, not on the thread count.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../core/image.hpp"
#include "../core/parallel.hpp"
#include "descriptors.hpp"
#include "keypoints.hpp"
#include "nearest.hpp"

namespace lpuppet {

/// The score w_T of a round (MatchOptions::score).
enum class VoteScore {
  /// docs/method.md §5 / paper eq. 4 literally: w_T = exp(−D_I²/σ_I²) · exp(−D_F²/σ_F²).
  /// As D_I averages over every pair within δu, a transform that aligns
  /// nothing but its own quadruplet (D_I = 0) outscores one that aligns a
  /// whole body part (D_I ≈ 3–4 σ_I with dense keypoints) by orders of
  /// magnitude; see tests/match/voting.cpp for what that costs.
  paper,
  /// [choice] "votes proportional to the fraction of the puppet that aligned
  /// well" (paper §4.1, in words): w_T = A · exp(−D_F²/σ_F²) with
  /// A = (1/#Q_0) Σ_q max_{p ∈ N(q)} exp(−‖Tq − p‖²/σ_I²), the soft fraction of
  /// reference keypoints that T brings within about σ_I of a compatible target.
  aligned_fraction,
};

/// What a round adds to ω(q,p) (MatchOptions::kernel), times w_T.
enum class VoteKernel {
  /// docs/method.md §5 step 5 literally: w_I(q,p), flat (= 1) up to δl = 2 % D.
  paper,
  /// [choice] w_I(q,p) · exp(−‖Tq − p‖²/σ_I²): among compatible targets within
  /// δl of Tq the nearest gets the vote, so that corr(q) is precise to about
  /// σ_I rather than δl.
  sharpened,
};

struct MatchOptions {
  int K = 5;                      ///< |N(q)|, compatible targets per reference keypoint (docs/method.md §5 [choice])
  int rounds = 8000;              ///< votes cast (docs/method.md §5, paper §4.1)
  double delta_lower = 0.02;      ///< δl, fraction of D
  double delta_upper = 0.10;      ///< δu, fraction of D
  double sigma_I = 0.01;          ///< σ_I, fraction of D
  double sigma_F2_per_dim = 0.1;  ///< σ_F² = sigma_F2_per_dim · dim F (29.8 for 298 dimensions)
  VoteScore score = VoteScore::aligned_fraction;  ///< w_T [choice; VoteScore::paper is the paper's Eq. 4]
  VoteKernel kernel = VoteKernel::sharpened;      ///< per-pair vote [choice; VoteKernel::paper is the paper's]
  std::uint64_t seed = 0;         ///< seed of the random draws
  int blocks = 16;                ///< fixed blocks of rounds, each with its own generator
  int threads = 1;                ///< threads the blocks run on (does not change the result)
  /// [choice] With a layer restriction, each layer votes alone: its own
  /// quadruplets, the aligned fraction over its own keypoints, confidences
  /// relative to its own best. false: one vote over all keypoints.
  bool vote_per_layer = true;
  NearestOptions nearest;         ///< descriptor-space search

  /// docs/method.md §5 word for word (eq. 4 and step 5 as written).
  static MatchOptions paper() {
    MatchOptions o;
    o.score = VoteScore::paper;
    o.kernel = VoteKernel::paper;
    return o;
  }
};

/// Restriction of matching to layers (docs/method.md §5, from the second iteration
/// on): reference keypoints of layer l are matched only to target keypoints
/// inside the soft mask of layer l.
struct LayerRestriction {
  std::vector<int> ref_layer;        ///< per reference keypoint its layer; −1: unrestricted
  std::vector<Mask> target_masks;    ///< per layer, W by H over the target frame: inside where >= 128
};

struct MatchResult {
  /// Per reference keypoint: corr(q), a target keypoint index (−1 when N(q) is empty).
  std::vector<int> corr;
  /// Per reference keypoint: ω(q, corr q) / max ω, in [0, 1].
  std::vector<double> confidence;
  /// #ref by K: N(q), target keypoint indices, nearest first (−1 where fewer).
  Eigen::MatrixXi compatible;
  /// #ref by K: ω(q, N(q)_j), the sparse correspondence matrix.
  Eigen::MatrixXd omega;
  /// #ref by K: ‖F(p) − F(q)‖ of the compatible pairs (+∞ where none).
  Eigen::MatrixXf feature_distance;
  /// (reference, target) mutual nearest neighbours (within their layer).
  std::vector<std::pair<int, int>> mutual;
  /// Rounds that found a quadruplet (0 when no two mutual pairs satisfy δl < ‖q1 − q2‖ < δu).
  int rounds_cast = 0;
  /// Raw nearest neighbour of each reference keypoint, N(q)_0 (before voting).
  std::vector<int> nearest() const {
    std::vector<int> n(static_cast<std::size_t>(compatible.rows()), -1);
    for (Eigen::Index q = 0; q < compatible.rows(); ++q)
      if (compatible.cols() > 0) n[static_cast<std::size_t>(q)] = compatible(q, 0);
    return n;
  }
};

namespace detail {
namespace match {

/// splitmix64: decorrelated seeds for the blocks.
template <class Deferred = void>
inline std::uint64_t mix_seed(std::uint64_t seed, std::uint64_t block) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ULL * (block + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

/// Uniform integer in [0, n) from one draw (the same on every platform, unlike
/// std::uniform_int_distribution; the modulo bias is below 2⁻⁴⁰ for n < 2²⁴).
template <class Deferred = void>
inline std::uint64_t draw_below(std::mt19937_64& rng, std::uint64_t n) { return rng() % n; }

}  // namespace match
}  // namespace detail

/// Algorithm 1 on given compatible sets and mutual nearest neighbours.
/// @param ref_pos     #ref reference keypoint positions
/// @param tgt_pos     #tgt target keypoint positions
/// @param compatible  #ref by K, N(q) as target indices (−1 where none)
/// @param feature_distance  #ref by K, ‖F(p) − F(q)‖ of those pairs
/// @param mutual      (reference, target) mutual nearest neighbours
/// @param D           the character's size (bounding-box diagonal), pixels
/// @param dims        dim F, for σ_F²
/// @return ω, #ref by K; `rounds_cast` receives the rounds that found a quadruplet
template <class Deferred = void>
inline Eigen::MatrixXd vote(const std::vector<Vec2d>& ref_pos, const std::vector<Vec2d>& tgt_pos,
                            const Eigen::MatrixXi& compatible, const Eigen::MatrixXf& feature_distance,
                            const std::vector<std::pair<int, int>>& mutual, double D, int dims,
                            const MatchOptions& o, int* rounds_cast = nullptr) {
  const Eigen::Index R = compatible.rows(), K = compatible.cols();
  if (static_cast<Eigen::Index>(ref_pos.size()) != R || feature_distance.rows() != R || feature_distance.cols() != K)
    throw Error("", "voting: inconsistent sizes");
  Eigen::MatrixXd omega = Eigen::MatrixXd::Zero(R, K);
  if (rounds_cast) *rounds_cast = 0;
  const double dl = o.delta_lower * D, du = o.delta_upper * D;
  const double sigma_I2 = (o.sigma_I * D) * (o.sigma_I * D);
  const double sigma_F2 = o.sigma_F2_per_dim * dims;
  if (!(du > dl) || !(sigma_I2 > 0) || !(sigma_F2 > 0)) throw Error("", "voting: bad δl, δu, σ_I or σ_F");

  // Compatible pairs as R by K arrays (column j holds the j-th compatible
  // target of every q, contiguous), so that a round is a few vectorised
  // passes. Empty slots get a target position no transform reaches.
  const Eigen::Index P = R * K;
  Eigen::ArrayXf QX(R), QY(R);
  Eigen::ArrayXXf PX(R, K), PY(R, K), FD(R, K);
  for (Eigen::Index q = 0; q < R; ++q) {
    QX(q) = static_cast<float>(ref_pos[static_cast<std::size_t>(q)].x());
    QY(q) = static_cast<float>(ref_pos[static_cast<std::size_t>(q)].y());
    for (Eigen::Index j = 0; j < K; ++j) {
      const int t = compatible(q, j);
      if (t < 0 || t >= static_cast<int>(tgt_pos.size())) {
        PX(q, j) = PY(q, j) = 1e15f;
        FD(q, j) = 0;
      } else {
        PX(q, j) = static_cast<float>(tgt_pos[static_cast<std::size_t>(t)].x());
        PY(q, j) = static_cast<float>(tgt_pos[static_cast<std::size_t>(t)].y());
        FD(q, j) = feature_distance(q, j);
      }
    }
  }

  // Valid quadruplets: ordered pairs (a, b) of mutual pairs with δl < ‖q_a − q_b‖ < δu,
  // drawn uniformly through prefix sums over a.
  const std::size_t M = mutual.size();
  std::vector<std::vector<int>> partners(M);
  std::vector<std::uint64_t> prefix(M + 1, 0);
  for (std::size_t a = 0; a < M; ++a) {
    const Vec2d& qa = ref_pos[static_cast<std::size_t>(mutual[a].first)];
    for (std::size_t b = 0; b < M; ++b) {
      if (a == b) continue;
      const double d = (ref_pos[static_cast<std::size_t>(mutual[b].first)] - qa).norm();
      if (d > dl && d < du) partners[a].push_back(static_cast<int>(b));
    }
    prefix[a + 1] = prefix[a] + partners[a].size();
  }
  const std::uint64_t total = prefix[M];
  if (total == 0 || o.rounds <= 0) return omega;

  const int blocks = std::max(1, std::min(o.blocks, o.rounds));
  std::vector<Eigen::MatrixXd> block_omega(static_cast<std::size_t>(blocks));
  std::vector<int> block_cast(static_cast<std::size_t>(blocks), 0);
  std::vector<std::size_t> pair_q(static_cast<std::size_t>(P));  // q of pair index j·R + q
  for (Eigen::Index i = 0; i < P; ++i) pair_q[static_cast<std::size_t>(i)] = static_cast<std::size_t>(i % R);
  const float du2 = static_cast<float>(du * du), g_cut2 = static_cast<float>(16 * sigma_I2);
  const bool sharpened = o.kernel == VoteKernel::sharpened;
  const float du_f = static_cast<float>(du), inv_band = static_cast<float>(1.0 / (du - dl));
  const float inv_sigma_I2 = static_cast<float>(1.0 / sigma_I2);
  parallel_for_chunks(blocks, o.threads, [&](int b) {
    std::mt19937_64 rng(detail::match::mix_seed(o.seed, static_cast<std::uint64_t>(b)));
    Eigen::ArrayXXd w = Eigen::ArrayXXd::Zero(R, K);  // this block's ω
    Eigen::ArrayXf TX(R), TY(R);
    Eigen::ArrayXXf E2(R, K);
    std::vector<int> hit(static_cast<std::size_t>(P) + 1);  // pairs with ‖Tq − p‖ < δu
    std::vector<int> near_index(static_cast<std::size_t>(P) + 1);  // pairs within 4 σ_I
    Eigen::ArrayXf HE2(P), HFD(P), HE(P), HW(P), NE2(P), NG(P);
    std::vector<float> best(static_cast<std::size_t>(R), 0.f);  // per q: max of exp(−‖Tq − p‖²/σ_I²)
    const long r0 = static_cast<long>(o.rounds) * b / blocks, r1 = static_cast<long>(o.rounds) * (b + 1) / blocks;
    int cast = 0;
    for (long r = r0; r < r1; ++r) {
      // 1. The quadruplet.
      const std::uint64_t u = detail::match::draw_below(rng, total);
      const std::size_t a = static_cast<std::size_t>(std::upper_bound(prefix.begin(), prefix.end(), u) - prefix.begin() - 1);
      const std::size_t bb = static_cast<std::size_t>(partners[a][static_cast<std::size_t>(u - prefix[a])]);
      const Vec2d q1 = ref_pos[static_cast<std::size_t>(mutual[a].first)], q2 = ref_pos[static_cast<std::size_t>(mutual[bb].first)];
      const Vec2d p1 = tgt_pos[static_cast<std::size_t>(mutual[a].second)], p2 = tgt_pos[static_cast<std::size_t>(mutual[bb].second)];
      // 2. T(q) = p1 + c (q − q1) with c = (p2 − p1)/(q2 − q1) as complex numbers:
      //    a rotation by arg c and a scale |c| (no reflection).
      const double ex = q2.x() - q1.x(), ey = q2.y() - q1.y(), n2 = ex * ex + ey * ey;
      const double fx = p2.x() - p1.x(), fy = p2.y() - p1.y();
      const double cr = (fx * ex + fy * ey) / n2, ci = (fy * ex - fx * ey) / n2;
      const float ca = static_cast<float>(cr), cb = static_cast<float>(ci);
      const float X0 = static_cast<float>(p1.x() - (cr * q1.x() - ci * q1.y()));
      const float Y0 = static_cast<float>(p1.y() - (ci * q1.x() + cr * q1.y()));
      ++cast;
      // 3. ‖Tq − p‖² of every compatible pair (vectorised), then the pairs
      //    within δu (w_I > 0, eq. 1), collected without branches.
      TX = ca * QX - cb * QY + X0;
      TY = cb * QX + ca * QY + Y0;
      for (Eigen::Index j = 0; j < K; ++j) E2.col(j) = (TX - PX.col(j)).square() + (TY - PY.col(j)).square();
      const float* e2 = E2.data();
      Eigen::Index n = 0, nn = 0;
      for (Eigen::Index i = 0; i < P; ++i) {  // branch-free: the slot is written, n advances on a hit
        hit[static_cast<std::size_t>(n)] = static_cast<int>(i);
        n += e2[i] < du2 ? 1 : 0;
      }
      // 4. Z, D_I, D_F (eqs. 2, 3) over those pairs (gathered, then vectorised).
      for (Eigen::Index h = 0; h < n; ++h) {
        const int i = hit[static_cast<std::size_t>(h)];
        HE2(h) = e2[i];
        HFD(h) = FD.data()[i];
        near_index[static_cast<std::size_t>(nn)] = static_cast<int>(h);
        nn += e2[i] < g_cut2 ? 1 : 0;
      }
      HE.head(n) = HE2.head(n).sqrt();
      HW.head(n) = ((du_f - HE.head(n)) * inv_band).min(1.f);
      const double Z = HW.head(n).sum();
      if (!(Z > 0)) continue;
      const double DF = (HW.head(n) * HFD.head(n)).sum() / Z;
      // exp(−‖Tq − p‖²/σ_I²) of the pairs within 4 σ_I (beyond, it is below 1.2e-7 and taken as 0).
      for (Eigen::Index h = 0; h < nn; ++h) NE2(h) = HE2(near_index[static_cast<std::size_t>(h)]);
      NG.head(nn) = (NE2.head(nn) * -inv_sigma_I2).exp();
      double score;
      if (o.score == VoteScore::paper) {
        const double DI = (HW.head(n) * HE.head(n)).sum() / Z;
        score = std::exp(-DI * DI / sigma_I2);
      } else {
        // A = (1/#Q_0) Σ_q max_{p ∈ N(q)} exp(−‖Tq − p‖²/σ_I²).
        double A = 0;
        for (Eigen::Index h = 0; h < nn; ++h) {
          float& m = best[pair_q[static_cast<std::size_t>(hit[static_cast<std::size_t>(near_index[static_cast<std::size_t>(h)])])]];
          if (NG(h) > m) {
            A += NG(h) - m;
            m = NG(h);
          }
        }
        for (Eigen::Index h = 0; h < nn; ++h)
          best[pair_q[static_cast<std::size_t>(hit[static_cast<std::size_t>(near_index[static_cast<std::size_t>(h)])])]] = 0.f;
        score = A / double(R);
      }
      const double wT = score * std::exp(-DF * DF / sigma_F2);  // eq. 4 (or its [choice])
      // 5. Votes: ω(q,p) += w_T · w_I(q,p) (· exp(−‖Tq − p‖²/σ_I²) with the sharpened kernel).
      if (sharpened) {
        for (Eigen::Index h = 0; h < nn; ++h) {
          const int k = near_index[static_cast<std::size_t>(h)];
          w.data()[hit[static_cast<std::size_t>(k)]] += wT * (HW(k) * NG(h));
        }
      } else {
        for (Eigen::Index h = 0; h < n; ++h) w.data()[hit[static_cast<std::size_t>(h)]] += wT * HW(h);
      }
    }
    block_omega[static_cast<std::size_t>(b)] = w.matrix();
    block_cast[static_cast<std::size_t>(b)] = cast;
  });
  int cast = 0;
  for (int b = 0; b < blocks; ++b) {
    omega += block_omega[static_cast<std::size_t>(b)];
    cast += block_cast[static_cast<std::size_t>(b)];
  }
  if (rounds_cast) *rounds_cast = cast;
  return omega;
}

namespace detail {
namespace match {

/// corr(q) and confidence from ω (ties: the nearer in descriptor space).
template <class Deferred = void>
inline void finish_result(MatchResult& m) {
  const Eigen::Index R = m.compatible.rows(), K = m.compatible.cols();
  m.corr.assign(static_cast<std::size_t>(R), -1);
  m.confidence.assign(static_cast<std::size_t>(R), 0.0);
  const double max_omega = m.omega.size() > 0 ? m.omega.maxCoeff() : 0.0;
  for (Eigen::Index q = 0; q < R; ++q) {
    int best = -1;
    for (Eigen::Index j = 0; j < K; ++j) {
      if (m.compatible(q, j) < 0) continue;
      if (best < 0 || m.omega(q, j) > m.omega(q, best)) best = static_cast<int>(j);
    }
    if (best < 0) continue;
    m.corr[static_cast<std::size_t>(q)] = m.compatible(q, best);
    m.confidence[static_cast<std::size_t>(q)] = max_omega > 0 ? m.omega(q, best) / max_omega : 0.0;
  }
}

}  // namespace match
}  // namespace detail

/// Sparse correspondence between two keypoint sets (docs/method.md §5): compatible
/// sets N(q) and mutual nearest neighbours in descriptor space (nearest.hpp),
/// then voting.
/// @param ref       #R reference keypoints
/// @param ref_desc  #R by dim F, normalised jointly with tgt_desc (normalize_jointly)
/// @param tgt       #T target keypoints
/// @param tgt_desc  #T by dim F
/// @param D         the character's size in pixels (the reference's bounding-box diagonal)
/// @param layers    optional restriction to layers (null: none)
template <class Deferred = void>
inline MatchResult match_keypoints(const std::vector<Keypoint>& ref, const Eigen::MatrixXf& ref_desc,
                                   const std::vector<Keypoint>& tgt, const Eigen::MatrixXf& tgt_desc, double D,
                                   const MatchOptions& o = {}, const LayerRestriction* layers = nullptr) {
  const Eigen::Index R = static_cast<Eigen::Index>(ref.size()), T = static_cast<Eigen::Index>(tgt.size());
  if (ref_desc.rows() != R || tgt_desc.rows() != T) throw Error("", "match: one descriptor row per keypoint expected");
  if (ref_desc.cols() != tgt_desc.cols()) throw Error("", "match: descriptors of different dimensions");
  if (!(D > 0)) throw Error("", "match: the character size D must be positive");
  const int K = std::max(1, o.K);
  MatchResult m;
  m.compatible = Eigen::MatrixXi::Constant(R, K, -1);
  m.feature_distance = Eigen::MatrixXf::Constant(R, K, std::numeric_limits<float>::infinity());

  // Groups of reference keypoints with their candidate targets.
  std::vector<std::vector<int>> group_ref, group_tgt;
  if (!layers) {
    group_ref.emplace_back(static_cast<std::size_t>(R));
    for (Eigen::Index i = 0; i < R; ++i) group_ref[0][static_cast<std::size_t>(i)] = static_cast<int>(i);
    group_tgt.emplace_back(static_cast<std::size_t>(T));
    for (Eigen::Index i = 0; i < T; ++i) group_tgt[0][static_cast<std::size_t>(i)] = static_cast<int>(i);
  } else {
    if (static_cast<Eigen::Index>(layers->ref_layer.size()) != R)
      throw Error("", "match: one layer per reference keypoint expected");
    const int L = static_cast<int>(layers->target_masks.size());
    group_ref.resize(static_cast<std::size_t>(L) + 1);
    group_tgt.resize(static_cast<std::size_t>(L) + 1);
    for (Eigen::Index i = 0; i < R; ++i) {
      const int l = layers->ref_layer[static_cast<std::size_t>(i)];
      if (l >= L) throw Error("", "match: a reference keypoint's layer has no target mask");
      group_ref[static_cast<std::size_t>(l + 1)].push_back(static_cast<int>(i));
    }
    for (Eigen::Index t = 0; t < T; ++t) group_tgt[0].push_back(static_cast<int>(t));
    for (int l = 0; l < L; ++l) {
      const Mask& mk = layers->target_masks[static_cast<std::size_t>(l)];
      for (Eigen::Index t = 0; t < T; ++t) {
        const int x = static_cast<int>(std::lround(tgt[static_cast<std::size_t>(t)].pos.x()));
        const int y = static_cast<int>(std::lround(tgt[static_cast<std::size_t>(t)].pos.y()));
        if (mk.contains(x, y) && opaque(mk, x, y)) group_tgt[static_cast<std::size_t>(l + 1)].push_back(static_cast<int>(t));
      }
    }
  }
  for (std::size_t g = 0; g < group_ref.size(); ++g) {
    const std::vector<int>& gr = group_ref[g];
    const std::vector<int>& gt = group_tgt[g];
    if (gr.empty() || gt.empty()) continue;
    Eigen::MatrixXf Fr(static_cast<Eigen::Index>(gr.size()), ref_desc.cols());
    Eigen::MatrixXf Ft(static_cast<Eigen::Index>(gt.size()), tgt_desc.cols());
    for (std::size_t i = 0; i < gr.size(); ++i) Fr.row(static_cast<Eigen::Index>(i)) = ref_desc.row(gr[i]);
    for (std::size_t i = 0; i < gt.size(); ++i) Ft.row(static_cast<Eigen::Index>(i)) = tgt_desc.row(gt[i]);
    const NearestSets s = nearest_sets(Fr, Ft, K, o.nearest);
    for (std::size_t i = 0; i < gr.size(); ++i)
      for (int j = 0; j < K && j < s.forward.index.cols(); ++j) {
        const int t = s.forward.index(static_cast<Eigen::Index>(i), j);
        if (t < 0) continue;
        m.compatible(gr[i], j) = gt[static_cast<std::size_t>(t)];
        m.feature_distance(gr[i], j) = std::sqrt(s.forward.distance(static_cast<Eigen::Index>(i), j));
      }
    for (const auto& mu : s.mutual) m.mutual.emplace_back(gr[static_cast<std::size_t>(mu.first)], gt[static_cast<std::size_t>(mu.second)]);
  }
  std::sort(m.mutual.begin(), m.mutual.end());

  std::vector<Vec2d> rp(static_cast<std::size_t>(R)), tp(static_cast<std::size_t>(T));
  for (Eigen::Index i = 0; i < R; ++i) rp[static_cast<std::size_t>(i)] = ref[static_cast<std::size_t>(i)].pos;
  for (Eigen::Index i = 0; i < T; ++i) tp[static_cast<std::size_t>(i)] = tgt[static_cast<std::size_t>(i)].pos;
  if (!layers || !o.vote_per_layer) {
    m.omega = vote(rp, tp, m.compatible, m.feature_distance, m.mutual, D, static_cast<int>(ref_desc.cols()), o,
                   &m.rounds_cast);
    detail::match::finish_result(m);
    return m;
  }
  // Per layer: the layer's keypoints vote among themselves (the aligned
  // fraction is over the layer), and confidences are relative to the layer's
  // best, so that a small limb is not outvoted by the body.
  m.omega = Eigen::MatrixXd::Zero(R, K);
  m.corr.assign(static_cast<std::size_t>(R), -1);
  m.confidence.assign(static_cast<std::size_t>(R), 0.0);
  for (std::size_t g = 0; g < group_ref.size(); ++g) {
    const std::vector<int>& gr = group_ref[g];
    if (gr.empty()) continue;
    std::vector<int> local(static_cast<std::size_t>(R), -1);
    std::vector<Vec2d> rpg;
    Eigen::MatrixXi cg(static_cast<Eigen::Index>(gr.size()), K);
    Eigen::MatrixXf fg(static_cast<Eigen::Index>(gr.size()), K);
    for (std::size_t i = 0; i < gr.size(); ++i) {
      local[static_cast<std::size_t>(gr[i])] = static_cast<int>(i);
      rpg.push_back(rp[static_cast<std::size_t>(gr[i])]);
      cg.row(static_cast<Eigen::Index>(i)) = m.compatible.row(gr[i]);
      fg.row(static_cast<Eigen::Index>(i)) = m.feature_distance.row(gr[i]);
    }
    std::vector<std::pair<int, int>> mg;
    for (const auto& mu : m.mutual)
      if (local[static_cast<std::size_t>(mu.first)] >= 0) mg.emplace_back(local[static_cast<std::size_t>(mu.first)], mu.second);
    MatchOptions og = o;
    og.seed = detail::match::mix_seed(o.seed, 1000 + g);
    // [choice] The rounds are shared by the layers in proportion to their keypoints (at least 1000 each).
    og.rounds = std::min(o.rounds, std::max(1000, static_cast<int>(static_cast<long long>(o.rounds) *
                                                                   static_cast<long long>(gr.size()) / std::max<Eigen::Index>(1, R))));
    int cast = 0;
    const Eigen::MatrixXd wg = vote(rpg, tp, cg, fg, mg, D, static_cast<int>(ref_desc.cols()), og, &cast);
    m.rounds_cast += cast;
    MatchResult part;
    part.compatible = cg;
    part.omega = wg;
    detail::match::finish_result(part);
    for (std::size_t i = 0; i < gr.size(); ++i) {
      m.omega.row(gr[i]) = wg.row(static_cast<Eigen::Index>(i));
      m.corr[static_cast<std::size_t>(gr[i])] = part.corr[i];
      m.confidence[static_cast<std::size_t>(gr[i])] = part.confidence[i];
    }
  }
  return m;

}

struct ImageMatchOptions {
  KeypointOptions keypoints;
  DescriptorOptions descriptors;
  MatchOptions match;
};

/// Everything of the sparse step on two images.
struct ImageMatch {
  std::vector<Keypoint> ref, tgt;      ///< keypoints
  Eigen::MatrixXf ref_desc, tgt_desc;  ///< descriptors, normalised jointly (#ref by 298, #tgt by 298)
  double diagonal = 0;                 ///< D of the reference (δl, δu, σ_I)
  double target_diagonal = 0;          ///< D used for the target's radii
  MatchResult result;
};

/// Detect → describe → normalise jointly → match, on a reference and a target image.
/// Radii: D of the reference is its bounding-box diagonal (unless
/// options.keypoints.diagonal is set); the target's radii use
/// D·√(area_target / area_reference) [choice: a pose changes the bounding box
/// of an articulated character but hardly its area], so that both images are
/// described at the same scale.
/// @param ref_rgb, ref_mask  the reference f_0 (W by H by 3, W by H)
/// @param tgt_rgb, tgt_mask  the target frame
/// @param ref_layers   optional: per reference pixel its layer (−1 none); with target_masks, restricts matching
/// @param target_masks optional: per layer the target's soft mask
template <class Deferred = void>
inline ImageMatch match_images(const ImageF& ref_rgb, const Mask& ref_mask, const ImageF& tgt_rgb, const Mask& tgt_mask,
                               const ImageMatchOptions& o = {}, const LabelImage* ref_layers = nullptr,
                               const std::vector<Mask>* target_masks = nullptr) {
  ImageMatch out;
  const CharacterImage ri = prepare_character(ref_rgb, ref_mask, o.keypoints);
  KeypointOptions tk = o.keypoints;
  int tgt_area = 0;
  for (int y = 0; y < tgt_mask.height; ++y)
    for (int x = 0; x < tgt_mask.width; ++x) tgt_area += opaque(tgt_mask, x, y);
  if (tgt_area == 0) throw Error("", "match: the target mask has no opaque pixel");
  if (ri.opaque_count == 0) throw Error("", "match: the reference mask has no opaque pixel");
  // At most the target image's diagonal: a reference that shows a few pixels
  // only would otherwise give radii (and SIFT windows) far beyond the image.
  tk.diagonal = std::min(ri.diagonal * std::sqrt(double(tgt_area) / double(ri.opaque_count)),
                         std::hypot(double(tgt_mask.width), double(tgt_mask.height)));
  const CharacterImage ti = prepare_character(tgt_rgb, tgt_mask, tk);
  out.diagonal = ri.diagonal;
  out.target_diagonal = ti.diagonal;
  out.ref = detect_keypoints(ri, o.keypoints);
  out.tgt = detect_keypoints(ti, tk);
  out.ref_desc = describe_keypoints(ri, out.ref, o.descriptors);
  out.tgt_desc = describe_keypoints(ti, out.tgt, o.descriptors);
  normalize_jointly({&out.ref_desc, &out.tgt_desc});
  LayerRestriction lr;
  const bool restrict_layers = ref_layers && target_masks;
  if (restrict_layers) {
    lr.target_masks = *target_masks;
    for (const Keypoint& k : out.ref) {
      const int x = static_cast<int>(std::lround(k.pos.x())), y = static_cast<int>(std::lround(k.pos.y()));
      lr.ref_layer.push_back(ref_layers->contains(x, y) ? (*ref_layers)(x, y) : -1);
    }
  }
  out.result = match_keypoints(out.ref, out.ref_desc, out.tgt, out.tgt_desc, out.diagonal, o.match,
                               restrict_layers ? &lr : nullptr);
  return out;
}

}  // namespace lpuppet
