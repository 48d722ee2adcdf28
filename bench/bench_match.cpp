// The sparse-correspondence stage (docs/method.md §5), three benchmarks, Markdown output:
//  1. descriptor matching, 2,000 × 2,000 keypoints (real 298-dim descriptors
//     of generated characters, and clustered Gaussian data): the KD-tree path
//     against the fastest exact brute force (all distances from one Eigen
//     matrix product) and OpenCV's cv::BFMatcher, with recall of the true
//     nearest and mutual nearest neighbours;
//  2. the whole sparse step (detect, describe, normalise, match, 8000 votes)
//     on a 300×400 pair, one core;
//  3. precision after voting on generated characters (ground truth from the
//     generator).
// Usage: bench_match [--quick]
// Build: g++ -std=c++17 -O3 -DNDEBUG -I include -isystem /usr/include/eigen3 -isystem /usr/include/opencv4
//        bench/bench_match.cpp -lopencv_core -lopencv_imgproc -lopencv_features2d -lopencv_imgcodecs -o /tmp/bench_match
#include <lpuppet/match/voting.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <functional>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>
#ifdef __GLIBC__
#include <malloc.h>
#endif

using namespace lpuppet;

namespace {

/// Median over `reps` runs (after one warm-up) of the wall time and of this
/// thread's CPU time, in seconds.
struct Timing {
  double wall = 0, cpu = 0;
};

double thread_cpu_seconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

Timing median_timing(int reps, const std::function<void()>& f) {
  f();
  std::vector<double> w, c;
  for (int i = 0; i < reps; ++i) {
    const auto a = std::chrono::steady_clock::now();
    const double ca = thread_cpu_seconds();
    f();
    c.push_back(thread_cpu_seconds() - ca);
    w.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - a).count());
  }
  std::sort(w.begin(), w.end());
  std::sort(c.begin(), c.end());
  return {w[w.size() / 2], c[c.size() / 2]};
}

struct Posed {
  Rendering ref;
  TruthFrame frame;
};

Posed posed(CharacterKind kind, std::uint64_t seed) {
  const GeneratedCharacter ch = make_character(kind, seed);
  std::mt19937_64 rng(seed + 100);
  const Pose pose = random_pose(ch.truth, rng);
  return {composite_reference(ch.puppet), render_truth(ch.truth, pose, &ch.puppet)};
}

// ---------------------------------------------------------------- 1. matching

/// 2,000 reference and 2,000 target descriptors, normalised jointly: the
/// keypoints of generated characters (all kinds) in their reference pose and
/// in a random pose.
std::pair<Eigen::MatrixXf, Eigen::MatrixXf> real_descriptors(int n) {
  std::vector<Eigen::MatrixXf> R, T;
  Eigen::Index nr = 0, nt = 0;
  for (std::uint64_t seed = 10; nr < n || nt < n; ++seed) {
    const Posed p = posed(all_character_kinds()[seed % all_character_kinds().size()], seed);
    const ImageMatchOptions o;
    const CharacterImage ri = prepare_character(p.ref.color, p.ref.alpha, o.keypoints);
    const CharacterImage ti = prepare_character(p.frame.rgb, p.frame.alpha, o.keypoints);
    R.push_back(describe_keypoints(ri, detect_keypoints(ri, o.keypoints)));
    T.push_back(describe_keypoints(ti, detect_keypoints(ti, o.keypoints)));
    nr += R.back().rows();
    nt += T.back().rows();
  }
  Eigen::MatrixXf A(n, descriptor_size), B(n, descriptor_size);
  Eigen::Index r = 0;
  for (const Eigen::MatrixXf& m : R)
    for (Eigen::Index i = 0; i < m.rows() && r < n; ++i) A.row(r++) = m.row(i);
  r = 0;
  for (const Eigen::MatrixXf& m : T)
    for (Eigen::Index i = 0; i < m.rows() && r < n; ++i) B.row(r++) = m.row(i);
  normalize_jointly({&A, &B});
  return {A, B};
}

