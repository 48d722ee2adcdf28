#pragma once
/// @file capture.hpp
/// Capturing the pose of one frame (paper §4, docs/method.md §7): repeat
///   sparse correspondence (§2.1: the reference drawing, then the puppet as
///     the last fit posed it, matched to the frame; per layer from the second
///     iteration on)
///   → dense registration layer by layer in tree order, τ_color = 3·it (§2.2),
///     with [choice] E_bare's pull toward the character pixels the last fit
///     left bare (bare_pixels.hpp) from the second iteration on
///   → hard segmentation (§2.3) → soft masks (§2.4)
/// until no vertex moves more than 0.05 px or 12 iterations. The puppet is
/// read, never changed: texture completion (§2.5) is a separate, explicit step
/// (texture_completion.hpp).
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

#include "../energy/arap.hpp"
#include "../energy/color.hpp"
#include "../energy/correspondence.hpp"
#include "../energy/joint.hpp"
#include "../match/voting.hpp"
#include "../model/lbs.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "../segment/layers.hpp"
#include "../segment/soft_masks.hpp"
#include "bare_pixels.hpp"
#include "dense_registration.hpp"
#include "target_frame.hpp"

namespace lpuppet {

/// Every parameter of docs/method.md §7, with its default.
struct CaptureOptions {
  int max_iterations = 12;            ///< docs/method.md §7: it = 1..12
  double convergence_px = 0.05;       ///< stop when no vertex moved more than this in an iteration
  /// [choice] Which vertices the convergence test (and rematch_until_px)
  /// looks at: only those the frame shows, i.e. whose pixel the hard
  /// segmentation gives to their own layer. A hidden limb has no colour and
  /// few matches to hold it and creeps by a pixel an iteration without
  /// changing a visible pixel; counting it (docs/method.md §7 literally: every vertex,
  /// `false`) keeps nearly every frame at 12 iterations for no gain in
  /// accuracy (bench_accuracy, iterations-4 against lpuppet).
  bool converge_on_visible_vertices = true;
  /// [choice] Once the matches and soft masks are held (rematch_until_px), an
  /// iteration that moves no visible vertex more than this also ends the
  /// loop (0: only convergence_px). What is left then is the drift of the
  /// τ_color = 3·it schedule: a layer of several handles bends by about a
  /// tenth of a pixel an iteration as colour gains weight over ARAP, and a
  /// frame would otherwise always take 12 iterations.
  double settled_px = 0.25;
  /// [choice] Once the matches and soft masks are held, an iteration whose
  /// visible vertices (as converge_on_visible_vertices) move less than this
  /// on average also ends the loop (0: off). A limb or tail that its soft
  /// mask holds back creeps out a pixel or two an iteration while the rest
  /// is still; settled_px, a maximum, waits for it to 12 iterations.
  /// Measured (bench_accuracy, 5 seeds × 6 frames a kind, against 0): mixed
  /// 1.21 → 1.12 px and a median of 2.50 → 1.42 s a frame (8 → 4
  /// iterations), the other kinds within 0.01 px and 10–20 % faster.
  double settled_mean_px = 0.1;
  double tau_color_per_iteration = 3; ///< τ_color = 3·it (docs/method.md §3)
  /// Coarse-to-fine levels of the first iteration (1 + blurred copies, σ = 2^k);
  /// later iterations start near the answer and use `refine_levels`.
  int levels = 4;
  int refine_levels = 1;
  /// [choice] The iterations that search layer rotations (DenseRegistrationOptions;
  /// 0: none, 1: the first only, max_iterations: every one): a limb that the first pass
  /// put in the wrong place can still jump to the right one once the others
  /// are fitted and the matches are made per layer, inside the soft masks.
  int search_iterations = 2;
  /// The dense registration; its layer rotation search runs in the first
  /// search_iterations iterations, later ones start from the previous pose.
  DenseRegistrationOptions dense;
  ImageMatchOptions matching;
  LayerSegmentationOptions segmentation;
  SoftMaskOptions soft_masks;
  /// Paper §4.1: "we treat the resulting deformed puppet f_0 = P(Θ_0) as an
  /// image": from this iteration on, the sparse step matches the frame
  /// against the puppet rendered at the current pose (the start, then the
  /// last fit), and each keypoint found on that rendering becomes the
  /// reference point under it (the inverse map); before it, against the
  /// reference drawing. 0: the reference drawing in every iteration. From the
  /// second iteration, once a fit is near, the descriptors of the posed
  /// puppet and the frame agree and the vote's similarity transforms are near
  /// the identity: the wrong matches of the second iteration drop from 14–17 %
  /// to 3–9 % of the weight (tests/fit/capture.cpp). [choice] From the first
  /// too (1): the previous frame's fit is matched, which on an animation's
  /// frames is near the next (in the first iteration too: tests/fit/capture.cpp).
  /// Where the start is the fit of an unrelated pose its errors are matched
  /// too, and a retry or restart from the reference pose matches the drawing
  /// (the reference posed). Measured against 2 (bench_accuracy, README
  /// session 13): on a smooth walk deformable 1.57 → 1.13 px, mixed 0.77 →
  /// 0.53; on independent poses articulated 0.59 → 0.49, low-texture 1.94 →
  /// 1.48, deformable 2.23 → 2.45. The figures of rematch_iterations below
  /// were measured at 2.
  int match_posed_from = 1;
  /// Correspondences whose confidence ω(q, corr q)/max ω is below this are dropped [choice].
  double min_match_confidence = 0.05;
  /// [choice] Sparse correspondences and soft masks are computed again in each
  /// iteration until one moves no vertex more than this, then held: a re-vote
  /// or a segmentation that flips a few matches or border pixels moves the pose
  /// by a few tenths of a pixel forever, and the loop would never meet convergence_px.
  double rematch_until_px = 1.0;
  /// [choice] ... and in at most this many iterations (0: no limit). The
  /// matches against the posed puppet (match_posed_from) change with every
  /// pose, and a vertex or two then moves a pixel or more in each iteration
  /// while the fit stays where it is: matching on to iteration 12 gives about
  /// the same errors as stopping after 6 (mixed 0.96 against 1.01 px) at
  /// 1.2× the median seconds a frame; after 3 or 4, mixed 1.12 and 1.03 px.
  int rematch_iterations = 6;
  /// [choice] robust loss on the correspondence term: Cauchy with this scale
  /// in px (0: plain squares as docs/method.md §3 writes E_corrs). A wrong match then
  /// pulls with a bounded force instead of one that grows with its error; a fit
  /// that this leaves doubtful is retried with plain squares.
  double correspondence_loss_px = 5;
  /// [choice] Below this confidence the fit is tried again (capture_pose); 0: never.
  double retry_below_confidence = 0.75;
  /// [choice] A fit whose confidence is at least retry_below_confidence but
  /// below this is tried again (capture_pose; 0: never): from its start with
  /// plain squares, from the reference pose when it started elsewhere, and
  /// from its start by colour alone (retry_without_correspondences). The
  /// previous frame's fit can hold a limb on the wrong side of another, where
  /// the robust loss does not let the matches pull it back; and the matches
  /// of a character stretched far from its drawing can hold it compact (a
  /// ghost whose skirt's teeth matched the wrong teeth: 8.3 px at confidence
  /// 0.82 from the reference, 2.1 px at 0.92 by colour alone). 0.88 since
  /// E_bare (tau_bare): the ghosts it stretches but whose wrong matches still
  /// hold them off score 0.855–0.87, and the fit without the matches then
  /// wins (bench_accuracy, deformable seed 2 frame 0, with E_bare: 5.35 px at
  /// 0.86 with the restart below 0.86, 1.18 px at 0.95 with it below 0.88).
  double restart_below_confidence = 0.88;
  /// [choice] Retries also fit by colour alone, without the sparse matches
  /// (E_bare, a pull toward the character too, stays: tau_bare)
  /// (retries: from `start` first and from the reference last; restarts:
  /// from `start` last; capture_pose): where the layers have little texture
  /// the matches point anywhere
  /// (bench_accuracy, low-texture: 9.45 → 2.51 px mean), and on a character
  /// stretched far from its drawing the matches of a flat region land where
  /// the vote's similarity transforms would put it unstretched.
  bool retry_without_correspondences = true;
  /// [choice] Iterations of each retry; the retry that wins is then run on
  /// from where it stopped (a doubtful frame costs about one fit more, not three).
  int retry_iterations = 3;
  /// [choice] When the puppet at the start pose overlaps the frame's character
  /// by less than this IoU, the root is first moved so that the centroids
  /// agree (the character may be anywhere in a frame of another size).
  double recentre_below_iou = 0.3;

