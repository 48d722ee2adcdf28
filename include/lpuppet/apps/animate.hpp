#pragma once
/// @file animate.hpp
/// In-betweens (docs/method.md §9, paper §7 and Figure 15): poses between fitted key
/// poses. Per handle, θ is interpolated along the shorter arc, the
/// translations and the global scale (in log) linearly or along a Catmull–Rom
/// spline through the keys, each key with a hold and an easing of the motion
/// that leaves it. A child layer tied to its parent by joints is then shifted
/// as a whole (its weights sum to one, so a common translation moves every
/// point alike) so that its joints follow the parent's motion rather than the
/// straight chord of its own translation: hinges hold along the in-betweens.
/// Where the keys themselves leave a gap at a joint (a fit is not exact), the
/// gap is interpolated too, so the keys come back unchanged.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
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

namespace lpuppet {

/// How the motion leaving a key is spaced in time (u ∈ [0, 1] from this key to the next).
enum class Easing {
  linear,      ///< even spacing: u
  ease_in,     ///< starts slowly and speeds up towards the next key: u²
  ease_out,    ///< leaves quickly and slows into the next key: 1 − (1 − u)²
  ease_in_out  ///< slow at both keys: 3u² − 2u³
};

/// "linear", "ease-in", "ease-out", "ease-in-out".
template <class Deferred = void>
inline const char* to_string(Easing e) {
  switch (e) {
    case Easing::linear: return "linear";
    case Easing::ease_in: return "ease-in";
    case Easing::ease_out: return "ease-out";
    case Easing::ease_in_out: return "ease-in-out";
  }
  return "?";
}

/// The easing named `name` (as to_string prints it). Throws lpuppet::Error("", problem).
template <class Deferred = void>
inline Easing parse_easing(const std::string& name) {
  for (Easing e : {Easing::linear, Easing::ease_in, Easing::ease_out, Easing::ease_in_out})
    if (name == to_string(e)) return e;
  throw Error("", "unknown easing '" + name + "' (expected linear, ease-in, ease-out or ease-in-out)");
}

/// The eased parameter: ease(e, 0) = 0, ease(e, 1) = 1, increasing in between.
template <class Deferred = void>
inline double ease(Easing e, double u) {
  u = std::clamp(u, 0.0, 1.0);
  switch (e) {
    case Easing::linear: return u;
    case Easing::ease_in: return u * u;
    case Easing::ease_out: return 1.0 - (1.0 - u) * (1.0 - u);
    case Easing::ease_in_out: return u * u * (3.0 - 2.0 * u);
  }
  return u;
}

/// The path through the keys.
enum class Curve {
  linear,  ///< straight from key to key
  smooth   ///< a Catmull–Rom spline through the keys (the end keys repeated), no corner at a key
};

template <class Deferred = void>
inline const char* to_string(Curve c) { return c == Curve::linear ? "linear" : "smooth"; }

/// The curve named `name` ("linear" or "smooth"). Throws lpuppet::Error("", problem).
template <class Deferred = void>
inline Curve parse_curve(const std::string& name) {
  if (name == "linear") return Curve::linear;
  if (name == "smooth") return Curve::smooth;
  throw Error("", "unknown curve '" + name + "' (expected linear or smooth)");
}

/// The timing of one key (TIMING.json, io/timing_io.hpp).
struct KeyTiming {
  int hold = 0;                    ///< extra frames the key stays on screen (0: shown once)
  Easing easing = Easing::linear;  ///< of the motion from this key to the next
  int inbetweens = -1;             ///< in-betweens after this key; −1: InbetweenOptions::inbetweens

  static constexpr int kMaxHold = 100000;
  static constexpr int kMaxInbetweens = 1000;

  /// Throws lpuppet::Error("", problem) for a negative or absurd hold or count.
  void validate() const {
    if (hold < 0 || hold > kMaxHold)
      throw Error("", "hold " + std::to_string(hold) + " out of range (0 to " + std::to_string(kMaxHold) + " frames)");
    if (inbetweens < -1 || inbetweens > kMaxInbetweens)
      throw Error("", "in-betweens " + std::to_string(inbetweens) + " out of range (0 to " +
                          std::to_string(kMaxInbetweens) + ")");
  }
};

struct InbetweenOptions {
  int inbetweens = 3;           ///< frames between consecutive keys (a key's KeyTiming may say otherwise)
  Curve curve = Curve::linear;  ///< the path through the keys
  /// Shift every child layer tied to its parent by joints so that the joints
  /// follow the parent (the keys' own gap interpolated); false: each handle
  /// follows its own interpolated parameters alone (the chord).
  bool follow_joints = true;

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (inbetweens < 0 || inbetweens > KeyTiming::kMaxInbetweens)
      throw Error("inbetweens", "is " + std::to_string(inbetweens) + "; it must be from 0 to " +
                                    std::to_string(KeyTiming::kMaxInbetweens));
  }
};

