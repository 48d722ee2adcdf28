#pragma once
/// @file retarget.hpp
/// Motion transfer (docs/method.md §9, paper §7 and Figure 16): the poses of a source
/// puppet carried to a target puppet through a map between their handles.
/// Each mapped handle's motion relative to the reference pose (its θ, and its
/// translation times the ratio of the puppets' sizes) is given to its target
/// handle; the global scale is kept. Target handles the map leaves out follow:
/// a handle of a mapped layer moves rigidly with the nearest mapped handle of
/// its layer; a layer with no mapped handle moves rigidly with its parent at
/// its joint (an unmapped root stays at rest). Then, parents first, each
/// mapped child layer with joints is shifted as a whole so that its joints
/// follow its parent with the source's own gap there (scaled): puppets of
/// other proportions stay joined, and the identity map gives the source poses
/// back unchanged.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../energy/skinned_point.hpp"
#include "../model/lbs.hpp"
#include "../model/mesh.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "animate.hpp"

namespace lpuppet {

/// A source handle whose motion drives a target handle.
struct HandlePair {
  int source_layer = -1;   ///< index into the source puppet's layers
  int source_handle = -1;  ///< index into that layer's handles
  int target_layer = -1;
  int target_handle = -1;
};

/// Which source handle drives each target handle (MAP.json, io/retarget_map_io.hpp).
/// A target handle appears at most once; a source handle may drive several.
struct RetargetMap {
  std::vector<HandlePair> pairs;
};

/// Throws lpuppet::Error("", problem) unless every pair names existing layers
/// and handles, no target handle is driven twice, and some handle is mapped.
template <class Deferred = void>
inline void check_retarget_map(const RetargetMap& map, const Puppet& source, const Puppet& target) {
  if (map.pairs.empty()) throw Error("", "the map pairs no handles");
  std::vector<std::vector<int>> driven(target.layers.size());
  for (int l = 0; l < target.layer_count(); ++l) driven[l].assign(target.layers[l].handles.size(), -1);
  for (std::size_t i = 0; i < map.pairs.size(); ++i) {
    const HandlePair& p = map.pairs[i];
    const std::string at = "pair " + std::to_string(i) + ": ";
    if (p.source_layer < 0 || p.source_layer >= source.layer_count()) throw Error("", at + "no such source layer");
    if (p.target_layer < 0 || p.target_layer >= target.layer_count()) throw Error("", at + "no such target layer");
    const Layer& sl = source.layers[p.source_layer];
    const Layer& tl = target.layers[p.target_layer];
    if (p.source_handle < 0 || p.source_handle >= sl.handle_count())
      throw Error("", at + "source layer '" + sl.name + "' has no handle " + std::to_string(p.source_handle));
    if (p.target_handle < 0 || p.target_handle >= tl.handle_count())
      throw Error("", at + "target layer '" + tl.name + "' has no handle " + std::to_string(p.target_handle));
    int& d = driven[p.target_layer][p.target_handle];
    if (d >= 0)
      throw Error("", at + "target handle " + std::to_string(p.target_handle) + " of '" + tl.name +
                          "' is already driven (by pair " + std::to_string(d) + ")");
    d = static_cast<int>(i);
  }
}

/// Pairs the handles of two mapped layers in their puppet.json order (as many
/// as the smaller layer has), skipping target handles the map already drives.
template <class Deferred = void>
inline void map_layer_handles(RetargetMap& map, const Puppet& source, int source_layer, const Puppet& target,
                              int target_layer) {
  const int n = std::min(source.layers[source_layer].handle_count(), target.layers[target_layer].handle_count());
  for (int h = 0; h < n; ++h) {
    bool driven = false;
    for (const HandlePair& p : map.pairs) driven = driven || (p.target_layer == target_layer && p.target_handle == h);
    if (!driven) map.pairs.push_back({source_layer, h, target_layer, h});
  }
}

/// The map of layers of the same name, their handles in order (what to use
/// when the two puppets were built alike). Throws lpuppet::Error if no name is shared.
template <class Deferred = void>
inline RetargetMap map_layers_by_name(const Puppet& source, const Puppet& target) {
  RetargetMap map;
  for (int t = 0; t < target.layer_count(); ++t) {
    const int s = source.find_layer(target.layers[t].name);
    if (s >= 0) map_layer_handles(map, source, s, target, t);
  }
  if (map.pairs.empty()) throw Error("", "the two puppets have no layer name in common (give a map)");
  return map;
}

/// The size of a puppet: the diagonal of the bounding box of the opaque
/// pixels of all its layers (0 if it has none).
template <class Deferred = void>
inline double puppet_size(const Puppet& puppet) {
  int x0 = std::numeric_limits<int>::max(), y0 = x0, x1 = -1, y1 = -1;
  for (const Layer& l : puppet.layers)
    for (int y = 0; y < l.alpha.height; ++y)
      for (int x = 0; x < l.alpha.width; ++x)
        if (opaque(l.alpha, x, y)) x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x), y1 = std::max(y1, y);
  return x1 < 0 ? 0.0 : std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0);
}

