#pragma once
/// @file sequence.hpp
/// Many frames as one job (paper §5, docs/method.md §8):
///   every frame read once and reduced to a thumbnail
///   → the fitting order: the minimum spanning tree of the L2 distances
///     between the thumbnails of the reference and the frames, rooted at the
///     reference (or the given order, a chain)
///   → each frame fitted (capture_pose) from its tree parent's fit, seeing the
///     texture completed (docs/method.md §7.7) by the frames of the tree's earlier
///     levels (or by its ancestors only), the frames of a level (or of
///     different subtrees) at once on several threads
///   → the puppet's texture completed by every frame, merged breadth first.
/// Every result is the same at any thread count: what a frame depends on is
/// fixed by the tree, and so is the merge order.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <exception>
#include <functional>
#include <limits>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "../core/error.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "capture.hpp"
#include "cycle_matches.hpp"
#include "target_frame.hpp"
#include "texture_completion.hpp"

namespace lpuppet {

/// In which order the frames are fitted, and so which fit each starts from.
enum class FittingOrder {
  tree,   ///< docs/method.md §8: the minimum spanning tree of image distances, rooted at the reference
  given,  ///< the order given, each frame after the previous one (a chain)
};

/// Where each frame starts.
enum class FrameStart {
  parent,     ///< its tree parent's fit (the reference pose for the reference's children)
  reference,  ///< the reference pose: every frame on its own (the tree is a star)
};

/// Whose texture completion (docs/method.md §7.7) a frame sees.
enum class TextureSharing {
  /// Every frame of the earlier levels of the tree (nearer the reference),
  /// ancestors included; the frames of one level are fitted at once, a level
  /// after the one before. In the given order (a chain): every frame before.
  earlier_levels,
  /// Its tree ancestors only: every subtree on its own, at once.
  ancestors,
};

struct SequenceOptions {
  FittingOrder order = FittingOrder::tree;
  FrameStart start = FrameStart::parent;
  /// Side of the square thumbnails whose L2 distances give the fitting order:
  /// the character's bounding box, padded to a square, premultiplied RGB and
  /// its mask (so that the order does not depend on where in the frame, or at
  /// what size, the character is drawn).
  int thumbnail_size = 48;
  bool complete_texture = true;  ///< docs/method.md §7.7, frame by frame along the tree
  TextureSharing texture_sharing = TextureSharing::earlier_levels;
  /// Threads for the whole job: frames of different subtrees are fitted at
  /// once, and a frame alone gets them for its own matching and solves. The
  /// results do not depend on it.
  int threads = 1;
  CaptureOptions capture;  ///< each frame's fit (its `threads` is set by the job)
  /// docs/method.md §8: the first iteration of each frame matches the reference
  /// drawing with ω made cycle consistent over the job's images
  /// (cycle_matches.hpp), instead of matching the frame alone.
  bool cycle_consistency = false;
  CycleMatchOptions cycle;