/// Clustered Gaussian data: 80 clusters in a 24-dimensional subspace plus
/// noise; targets are noisy copies of the references (shuffled), a fifth unrelated.
std::pair<Eigen::MatrixXf, Eigen::MatrixXf> clustered_descriptors(int n) {
  std::mt19937_64 rng(7);
  std::normal_distribution<float> N(0.f, 1.f);
  const int dims = descriptor_size, sub = 24, clusters = 80;
  Eigen::MatrixXf basis(sub, dims), centres(clusters, dims);
  for (Eigen::Index i = 0; i < basis.size(); ++i) basis.data()[i] = N(rng) / std::sqrt(float(sub));
  for (int c = 0; c < clusters; ++c) {
    Eigen::RowVectorXf z(sub);
    for (int j = 0; j < sub; ++j) z(j) = 4.f * N(rng);
    centres.row(c) = z * basis;
  }
  Eigen::MatrixXf A(n, dims), B(n, dims);
  for (int i = 0; i < n; ++i) {
    const int c = static_cast<int>(rng() % clusters);
    for (int j = 0; j < dims; ++j) A(i, j) = centres(c, j) + 3.f * N(rng);
  }
  std::vector<int> perm(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) perm[static_cast<std::size_t>(i)] = i;
  std::shuffle(perm.begin(), perm.end(), rng);
  for (int i = 0; i < n; ++i) {
    if (i % 5 == 4) {
      const int c = static_cast<int>(rng() % clusters);
      for (int j = 0; j < dims; ++j) B(i, j) = centres(c, j) + 3.f * N(rng);
    } else {
      for (int j = 0; j < dims; ++j) B(i, j) = A(perm[static_cast<std::size_t>(i)], j) + 2.f * N(rng);
    }
  }
  normalize_jointly({&A, &B});
  return {A, B};
}

/// N(q) (K = 5) and mutual pairs with OpenCV's brute-force matcher.
NearestSets opencv_bf(const Eigen::MatrixXf& A, const Eigen::MatrixXf& B, const cv::Ptr<cv::BFMatcher>& bf) {
  const RowMatrixXf ra = A, rb = B;
  const cv::Mat ma(static_cast<int>(ra.rows()), static_cast<int>(ra.cols()), CV_32F, const_cast<float*>(ra.data()));
  const cv::Mat mb(static_cast<int>(rb.rows()), static_cast<int>(rb.cols()), CV_32F, const_cast<float*>(rb.data()));
  std::vector<std::vector<cv::DMatch>> fwd;
  std::vector<cv::DMatch> back;
  bf->knnMatch(ma, mb, fwd, 5);
  bf->match(mb, ma, back);
  NearestSets s;
  s.forward.index = Eigen::MatrixXi::Constant(A.rows(), 5, -1);
  s.forward.distance = Eigen::MatrixXf::Constant(A.rows(), 5, std::numeric_limits<float>::infinity());
  for (std::size_t q = 0; q < fwd.size(); ++q)
    for (std::size_t j = 0; j < fwd[q].size() && j < 5; ++j) {
      s.forward.index(static_cast<Eigen::Index>(q), static_cast<Eigen::Index>(j)) = fwd[q][j].trainIdx;
      s.forward.distance(static_cast<Eigen::Index>(q), static_cast<Eigen::Index>(j)) = fwd[q][j].distance * fwd[q][j].distance;
    }
  for (Eigen::Index q = 0; q < A.rows(); ++q) {
    const int t = s.forward.index(q, 0);
    if (t >= 0 && back[static_cast<std::size_t>(t)].trainIdx == q) s.mutual.emplace_back(static_cast<int>(q), t);
  }
  return s;
}

struct Recall {
  double nn = 0, k5 = 0, mutual = 0, mutual_precision = 0;
};

Recall recall(const NearestSets& s, const NearestSets& truth) {
  Recall r;
  const Eigen::Index n = truth.forward.rows();
  for (Eigen::Index q = 0; q < n; ++q) {
    const float d0 = truth.forward.distance(q, 0), d4 = truth.forward.distance(q, 4);
    r.nn += std::abs(s.forward.distance(q, 0) - d0) <= 1e-3f * d0;
    r.k5 += std::abs(s.forward.distance(q, 4) - d4) <= 1e-3f * d4;
  }
  r.nn /= double(n);
  r.k5 /= double(n);
  const std::set<std::pair<int, int>> t(truth.mutual.begin(), truth.mutual.end());
  int common = 0;
  for (const auto& m : s.mutual) common += t.count(m) > 0 ? 1 : 0;
  r.mutual = double(common) / double(t.size());
  r.mutual_precision = s.mutual.empty() ? 1.0 : double(common) / double(s.mutual.size());
  return r;
}