  // Ablations (the paper's Figure 8) and the one-pass variant.
  // E_bare is not one of the paper's terms: tau_bare = 0 turns it off, and
  // use_correspondences = false leaves it on.
  bool use_correspondences = true;
  bool use_color = true;
  bool use_arap = true;
  bool use_joints = true;
  bool use_soft_masks = true;  ///< false: every layer is registered to the whole character mask
  /// [choice] τ_bare of E_bare (fit/bare_pixels.hpp; 0: off): from the
  /// second iteration on, each character pixel that the last fit leaves
  /// bare pulls the nearest rendered pixel of a bendable layer, the pairs
  /// made again every iteration (ICP). Measured (bench_accuracy, 5 seeds ×
  /// 6 frames, against 0): see README.
  double tau_bare = 0.3;
  BarePixelOptions bare;
  int threads = 1;             ///< for the solver and the matching (results do not depend on it)
};

/// What the progress callback is told after each iteration.
struct CaptureProgress {
  int iteration = 0;     ///< 1-based
  int max_iterations = 0;
  double energy = 0;     ///< E(Θ) at the end of the iteration
  double moved_px = 0;   ///< largest vertex motion of the iteration (of the visible ones: CaptureOptions)
  double seconds = 0;    ///< since the start of the capture
};

/// Called after every iteration; return false to cancel (the result so far is
/// returned, `cancelled` set). A retried fit (CaptureOptions::retry_below_confidence)
/// reports its iterations again from 1.
using CaptureCallback = std::function<bool(const CaptureProgress&)>;

/// The terms of E(Θ) (docs/method.md §3) at the fitted pose, each the mean over its
/// elements summed over layers, E_bare (bare_pixels.hpp) over the pairs of
/// the last iteration (made from the pose before its solve, so not 0 at a
/// fit that now covers the character), and the weighted total. tau_bare is
/// 0 unless set: energy_terms leaves E_bare out of the total, and
/// capture_pose sets the weights it used (0 in a fit's first iteration).
struct EnergyTerms {
  double corrs = 0, color = 0, joint = 0, arap = 0, bare = 0;
  double tau_corrs = 1, tau_color = 1, tau_joint = 1, tau_arap = 1, tau_bare = 0;
  double total() const {
    return tau_corrs * corrs + tau_color * color + tau_joint * joint + tau_arap * arap + tau_bare * bare;
  }
};

struct CaptureResult {
  Pose pose;                  ///< the fitted pose (handle parameters and the global scale)
  LabelImage labels;          ///< W by H: the layer of each character pixel (hard segmentation), −1 background
  std::vector<Mask> soft_masks;  ///< per layer, W by H: A_l of the last iteration
  /// W by H by 2: per character pixel the reference point on its labelled
  /// layer (P⁻¹ through the layer's posed mesh, margin included), NaN where
  /// the layer's mesh does not reach.
  ImageF correspondence;
  Rendering rendering;        ///< the puppet at the fitted pose, frame size
  std::vector<Correspondence> matches;  ///< the sparse correspondences of the last iteration
  EnergyTerms energy;
  /// In [0, 1]: the mean colour confidence c_{L(p)}(p) over the character
  /// times the overlap (IoU) of the fitted puppet with the character. Low
  /// when the fit is doubtful (for instance a frame of another character).
  /// [choice] Both leave out the character pixels that the fitted puppet
  /// leaves bare where a layer shows a part the reference drawing hid behind
  /// a nearer layer (detail::capture::judged_pixels): the puppet cannot tell
  /// what is there, so they speak neither for the fit nor against it.
  double confidence = 0;
  double color_agreement = 0, overlap = 0;  ///< its two factors
  int iterations = 0;
  int attempts = 1;  ///< fits tried (retries of a doubtful fit and restarts included; see retry_below_confidence, restart_below_confidence)
  bool converged = false;
  bool cancelled = false;
  double seconds = 0;
};

namespace detail {
namespace capture {

/// Calls f(distance) for each posed vertex, the distance it moved between
/// two poses: every vertex, or with `visible_in` only those whose pixel (at
/// pose b) shows their own layer.
template <class F>
void for_each_vertex_motion(const Puppet& puppet, const Pose& a, const Pose& b, const LabelImage* visible_in, F&& f) {
  const std::vector<Eigen::MatrixX2d> va = posed_vertices(puppet, a), vb = posed_vertices(puppet, b);
  for (std::size_t l = 0; l < va.size(); ++l)
    for (Eigen::Index i = 0; i < va[l].rows(); ++i) {
      if (visible_in) {
        const int x = static_cast<int>(std::lround(vb[l](i, 0))), y = static_cast<int>(std::lround(vb[l](i, 1)));
        if (x < 0 || y < 0 || x >= visible_in->width || y >= visible_in->height) continue;
        if ((*visible_in)(x, y) != static_cast<int>(l)) continue;
      }
      f((va[l].row(i) - vb[l].row(i)).norm());
    }
}

/// Largest distance a posed vertex (global scale applied) moved between two
/// poses. With `visible_in`, only vertices whose pixel at pose b is labelled
/// with their own layer count (no such vertex: 0).
template <class Deferred = void>
inline double max_vertex_motion(const Puppet& puppet, const Pose& a, const Pose& b,
                                const LabelImage* visible_in = nullptr) {
  double m = 0;
  for_each_vertex_motion(puppet, a, b, visible_in, [&m](double d) { m = std::max(m, d); });
  return m;
}

/// The mean distance the posed vertices moved between two poses, over the
/// vertices max_vertex_motion counts (all, or those visible in `visible_in`);
/// 0 where none counts.
template <class Deferred = void>
inline double mean_vertex_motion(const Puppet& puppet, const Pose& a, const Pose& b,
                                 const LabelImage* visible_in = nullptr) {
  double sum = 0;
  long n = 0;
  for_each_vertex_motion(puppet, a, b, visible_in, [&](double d) {
    sum += d;
    ++n;
  });
  return n ? sum / static_cast<double>(n) : 0.0;
}

/// The character pixels a fit can be judged on (CaptureResult::confidence):
/// 255 at every character pixel of the target except those the fitted
/// puppet leaves bare (rendered alpha < 128) where the posed mesh of a layer
/// puts one of its reference points that the reference drawing shows covered
/// by a nearer layer: a part hidden in the drawing, transparent in the
/// layer's PNG, that the frame may show.
/// @param posed      per layer the posed mesh vertices (posed_vertices)
/// @param fitted     the puppet rendered at that pose, target size
/// @param reference  composite_reference(puppet)
/// @param mask       W×H character mask of the target
template <class Deferred = void>
inline Mask judged_pixels(const Puppet& puppet, const std::vector<Eigen::MatrixX2d>& posed, const Rendering& fitted,
                          const Rendering& reference, const Mask& mask) {
  const int W = mask.width, H = mask.height;
  Mask out(W, H, 1, 0);
  for (std::size_t i = 0; i < mask.data.size(); ++i) out.data[i] = mask.data[i] >= 128 ? 255 : 0;
  for (int l = 0; l < puppet.layer_count() && l < static_cast<int>(posed.size()); ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    detail::segment::for_each_covered_pixel(layer, posed[static_cast<std::size_t>(l)], W, H,
                                            [&](int x, int y, double rx, double ry) {
      if (!out(x, y) || fitted.alpha(x, y) >= 128) return;
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!reference.layer.contains(ix, iy) || opaque(layer.alpha, ix, iy)) return;
      const int front = reference.layer(ix, iy);
      if (front >= 0 && front != l && puppet.layers[static_cast<std::size_t>(front)].depth < layer.depth) out(x, y) = 0;
    });
  }
  return out;
}

/// IoU of two masks (>= 128). With `judged` (judged_pixels), the pixels of b
/// that a leaves bare count only where judged is non-zero.
template <class Deferred = void>
inline double mask_iou(const Mask& a, const Mask& b, const Mask* judged = nullptr) {
  long inter = 0, uni = 0;
  for (std::size_t i = 0; i < a.data.size() && i < b.data.size(); ++i) {
    const bool x = a.data[i] >= 128, y = b.data[i] >= 128;
    if (y && !x && judged && !judged->data[i]) continue;
    inter += x && y;
    uni += x || y;
  }
  return uni > 0 ? double(inter) / double(uni) : 0.0;
}

/// The reference point under a sub-pixel position of a rendering: its inverse
/// map interpolated bilinearly where the four pixels around `pos` show the
/// same layer, else the nearest pixel's (NaN where no layer is). On
/// composite_reference the map is the identity, and this returns `pos`.
template <class Deferred = void>
inline Vec2d reference_point_at(const Rendering& source, const Vec2d& pos, int* layer) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const int x = static_cast<int>(std::lround(pos.x())), y = static_cast<int>(std::lround(pos.y()));
  *layer = source.layer.contains(x, y) ? source.layer(x, y) : -1;
  if (*layer < 0) return Vec2d(nan, nan);
  const int x0 = static_cast<int>(std::floor(pos.x())), y0 = static_cast<int>(std::floor(pos.y()));
  bool same = true;
  for (int dy = 0; dy <= 1 && same; ++dy)
    for (int dx = 0; dx <= 1 && same; ++dx)
      same = source.layer.contains(x0 + dx, y0 + dy) && source.layer(x0 + dx, y0 + dy) == *layer;
  if (!same) return Vec2d(source.reference(x, y, 0), source.reference(x, y, 1));
  // All four pixels around pos show the layer: the inverse map, bilinearly.
  double q[2];
  sample_bilinear<double>(source.reference, pos.x(), pos.y(), q);
  return Vec2d(q[0], q[1]);
}

/// Sparse matches → correspondences of the energy: each keypoint of the
/// source image (the puppet rendered at some pose) becomes the reference
/// point under it on the layer it shows (the rendering's inverse map), with
/// the weight ω of its match.
template <class Deferred = void>
inline std::vector<Correspondence> to_correspondences(const ImageMatch& m, const Rendering& source,
                                                      double min_confidence) {
  std::vector<Correspondence> out;
  for (std::size_t q = 0; q < m.ref.size(); ++q) {
    const int p = m.result.corr[q];
    if (p < 0 || m.result.confidence[q] < min_confidence) continue;
    int layer = -1;
    const Vec2d r = reference_point_at(source, m.ref[q].pos, &layer);
    if (layer < 0 || !r.allFinite()) continue;
    out.push_back({layer, r, m.tgt[static_cast<std::size_t>(p)].pos, m.result.confidence[q]});
  }
  return out;
}

}  // namespace capture
}  // namespace detail

