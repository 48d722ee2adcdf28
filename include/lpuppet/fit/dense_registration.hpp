#pragma once
/// @file dense_registration.hpp
/// Dense registration (paper §4.2, docs/method.md §3): minimise
///   E(Θ) = τ_corrs E_corrs + τ_color E_color + τ_joint E_joint + τ_arap E_arap
/// (+ τ_bare E_bare, fit/bare_pixels.hpp, where capture_pose gives its pairs)
/// layer by layer in tree order, each parent held fixed for its children's
/// joints, the global scale solved with the root and held for the children,
/// coarse to fine over blurred copies of the target so that the basin is wide.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <vector>

#include "../energy/arap.hpp"
#include "../energy/color.hpp"
#include "../energy/correspondence.hpp"
#include "../energy/joint.hpp"
#include "../model/lbs.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "../solve/levenberg_marquardt.hpp"

namespace lpuppet {

/// Turns a layer's skinned shape by φ about the point c (unscaled coordinates):
/// θ_i += φ, t_i = R(φ)(h_i + t_i − c) + c − h_i.
template <class Deferred = void>
inline void turn_layer(const Layer& layer, double phi, const Vec2d& c, double* params) {
  for (int i = 0; i < layer.handle_count(); ++i) {
    const Vec2d h = layer.handles[i];
    const Vec2d t = rotate<double>(phi, h + Vec2d(params[3 * i + 1], params[3 * i + 2]) - c) + c - h;
    params[3 * i] += phi;
    params[3 * i + 1] = t.x();
    params[3 * i + 2] = t.y();
  }
}

/// The pivot of a layer's rotation search: its first joint where the layer
/// puts it now, or (the root, or no joint) the posed centroid of its opaque pixels.
template <class Deferred = void>
inline Vec2d layer_pivot(const Layer& layer, const MeshLocator& locator, const double* params) {
  if (!layer.joints.empty()) return skin_point<double>(layer, params, locator.locate(layer.joints[0].at));
  return skin_point<double>(layer, params, locator.locate(mask_centroid(layer.alpha, Vec2d::Zero(), 2)));
}

/// The local rotation of a skinned layer at a reference point: the rotation
/// part of the deformation gradient of the face holding it (θ for one handle).
template <class Deferred = void>
inline double layer_rotation_at(const Layer& layer, const double* params, const MeshPoint& mp) {
  if (layer.handle_count() == 1 || mp.face < 0) return params[0];
  Vec2d rest[3], posed[3];
  for (int k = 0; k < 3; ++k) {
    const int v = layer.mesh.F(mp.face, k);
    rest[k] = layer.mesh.vertex(v);
    posed[k] = blend<double>(params, layer.handles, layer.weights.row(v).transpose(), rest[k]);
  }
  Eigen::Matrix2d A, B;
  A << rest[1] - rest[0], rest[2] - rest[0];
  B << posed[1] - posed[0], posed[2] - posed[0];
  if (std::abs(A.determinant()) < 1e-12) return params[0];
  const Eigen::Matrix2d F = B * A.inverse();
  return std::atan2(F(1, 0) - F(0, 1), F(0, 0) + F(1, 1));
}

/// [choice] Carries a child layer along with its parent's motion: turns it by
/// the change of the parent's local rotation at their joint and moves it so
/// that its joint lands where the parent now puts the joint. Without it a
/// limb whose parent turned by 90° starts far from its joint.
template <class Deferred = void>
inline void carry_child(const Layer& parent, const MeshLocator& parent_locator, const double* parent_before,
                        const double* parent_after, const Layer& child, const MeshLocator& child_locator,
                        double* child_params) {
  if (child.joints.empty()) return;
  const Vec2d j = child.joints[0].at;
  const MeshPoint pm = parent_locator.locate(j);
  const double phi = layer_rotation_at(parent, parent_after, pm) - layer_rotation_at(parent, parent_before, pm);
  const Vec2d target = skin_point<double>(parent, parent_after, pm);
  const MeshPoint cm = child_locator.locate(j);
  const Vec2d now = skin_point<double>(child, child_params, cm);
  turn_layer(child, phi, now, child_params);
  for (int i = 0; i < child.handle_count(); ++i) {
    child_params[3 * i + 1] += target.x() - now.x();
    child_params[3 * i + 2] += target.y() - now.y();
  }
}

/// [choice] The global scale that the sparse matches tell: the mode of
/// ‖p_i − p_j‖ / ‖q_i − q_j‖ over pairs of matches (q → p) of one layer whose
/// reference points lie at least min_distance px apart. A layer moves nearly
/// rigidly, so such a distance changes by the scale alone; wrong matches
/// scatter the ratio, and the mode (the densest window of ±window in log)
/// stands when at least min_support pairs and a tenth of all agree.
/// @param corrs         sparse matches (weight ≤ 0: ignored)
/// @param min_distance  px between the two reference points of a pair
/// @param window        half width of the mode's window, in log of the ratio
/// @param min_support   pairs the mode needs (and a tenth of all pairs)
/// @param max_per_layer at most this many matches of a layer (every n-th)
/// @return the scale, or 0 when the matches tell none
template <class Deferred = void>
inline double scale_from_matches(const std::vector<Correspondence>& corrs, double min_distance = 20.0,
                                 double window = 0.03, int min_support = 30, int max_per_layer = 60) {
  std::vector<std::vector<const Correspondence*>> by_layer;
  for (const Correspondence& c : corrs) {
    if (c.weight <= 0 || c.layer < 0) continue;
    if (static_cast<int>(by_layer.size()) <= c.layer) by_layer.resize(static_cast<std::size_t>(c.layer) + 1);
    by_layer[static_cast<std::size_t>(c.layer)].push_back(&c);
  }
  std::vector<double> log_ratio;
  for (const auto& all : by_layer) {
    const std::size_t step = std::max<std::size_t>(1, (all.size() + max_per_layer - 1) / std::max(1, max_per_layer));
    for (std::size_t i = 0; i < all.size(); i += step)
      for (std::size_t j = i + step; j < all.size(); j += step) {
        const double dq = (all[i]->reference - all[j]->reference).norm(), dp = (all[i]->target - all[j]->target).norm();
        if (dq >= min_distance && dp > 0) log_ratio.push_back(std::log(dp / dq));
      }
  }
  if (static_cast<int>(log_ratio.size()) < min_support) return 0;
  std::sort(log_ratio.begin(), log_ratio.end());
  std::size_t best_lo = 0, best_n = 0;
  for (std::size_t lo = 0, hi = 0; lo < log_ratio.size(); ++lo) {
    while (hi < log_ratio.size() && log_ratio[hi] <= log_ratio[lo] + 2 * window) ++hi;
    if (hi - lo > best_n) best_n = hi - lo, best_lo = lo;
  }
  if (static_cast<int>(best_n) < min_support || 10 * best_n < log_ratio.size()) return 0;
  return std::exp(log_ratio[best_lo + best_n / 2]);  // the median of the densest window
}

/// τ_corrs E_corrs of one layer under a Cauchy loss of scale delta px (the rotation search's score).
template <class Deferred = void>
inline double correspondence_cost(const Puppet& puppet, int l, const MeshLocator& locator, const double* params,
                                  double scale, const std::vector<Correspondence>& corrs, double tau, double delta) {
  double sum = 0;
  int n = 0;
  const double d2 = delta * delta;
  for (const Correspondence& c : corrs) {
    if (c.layer != l || c.weight <= 0) continue;
    const Vec2d p = apply_scale<double>(scale, puppet.centroid,
                                        skin_point<double>(puppet.layers[l], params, locator.locate(c.reference)));
    sum += c.weight * d2 * std::log1p((p - c.target).squaredNorm() / d2);
    ++n;
  }
  return n > 0 ? tau * sum / static_cast<double>(corrs.size()) : 0.0;  // the mean over all correspondences
}

/// Per target pixel, the layer that the puppet at `pose`, without the layers
/// in `without`, shows there in the target's colour (mean squared difference
/// per channel at most `tolerance`, colours in [0, 1]); −1 where no layer
/// covers the pixel or the one that does shows another colour.
template <class Deferred = void>
inline LabelImage explaining_layers(const Puppet& puppet, const Pose& pose, const std::vector<int>& without,
                                    const ColorTarget& target, double tolerance = 0.01) {
  const int W = target.width(), H = target.height();
  std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
  for (int m : without) posed[static_cast<std::size_t>(m)].setConstant(-1e7);  // off every frame
  const Rendering r = render_vertices(puppet, posed, RenderOptions{W, H});
  LabelImage out(W, H, 1, -1);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (r.layer(x, y) < 0) continue;
      double d = 0;
      for (int c = 0; c < 3; ++c) {
        const double e = double(r.color(x, y, c)) - double(target.rgb[0](x, y, c));
        d += e * e;
      }
      if (d / 3.0 <= tolerance) out(x, y) = r.layer(x, y);
    }
  return out;
}