struct RetargetOptions {
  /// Translations are multiplied by this; 0: puppet_size(target) / puppet_size(source).
  double translation_scale = 0;
  /// Shift mapped child layers so that their joints follow their parent (with
  /// the source's gap, scaled); false: the carried parameters alone.
  bool follow_joints = true;

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (!(std::isfinite(translation_scale) && translation_scale >= 0 && translation_scale <= 1e3))
      throw Error("translation_scale", "must be from 0 (automatic) to 1000");
  }
};

namespace detail {

/// What retargeting needs of the two puppets, computed once for many poses.
class Retargeter {
 public:
  Retargeter(const Puppet& source, const Puppet& target, const RetargetMap& map, const RetargetOptions& options)
      : source_(&source), target_(&target), options_(options) {
    options.validate();
    check_retarget_map(map, source, target);
    ratio_ = options.translation_scale;
    if (ratio_ == 0) {
      const double s = puppet_size(source), t = puppet_size(target);
      if (!(s > 0 && t > 0)) throw Error("", "a puppet without opaque pixels has no size to scale translations by");
      ratio_ = t / s;
    }
    driver_.resize(target.layers.size());
    source_of_.assign(target.layers.size(), -1);
    for (int l = 0; l < target.layer_count(); ++l) driver_[l].assign(target.layers[l].handles.size(), {-1, -1});
    for (const HandlePair& p : map.pairs) {
      driver_[p.target_layer][p.target_handle] = {p.source_layer, p.source_handle};
      if (source_of_[p.target_layer] < 0) source_of_[p.target_layer] = p.source_layer;
    }
    order_ = target.tree_order();
    target_anchors_ = joint_anchors(target);
    source_anchors_ = joint_anchors(source);
    // Unmapped layers follow their parent at their first joint (or the mean of their handles).
    follow_.resize(target.layers.size());
    for (int l = 0; l < target.layer_count(); ++l) {
      const Layer& L = target.layers[l];
      if (source_of_[l] >= 0 || L.parent < 0) continue;
      Vec2d a = Vec2d::Zero();
      if (!L.joints.empty()) {
        a = L.joints[0].at;
      } else {
        for (const Vec2d& h : L.handles) a += h;
        a /= std::max(1, L.handle_count());
      }
      const Layer& P = target.layers[L.parent];
      follow_[l] = make_skinned_point(P, MeshLocator(P.mesh), a, 0, false);
    }
  }

  double ratio() const { return ratio_; }