/// The energy terms of docs/method.md §3 at a pose.
/// @param layer_targets  per layer the target of its colour term (null or empty: `target`)
/// @param bare_pairs     E_bare's pairs (bare_pixel_pairs; empty: E_bare = 0)
template <class Deferred = void>
inline EnergyTerms energy_terms(const Puppet& puppet, const Pose& pose, const ColorTarget& target,
                                const std::vector<Correspondence>& corrs,
                                const std::vector<const ColorTarget*>& layer_targets = {},
                                const std::vector<Correspondence>& bare_pairs = {}) {
  EnergyTerms e;
  const Rendering r = render(puppet, pose, RenderOptions{target.width(), target.height()});
  e.corrs = correspondence_energy(puppet, pose, corrs);
  e.bare = correspondence_energy(puppet, pose, bare_pairs);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[l];
    const MeshLocator loc(layer.mesh);
    const ColorTarget& t =
        (static_cast<int>(layer_targets.size()) > l && layer_targets[l]) ? *layer_targets[l] : target;
    e.color += color_energy(puppet, pose, l, visible_reference_pixels(puppet, pose, l, r, loc), t, 0);
    if (layer.parent >= 0) e.joint += joint_energy(puppet, pose, l);
    if (layer.handle_count() > 1) {
      Eigen::Matrix<double, Eigen::Dynamic, 2> V;
      skin_vertices<double>(layer, pose.layers[l].data(), V);
      e.arap += arap_energy(layer, V);
    }
  }
  return e;
}