void bench_matching(bool quick) {
  const int n = 2000, reps = quick ? 3 : 7;
  std::printf("## 1. Descriptor matching, %d × %d keypoints, %d dimensions (one thread)\n\n", n, n, descriptor_size);
  std::printf("N(q) with K = 5 for every reference keypoint and the mutual nearest neighbours. Recall: fraction of\n"
              "queries whose nearest (5th nearest) distance equals brute force's; mutual: of brute force's mutual pairs.\n"
              "Median of %d runs; CPU time of the thread.\n\n", reps);
  std::printf("| data | method | time (ms) | vs Eigen product | NN recall | 5-NN recall | mutual recall | mutual precision |\n");
  std::printf("|---|---|---:|---:|---:|---:|---:|---:|\n");
  const std::pair<Eigen::MatrixXf, Eigen::MatrixXf> sets[2] = {real_descriptors(n), clustered_descriptors(n)};
  const char* names[2] = {"real (generated characters)", "clustered Gaussian"};
  cv::Ptr<cv::BFMatcher> bf = cv::BFMatcher::create(cv::NORM_L2);
  for (int d = 0; d < 2; ++d) {
    const Eigen::MatrixXf &A = sets[d].first, &B = sets[d].second;
    NearestSets truth;
    const Timing tb = median_timing(reps, [&] { truth = nearest_sets_brute_force(A, B, 5); });
    const auto row = [&](const char* method, const Timing& t, const NearestSets& s) {
      const Recall r = recall(s, truth);
      std::printf("| %s | %s | %.1f | %.2f× | %.4f | %.4f | %.4f | %.4f |\n", names[d], method, 1e3 * t.cpu, tb.cpu / t.cpu, r.nn,
                  r.k5, r.mutual, r.mutual_precision);
    };
    row("brute force, one Eigen product (‖a‖² + ‖b‖² − 2AᵀB)", tb, truth);
    NearestSets cvs;
    const Timing tc = median_timing(reps, [&] { cvs = opencv_bf(A, B, bf); });
    row("cv::BFMatcher (NORM_L2)", tc, cvs);
    NearestOptions def, more, verified, exact;
    more.candidates = 32;
    more.tree_eps = 2;
    verified.verify_mutual = true;
    exact.exact = true;
    const std::string dflt = "KD-tree, PCA-" + std::to_string(def.projection_dims) + " + re-rank (default: " +
                             std::to_string(def.candidates) + " candidates, eps " + std::to_string(int(def.tree_eps)) + ")";
    for (const auto& [label, o] : {std::make_pair(dflt, def),
                                   std::make_pair(std::string("KD-tree, default with 32 candidates, eps 2"), more),
                                   std::make_pair(std::string("KD-tree, default + mutual pairs verified by a tree search"), verified),
                                   std::make_pair(std::string("KD-tree, exact branch and bound"), exact)}) {
      NearestSets s;
      const Timing t = median_timing(reps, [&] { s = nearest_sets(A, B, 5, o); });
      row(label.c_str(), t, s);
    }
  }
  std::printf("\n");
}

// ------------------------------------------------------------ 2. sparse step