  /// Throws lpuppet::Error("SequenceOptions", ...) for a value out of range.
  void validate() const {
    if (thumbnail_size < 4 || thumbnail_size > 1024)
      throw Error("SequenceOptions", "thumbnail_size is " + std::to_string(thumbnail_size) + "; it must be 4 to 1024");
    if (threads < 1 || threads > 1024)
      throw Error("SequenceOptions", "threads is " + std::to_string(threads) + "; it must be 1 to 1024");
    if (cycle_consistency) cycle.validate();
  }
};

/// The frames of a job, in the user's order.
struct SequenceInput {
  /// File names, unique (outputs are named after them); their order is the
  /// order of SequenceResult::frames and of the given fitting order.
  std::vector<std::string> names;
  /// Reads frame i (0-based); throws lpuppet::Error naming the file. Called
  /// once per frame for the order and once more when the frame is fitted, so
  /// that a long job does not hold every frame in memory; with several
  /// threads, from several at once.
  std::function<TargetFrame(int)> load;
  /// Optional, empty or one per frame: start this frame from the pose given
  /// (a correction) instead of its parent's fit.
  std::vector<std::optional<Pose>> start;
  /// Optional, empty or one per frame: the frame is not fitted again, its
  /// pose is this one (its children start from it); it completes no texture.
  std::vector<std::optional<Pose>> fitted;
};

/// A frame just fitted, handed to SequenceCallbacks::frame_done.
struct FrameFit {
  int index = -1;             ///< in SequenceInput::names
  int parent = -1;            ///< the frame its start came from; −1: the reference pose (or SequenceInput::start)
  const TargetFrame* frame = nullptr;
  const CaptureResult* fit = nullptr;
  double seconds = 0;         ///< its fit and texture completion
};

/// What the progress callback is told: after each iteration of a frame.
struct SequenceProgress {
  int done = 0;               ///< frames finished so far
  int total = 0;              ///< frames to fit
  int frame = -1;             ///< the frame that reports (index in SequenceInput::names)
  CaptureProgress capture;    ///< its iteration
};

struct SequenceCallbacks {
  /// After each iteration of any frame, one call at a time; return false to
  /// cancel the job (the frames under way stop, none starts).
  std::function<bool(const SequenceProgress&)> progress;
  /// When a frame is fitted, one call at a time, in the order frames finish
  /// (which depends on the threads; what each call carries does not).
  std::function<void(const FrameFit&)> frame_done;
};

/// Fits one frame; the default is capture_pose. @param index  the frame's
/// index; @param first_matches  the first iteration's correspondences
/// (SequenceOptions::cycle_consistency), or null: the fit matches itself
using FrameFitter = std::function<CaptureResult(int index, const Puppet& puppet, const Pose& start,
                                                const TargetFrame& frame, const CaptureOptions& options,
                                                const CaptureCallback& progress,
                                                const std::vector<Correspondence>* first_matches)>;

/// One frame of the job's result.
struct SequenceFrame {
  bool fitted = false;        ///< fitted in this job (false: SequenceInput::fitted, or cancelled before)
  int parent = -1;            ///< the frame it started from (index), −1 the reference pose
  Pose pose;
  double energy = 0, confidence = 0, seconds = 0;
  int iterations = 0, attempts = 0;
  long texels_completed = 0;  ///< reference pixels this frame completed
};

struct SequenceResult {
  /// Per frame its parent in the fitting tree (index; −1: the reference), as
  /// used for the texture; SequenceFrame::parent is where its start came from.
  std::vector<int> tree_parent;
  std::vector<int> breadth_first;      ///< the frames in tree breadth-first order, ties by index
  std::vector<SequenceFrame> frames;   ///< in SequenceInput order
  Puppet puppet;                       ///< the input puppet with every frame's completion merged breadth first
  bool cancelled = false;
  double order_seconds = 0;            ///< reading the frames and finding the order
  CycleMatches cycle;                  ///< with SequenceOptions::cycle_consistency: the first matches
  double seconds = 0;                  ///< the whole job
};

// ---- the fitting order -----------------------------------------------------

/// A frame reduced for the fitting order: its character's bounding box padded
/// to a square about the box's centre, resized to size × size (area
/// averaging), premultiplied RGB and the mask in [0, 1].
/// @param rgb   W by H by 3
/// @param mask  W by H (character where >= 128)
/// @return size·size·4 values, row-major, channels r, g, b, mask
template <class Deferred = void>
inline Eigen::VectorXf order_thumbnail(const ImageF& rgb, const Mask& mask, int size) {
  Eigen::VectorXf out = Eigen::VectorXf::Zero(static_cast<Eigen::Index>(size) * size * 4);
  int x0 = mask.width, y0 = mask.height, x1 = -1, y1 = -1;
  for (int y = 0; y < mask.height; ++y)
    for (int x = 0; x < mask.width; ++x)
      if (mask(x, y) >= 128) x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
  if (x1 < 0) return out;
  const double side = std::max(x1 - x0 + 1, y1 - y0 + 1);
  const double cx = 0.5 * (x0 + x1), cy = 0.5 * (y0 + y1), cell = side / size;
  // Area averaging on a fixed 4×4 grid of samples a cell: cheap, and the
  // same for any frame size.
  constexpr int S = 4;
  for (int ty = 0; ty < size; ++ty)
    for (int tx = 0; tx < size; ++tx) {
      float acc[4] = {0, 0, 0, 0};
      for (int sy = 0; sy < S; ++sy)
        for (int sx = 0; sx < S; ++sx) {
          const int x = static_cast<int>(std::lround(cx - 0.5 * side + (tx + (sx + 0.5) / S) * cell - 0.5));
          const int y = static_cast<int>(std::lround(cy - 0.5 * side + (ty + (sy + 0.5) / S) * cell - 0.5));
          if (!mask.contains(x, y)) continue;
          const float m = mask(x, y) / 255.f;
          const float* c = rgb.pixel(x, y);
          acc[0] += m * c[0], acc[1] += m * c[1], acc[2] += m * c[2], acc[3] += m;
        }
      for (int c = 0; c < 4; ++c)
        out[(static_cast<Eigen::Index>(ty) * size + tx) * 4 + c] = acc[c] / float(S * S);
    }
  return out;
}

/// The minimum spanning tree of a complete graph rooted at node 0 (Prim's
/// algorithm; ties go to the smaller index, so the tree is unique).
/// @param distances  n by n, symmetric, finite, non-negative
/// @return per node its parent, −1 for node 0
template <class Deferred = void>
inline std::vector<int> minimum_spanning_tree(const Eigen::MatrixXd& distances) {
  const int n = static_cast<int>(distances.rows());
  if (distances.cols() != n) throw Error("minimum_spanning_tree", "the distance matrix is not square");
  std::vector<int> parent(static_cast<std::size_t>(n), -1);
  if (n == 0) return parent;
  std::vector<double> best(static_cast<std::size_t>(n), std::numeric_limits<double>::infinity());
  std::vector<char> in(static_cast<std::size_t>(n), 0);
  best[0] = 0;
  for (int k = 0; k < n; ++k) {
    int u = -1;
    for (int v = 0; v < n; ++v)
      if (!in[static_cast<std::size_t>(v)] && (u < 0 || best[static_cast<std::size_t>(v)] < best[static_cast<std::size_t>(u)]))
        u = v;
    in[static_cast<std::size_t>(u)] = 1;
    for (int v = 0; v < n; ++v)
      if (!in[static_cast<std::size_t>(v)] && distances(u, v) < best[static_cast<std::size_t>(v)])
        best[static_cast<std::size_t>(v)] = distances(u, v), parent[static_cast<std::size_t>(v)] = u;
  }
  return parent;
}

/// L2 distances between thumbnails (order_thumbnail, equal sizes).
/// @return #thumbnails by #thumbnails, symmetric
template <class Deferred = void>
inline Eigen::MatrixXd thumbnail_distances(const std::vector<Eigen::VectorXf>& thumbnails) {
  const Eigen::Index n = static_cast<Eigen::Index>(thumbnails.size());
  Eigen::MatrixXd d = Eigen::MatrixXd::Zero(n, n);
  for (Eigen::Index a = 0; a < n; ++a)
    for (Eigen::Index b = a + 1; b < n; ++b)
      d(a, b) = d(b, a) =
          static_cast<double>((thumbnails[static_cast<std::size_t>(a)] - thumbnails[static_cast<std::size_t>(b)]).norm());
  return d;
}

/// The fitting tree over the frames (docs/method.md §8).
/// @param distances  (n+1) by (n+1) image distances, node 0 the reference, then the frames
/// @param order      tree: their minimum spanning tree; given: a chain
/// @return per frame (n of them) its parent frame, −1 the reference
template <class Deferred = void>
inline std::vector<int> fitting_tree(const Eigen::MatrixXd& distances, FittingOrder order) {
  const int n = static_cast<int>(distances.rows()) - 1;
  std::vector<int> parent(static_cast<std::size_t>(std::max(0, n)), -1);
  if (n <= 0) return parent;
  if (order == FittingOrder::given) {
    for (int i = 0; i < n; ++i) parent[static_cast<std::size_t>(i)] = i - 1;
    return parent;
  }
  const std::vector<int> node_parent = minimum_spanning_tree(distances);
  for (int i = 0; i < n; ++i) parent[static_cast<std::size_t>(i)] = node_parent[static_cast<std::size_t>(i + 1)] - 1;
  return parent;
}

/// The frames in breadth-first order of a tree given by parents (−1: a child
/// of the root), ties by index.
template <class Deferred = void>
inline std::vector<int> breadth_first_order(const std::vector<int>& parent) {
  const int n = static_cast<int>(parent.size());
  std::vector<int> depth(static_cast<std::size_t>(n), -1), order;
  std::function<int(int)> depth_of = [&](int i) -> int {
    int& d = depth[static_cast<std::size_t>(i)];
    if (d < 0) {
      d = 0;  // guards a cycle
      const int p = parent[static_cast<std::size_t>(i)];
      d = p < 0 ? 0 : 1 + depth_of(p);
    }
    return d;
  };
  for (int i = 0; i < n; ++i) depth_of(i), order.push_back(i);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return depth[static_cast<std::size_t>(a)] < depth[static_cast<std::size_t>(b)]; });
  return order;
}