/// One frame of an animation through keys.
struct AnimationFrame {
  int key = 0;      ///< the key it is or follows (index into the keys)
  int step = 0;     ///< 0: the key itself; 1..steps: the in-betweens after it
  int steps = 0;    ///< how many in-betweens follow the key
  double time = 0;  ///< where on the track through the keys: key + eased(step / (steps + 1)); key k is at time k
  int repeat = 1;   ///< how many frames it stays on screen (1 + the hold for a key, 1 for an in-between)
  Pose pose;
};

namespace detail {

/// The joints of a layer to its parent, each as a point followed on the
/// parent (first) and on the layer (second), without the global scale (as
/// E_joint compares them, energy/joint.hpp).
struct JointAnchors {
  int layer = -1;
  std::vector<std::pair<SkinnedPoint, SkinnedPoint>> points;
};

/// Per layer (index = layer), its joint anchors; layers without a parent or joints have none.
template <class Deferred = void>
inline std::vector<JointAnchors> joint_anchors(const Puppet& puppet) {
  std::vector<JointAnchors> out(puppet.layers.size());
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& c = puppet.layers[l];
    out[l].layer = l;
    if (c.parent < 0 || c.joints.empty()) continue;
    const Layer& p = puppet.layers[c.parent];
    const MeshLocator lp(p.mesh), lc(c.mesh);
    for (const Joint& j : c.joints)
      out[l].points.emplace_back(make_skinned_point(p, lp, j.at, 0, false), make_skinned_point(c, lc, j.at, 1, false));
  }
  return out;
}

/// Mean over a layer's joints of P_parent(Θ, j) − P_child(Θ, j) (no global scale): the shift that closes them.
template <class Deferred = void>
inline Vec2d joint_offset(const Puppet& puppet, const Pose& pose, const JointAnchors& a) {
  Vec2d sum = Vec2d::Zero();
  if (a.points.empty()) return sum;
  const Layer& c = puppet.layers[a.layer];
  const Layer& p = puppet.layers[c.parent];
  for (const auto& pc : a.points) {
    const Eigen::Vector3d on_parent = skinned_pose<double>(pc.first, p.handles, pose.layers[c.parent].data());
    const Eigen::Vector3d on_child = skinned_pose<double>(pc.second, c.handles, pose.layers[a.layer].data());
    sum += Vec2d(on_parent[0] - on_child[0], on_parent[1] - on_child[1]);
  }
  return sum / static_cast<double>(a.points.size());
}

/// Adds d to every handle's translation of a layer (a common motion of the whole layer).
template <class Deferred = void>
inline void shift_layer(Eigen::VectorXd& params, const Vec2d& d) {
  for (Eigen::Index k = 0; k + 2 < params.size(); k += 3) {
    params[k + 1] += d.x();
    params[k + 2] += d.y();
  }
}

/// Throws Error("", problem) unless every pose fits the puppet with finite values and a positive scale.
template <class Deferred = void>
inline void check_poses(const Puppet& puppet, const std::vector<Pose>& poses, const char* what) {
  for (std::size_t k = 0; k < poses.size(); ++k) {
    const Pose& p = poses[k];
    const std::string name = std::string(what) + " " + std::to_string(k);
    if (!p.fits(puppet)) throw Error("", name + " does not fit the puppet (layer or handle count)");
    if (!(std::isfinite(p.scale) && p.scale > 0)) throw Error("", name + ": the scale is not a positive number");
    for (const Eigen::VectorXd& q : p.layers)
      if (!q.allFinite()) throw Error("", name + ": a handle parameter is not finite");
  }
}