  Pose operator()(const Pose& from) const {
    const Puppet& S = *source_;
    const Puppet& T = *target_;
    Pose out = Pose::reference(T);
    out.scale = from.scale;
    for (int l : order_) {
      const Layer& L = T.layers[l];
      Eigen::VectorXd& q = out.layers[l];
      if (source_of_[l] < 0) {
        if (L.parent < 0) continue;  // an unmapped root stays at rest
        // rigidly with the parent's local transform at the anchor
        const Eigen::Vector3d at = skinned_pose<double>(follow_[l], T.layers[L.parent].handles, out.layers[L.parent].data());
        const Vec2d a = follow_[l].rest, moved(at[0], at[1]);
        for (int h = 0; h < L.handle_count(); ++h) {
          const Vec2d t = rotate<double>(at[2], L.handles[h] - a) + moved - L.handles[h];
          q[3 * h] = at[2];
          q[3 * h + 1] = t.x();
          q[3 * h + 2] = t.y();
        }
        continue;
      }
      std::vector<int> mapped;
      for (int h = 0; h < L.handle_count(); ++h) {
        const auto [sl, sh] = driver_[l][h];
        if (sl < 0) continue;
        const double* p = from.layers[sl].data() + 3 * sh;
        q[3 * h] = p[0];
        q[3 * h + 1] = ratio_ * p[1];
        q[3 * h + 2] = ratio_ * p[2];
        mapped.push_back(h);
      }
      for (int h = 0; h < L.handle_count(); ++h) {
        if (driver_[l][h].first >= 0) continue;
        // rigidly with the nearest mapped handle of the layer
        int m = mapped.front();
        for (int k : mapped)
          if ((L.handles[k] - L.handles[h]).squaredNorm() < (L.handles[m] - L.handles[h]).squaredNorm()) m = k;
        const Vec2d moved = handle_transform<double>(q.data() + 3 * m, L.handles[m], L.handles[h]);
        q[3 * h] = q[3 * m];
        q[3 * h + 1] = moved.x() - L.handles[h].x();
        q[3 * h + 2] = moved.y() - L.handles[h].y();
      }
      if (!options_.follow_joints || target_anchors_[l].points.empty()) continue;
      // The source's own gap at this joint, when the source layer is a child of the layer driving the parent.
      Vec2d gap = Vec2d::Zero();
      const int sl = source_of_[l];
      if (S.layers[sl].parent >= 0 && S.layers[sl].parent == source_of_[L.parent])
        gap = ratio_ * joint_offset(S, from, source_anchors_[sl]);
      shift_layer(q, joint_offset(T, out, target_anchors_[l]) - gap);
    }
    return out;
  }

 private:
  const Puppet* source_;
  const Puppet* target_;
  RetargetOptions options_;
  double ratio_ = 1;
  std::vector<std::vector<std::pair<int, int>>> driver_;  ///< per target handle: (source layer, handle) or (−1, −1)
  std::vector<int> source_of_;                            ///< per target layer: the source layer of its first mapped handle
  std::vector<int> order_;
  std::vector<JointAnchors> target_anchors_, source_anchors_;
  std::vector<SkinnedPoint> follow_;
};

}  // namespace detail

/// The source poses carried to the target (see the file comment).
/// @param source        a built puppet, the one `poses` fit
/// @param target        a built puppet
/// @param map           which source handle drives which target handle (check_retarget_map)
/// @param poses         poses of the source
/// @return              one pose of the target per source pose
/// Throws lpuppet::Error for a bad map, pose or option.
template <class Deferred = void>
inline std::vector<Pose> retarget_poses(const Puppet& source, const Puppet& target, const RetargetMap& map,
                                        const std::vector<Pose>& poses, const RetargetOptions& options = {}) {
  detail::check_poses(source, poses, "source pose");
  const detail::Retargeter carry(source, target, map, options);
  std::vector<Pose> out;
  out.reserve(poses.size());
  for (const Pose& p : poses) out.push_back(carry(p));
  return out;
}

/// One source pose carried to the target (retarget_poses for one pose).
template <class Deferred = void>
inline Pose retarget_pose(const Puppet& source, const Puppet& target, const RetargetMap& map, const Pose& pose,
                          const RetargetOptions& options = {}) {
  return retarget_poses(source, target, map, {pose}, options).front();
}

}  // namespace lpuppet