/// Per target pixel labelled l, its reference point on layer l (P⁻¹ through
/// the posed mesh of l, which covers the layer's transparent margin too).
/// @return W by H by 2, NaN where the labelled layer's mesh does not reach
template <class Deferred = void>
inline ImageF labelled_correspondence(const Puppet& puppet, const Pose& pose, const LabelImage& labels) {
  const int W = labels.width, H = labels.height;
  ImageF out(W, H, 2, std::numeric_limits<float>::quiet_NaN());
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
  for (int l = 0; l < puppet.layer_count(); ++l)
    detail::segment::for_each_covered_pixel(puppet.layers[l], posed[l], W, H, [&](int x, int y, double rx, double ry) {
      if (labels(x, y) != l) return;
      out(x, y, 0) = static_cast<float>(rx);
      out(x, y, 1) = static_cast<float>(ry);
    });
  return out;
}

namespace detail {
namespace capture {
template <class Deferred = void>
inline CaptureResult capture_once(const Puppet& puppet, const Pose& start, const TargetFrame& frame,
                                  const CaptureOptions& options, const CaptureCallback& progress,
                                  int first_iteration = 1, const std::vector<Correspondence>* first_matches = nullptr);
}  // namespace capture
}  // namespace detail

/// Fits the puppet, from `start`, to one frame (docs/method.md §7).
/// [choice] A fit whose confidence is below options.retry_below_confidence is
/// tried again, each for retry_iterations, until one is confident: from
/// `start` by colour alone (retry_without_correspondences) and with plain
/// squares on the correspondences; then, if it did not start there, from the
/// reference pose as the first fit, with plain squares and by colour alone; a retry
/// more confident than the first fit is run on to max_iterations, and the most
/// confident fit is returned. A fit that is confident but less than
/// options.restart_below_confidence is tried again the same way, from `start`
/// with plain squares, then from the reference pose (if it started
/// elsewhere), then from `start` by colour alone, until one reaches
/// restart_below_confidence. ("By colour alone": without the sparse
/// matches; E_bare stays, CaptureOptions::tau_bare.)
/// @param puppet    a built puppet
/// @param start     the starting pose Θ_0 (the reference, or the fit of the frame this one follows)
/// @param frame     the target: RGB and the character mask (any size)
/// @param progress  optional; called after each iteration, returns false to cancel
/// @param first_matches  optional: the sparse correspondences of the first
///                  iteration of the first fit, instead of matching (for
///                  instance the cycle-consistent matches of a job,
///                  cycle_matches.hpp); retries and restarts match afresh
template <class Deferred = void>
inline CaptureResult capture_pose(const Puppet& puppet, const Pose& start, const TargetFrame& frame,
                                  const CaptureOptions& options = {}, const CaptureCallback& progress = {},
                                  const std::vector<Correspondence>* first_matches = nullptr) {
  const auto t0 = std::chrono::steady_clock::now();
  CaptureResult best = detail::capture::capture_once(puppet, start, frame, options, progress, 1, first_matches);
  const Pose reference = Pose::reference(puppet);
  bool at_reference = true;
  for (std::size_t l = 0; l < start.layers.size(); ++l)
    at_reference = at_reference && start.layers[l].isZero() && start.scale == 1.0;
  const bool doubtful = best.confidence < options.retry_below_confidence;
  const bool restart = !doubtful && best.confidence < options.restart_below_confidence;
  if (best.cancelled || !(doubtful || restart)) return best;
  std::vector<std::pair<Pose, CaptureOptions>> tries;
  CaptureOptions plain = options;
  plain.correspondence_loss_px = 0;
  CaptureOptions colour_alone = options;
  colour_alone.use_correspondences = false;
  const bool colour_retry = options.retry_without_correspondences && options.use_correspondences;
  if (restart) {
    if (options.correspondence_loss_px > 0) tries.emplace_back(start, plain);
    if (!at_reference) tries.emplace_back(reference, options);
    if (colour_retry) tries.emplace_back(start, colour_alone);
  } else {
    if (colour_retry) tries.emplace_back(start, colour_alone);
    if (options.correspondence_loss_px > 0) tries.emplace_back(start, plain);
    if (!at_reference) {
      tries.emplace_back(reference, options), tries.emplace_back(reference, plain);
      if (colour_retry) tries.emplace_back(reference, colour_alone);
    }
  }
  const double enough = restart ? options.restart_below_confidence : options.retry_below_confidence;
  int attempts = 1;
  const CaptureOptions* winner = nullptr;  // options of the best retry, if one beats the first fit
  for (const auto& [s, o] : tries) {
    CaptureOptions short_run = o;
    short_run.max_iterations = std::max(1, std::min(o.max_iterations, options.retry_iterations));
    CaptureResult r = detail::capture::capture_once(puppet, s, frame, short_run, progress);
    ++attempts;
    if (r.cancelled) return r;
    if (r.confidence > best.confidence) best = std::move(r), winner = &o;
    if (!(best.confidence < enough)) break;
  }
  if (winner && !best.converged && best.iterations < options.max_iterations) {
    // Run the winning retry on from its pose and iteration (matches and soft masks made afresh).
    CaptureResult r = detail::capture::capture_once(puppet, best.pose, frame, *winner, progress, best.iterations + 1);
    ++attempts;
    if (r.cancelled) return r;
    if (r.confidence >= best.confidence) best = std::move(r);
  }
  best.attempts = attempts;
  best.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return best;
}

