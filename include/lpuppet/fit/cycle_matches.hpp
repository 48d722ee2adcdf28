#pragma once
/// @file cycle_matches.hpp
/// Cycle consistency over the frames of a job (paper §5, docs/method.md §8): the
/// reference drawing and every frame described once, matched pairwise
/// (docs/method.md §5), the pairwise ω stacked and projected onto a non-negative
/// low-rank A Aᵀ (match/cycle_consistency.hpp), and the improved ω of each
/// (reference, frame) pair turned into the sparse correspondences of that
/// frame's first iteration.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "../energy/correspondence.hpp"
#include "../match/cycle_consistency.hpp"
#include "../match/voting.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "capture.hpp"
#include "target_frame.hpp"

namespace lpuppet {

struct CycleMatchOptions {
  /// Up to this many frames every pair of images is matched (the reference
  /// and n frames: n(n+1)/2 pairs); beyond, each frame is matched with the
  /// reference, its tree parent and its `neighbours` nearest frames by image
  /// distance, so that the cost grows with n rather than n².
  int all_pairs_up_to = 12;
  int neighbours = 4;
  CycleConsistencyOptions factor;  ///< the factorisation (match/cycle_consistency.hpp)

  void validate() const {
    if (all_pairs_up_to < 0) throw Error("CycleMatchOptions", "all_pairs_up_to must be at least 0");
    if (neighbours < 0) throw Error("CycleMatchOptions", "neighbours must be at least 0");
    factor.validate();
  }
};

/// What the cycle-consistent matching made, per frame (index in the job).
struct CycleMatches {
  /// The first iteration's correspondences of each frame: the (reference,
  /// frame) matches with ω improved (reference points on the drawing).
  std::vector<std::vector<Correspondence>> improved;
  /// The same matches from ω as voted, for comparison.
  std::vector<std::vector<Correspondence>> voted;
  int pairs = 0;           ///< image pairs matched
  double seconds = 0;      ///< all of it: describing, matching, factorising
  double factor_seconds = 0;
  CycleConsistencySummary summary;
};

/// The image pairs matched for cycle consistency: node 0 the reference, 1..n
/// the frames; each pair (a, b) with a < b.
/// @param distances  (n+1) by (n+1) image distances (for the neighbours)
/// @param tree_parent  per frame its parent frame (−1 the reference)
template <class Deferred = void>
inline std::vector<std::pair<int, int>> cycle_pairs(const Eigen::MatrixXd& distances, const std::vector<int>& tree_parent,
                                                    const CycleMatchOptions& o) {
  const int n = static_cast<int>(tree_parent.size());
  std::vector<std::pair<int, int>> out;
  std::vector<char> chosen(static_cast<std::size_t>(n + 1) * static_cast<std::size_t>(n + 1), 0);
  auto add = [&](int a, int b) {
    if (a == b) return;
    if (a > b) std::swap(a, b);
    char& c = chosen[static_cast<std::size_t>(a) * static_cast<std::size_t>(n + 1) + static_cast<std::size_t>(b)];
    if (!c) c = 1, out.emplace_back(a, b);
  };
  if (n <= o.all_pairs_up_to) {
    for (int a = 0; a <= n; ++a)
      for (int b = a + 1; b <= n; ++b) add(a, b);
  } else {
    for (int i = 1; i <= n; ++i) {
      add(0, i);
      add(tree_parent[static_cast<std::size_t>(i - 1)] + 1, i);
      std::vector<int> others;
      for (int j = 1; j <= n; ++j)
        if (j != i) others.push_back(j);
      const int k = std::min(o.neighbours, static_cast<int>(others.size()));
      std::partial_sort(others.begin(), others.begin() + k, others.end(), [&](int a, int b) {
        return distances(i, a) < distances(i, b) || (distances(i, a) == distances(i, b) && a < b);
      });
      for (int j = 0; j < k; ++j) add(i, others[static_cast<std::size_t>(j)]);
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

/// Cycle-consistent first matches of every frame of a job (docs/method.md §8).
/// @param puppet     the puppet (its reference drawing is image 0)
/// @param load       reads frame i (0-based)
/// @param frames     the number of frames
/// @param distances  (frames+1) by (frames+1) image distances, node 0 the reference
/// @param tree_parent  per frame its parent frame (−1 the reference)
/// @param matching   the sparse step's options (CaptureOptions::matching)
/// @param min_confidence  correspondences below this confidence are dropped (CaptureOptions::min_match_confidence)
/// @param threads    for the pairwise matches (the result does not depend on it)
template <class Deferred = void>
inline CycleMatches cycle_consistent_first_matches(const Puppet& puppet, const std::function<TargetFrame(int)>& load,
                                                   int frames, const Eigen::MatrixXd& distances,
                                                   const std::vector<int>& tree_parent, const ImageMatchOptions& matching,
                                                   double min_confidence, const CycleMatchOptions& options,
                                                   int threads = 1) {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  options.validate();
  CycleMatches out;
  out.improved.resize(static_cast<std::size_t>(frames));
  out.voted.resize(static_cast<std::size_t>(frames));
  if (frames <= 0) return out;
  const Rendering reference = composite_reference(puppet);
  // Every image described once, at the scale match_images uses.
  const int M = frames + 1;
  std::vector<std::vector<Keypoint>> kp(static_cast<std::size_t>(M));
  std::vector<Eigen::MatrixXf> desc(static_cast<std::size_t>(M));
  std::vector<double> diagonal(static_cast<std::size_t>(M), 0);
  std::vector<std::pair<int, int>> size(static_cast<std::size_t>(M), {0, 0});
  const CharacterImage ri = prepare_character(reference.color, reference.alpha, matching.keypoints);
  if (ri.opaque_count == 0) throw Error("", "cycle consistency: the reference drawing has no opaque pixel");
  kp[0] = detect_keypoints(ri, matching.keypoints);
  desc[0] = describe_keypoints(ri, kp[0], matching.descriptors);
  diagonal[0] = ri.diagonal;
  parallel_for_chunks(frames, threads, [&](int i) {
    const TargetFrame f = load(i);
    KeypointOptions tk = matching.keypoints;
    const double area = static_cast<double>(character_pixel_count(f.mask));
    tk.diagonal = std::min(ri.diagonal * std::sqrt(area / double(ri.opaque_count)),
                           std::hypot(double(f.width()), double(f.height())));
    const CharacterImage ci = prepare_character(f.rgb, f.mask, tk);
    const std::size_t k = static_cast<std::size_t>(i + 1);
    kp[k] = detect_keypoints(ci, tk);
    desc[k] = describe_keypoints(ci, kp[k], matching.descriptors);
    diagonal[k] = ci.diagonal;
    size[k] = {f.width(), f.height()};
  });
  {
    std::vector<Eigen::MatrixXf*> all;
    for (Eigen::MatrixXf& d : desc) all.push_back(&d);
    normalize_jointly(all);
  }
  // The reference's keypoints vote per layer, as in a fit's first iteration.
  LayerRestriction by_layer;
  for (const Keypoint& k : kp[0]) {
    const int x = static_cast<int>(std::lround(k.pos.x())), y = static_cast<int>(std::lround(k.pos.y()));
    by_layer.ref_layer.push_back(reference.layer.contains(x, y) ? reference.layer(x, y) : -1);
  }
  const std::vector<std::pair<int, int>> pairs = cycle_pairs(distances, tree_parent, options);
  std::vector<PairMatch> matched(pairs.size());
  MatchOptions mo = matching.match;
  mo.threads = 1;
  parallel_for_chunks(static_cast<int>(pairs.size()), threads, [&](int k) {
    const auto [a, b] = pairs[static_cast<std::size_t>(k)];
    PairMatch& pm = matched[static_cast<std::size_t>(k)];
    pm.ref_image = a, pm.tgt_image = b;
    const std::size_t ua = static_cast<std::size_t>(a), ub = static_cast<std::size_t>(b);
    if (kp[ua].empty() || kp[ub].empty()) {
      pm.match.compatible = Eigen::MatrixXi::Constant(static_cast<Eigen::Index>(kp[ua].size()), std::max(1, mo.K), -1);
      pm.match.omega = Eigen::MatrixXd::Zero(pm.match.compatible.rows(), pm.match.compatible.cols());
      return;
    }
    // Reference to frame: voting per layer, every layer within the whole
    // character, as a fit's first iteration (capture.hpp) matches.
    LayerRestriction whole;
    if (a == 0) {
      whole.ref_layer = by_layer.ref_layer;
      const Mask inside(size[ub].first, size[ub].second, 1, 255);
      whole.target_masks.assign(static_cast<std::size_t>(puppet.layer_count()), inside);
    }
    pm.match = match_keypoints(kp[ua], desc[ua], kp[ub], desc[ub], diagonal[ua], mo, a == 0 ? &whole : nullptr);
  });
  out.pairs = static_cast<int>(pairs.size());
  std::vector<int> counts;
  for (const auto& k : kp) counts.push_back(static_cast<int>(k.size()));
  const auto tf = clock::now();
  const std::vector<MatchResult> improved = cycle_consistent_matches(counts, matched, options.factor, &out.summary);
  out.factor_seconds = std::chrono::duration<double>(clock::now() - tf).count();
  // The (reference, frame) pairs become each frame's correspondences.
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    if (pairs[k].first != 0) continue;
    const int i = pairs[k].second - 1;
    ImageMatch m;
    m.ref = kp[0];
    m.tgt = kp[static_cast<std::size_t>(i + 1)];
    m.result = matched[k].match;
    out.voted[static_cast<std::size_t>(i)] = detail::capture::to_correspondences(m, reference, min_confidence);
    m.result = improved[k];
    out.improved[static_cast<std::size_t>(i)] = detail::capture::to_correspondences(m, reference, min_confidence);
  }
  out.seconds = std::chrono::duration<double>(clock::now() - t0).count();
  return out;
}

}  // namespace lpuppet