// ---- the job ---------------------------------------------------------------

/// Fits every frame of a job (paper §5, docs/method.md §8).
/// @param puppet     a built puppet (read, not changed; SequenceResult::puppet is the completed copy)
/// @param input      the frames, in the user's order, and optional starts and known fits
/// @param options    validated first
/// @param callbacks  optional progress (and cancel) and per-frame results
/// @param fitter     optional; the fit of one frame (default capture_pose)
/// Throws lpuppet::Error for bad options, an input whose optional vectors are
/// not one per frame, a pose that does not fit the puppet, and whatever
/// reading a frame throws (every frame is read before the first is fitted).
template <class Deferred = void>
inline SequenceResult fit_sequence(const Puppet& puppet, const SequenceInput& input, const SequenceOptions& options = {},
                                   const SequenceCallbacks& callbacks = {}, const FrameFitter& fitter = {}) {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  options.validate();
  const int n = static_cast<int>(input.names.size());
  if (!input.load) throw Error("fit_sequence", "no frame reader (SequenceInput::load)");
  if (!input.start.empty() && static_cast<int>(input.start.size()) != n)
    throw Error("fit_sequence", "SequenceInput::start must be empty or one per frame");
  if (!input.fitted.empty() && static_cast<int>(input.fitted.size()) != n)
    throw Error("fit_sequence", "SequenceInput::fitted must be empty or one per frame");
  for (const auto* poses : {&input.start, &input.fitted})
    for (std::size_t i = 0; i < poses->size(); ++i)
      if ((*poses)[i] && !(*poses)[i]->fits(puppet))
        throw Error(input.names[i], "the pose given for this frame does not fit the puppet");
  auto given = [](const std::vector<std::optional<Pose>>& v, int i) -> const Pose* {
    return v.empty() || !v[static_cast<std::size_t>(i)] ? nullptr : &*v[static_cast<std::size_t>(i)];
  };

  SequenceResult out;
  out.puppet = puppet;
  out.frames.resize(static_cast<std::size_t>(n));
  // Every frame read once: bad input stops the job before any fit.
  std::vector<Eigen::VectorXf> thumbnails;
  const bool need_thumbnails = (options.order == FittingOrder::tree && options.start == FrameStart::parent) ||
                               options.cycle_consistency;
  {
    const Rendering ref = composite_reference(puppet);
    thumbnails.push_back(order_thumbnail(ref.color, ref.alpha, options.thumbnail_size));
  }
  for (int i = 0; i < n; ++i) {
    const TargetFrame f = input.load(i);
    if (need_thumbnails) thumbnails.push_back(order_thumbnail(f.rgb, f.mask, options.thumbnail_size));
  }
  const Eigen::MatrixXd distances = need_thumbnails ? thumbnail_distances(thumbnails) : Eigen::MatrixXd::Zero(n + 1, n + 1);
  thumbnails.clear();
  out.tree_parent = options.start == FrameStart::reference ? std::vector<int>(static_cast<std::size_t>(n), -1)
                                                           : fitting_tree(distances, options.order);
  out.breadth_first = breadth_first_order(out.tree_parent);
  out.order_seconds = std::chrono::duration<double>(clock::now() - t0).count();
  if (options.cycle_consistency && options.capture.use_correspondences)
    out.cycle = cycle_consistent_first_matches(puppet, input.load, n, distances, out.tree_parent,
                                               options.capture.matching, options.capture.min_match_confidence,
                                               options.cycle, options.threads);

  // Per frame: what it completed (for its descendants and the merge).
  std::vector<std::vector<CompletedTexel>> completed(static_cast<std::size_t>(n));
  std::vector<char> done(static_cast<std::size_t>(n), 0), started(static_cast<std::size_t>(n), 0);
  int to_fit = 0;
  for (int i = 0; i < n; ++i) {
    SequenceFrame& sf = out.frames[static_cast<std::size_t>(i)];
    sf.parent = out.tree_parent[static_cast<std::size_t>(i)];
    if (const Pose* p = given(input.fitted, i)) {
      sf.pose = *p;
      done[static_cast<std::size_t>(i)] = started[static_cast<std::size_t>(i)] = 1;
    } else {
      ++to_fit;
    }
  }

  std::mutex m;  // guards everything below and the callbacks
  std::condition_variable cv;
  int finished = 0, running = 0, launched = 0;
  std::atomic<bool> cancel{false};
  std::exception_ptr error;
  // Depth in the tree (0: a child of the reference); with earlier_levels a
  // frame waits for every frame of the levels before its own.
  std::vector<int> depth(static_cast<std::size_t>(n), 0);
  for (int i : out.breadth_first) {
    const int p = out.tree_parent[static_cast<std::size_t>(i)];
    depth[static_cast<std::size_t>(i)] = p < 0 ? 0 : depth[static_cast<std::size_t>(p)] + 1;
  }
  const bool by_levels = options.texture_sharing == TextureSharing::earlier_levels && options.complete_texture;
  auto levels_done_below = [&](int d) {
    for (int j = 0; j < n; ++j)
      if (depth[static_cast<std::size_t>(j)] < d && !done[static_cast<std::size_t>(j)]) return false;
    return true;
  };
  auto is_ready = [&](int i) {
    const std::size_t k = static_cast<std::size_t>(i);
    if (started[k]) return false;
    const int p = out.tree_parent[k];
    if (p >= 0 && !done[static_cast<std::size_t>(p)]) return false;
    return !by_levels || levels_done_below(depth[k]);
  };
  // Ready frames, in breadth-first order so that the job's progress is even.
  auto next_ready = [&]() -> int {
    for (int i : out.breadth_first)
      if (is_ready(i)) return i;
    return -1;
  };
  auto ready_count = [&]() {
    int c = 0;
    for (int i = 0; i < n; ++i) c += is_ready(i);
    return c;
  };

  auto fit_one = [&](int i, int inner_threads) {
    const auto t1 = clock::now();
    const std::size_t k = static_cast<std::size_t>(i);
    // The frame's puppet: the input's, with the completions it sees
    // (TextureSharing), nearest the reference first.
    Puppet own = puppet;
    std::vector<int> chain;
    if (by_levels) {
      for (auto a = out.breadth_first.rbegin(); a != out.breadth_first.rend(); ++a)
        if (depth[static_cast<std::size_t>(*a)] < depth[k]) chain.push_back(*a);
    } else {
      for (int a = out.tree_parent[k]; a >= 0; a = out.tree_parent[static_cast<std::size_t>(a)]) chain.push_back(a);
    }
    Pose start = Pose::reference(puppet);
    int start_from = -1;
    {
      std::lock_guard<std::mutex> lock(m);
      for (auto a = chain.rbegin(); a != chain.rend(); ++a) apply_texture_completion(own, completed[static_cast<std::size_t>(*a)]);
      if (const Pose* s = given(input.start, i)) {
        start = *s;
      } else if (options.start == FrameStart::parent && out.tree_parent[k] >= 0) {
        start_from = out.tree_parent[k];
        start = out.frames[static_cast<std::size_t>(start_from)].pose;
      }
    }
    const TargetFrame frame = input.load(i);
    CaptureOptions co = options.capture;
    co.threads = inner_threads;
    const CaptureCallback report = [&](const CaptureProgress& p) {
      if (cancel) return false;
      if (!callbacks.progress) return true;
      std::lock_guard<std::mutex> lock(m);
      SequenceProgress sp;
      sp.done = finished, sp.total = to_fit, sp.frame = i, sp.capture = p;
      if (!callbacks.progress(sp)) cancel = true;
      return !cancel;
    };
    const std::vector<Correspondence>* first =
        out.cycle.improved.size() == static_cast<std::size_t>(n) ? &out.cycle.improved[k] : nullptr;
    const CaptureResult r =
        fitter ? fitter(i, own, start, frame, co, report, first) : capture_pose(own, start, frame, co, report, first);
    std::vector<CompletedTexel> texels;
    if (options.complete_texture && !r.cancelled) texels = texture_completion(own, r, frame);
    const double seconds = std::chrono::duration<double>(clock::now() - t1).count();
    std::lock_guard<std::mutex> lock(m);
    if (r.cancelled || cancel) return;
    SequenceFrame& sf = out.frames[k];
    sf.fitted = true;
    sf.parent = start_from;
    sf.pose = r.pose;
    sf.energy = r.energy.total();
    sf.confidence = r.confidence;
    sf.seconds = seconds;
    sf.iterations = r.iterations;
    sf.attempts = r.attempts;
    sf.texels_completed = static_cast<long>(texels.size());
    completed[k] = std::move(texels);
    ++finished;
    if (callbacks.frame_done) {
      FrameFit ff;
      ff.index = i, ff.parent = start_from, ff.frame = &frame, ff.fit = &r, ff.seconds = seconds;
      callbacks.frame_done(ff);
    }
  };

  auto worker = [&] {
    std::unique_lock<std::mutex> lock(m);
    for (;;) {
      int i = -1;
      cv.wait(lock, [&] { return cancel || error || launched == to_fit || (i = next_ready()) >= 0; });
      if (cancel || error || i < 0) break;
      started[static_cast<std::size_t>(i)] = 1;
      ++running, ++launched;
      // A frame alone gets the threads no other frame can use now.
      const int busy = running + ready_count();
      const int inner = std::max(1, options.threads / std::max(1, std::min(options.threads, busy)));
      lock.unlock();
      try {
        fit_one(i, inner);
      } catch (...) {
        std::lock_guard<std::mutex> g(m);
        if (!error) error = std::current_exception();
        cancel = true;  // the frames under way stop
      }
      lock.lock();
      --running;
      done[static_cast<std::size_t>(i)] = 1;
      cv.notify_all();
    }
    cv.notify_all();
  };
  const int workers = std::max(1, std::min(options.threads, to_fit));
  std::vector<std::thread> pool;
  for (int t = 1; t < workers; ++t) pool.emplace_back(worker);
  worker();
  for (std::thread& t : pool) t.join();
  if (error) std::rethrow_exception(error);
  out.cancelled = cancel;

  // The puppet of the whole job: every completion, breadth first.
  if (options.complete_texture)
    for (int i : out.breadth_first) apply_texture_completion(out.puppet, completed[static_cast<std::size_t>(i)]);
  out.seconds = std::chrono::duration<double>(clock::now() - t0).count();
  return out;
}

}  // namespace lpuppet