namespace detail {
namespace capture {
template <class Deferred>
inline CaptureResult capture_once(const Puppet& puppet, const Pose& start, const TargetFrame& frame,
                                  const CaptureOptions& options, const CaptureCallback& progress,
                                  int first_iteration, const std::vector<Correspondence>* first_matches) {
  using namespace detail::capture;
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };
  check_target_frame(frame, "");
  if (!start.fits(puppet)) throw Error("", "the start pose does not fit the puppet");
  const int W = frame.width(), H = frame.height(), L = puppet.layer_count();
  const RenderOptions at_frame{W, H};

  CaptureResult out;
  Pose pose = start;
  // The character may be anywhere in the frame: recentre a start that misses it.
  {
    const Rendering r0 = render(puppet, pose, at_frame);
    if (mask_iou(r0.alpha, frame.mask) < options.recentre_below_iou && character_pixel_count(r0.alpha) > 0) {
      const Vec2d d = mask_centroid(frame.mask) - mask_centroid(r0.alpha);
      // Moving the root moves everything attached to it: every layer follows by the same offset.
      for (int l = 0; l < L; ++l)
        for (int i = 0; i < puppet.layers[l].handle_count(); ++i) {
          pose.layers[l][3 * i + 1] += d.x() / pose.scale;
          pose.layers[l][3 * i + 2] += d.y() / pose.scale;
        }
    }
  }