/// The poses of the keys as one track of values per key: every handle's θ
/// (unwrapped: each key within π of the one before, the shorter arc), tx, ty,
/// then log s; and per layer with joints the keys' own joint gap.
class KeyTrack {
 public:
  KeyTrack(const Puppet& puppet, const std::vector<Pose>& keys, const InbetweenOptions& options)
      : puppet_(&puppet), keys_(&keys), options_(options) {
    options.validate();
    if (keys.empty()) throw Error("", "no key poses");
    check_poses(puppet, keys, "key");
    order_ = puppet.tree_order();
    if (options.follow_joints) anchors_ = joint_anchors(puppet);
    Eigen::Index n = 1;
    for (const Layer& l : puppet.layers) n += l.parameter_count();
    values_.assign(keys.size(), Eigen::VectorXd(n));
    for (std::size_t k = 0; k < keys.size(); ++k) {
      Eigen::VectorXd& v = values_[k];
      Eigen::Index i = 0;
      for (int l = 0; l < puppet.layer_count(); ++l) {
        const Eigen::VectorXd& q = keys[k].layers[l];
        for (Eigen::Index h = 0; h + 2 < q.size(); h += 3, i += 3) {
          // θ along the shorter arc from the previous key
          v[i] = k == 0 ? q[h] : values_[k - 1][i] + wrap_angle(q[h] - values_[k - 1][i]);
          v[i + 1] = q[h + 1];
          v[i + 2] = q[h + 2];
        }
      }
      v[i] = std::log(keys[k].scale);
    }
    if (!anchors_.empty()) {
      gaps_.assign(keys.size(), Eigen::VectorXd::Zero(2 * puppet.layer_count()));
      for (std::size_t k = 0; k < keys.size(); ++k)
        for (int l = 0; l < puppet.layer_count(); ++l) {
          // the offset the key leaves, to be left along the in-betweens too
          const Vec2d g = joint_offset(puppet, keys[k], anchors_[l]);
          gaps_[k][2 * l] = g.x();
          gaps_[k][2 * l + 1] = g.y();
        }
    }
  }

  int key_count() const { return static_cast<int>(values_.size()); }

  /// The pose at `time` (clamped to [0, #keys − 1]); at a whole number, that key exactly.
  Pose at(double time) const {
    const int n = key_count();
    time = std::clamp(std::isfinite(time) ? time : 0.0, 0.0, static_cast<double>(n - 1));
    const double whole = std::floor(time);
    if (time == whole) return (*keys_)[static_cast<std::size_t>(whole)];
    const int k = std::min(static_cast<int>(whole), n - 2);
    const double u = time - k;
    const Eigen::VectorXd v = blend(values_, k, u);
    Pose pose;
    pose.layers.reserve(puppet_->layers.size());
    Eigen::Index i = 0;
    for (const Layer& l : puppet_->layers) {
      Eigen::VectorXd q(l.parameter_count());
      for (Eigen::Index h = 0; h < q.size(); ++h) q[h] = v[i++];
      pose.layers.push_back(std::move(q));
    }
    pose.scale = std::exp(v[i]);
    if (!anchors_.empty()) {
      const Eigen::VectorXd g = blend(gaps_, k, u);
      for (int l : order_) {
        if (anchors_[l].points.empty()) continue;
        const Vec2d d = joint_offset(*puppet_, pose, anchors_[l]) - Vec2d(g[2 * l], g[2 * l + 1]);
        shift_layer(pose.layers[l], d);
      }
    }
    return pose;
  }

 private:
  /// The track between keys k and k + 1 at u ∈ [0, 1].
  Eigen::VectorXd blend(const std::vector<Eigen::VectorXd>& v, int k, double u) const {
    const Eigen::VectorXd& p1 = v[k];
    const Eigen::VectorXd& p2 = v[k + 1];
    if (options_.curve == Curve::linear) return (1.0 - u) * p1 + u * p2;
    const Eigen::VectorXd& p0 = v[k > 0 ? k - 1 : k];
    const Eigen::VectorXd& p3 = v[k + 2 < key_count() ? k + 2 : k + 1];
    // Uniform Catmull–Rom: through p1 at u = 0 and p2 at u = 1, tangents (p2 − p0) / 2 and (p3 − p1) / 2.
    const double u2 = u * u, u3 = u2 * u;
    return 0.5 * ((2.0 * p1) + (p2 - p0) * u + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u2 +
                  (3.0 * p1 - p0 - 3.0 * p2 + p3) * u3);
  }

  const Puppet* puppet_;
  const std::vector<Pose>* keys_;
  InbetweenOptions options_;
  std::vector<int> order_;
  std::vector<JointAnchors> anchors_;
  std::vector<Eigen::VectorXd> values_, gaps_;
};

}  // namespace detail