/// Character pixels of the target that the puppet at `pose`, without the
/// layers in `without`, does not show in their colour (explaining_layers).
template <class Deferred = void>
inline Mask unexplained_pixels(const Puppet& puppet, const Pose& pose, const std::vector<int>& without,
                               const ColorTarget& target, double tolerance = 0.01) {
  const LabelImage shown = explaining_layers(puppet, pose, without, target, tolerance);
  Mask out(target.width(), target.height(), 1, 0);
  for (std::size_t i = 0; i < out.data.size(); ++i)
    if (target.mask[0].data[i] >= 0.5f && shown.data[i] < 0) out.data[i] = 255;
  return out;
}

/// τ times the mean, over a layer's colour points, of (1 − E_pixel) for the
/// points that land on an unexplained pixel (unexplained_pixels): how much of
/// what nobody else shows this placement of the layer shows.
template <class Deferred = void>
inline double coverage_reward(const Puppet& puppet, const LayerColorPoints& cp, const double* params, double scale,
                              const ColorTarget& target, int level, const Mask& unexplained, double tau) {
  if (cp.points.empty()) return 0.0;
  const Layer& layer = puppet.layers[static_cast<std::size_t>(cp.layer)];
  double sum = 0;
  for (std::size_t k = 0; k < cp.points.size(); ++k) {
    const Eigen::Vector3d v = skinned_pose<double>(cp.points[k], layer.handles, params);
    const Vec2d q = apply_scale<double>(scale, puppet.centroid, Vec2d(v[0], v[1]));
    const int x = static_cast<int>(std::lround(q.x())), y = static_cast<int>(std::lround(q.y()));
    if (x < 0 || y < 0 || x >= unexplained.width || y >= unexplained.height || unexplained(x, y) < 128) continue;
    sum += 1.0 - color_pixel_energy(target, level, cp.colours[k], q);
  }
  return tau * sum / static_cast<double>(cp.points.size());
}