  const Rendering reference = composite_reference(puppet);
  const ColorTarget whole = make_color_target(frame.rgb, frame.mask, std::max(options.levels, options.refine_levels));
  std::vector<ColorTarget> per_layer;
  std::vector<const ColorTarget*> layer_targets;
  std::vector<Mask> soft;
  std::vector<Correspondence> corrs;
  LayerSegmentation seg;
  DenseRegistrationOptions dense = options.dense;
  dense.solver.num_threads = options.threads;
  dense.tau_corrs = options.use_correspondences ? options.dense.tau_corrs : 0.0;
  dense.tau_joint = options.use_joints ? options.dense.tau_joint : 0.0;
  dense.tau_arap = options.use_arap ? options.dense.tau_arap : 0.0;
  dense.correspondence_loss_px = options.correspondence_loss_px;
  ImageMatchOptions matching = options.matching;
  matching.match.threads = options.threads;

  const long frame_pixels = character_pixel_count(frame.mask);
  bool rematch = true;
  for (int it = std::max(1, first_iteration); it <= std::max(1, options.max_iterations); ++it) {
    // The puppet at the pose this iteration starts from, rendered once for
    // the sparse step and E_bare's pairs (whichever asks first).
    Rendering at_start;
    bool rendered_at_start = false;
    auto start_rendering = [&]() -> const Rendering& {
      if (!rendered_at_start) at_start = render(puppet, pose, at_frame), rendered_at_start = true;
      return at_start;
    };
    // §2.1 sparse correspondence; per layer inside the soft masks from the second iteration.
    if (options.use_correspondences && it == 1 && first_matches) {
      corrs = *first_matches;
    } else if (options.use_correspondences && rematch) {
      // [choice] The first iteration has no soft masks yet: every layer is
      // matched within the whole character, still voting per layer.
      const std::vector<Mask> whole_masks(static_cast<std::size_t>(L), frame.mask);
      // Paper §4.1: the puppet deformed by the current parameters is the image matched.
      // A fit that left the frame, or shrank to a speck, falls back on the drawing.
      const bool try_posed = options.match_posed_from > 0 && it >= options.match_posed_from;
      const bool match_posed = try_posed && 10 * character_pixel_count(start_rendering().alpha) >= frame_pixels;
      const Rendering& source = match_posed ? start_rendering() : reference;
      const ImageMatch m = match_images(source.color, source.alpha, frame.rgb, frame.mask, matching, &source.layer,
                                        soft.empty() ? &whole_masks : &soft);
      corrs = to_correspondences(m, source, options.min_match_confidence);
    }
    // §2.2 dense registration.
    dense.tau_color = options.use_color ? options.tau_color_per_iteration * it : 0.0;
    if (it > 1) {
      // [choice] The scale from the ratio of areas is a start for the first
      // iteration; later ones keep the solved scale (reset each time it
      // moved every vertex by up to a pixel and the loop never settled).
      dense.scale_from_areas = false;
      dense.coarsest_level = std::max(0, options.refine_levels - 1);
      dense.search_keeps_start = true;
    }
    if (it > options.search_iterations) dense.rotation_range = dense.root_rotation_range = 0;
    // E_bare's pairs, from the last fit (bare_pixels.hpp).
    dense.tau_bare = it > 1 ? options.tau_bare : 0.0;
    dense.bare_pairs.clear();
    if (dense.tau_bare > 0 && bare_pixels_can_pull(puppet, options.bare)) {  // no render for a puppet of rigid layers
      const Rendering& fitted = start_rendering();
      const Mask judged = judged_pixels(puppet, posed_vertices(puppet, pose), fitted, reference, frame.mask);
      dense.bare_pairs = bare_pixel_pairs(puppet, fitted, frame.mask, options.bare, &judged);
    }
    const Pose before = pose;
    pose = register_dense(puppet, pose, whole, corrs, dense, layer_targets);
    // §2.3 hard segmentation, §2.4 soft masks.
    seg = segment_layers(puppet, pose, frame.rgb, frame.mask, options.segmentation);
    if (rematch || soft.empty()) {
      const SoftMasks sm = soft_masks(puppet, pose, frame.rgb, frame.mask, seg, options.soft_masks);
      soft = sm.masks;
    }
    if (options.use_soft_masks && (rematch || per_layer.empty())) {
      per_layer.clear();
      per_layer.reserve(static_cast<std::size_t>(L));
      for (int l = 0; l < L; ++l)
        per_layer.push_back(make_color_target(frame.rgb, soft[static_cast<std::size_t>(l)], options.refine_levels));
      layer_targets.clear();
      for (const ColorTarget& t : per_layer) layer_targets.push_back(&t);
    }
    out.iterations = it;
    // The largest and the mean vertex motion, in one walk.
    double moved = 0, moved_sum = 0;
    long moved_count = 0;
    for_each_vertex_motion(puppet, before, pose, options.converge_on_visible_vertices ? &seg.labels : nullptr,
                           [&](double d) {
                             moved = std::max(moved, d);
                             moved_sum += d;
                             ++moved_count;
                           });
    const double moved_mean = moved_count ? moved_sum / static_cast<double>(moved_count) : 0.0;
    CaptureProgress pr;
    pr.iteration = it;
    pr.max_iterations = std::max(1, options.max_iterations);
    pr.moved_px = moved;
    pr.seconds = elapsed();
    if (progress) {
      EnergyTerms e = energy_terms(puppet, pose, whole, corrs, layer_targets, dense.bare_pairs);
      e.tau_color = dense.tau_color, e.tau_corrs = dense.tau_corrs, e.tau_joint = dense.tau_joint,
      e.tau_arap = dense.tau_arap, e.tau_bare = dense.tau_bare;
      pr.energy = e.total();
      if (!progress(pr)) {
        out.cancelled = true;
        break;
      }
    }
    const bool held = !rematch;
    if (moved < options.rematch_until_px || (options.rematch_iterations > 0 && it >= options.rematch_iterations))
      rematch = false;
    const bool settled_on_average = held && options.settled_mean_px > 0 && moved_mean < options.settled_mean_px;
    if (moved < options.convergence_px || (held && moved < options.settled_px) || settled_on_average) {
      out.converged = true;
      break;
    }
  }