/// The pose at `time` on the track through the keys (key k at time k; between
/// k and k + 1 the in-between at u = time − k, before any easing).
/// @param puppet  a built puppet (meshes and weights follow the joints)
/// @param keys    ≥ 1 poses that fit the puppet
/// @param time    in [0, #keys − 1] (clamped); at a whole number the key itself, exactly
/// Throws lpuppet::Error for bad keys or options.
template <class Deferred = void>
inline Pose interpolate_keys(const Puppet& puppet, const std::vector<Pose>& keys, double time,
                             const InbetweenOptions& options = {}) {
  return detail::KeyTrack(puppet, keys, options).at(time);
}

/// Every frame of the animation through the keys, in order: each key (held
/// for 1 + its hold frames), then, before the next key, its in-betweens at
/// u = s / (n + 1), s = 1..n, eased by the key's easing.
/// @param puppet  a built puppet
/// @param keys    ≥ 1 poses that fit the puppet
/// @param timing  empty (every key: no hold, linear, options.inbetweens) or one per key
/// @return        #keys + Σ in-betweens frames (a hold is a repeat count, not extra frames)
/// Throws lpuppet::Error for bad keys, timing or options.
template <class Deferred = void>
inline std::vector<AnimationFrame> inbetween_frames(const Puppet& puppet, const std::vector<Pose>& keys,
                                                    const std::vector<KeyTiming>& timing = {},
                                                    const InbetweenOptions& options = {}) {
  const detail::KeyTrack track(puppet, keys, options);
  if (!timing.empty() && timing.size() != keys.size())
    throw Error("", std::to_string(timing.size()) + " key timings for " + std::to_string(keys.size()) + " keys");
  for (std::size_t k = 0; k < timing.size(); ++k) {
    try {
      timing[k].validate();
    } catch (const Error& e) {
      throw Error("", "key " + std::to_string(k) + ": " + e.problem());
    }
  }
  std::vector<AnimationFrame> out;
  const int n = static_cast<int>(keys.size());
  for (int k = 0; k < n; ++k) {
    const KeyTiming t = timing.empty() ? KeyTiming{} : timing[static_cast<std::size_t>(k)];
    const int steps = k + 1 < n ? (t.inbetweens >= 0 ? t.inbetweens : options.inbetweens) : 0;
    AnimationFrame key;
    key.key = k;
    key.steps = steps;
    key.time = k;
    key.repeat = 1 + t.hold;
    key.pose = keys[static_cast<std::size_t>(k)];
    out.push_back(std::move(key));
    for (int s = 1; s <= steps; ++s) {
      AnimationFrame f;
      f.key = k;
      f.step = s;
      f.steps = steps;
      f.time = k + ease(t.easing, static_cast<double>(s) / (steps + 1));
      f.pose = track.at(f.time);
      out.push_back(std::move(f));
    }
  }
  return out;
}

/// The gap at every joint, in output pixels (global scale applied):
/// ‖P_parent(Θ, j) − P_child(Θ, j)‖, joints in puppet.json order (layer by
/// layer, each layer's joints in order); 0 where a joint holds. The joints are
/// located on the meshes once, for many poses.
class JointGaps {
 public:
  /// @param puppet  a built puppet (kept by reference)
  explicit JointGaps(const Puppet& puppet) : puppet_(&puppet), anchors_(detail::joint_anchors(puppet)) {}

  /// @param pose  fits the puppet
  std::vector<double> operator()(const Pose& pose) const {
    const Puppet& puppet = *puppet_;
    detail::check_poses(puppet, {pose}, "pose");
    std::vector<double> out;
    for (const detail::JointAnchors& a : anchors_) {
      if (a.points.empty()) continue;
      const Layer& c = puppet.layers[a.layer];
      for (const auto& pc : a.points) {
        const Eigen::Vector3d p = skinned_pose<double>(pc.first, puppet.layers[c.parent].handles,
                                                       pose.layers[c.parent].data());
        const Eigen::Vector3d q = skinned_pose<double>(pc.second, c.handles, pose.layers[a.layer].data());
        out.push_back(pose.scale * std::hypot(p[0] - q[0], p[1] - q[1]));
      }
    }
    return out;
  }

  /// The largest gap of a pose (0 for a puppet without joints).
  double largest(const Pose& pose) const {
    const std::vector<double> g = (*this)(pose);
    return g.empty() ? 0.0 : *std::max_element(g.begin(), g.end());
  }

 private:
  const Puppet* puppet_;
  std::vector<detail::JointAnchors> anchors_;
};

/// JointGaps for one pose.
template <class Deferred = void>
inline std::vector<double> joint_gaps(const Puppet& puppet, const Pose& pose) { return JointGaps(puppet)(pose); }

}  // namespace lpuppet