struct DenseRegistrationOptions {
  double tau_color = 3.0;   ///< τ_color (docs/method.md §3: 3·it in iteration it)
  double tau_corrs = 1.0;   ///< τ_corrs
  double tau_joint = 1.0;   ///< τ_joint
  double tau_arap = 1.0;    ///< τ_arap
  /// [choice] Cauchy loss on each correspondence with this scale in px (0: the
  /// plain squares of docs/method.md §3); a wrong match then pulls with bounded force.
  double correspondence_loss_px = 0;
  /// Coarse-to-fine: the levels of the ColorTarget used, coarsest first
  /// (all its levels by default, down to 0, the frame itself).
  int coarsest_level = -1;
  /// Solve the global scale (docs/method.md §2). Colour alone cannot tell the root's
  /// scale (a shrunken root hides its occluded and boundary pixels), so [choice]:
  /// the scale starts from the ratio of the character's areas in the target and
  /// in the current render (or the sparse matches': match_scale_tolerance), is
  /// held while the layers are solved one by one, and is solved in the final
  /// joint refinement of all layers.
  bool solve_scale = true;
  /// Start the scale from the ratio of the character's areas (see solve_scale);
  /// false: from `start` (capture_pose does so after its first iteration).
  bool scale_from_areas = true;
  /// [choice] Where the sparse matches tell a scale (scale_from_matches) that
  /// differs from the ratio of areas by more than this (in log; 0: never),
  /// start from the matches': a limb hidden in one frame and shown in the
  /// next changes the area by its own, and the layers were then searched and
  /// solved at a scale 10% off (the demo's frame 1 lost an arm so).
  double match_scale_tolerance = 0.05;
  /// Before the coarsest level, try turning the layer about its joint (the
  /// root: about its centroid) by ±k·rotation_step up to ±rotation_range and
  /// start from the best, or from the best of search_candidates once each is
  /// solved [choice: two limbs of one colour make the colour energy bimodal,
  /// and its coarse levels alone do not always pick the right mode].
  /// The search scores the colour term plus the layer's correspondences under
  /// a Cauchy loss (scale search_loss_px). It runs for a layer hidden at the
  /// start too. Ranges: the whole circle for a child layer (limbs turn
  /// up to ±90° from any start), ±30° for the root.
  double rotation_range = 3.1415926535897931;
  double root_rotation_range = 0.52359877559829882;
  /// The layers searched, by layer index (empty: every layer; a layer past
  /// the end of a shorter vector is not searched).
  std::vector<bool> searched_layers;
  double rotation_step = 0.17453292519943295;  ///< 10°
  double search_loss_px = 5.0;
  /// [choice] The search also rewards a placement for showing what the
  /// layers placed so far leave unexplained (coverage_reward, this weight
  /// times τ_color; 0: off). Colour alone lets a limb hide behind a body
  /// part of its own colour, where its pixels match as well as anywhere.
  double search_coverage_weight = 0.5;
  /// [choice] Also try a bendable leaf layer unbent (its reference shape,
  /// rigid, about its joint): a limb bent in the previous frame and straight
  /// in this one matches no rotation of its previous shape.
  bool search_unbent = true;
  /// [choice] In the search, a match of the searched layer (or one below it)
  /// whose target pixel a layer placed earlier in this pass already shows in
  /// its colour does not vote: two limbs alike match each other's pixels, and
  /// such matches led a limb onto its twin (bench_accuracy, mixed).
  bool search_skip_explained_matches = true;
  /// [choice] Below a non-root layer, each child (with its descendants) is
  /// turned about its joint to its best angle for every candidate angle of
  /// the layer (36 × 36 placements of an upper arm and its forearm): a bent
  /// elbow matches no angle of the upper arm with the forearm held at the
  /// start's bend. false: the children are carried rigidly.
  bool search_nested = true;
  /// [choice] At most about this many colour points a layer in the search
  /// (every n-th; 0: all): it scores the blurred coarsest level.
  int search_point_count = 400;
  /// [choice] The search keeps up to this many placements (1: its best
  /// only): those of distinct angles (search_candidate_separation apart)
  /// whose score is within search_candidate_margin · |best| of the best.
  /// Each is solved coarse to fine, and the one that scores best on the
  /// finest level (the same score: colour − coverage + matches) is kept. The
  /// coarse score is on a knife edge between two modes (8-bit rounding of
  /// the same frame flipped it); the solved, sharp score tells them apart.
  int search_candidates = 3;
  /// [choice] The start placement is solved and scored with the candidates
  /// (capture_pose sets it after its first iteration, whose start is a fit
  /// already): a search then never leaves a fit for a placement that scores
  /// worse once solved.
  bool search_keeps_start = false;
  double search_candidate_margin = 0.25;
  double search_candidate_separation = 0.52359877559829882;  ///< 30°
  /// Carry each child along with its parent once the parent is solved (carry_child).
  bool carry_children = true;
  /// [choice] On a blurred level k the colour term uses 1 in 4^k of the layer's
  /// pixels (never fewer than min_level_points); the finest level uses all.
  bool subsample_levels = true;
  /// [choice] Before a child layer is solved, its correspondences must agree
  /// with its joint: a match q → p is dropped when | ‖p − J‖ − s‖q − j‖ | exceeds
  /// joint_consistency_px + joint_consistency_fraction · s‖q − j‖ (J: where the
  /// placed parent puts the joint j). 0: keep every match.
  double joint_consistency_px = 8.0;
  double joint_consistency_fraction = 0.1;
  /// [choice] E_bare (fit/bare_pixels.hpp): the pairs that pull the puppet
  /// over the character pixels it leaves bare, weighted by tau_bare (0:
  /// off), plain squares, in every solve. capture_pose sets both in each
  /// iteration (from CaptureOptions::tau_bare and the last fit; what is
  /// set here is overwritten). The rotation search neither scores them nor
  /// uses them to choose among its solved candidates.
  std::vector<Correspondence> bare_pairs;
  double tau_bare = 0;
  int min_level_points = 1000;
  /// After the layer-by-layer pass, refine all layers and the scale together
  /// on the finest level (the same energy, every block free).
  bool joint_refinement = true;
  /// [choice] Each solve stops when the cost changes by less than 1e-5 of
  /// itself (or the step by 1e-5 of the parameters): the loop of docs/method.md §7
  /// solves again with new matches, masks and τ_color, so the last digits of
  /// one solve are not worth their iterations. Against 1e-7 (bench_accuracy,
  /// 5 seeds × 6 frames a kind): 10–35 % less time a frame, the same errors
  /// but where a frame's retries took another path.
  SolverOptions solver = [] {
    SolverOptions o;
    o.max_iterations = 30;
    o.function_tolerance = 1e-5;
    o.parameter_tolerance = 1e-5;
    return o;
  }();
};