  out.pose = pose;
  out.rendering = render(puppet, pose, at_frame);
  out.labels = seg.labels;
  out.soft_masks = soft;
  out.matches = corrs;
  out.correspondence = labelled_correspondence(puppet, pose, seg.labels);
  out.energy = energy_terms(puppet, pose, whole, corrs, layer_targets, dense.bare_pairs);
  out.energy.tau_color = dense.tau_color, out.energy.tau_corrs = dense.tau_corrs;
  out.energy.tau_joint = dense.tau_joint, out.energy.tau_arap = dense.tau_arap;
  out.energy.tau_bare = dense.tau_bare;
  // Confidence: colour agreement of the labelled layers × overlap, over the
  // pixels the puppet can be judged on.
  const Mask judged = judged_pixels(puppet, posed_vertices(puppet, pose), out.rendering, reference, frame.mask);
  double agree = 0;
  long n = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (!judged(x, y)) continue;  // background, or not to be judged
      const int l = seg.labels(x, y);
      agree += l >= 0 ? seg.confidence[static_cast<std::size_t>(l)](x, y) : 0.0;
      ++n;
    }
  out.color_agreement = n > 0 ? agree / double(n) : 0.0;
  out.overlap = mask_iou(out.rendering.alpha, frame.mask, &judged);
  out.confidence = std::clamp(out.color_agreement * out.overlap, 0.0, 1.0);
  out.seconds = elapsed();
  return out;
}
}  // namespace capture
}  // namespace detail

}  // namespace lpuppet