void bench_sparse_step(bool quick) {
  const int reps = quick ? 3 : 9;
  const Posed p = posed(CharacterKind::mixed, 1);
  const ImageMatchOptions o;
  CharacterImage ri, ti;
  std::vector<Keypoint> kr, kt;
  Eigen::MatrixXf fr, ft;
  NearestSets ns;
  MatchResult m;
  const Timing t_prep = median_timing(reps, [&] {
    ri = prepare_character(p.ref.color, p.ref.alpha, o.keypoints);
    KeypointOptions tk = o.keypoints;
    tk.diagonal = ri.diagonal;
    ti = prepare_character(p.frame.rgb, p.frame.alpha, tk);
  });
  const Timing t_detect = median_timing(reps, [&] {
    kr = detect_keypoints(ri, o.keypoints);
    kt = detect_keypoints(ti, o.keypoints);
  });
  const Timing t_describe = median_timing(reps, [&] {
    fr = describe_keypoints(ri, kr, o.descriptors);
    ft = describe_keypoints(ti, kt, o.descriptors);
    normalize_jointly({&fr, &ft});
  });
  const Timing t_nearest = median_timing(reps, [&] { ns = nearest_sets(fr, ft, o.match.K, o.match.nearest); });
  std::vector<Vec2d> rp, tp;
  for (const Keypoint& k : kr) rp.push_back(k.pos);
  for (const Keypoint& k : kt) tp.push_back(k.pos);
  Eigen::MatrixXf fd(ns.forward.rows(), o.match.K);
  for (Eigen::Index q = 0; q < fd.rows(); ++q)
    for (int j = 0; j < o.match.K; ++j) fd(q, j) = std::sqrt(ns.forward.distance(q, j));
  const Timing t_vote = median_timing(reps, [&] {
    (void)vote(rp, tp, ns.forward.index, fd, ns.mutual, ri.diagonal, descriptor_size, o.match);
  });
  const Timing t_vote_paper = median_timing(reps, [&] {
    (void)vote(rp, tp, ns.forward.index, fd, ns.mutual, ri.diagonal, descriptor_size, MatchOptions::paper());
  });
  ImageMatch whole, dense;
  const Timing t_all = median_timing(reps, [&] { whole = match_images(p.ref.color, p.ref.alpha, p.frame.rgb, p.frame.alpha, o); });
  ImageMatchOptions od = o;  // denser edge samples: about 500 keypoints per image
  od.keypoints.edge_spacing = 0.01;
  od.keypoints.min_spacing = 0.008;
  const Timing t_dense = median_timing(reps, [&] { dense = match_images(p.ref.color, p.ref.alpha, p.frame.rgb, p.frame.alpha, od); });
  std::printf("## 2. The whole sparse step on a 300×400 pair (one core)\n\n");
  std::printf("A generated 'mixed' character, reference and a random pose: %zu and %zu keypoints, %zu mutual pairs,\n"
              "8000 votes. cv::setNumThreads(1), MatchOptions::threads = 1. Median of %d runs.\n\n",
              whole.ref.size(), whole.tgt.size(), whole.result.mutual.size(), reps);
  std::printf("| stage | CPU (ms) | wall (ms) |\n|---|---:|---:|\n");
  const auto row = [](const char* s, const Timing& t) { std::printf("| %s | %.1f | %.1f |\n", s, 1e3 * t.cpu, 1e3 * t.wall); };
  row("prepare both images (crop, grey, Canny)", t_prep);
  row("detect keypoints (both)", t_detect);
  row("describe + normalise (both)", t_describe);
  row("N(q) and mutual nearest neighbours (KD-tree)", t_nearest);
  row("8000 votes (default)", t_vote);
  row("8000 votes (MatchOptions::paper())", t_vote_paper);
  row("**match_images, all of it**", t_all);
  const std::string dense_label = "**match_images, edge_spacing 0.01, min_spacing 0.008: " + std::to_string(dense.ref.size()) + " and " +
                                  std::to_string(dense.tgt.size()) + " keypoints**";
  row(dense_label.c_str(), t_dense);
  std::printf("\nAim: under 60 ms on one core.\n\n");
}

// -------------------------------------------------------------- 3. precision

struct Scores {
  double raw = 0, top_half = 0;
  double conf[3] = {0, 0, 0};  // precision of matches with confidence ≥ 0.1, 0.25, 0.5
  double share[3] = {0, 0, 0}; // their share of the keypoints with a known truth
  int scenes = 0;
};