struct DenseRegistrationReport {
  std::vector<SolverSummary> layers;  ///< the last level's summary of each layer, by layer index
  SolverSummary joint;                ///< the joint refinement of all layers
  int solves = 0;
  double seconds = 0;
};

/// Registers the puppet to a target frame, starting from `start`.
/// @param target         the frame and the character mask, with blurred levels
/// @param layer_targets  optional, per layer: a target with that layer's soft mask
///                       (docs/method.md §6.6; null entries or an empty vector: `target`)
/// @param corrs          sparse correspondences (may be empty)
/// @return the registered pose
template <class Deferred = void>
inline Pose register_dense(const Puppet& puppet, const Pose& start, const ColorTarget& target,
                           const std::vector<Correspondence>& corrs, const DenseRegistrationOptions& options = {},
                           const std::vector<const ColorTarget*>& layer_targets = {},
                           DenseRegistrationReport* report = nullptr) {
  Pose pose = start;
  double scale = pose.scale;
  const Rendering current = render(puppet, start, RenderOptions{target.width(), target.height()});
  if (options.solve_scale && options.scale_from_areas) {
    double target_area = 0, render_area = 0;
    for (float m : target.mask[0].data) target_area += m;
    for (std::uint8_t a : current.alpha.data) render_area += a / 255.0;
    if (target_area > 0 && render_area > 0) scale = std::clamp(scale * std::sqrt(target_area / render_area), 0.25, 4.0);
    // Where the matches tell a scale off the areas' by more than
    // match_scale_tolerance, a part hidden in one pose and shown in the
    // other has changed the area: start from the matches' instead.
    const double matched = options.match_scale_tolerance > 0 ? scale_from_matches(corrs) : 0.0;
    if (matched > 0 && std::abs(std::log(matched / scale)) > options.match_scale_tolerance)
      scale = std::clamp(matched, 0.25, 4.0);
  }
  std::vector<MeshLocator> locators;
  locators.reserve(puppet.layers.size());
  for (const Layer& l : puppet.layers) locators.emplace_back(l.mesh);
  if (report) report->layers.assign(puppet.layers.size(), SolverSummary{});
  const auto t0 = std::chrono::steady_clock::now();
  // The colour points of every layer (visible at the start) and each layer's descendants.
  std::vector<LayerColorPoints> points(puppet.layers.size());
  std::vector<std::vector<int>> subtree(puppet.layers.size());
  std::vector<long> opaque_count(puppet.layers.size(), 0);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    points[l] = color_points(puppet, l, locators[l], visible_reference_pixels(puppet, pose, l, current, locators[l]));
    opaque_count[l] = static_cast<long>(opaque_pixels(puppet.layers[l]).size());
    for (int a = puppet.layers[l].parent, guard = 0; a >= 0 && guard < puppet.layer_count(); a = puppet.layers[a].parent, ++guard)
      subtree[a].push_back(l);
  }
  // Level k of the target is blurred by σ = 2^k: 1 in min(4^k, n/min_level_points) points suffices there.
  auto at_level = [&](const LayerColorPoints& cp, int level) {
    int step = 1;
    for (int k = 0; k < level; ++k) step *= 4;
    step = std::min(step, std::max(1, static_cast<int>(cp.points.size()) / std::max(1, options.min_level_points)));
    return every_nth_point(cp, options.subsample_levels ? step : 1);
  };
  auto target_of = [&](int l) -> const ColorTarget& {
    return (static_cast<int>(layer_targets.size()) > l && layer_targets[l]) ? *layer_targets[l] : target;
  };
  // The correspondences in use: those of a child layer that disagree with its
  // joint get weight 0 once its parent is placed (the mean stays over all).
  std::vector<Correspondence> active = corrs;
  std::vector<char> placed(puppet.layers.size(), 0);
  for (int l : puppet.tree_order()) {
    const Layer& layer = puppet.layers[l];
    const ColorTarget& t = target_of(l);
    if (options.joint_consistency_px > 0 && layer.parent >= 0 && !layer.joints.empty()) {
      // A point at distance r from the joint in the reference lands at about
      // s·r from where the parent now puts the joint (rigid about the hinge).
      const Vec2d j = layer.joints[0].at;
      const Vec2d J = apply_scale<double>(
          scale, puppet.centroid,
          skin_point<double>(puppet.layers[layer.parent], pose.layers[layer.parent].data(), locators[layer.parent].locate(j)));
      // When most of the layer's weight disagrees, the parent is the one that
      // is wrong (its matches may be all wrong): keep them, they will move it
      // in the joint refinement.
      std::vector<std::size_t> drop;
      double kept = 0, total = 0;
      for (std::size_t i = 0; i < active.size(); ++i) {
        const Correspondence& c = active[i];
        if (c.layer != l || c.weight <= 0) continue;
        const double r = scale * (c.reference - j).norm(), d = (c.target - J).norm();
        total += c.weight;
        if (std::abs(d - r) > options.joint_consistency_px + options.joint_consistency_fraction * r)
          drop.push_back(i);
        else
          kept += c.weight;
      }
      if (kept >= 0.5 * total)
        for (std::size_t i : drop) active[i].weight = 0;
    }
    const LayerColorPoints& cp = points[l];
    const Eigen::VectorXd before = pose.layers[l];
    // One coarse-to-fine step of the layer: solve it on `level` (false: nothing to solve).
    auto solve_at = [&](int level) {
      Problem problem;
      double* params = pose.layers[l].data();
      problem.add_parameter_block(params, layer.parameter_count());
      problem.add_parameter_block(&scale, 1);
      if (options.tau_color > 0)
        add_color_residuals(problem, puppet, at_level(cp, level), params, &scale, t, options.tau_color, level);
      if (options.tau_corrs > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, active, options.tau_corrs,
                                     options.correspondence_loss_px);
      if (options.tau_bare > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, options.bare_pairs,
                                     options.tau_bare);
      if (options.tau_arap > 0) add_arap_residuals(problem, layer, params, options.tau_arap);
      if (layer.parent >= 0 && !layer.joints.empty() && options.tau_joint > 0) {
        double* parent_params = pose.layers[layer.parent].data();
        add_joint_residuals(problem, puppet, l, parent_params, params, options.tau_joint);
        problem.set_parameter_block_constant(parent_params);
      }
      problem.set_parameter_block_constant(&scale);
      if (problem.residual_blocks().empty()) return false;
      SolverOptions so = options.solver;
      if (layer.handle_count() > 1) {
        // Reject a step that inverts a face (docs/method.md §3).
        so.step_check = [&layer, params] {
          Eigen::Matrix<double, Eigen::Dynamic, 2> V;
          skin_vertices<double>(layer, params, V);
          return no_inverted_face(layer, V);
        };
      }
      const SolverSummary s = solve(so, problem);
      if (report) {
        report->layers[l] = s;
        ++report->solves;
      }
      return true;
    };
    const int coarsest = options.coarsest_level < 0 ? t.levels() - 1 : std::min(options.coarsest_level, t.levels() - 1);
    for (int level = coarsest; level >= 0; --level) {
      const bool layer_searched = options.searched_layers.empty() ||
                                  (static_cast<std::size_t>(l) < options.searched_layers.size() &&
                                   options.searched_layers[static_cast<std::size_t>(l)]);
      const double range = !layer_searched ? 0.0 : layer.parent < 0 ? options.root_rotation_range : options.rotation_range;
      if (level == coarsest && range > 0 && options.rotation_step > 0 && opaque_count[l] > 0) {
        // Rotation search on the coarsest level: the layer turns about its
        // joint with its descendants attached; scored by the colour term and
        // the correspondences of the layer and its descendants.
        const Vec2d c = layer_pivot(layer, locators[l], pose.layers[l].data());
        std::vector<int> moved = {l};
        moved.insert(moved.end(), subtree[l].begin(), subtree[l].end());
        std::vector<int> moved_index(puppet.layers.size(), -1);  // layer → its index in `moved`, −1: not moved
        for (std::size_t i = 0; i < moved.size(); ++i) moved_index[moved[i]] = static_cast<int>(i);
        std::vector<Eigen::VectorXd> keep, best;
        std::vector<LayerColorPoints> search_points;
        // The search samples the blurred coarsest level (search_point_count).
        auto thin = [&](const LayerColorPoints& cp) {
          const int n = static_cast<int>(cp.points.size());
          return options.search_point_count > 0 && n > options.search_point_count
                     ? every_nth_point(cp, n / options.search_point_count)
                     : cp;
        };
        bool hidden_at_start = false;
        for (int m : moved) {
          keep.push_back(pose.layers[m]);
          // All visible points: the search decides the mode. [choice] A layer
          // mostly hidden at the start (behind another in the previous
          // frame's pose) is scored by all its opaque pixels: by its visible
          // ones alone it would have nothing to show where it went.
          if (2 * points[m].points.size() < static_cast<std::size_t>(opaque_count[m])) {
            search_points.push_back(thin(color_points(puppet, m, locators[m], opaque_pixels(puppet.layers[m]))));
            hidden_at_start = true;
          } else {
            search_points.push_back(thin(points[m]));
          }
        }
        best = keep;
        Mask unexplained;
        if (options.search_coverage_weight > 0 && options.tau_color > 0) {
          pose.scale = scale;
          unexplained = unexplained_pixels(puppet, pose, moved, target);
        }
        std::vector<Correspondence> searched = active;  // the matches the search scores
        if (options.search_skip_explained_matches) {
          // A match on a pixel that a placed layer shows is that layer's
          // (search_skip_explained_matches).
          std::vector<int> unplaced;
          for (int m = 0; m < puppet.layer_count(); ++m)
            if (!placed[static_cast<std::size_t>(m)]) unplaced.push_back(m);  // the moved layers among them
          pose.scale = scale;
          const LabelImage shown_by_placed = explaining_layers(puppet, pose, unplaced, target);
          for (Correspondence& c : searched) {
            if (c.weight <= 0 || moved_index[static_cast<std::size_t>(c.layer)] < 0) continue;
            const int x = static_cast<int>(std::lround(c.target.x())), y = static_cast<int>(std::lround(c.target.y()));
            if (shown_by_placed.contains(x, y) && shown_by_placed(x, y) >= 0) c.weight = 0;
          }
        }
        double best_cost = std::numeric_limits<double>::infinity();
        const int steps = static_cast<int>(std::floor(range / options.rotation_step + 1e-9));
        // A bendable leaf layer (several handles, a joint, no descendants) is
        // also tried unbent (search_unbent): its reference shape, rigid,
        // turned about the joint to every angle of the full circle.
        const bool unbent = options.search_unbent && moved.size() == 1 && layer.handle_count() > 1 &&
                            !layer.joints.empty() && layer.parent >= 0;
        const int circle_steps = static_cast<int>(std::floor(2 * 3.14159265358979323846 / options.rotation_step + 1e-9));
        const int rest_steps = unbent ? circle_steps : 0;
        // The score of moved layer i where it is now: colour − coverage + matches.
        auto score_at = [&](std::size_t i, int at) {
          const int m = moved[i];
          const ColorTarget& tm = target_of(m);
          const int lv = std::min(at, tm.levels() - 1);
          double v = 0;
          if (options.tau_color > 0)
            v += color_cost(puppet, search_points[i], pose.layers[m].data(), scale, tm, options.tau_color, lv);
          if (!unexplained.data.empty())
            v -= coverage_reward(puppet, search_points[i], pose.layers[m].data(), scale, tm, lv, unexplained,
                                 options.search_coverage_weight * options.tau_color);
          if (options.tau_corrs > 0)
            v += correspondence_cost(puppet, m, locators[m], pose.layers[m].data(), scale, searched, options.tau_corrs,
                                     options.search_loss_px);
          return v;
        };
        auto score = [&](std::size_t i) { return score_at(i, level); };
        // Below a non-root layer, each child group is turned to its best
        // angle for every angle of the layer (search_nested).
        std::vector<std::vector<std::size_t>> groups;  // per direct child: its indices in `moved`
        if (options.search_nested && layer.parent >= 0)
          for (std::size_t i = 1; i < moved.size(); ++i)
            if (puppet.layers[moved[i]].parent == l && !puppet.layers[moved[i]].joints.empty()) {
              std::vector<std::size_t> g = {i};
              for (int d : subtree[moved[i]]) g.push_back(static_cast<std::size_t>(moved_index[d]));
              groups.push_back(std::move(g));
            }
        std::vector<char> grouped(moved.size(), 0);
        for (const auto& g : groups)
          for (std::size_t i : g) grouped[i] = 1;
        struct Candidate {
          double cost;
          double phi;
          bool rest;
          std::vector<Eigen::VectorXd> placement;
        };
        std::vector<Candidate> tried;
        for (int k = 0; k <= 2 * steps + rest_steps; ++k) {
          const bool rest = k > 2 * steps;
          const double phi = rest ? (k - 2 * steps - 1) * options.rotation_step
                                  : (k % 2 ? 1 : -1) * ((k + 1) / 2) * options.rotation_step;  // 0, −Δ, +Δ, −2Δ, ...
          double cost = 0;
          for (std::size_t i = 0; i < moved.size(); ++i) {
            const int m = moved[i];
            pose.layers[m] = keep[i];
            if (rest) {
              // x ↦ R(φ)(x − j) + c for every handle: θ_i = φ, t_i = (R − I)(h_i − j) + c − j.
              const Vec2d j = layer.joints[0].at;
              for (int h = 0; h < layer.handle_count(); ++h) {
                const Vec2d t = rotate<double>(phi, layer.handles[h] - j) - (layer.handles[h] - j) + c - j;
                pose.layers[m][3 * h] = phi;
                pose.layers[m][3 * h + 1] = t.x();
                pose.layers[m][3 * h + 2] = t.y();
              }
            } else {
              turn_layer(puppet.layers[m], phi, c, pose.layers[m].data());
            }
            if (!grouped[i]) cost += score(i);
          }
          for (const auto& g : groups) {
            const int ch = moved[g[0]];
            const Vec2d cj = layer_pivot(puppet.layers[ch], locators[ch], pose.layers[ch].data());
            std::vector<Eigen::VectorXd> base, chosen;
            for (std::size_t i : g) base.push_back(pose.layers[moved[i]]);
            chosen = base;
            double best_g = std::numeric_limits<double>::infinity();
            for (int kk = 0; kk < circle_steps; ++kk) {
              const double psi = (kk % 2 ? 1 : -1) * ((kk + 1) / 2) * options.rotation_step;
              double v = 0;
              for (std::size_t a = 0; a < g.size(); ++a) {
                pose.layers[moved[g[a]]] = base[a];
                turn_layer(puppet.layers[moved[g[a]]], psi, cj, pose.layers[moved[g[a]]].data());
                v += score(g[a]);
              }
              if (v < best_g) {
                best_g = v;
                for (std::size_t a = 0; a < g.size(); ++a) chosen[a] = pose.layers[moved[g[a]]];
              }
            }
            for (std::size_t a = 0; a < g.size(); ++a) pose.layers[moved[g[a]]] = chosen[a];
            cost += best_g;
          }
          if (cost < best_cost) {
            best_cost = cost;
            for (std::size_t i = 0; i < moved.size(); ++i) best[i] = pose.layers[moved[i]];
          }
          if (options.search_candidates > 1) {
            std::vector<Eigen::VectorXd> at;
            for (int m : moved) at.push_back(pose.layers[m]);
            tried.push_back({cost, phi, rest, std::move(at)});
          }
        }
        // The candidates: the best, then those of distinct angles within the margin (search_candidates).
        std::vector<const Candidate*> chosen;
        if (options.search_candidates > 1 && std::isfinite(best_cost)) {
          std::vector<const Candidate*> order;
          for (const Candidate& cd : tried) order.push_back(&cd);
          std::stable_sort(order.begin(), order.end(), [](const Candidate* a, const Candidate* b) { return a->cost < b->cost; });
          const double limit = best_cost + options.search_candidate_margin * std::abs(best_cost);
          for (const Candidate* cd : order) {
            if (static_cast<int>(chosen.size()) >= options.search_candidates || cd->cost > limit) break;
            bool distinct = true;
            for (const Candidate* o : chosen) {
              const double d = std::remainder(cd->phi - o->phi, 2 * 3.14159265358979323846);
              distinct = distinct && (cd->rest != o->rest || std::abs(d) >= options.search_candidate_separation);
            }
            if (distinct) chosen.push_back(cd);
          }
        }
        // The start itself is a candidate (search_keeps_start).
        Candidate start_candidate, best_candidate;  // filled only when used
        if (options.search_keeps_start && std::isfinite(best_cost)) {
          start_candidate = {0, 0, false, keep};
          best_candidate = {best_cost, 0, false, best};
          if (chosen.empty()) chosen.push_back(&best_candidate);
          bool there = false;
          for (const Candidate* cd : chosen) there = there || cd->placement == keep;
          if (!there) chosen.push_back(&start_candidate);
        }
        // It turned out of hiding: its colour points are those visible now.
        auto refresh_points = [&] {
          if (!hidden_at_start || pose.layers[moved[0]] == keep[0]) return;
          pose.scale = scale;
          const Rendering now = render(puppet, pose, RenderOptions{target.width(), target.height()});
          for (int m : moved) points[m] = color_points(puppet, m, locators[m], visible_reference_pixels(puppet, pose, m, now, locators[m]));
        };
        if (chosen.size() > 1) {
          // Solve each candidate coarse to fine; keep the one the finest level scores best.
          std::vector<LayerColorPoints> points_before;
          for (int m : moved) points_before.push_back(points[m]);
          double best_final = std::numeric_limits<double>::infinity();
          std::vector<Eigen::VectorXd> best_solved = best;
          std::vector<LayerColorPoints> best_points = points_before;
          for (const Candidate* cd : chosen) {
            for (std::size_t i = 0; i < moved.size(); ++i) pose.layers[moved[i]] = cd->placement[i], points[moved[i]] = points_before[i];
            refresh_points();
            for (int lv = level; lv >= 0; --lv)
              if (!solve_at(lv)) break;
            double final_cost = 0;
            for (std::size_t i = 0; i < moved.size(); ++i) final_cost += score_at(i, 0);
            if (final_cost < best_final) {
              best_final = final_cost;
              for (std::size_t i = 0; i < moved.size(); ++i) best_solved[i] = pose.layers[moved[i]], best_points[i] = points[moved[i]];
            }
          }
          for (std::size_t i = 0; i < moved.size(); ++i) pose.layers[moved[i]] = best_solved[i], points[moved[i]] = best_points[i];
          break;  // every level of the layer is solved
        }
        for (std::size_t i = 0; i < moved.size(); ++i) pose.layers[moved[i]] = best[i];
        refresh_points();
      }
      if (!solve_at(level)) break;
    }
    placed[static_cast<std::size_t>(l)] = 1;
    if (options.carry_children)
      for (int c = 0; c < puppet.layer_count(); ++c)
        if (puppet.layers[c].parent == l)
          carry_child(layer, locators[l], before.data(), pose.layers[l].data(), puppet.layers[c], locators[c],
                      pose.layers[c].data());
  }
  if (options.joint_refinement) {
    Problem problem;
    std::vector<std::vector<Vec2d>> pixels(puppet.layers.size());
    for (int l = 0; l < puppet.layer_count(); ++l) {
      const Layer& layer = puppet.layers[l];
      const ColorTarget& t =
          (static_cast<int>(layer_targets.size()) > l && layer_targets[l]) ? *layer_targets[l] : target;
      double* params = pose.layers[l].data();
      problem.add_parameter_block(params, layer.parameter_count());
      if (options.tau_color > 0)
        add_color_residuals(problem, puppet, l, locators[l], params, &scale,
                            visible_reference_pixels(puppet, pose, l, current, locators[l]), t, options.tau_color, 0);
      if (options.tau_corrs > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, active, options.tau_corrs,
                                     options.correspondence_loss_px);
      if (options.tau_bare > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, options.bare_pairs,
                                     options.tau_bare);
      if (options.tau_arap > 0) add_arap_residuals(problem, layer, params, options.tau_arap);
      if (layer.parent >= 0 && !layer.joints.empty() && options.tau_joint > 0)
        add_joint_residuals(problem, puppet, l, pose.layers[layer.parent].data(), params, options.tau_joint);
    }
    problem.add_parameter_block(&scale, 1);
    if (!options.solve_scale) problem.set_parameter_block_constant(&scale);
    SolverOptions so = options.solver;
    so.step_check = [&] {
      for (int l = 0; l < puppet.layer_count(); ++l) {
        if (puppet.layers[l].handle_count() <= 1) continue;
        Eigen::Matrix<double, Eigen::Dynamic, 2> V;
        skin_vertices<double>(puppet.layers[l], pose.layers[l].data(), V);
        if (!no_inverted_face(puppet.layers[l], V)) return false;
      }
      return true;
    };
    const SolverSummary s = solve(so, problem);
    if (report) {
      report->joint = s;
      ++report->solves;
    }
  }
  pose.scale = scale;
  if (report) report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return pose;
}

}  // namespace lpuppet