void score(const Posed& p, const ImageMatch& m, Scores& s) {
  std::vector<int> ids;
  std::vector<Vec2d> truth(m.ref.size());
  for (std::size_t i = 0; i < m.ref.size(); ++i) {
    const int x = static_cast<int>(std::lround(m.ref[i].pos.x())), y = static_cast<int>(std::lround(m.ref[i].pos.y()));
    const int l = p.ref.layer(x, y);
    if (l < 0 || p.frame.validity(l, x, y) != TruthValidity::visible) continue;
    truth[i] = Vec2d(p.frame.location[static_cast<std::size_t>(l)](x, y, 0), p.frame.location[static_cast<std::size_t>(l)](x, y, 1));
    ids.push_back(static_cast<int>(i));
  }
  auto ok = [&](int i, int t) { return t >= 0 && (m.tgt[static_cast<std::size_t>(t)].pos - truth[static_cast<std::size_t>(i)]).norm() <= 3.0; };
  const std::vector<int> nn = m.result.nearest();
  double raw = 0;
  for (int i : ids) raw += ok(i, nn[static_cast<std::size_t>(i)]);
  std::vector<int> by = ids;
  std::stable_sort(by.begin(), by.end(), [&](int a, int b) {
    return m.result.confidence[static_cast<std::size_t>(a)] > m.result.confidence[static_cast<std::size_t>(b)];
  });
  double top = 0;
  for (std::size_t k = 0; k < by.size() / 2; ++k) top += ok(by[k], m.result.corr[static_cast<std::size_t>(by[k])]);
  const double thr[3] = {0.1, 0.25, 0.5};
  for (int t = 0; t < 3; ++t) {
    double good = 0, count = 0;
    for (int i : ids)
      if (m.result.confidence[static_cast<std::size_t>(i)] >= thr[t]) {
        ++count;
        good += ok(i, m.result.corr[static_cast<std::size_t>(i)]);
      }
    s.conf[t] += count > 0 ? good / count : 1.0;
    s.share[t] += count / double(ids.size());
  }
  s.raw += raw / double(ids.size());
  s.top_half += top / double(by.size() / 2);
  ++s.scenes;
}

void bench_precision(bool quick) {
  const int seeds = quick ? 2 : 6;
  std::printf("## 3. Precision after voting on generated characters\n\n");
  std::printf("Reference pose against a random pose (synth/posing.hpp), %d characters per kind; a match is right\n"
              "within 3 px of the generator's true location. Raw: the nearest neighbour in descriptor space, all\n"
              "keypoints. Voting: corr(q), the half with the largest confidence, and the matches with confidence ≥ c\n"
              "(their share of the keypoints in brackets).\n\n", seeds);
  std::printf("| kind | voting | raw NN | top half by ω | conf ≥ 0.1 | conf ≥ 0.25 | conf ≥ 0.5 |\n|---|---|---:|---:|---:|---:|---:|\n");
  for (CharacterKind kind : all_character_kinds()) {
    Scores d, lit;
    for (int s = 1; s <= seeds; ++s) {
      const Posed p = posed(kind, static_cast<std::uint64_t>(s));
      const ImageMatch m = match_images(p.ref.color, p.ref.alpha, p.frame.rgb, p.frame.alpha);
      score(p, m, d);
      ImageMatch l = m;
      l.result = match_keypoints(m.ref, m.ref_desc, m.tgt, m.tgt_desc, m.diagonal, MatchOptions::paper());
      score(p, l, lit);
    }
    for (const auto& [label, sc] : {std::make_pair("default", d), std::make_pair("paper()", lit)}) {
      const double n = sc.scenes;
      std::printf("| %s | %s | %.3f | %.3f | %.3f (%.0f%%) | %.3f (%.0f%%) | %.3f (%.0f%%) |\n", to_string(kind), label, sc.raw / n,
                  sc.top_half / n, sc.conf[0] / n, 100 * sc.share[0] / n, sc.conf[1] / n, 100 * sc.share[1] / n, sc.conf[2] / n,
                  100 * sc.share[2] / n);
    }
  }
  std::printf("\nAim: at least 0.9 of the confident matches within 3 px on articulated characters.\n");
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && !std::strcmp(argv[1], "--quick");
#ifdef __GLIBC__
  // Keep freed memory for reuse: in this VM a first touch of a page costs
  // ~10 µs, and glibc returns large blocks (the brute force's 16 MB distance
  // matrix, the descriptor copies) to the system after every call.
  mallopt(M_MMAP_THRESHOLD, 256 << 20);
  mallopt(M_TRIM_THRESHOLD, 512 << 20);
#endif
  cv::setNumThreads(1);
  std::printf("# bench_match: sparse correspondence (docs/method.md §5)\n\n");
  bench_matching(quick);
  bench_sparse_step(quick);
  bench_precision(quick);
  return 0;
}
