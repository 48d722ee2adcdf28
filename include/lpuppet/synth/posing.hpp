#pragma once
/// @file posing.hpp
/// Known poses for a puppet (typically GeneratedCharacter::truth): random
/// poses that respect the layer tree, so that the joints of rigid layers hold
/// exactly, and sequences of them.
///
/// Kinematics. Every handle gets a rigid world transform G_k (a rotation
/// angle and where it takes one point); its parameters are θ_k = angle(G_k),
/// t_k = G_k(h_k) − h_k, so that T_k = G_k (docs/method.md §2).
/// - The root layer turns by the body rotation about its opaque centroid and
///   moves by the translation.
/// - A child layer starts from its parent's local transform at its (first)
///   joint j: the point P_parent(Θ, j) and the rotation of the parent's
///   deformation gradient there (exactly the parent's θ for a rigid parent),
///   composed with a rotation about j (none for a welded joint). For a rigid
///   child this is `G_child = G_parent ∘ R_j(φ)`: the joint holds exactly.
/// - Inside a multi-handle layer, the handles form a tree (the minimum
///   spanning tree of their rest positions, rooted at the handle nearest the
///   joint, or the root layer's centroid); each non-root handle turns by its
///   `bend` about its tree parent, composed along the tree (progressive
///   rotations: a smooth bend). A multi-handle child is then shifted as a
///   whole so that P_child(Θ, j) = P_parent(Θ, j) under the truth's weights.
/// - The global scale s about Puppet::centroid is applied last; then the
///   whole character is shifted, if needed, to stay inside the frame.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include "../core/geometry.hpp"
#include "../model/lbs.hpp"
#include "../model/mesh.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "random.hpp"

namespace lpuppet {

/// Ranges of random poses (uniform draws).
struct PoseRanges {
  double limb = 1.5707963267948966;            ///< rotation about a hinge joint: ±limb
  double body_rotation = 0.26179938779914941;  ///< rotation of the root layer: ±15°
  double scale_min = 0.9;                      ///< global scale s in [scale_min, scale_max]
  double scale_max = 1.1;
  double translation = 20;  ///< root translation per axis: ±px
  /// Total bend of one branch of a multi-handle layer's handle tree, as a
  /// fraction of `limb` (capped at 0.3 per bone, so a two-handle layer bends by
  /// at most 0.3 limb).
  double bend = 0.6;
  int frame_margin = 4;  ///< keep the character this many px inside the frame
};

/// The parameters a pose is made from (interpolable).
struct PoseControls {
  double scale = 1.0;
  double body_rotation = 0.0;
  Vec2d translation = Vec2d::Zero();
  /// Per layer: rotation about its first joint (ignored for the root and welded joints).
  std::vector<double> joint_rotation;
  /// Per layer, per handle: rotation of the handle about its parent in the
  /// layer's handle tree (ignored for the tree's root handle).
  std::vector<std::vector<double>> bend;
  /// Shift the character, if needed, so that its opaque part stays inside the frame.
  bool keep_in_frame = true;
  int frame_margin = 4;
};

namespace detail {
namespace synth {

/// A rigid map x ↦ R(angle)(x − from) + to.
struct Rigid {
  double angle = 0;
  Vec2d from = Vec2d::Zero(), to = Vec2d::Zero();
  Vec2d operator()(const Vec2d& x) const { return rotate<double>(angle, x - from) + to; }
};

/// The structure random poses are built on, derived from a built puppet.
struct Rig {
  struct LayerRig {
    int root_handle = 0;
    std::vector<int> handle_parent;  ///< −1 for the root handle
    std::vector<int> order;          ///< handles, parents first
    std::vector<int> branch;         ///< the root's child whose subtree holds the handle (−1: the root)
    std::vector<int> depth;          ///< tree depth of each handle
    Vec2d anchor = Vec2d::Zero();    ///< joint point (children) or opaque centroid (root layer)
    bool welded = false;
    bool has_joint = false;
    MeshPoint on_parent, on_self;  ///< the anchor on the parent's mesh and on the layer's own
    std::vector<int> opaque_vertices;
  };
  std::vector<LayerRig> layers;
};

inline Rig make_rig(const Puppet& p) {
  Rig rig;
  rig.layers.resize(p.layers.size());
  for (int l = 0; l < p.layer_count(); ++l) {
    const Layer& L = p.layers[l];
    Rig::LayerRig& r = rig.layers[l];
    // Anchor: the joint, or the centroid of the opaque pixels.
    Vec2d c = Vec2d::Zero();
    double cnt = 0;
    for (int y = 0; y < L.alpha.height; ++y)
      for (int x = 0; x < L.alpha.width; ++x)
        if (opaque(L.alpha, x, y)) {
          c += Vec2d(x, y);
          cnt += 1;
        }
    if (cnt > 0) c /= cnt;
    r.has_joint = L.parent >= 0 && !L.joints.empty();
    r.anchor = r.has_joint ? L.joints[0].at : c;
    r.welded = r.has_joint && L.joints[0].type == JointType::welded;
    const int nh = L.handle_count();
    r.handle_parent.assign(nh, -1);
    r.branch.assign(nh, -1);
    r.depth.assign(nh, 0);
    if (nh == 0) continue;
    double best = std::numeric_limits<double>::infinity();
    for (int i = 0; i < nh; ++i) {
      const double d = (L.handles[i] - r.anchor).squaredNorm();
      if (d < best) {
        best = d;
        r.root_handle = i;
      }
    }
    // Prim's minimum spanning tree from the root handle.
    std::vector<bool> in(nh, false);
    in[r.root_handle] = true;
    r.order.push_back(r.root_handle);
    for (int added = 1; added < nh; ++added) {
      double bd = std::numeric_limits<double>::infinity();
      int bi = -1, bp = -1;
      for (int a : r.order)
        for (int b = 0; b < nh; ++b)
          if (!in[b]) {
            const double d = (L.handles[a] - L.handles[b]).squaredNorm();
            if (d < bd) {
              bd = d;
              bi = b;
              bp = a;
            }
          }
      in[bi] = true;
      r.handle_parent[bi] = bp;
      r.depth[bi] = r.depth[bp] + 1;
      r.branch[bi] = bp == r.root_handle ? bi : r.branch[bp];
      r.order.push_back(bi);
    }
    if (L.mesh.face_count() > 0) {
      r.on_self = MeshLocator(L.mesh).locate(r.anchor);
      if (L.parent >= 0 && p.layers[L.parent].mesh.face_count() > 0)
        r.on_parent = MeshLocator(p.layers[L.parent].mesh).locate(r.anchor);
    }
    for (int v = 0; v < L.mesh.vertex_count(); ++v) {
      const int x = static_cast<int>(std::lround(L.mesh.V(v, 0))), y = static_cast<int>(std::lround(L.mesh.V(v, 1)));
      if (L.alpha.contains(x, y) && opaque(L.alpha, x, y)) r.opaque_vertices.push_back(v);
    }
  }
  return rig;
}

/// The rotation of the deformation of the face holding a mesh point (the
/// angle of the nearest rotation to its 2×2 deformation gradient).
inline double local_rotation(const Layer& L, const double* params, const MeshPoint& mp) {
  if (mp.face < 0) return params[0];
  Vec2d rest[3], posed[3];
  for (int k = 0; k < 3; ++k) {
    const int v = L.mesh.F(mp.face, k);
    rest[k] = L.mesh.vertex(v);
    posed[k] = blend<double>(params, L.handles, L.weights.row(v).transpose(), rest[k]);
  }
  Eigen::Matrix2d A, B, Ai;
  A << rest[1] - rest[0], rest[2] - rest[0];
  B << posed[1] - posed[0], posed[2] - posed[0];
  const double det = A(0, 0) * A(1, 1) - A(0, 1) * A(1, 0);
  if (std::abs(det) < 1e-12) return params[0];
  Ai << A(1, 1) / det, -A(0, 1) / det, -A(1, 0) / det, A(0, 0) / det;
  const Eigen::Matrix2d F = B * Ai;
  return std::atan2(F(1, 0) - F(0, 1), F(0, 0) + F(1, 1));
}

inline double at_or(const std::vector<double>& v, std::size_t i, double d = 0) { return i < v.size() ? v[i] : d; }

}  // namespace synth
}  // namespace detail

/// pose_from_controls with the puppet's rig (detail::synth::make_rig(truth))
/// made once for many poses.
inline Pose pose_from_controls(const Puppet& truth, const PoseControls& c, const detail::synth::Rig& rig) {
  using namespace detail::synth;
  Pose pose = Pose::reference(truth);
  pose.scale = c.scale;
  for (int l : truth.tree_order()) {
    const Layer& L = truth.layers[l];
    const Rig::LayerRig& r = rig.layers[l];
    const int nh = L.handle_count();
    if (nh == 0) continue;
    Rigid base;
    Vec2d joint_target = Vec2d::Zero();
    const bool follows = L.parent >= 0;
    if (!follows) {
      base = Rigid{c.body_rotation, r.anchor, r.anchor + c.translation};
    } else {
      const Layer& Pl = truth.layers[L.parent];
      const double* pp = pose.layers[L.parent].data();
      double rho = 0;
      if (r.on_parent.face >= 0) {
        joint_target = skin_point<double>(Pl, pp, r.on_parent);
        rho = local_rotation(Pl, pp, r.on_parent);
      } else {  // the parent has no mesh: follow its first handle
        joint_target = handle_transform<double>(pp, Pl.handles[0], r.anchor);
        rho = pp[0];
      }
      const double phi = r.welded ? 0.0 : at_or(c.joint_rotation, static_cast<std::size_t>(l));
      base = Rigid{rho + phi, r.anchor, joint_target};
    }
    std::vector<Rigid> G(nh);
    for (int k : r.order) {
      if (k == r.root_handle) {
        G[k] = base;
      } else {
        const int p = r.handle_parent[k];
        const double b = l < static_cast<int>(c.bend.size()) ? at_or(c.bend[l], static_cast<std::size_t>(k)) : 0.0;
        G[k] = Rigid{G[p].angle + b, L.handles[p], G[p](L.handles[p])};
      }
    }
    Eigen::VectorXd& q = pose.layers[l];
    for (int k = 0; k < nh; ++k) {
      const Vec2d t = G[k](L.handles[k]) - L.handles[k];
      q[3 * k] = G[k].angle;
      q[3 * k + 1] = t.x();
      q[3 * k + 2] = t.y();
    }
    if (follows && nh > 1 && r.on_self.face >= 0) {
      // Weights sum to one: a common translation moves every point by it.
      const Vec2d d = joint_target - skin_point<double>(L, q.data(), r.on_self);
      for (int k = 0; k < nh; ++k) {
        q[3 * k + 1] += d.x();
        q[3 * k + 2] += d.y();
      }
    }
  }
  if (c.keep_in_frame) {
    Vec2d lo = Vec2d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (int l = 0; l < truth.layer_count(); ++l) {
      const Layer& L = truth.layers[l];
      for (int v : rig.layers[l].opaque_vertices) {
        const Vec2d x = blend<double>(pose.layers[l].data(), L.handles, L.weights.row(v).transpose(), L.mesh.vertex(v));
        const Vec2d s = apply_scale<double>(pose.scale, truth.centroid, x);
        lo = lo.cwiseMin(s);
        hi = hi.cwiseMax(s);
      }
    }
    if (lo.x() <= hi.x()) {
      const double m = c.frame_margin;
      const double size[2] = {static_cast<double>(truth.width), static_cast<double>(truth.height)};
      Vec2d shift = Vec2d::Zero();
      for (int a = 0; a < 2; ++a) {
        if (hi[a] - lo[a] > size[a] - 1 - 2 * m)
          shift[a] = 0.5 * (size[a] - 1) - 0.5 * (lo[a] + hi[a]);
        else if (lo[a] < m)
          shift[a] = m - lo[a];
        else if (hi[a] > size[a] - 1 - m)
          shift[a] = size[a] - 1 - m - hi[a];
      }
      if (shift.squaredNorm() > 0) {
        const Vec2d d = shift / pose.scale;
        for (Eigen::VectorXd& q : pose.layers)
          for (Eigen::Index k = 0; k + 2 < q.size(); k += 3) {
            q[k + 1] += d.x();
            q[k + 2] += d.y();
          }
      }
    }
  }
  return pose;
}

/// The pose the controls describe (see the file comment).
/// @param truth  a built puppet (meshes and weights are used for the joints of
///               multi-handle layers and for keeping inside the frame)
inline Pose pose_from_controls(const Puppet& truth, const PoseControls& c) {
  return pose_from_controls(truth, c, detail::synth::make_rig(truth));
}

/// Random controls within the ranges: hinge rotations uniform in ±limb, per
/// branch of each multi-handle layer a total bend spread evenly over its bones
/// (with a little noise per bone), body rotation, translation and scale.
inline PoseControls random_controls(const Puppet& truth, std::mt19937_64& rng, const PoseRanges& ranges,
                                    const detail::synth::Rig& rig) {
  using namespace detail::synth;
  auto u = [&](double a, double b) { return uniform(rng, a, b); };
  PoseControls c;
  c.frame_margin = ranges.frame_margin;
  c.scale = u(ranges.scale_min, ranges.scale_max);
  c.body_rotation = u(-ranges.body_rotation, ranges.body_rotation);
  c.translation = Vec2d(u(-ranges.translation, ranges.translation), u(-ranges.translation, ranges.translation));
  c.joint_rotation.assign(truth.layers.size(), 0.0);
  c.bend.resize(truth.layers.size());
  for (int l = 0; l < truth.layer_count(); ++l) {
    const Rig::LayerRig& r = rig.layers[l];
    c.joint_rotation[l] = u(-ranges.limb, ranges.limb);
    const int nh = truth.layers[l].handle_count();
    c.bend[l].assign(nh, 0.0);
    if (nh <= 1) continue;
    std::vector<int> branch_depth(nh, 1);
    for (int k = 0; k < nh; ++k)
      if (r.branch[k] >= 0) branch_depth[r.branch[k]] = std::max(branch_depth[r.branch[k]], r.depth[k]);
    std::vector<double> total(nh, 0.0);
    for (int k = 0; k < nh; ++k)
      if (r.branch[k] == k) total[k] = u(-1, 1) * ranges.limb * std::min(ranges.bend, 0.3 * branch_depth[k]);
    for (int k = 0; k < nh; ++k) {
      if (r.branch[k] < 0) continue;
      const double D = branch_depth[r.branch[k]];
      c.bend[l][k] = total[r.branch[k]] / D + u(-1, 1) * 0.1 * ranges.limb / D;
    }
  }
  return c;
}

inline PoseControls random_controls(const Puppet& truth, std::mt19937_64& rng, const PoseRanges& ranges = {}) {
  return random_controls(truth, rng, ranges, detail::synth::make_rig(truth));
}

/// A random pose of a built puppet (see the file comment for the kinematics).
inline Pose random_pose(const Puppet& truth, std::mt19937_64& rng, const PoseRanges& ranges = {}) {
  const detail::synth::Rig rig = detail::synth::make_rig(truth);
  return pose_from_controls(truth, random_controls(truth, rng, ranges, rig), rig);
}

/// Linear interpolation of controls (same puppet).
inline PoseControls lerp_controls(const PoseControls& a, const PoseControls& b, double t) {
  PoseControls c = a;
  c.scale = a.scale + t * (b.scale - a.scale);
  c.body_rotation = a.body_rotation + t * (b.body_rotation - a.body_rotation);
  c.translation = a.translation + t * (b.translation - a.translation);
  for (std::size_t i = 0; i < c.joint_rotation.size() && i < b.joint_rotation.size(); ++i)
    c.joint_rotation[i] = a.joint_rotation[i] + t * (b.joint_rotation[i] - a.joint_rotation[i]);
  for (std::size_t l = 0; l < c.bend.size() && l < b.bend.size(); ++l)
    for (std::size_t k = 0; k < c.bend[l].size() && k < b.bend[l].size(); ++k)
      c.bend[l][k] = a.bend[l][k] + t * (b.bend[l][k] - a.bend[l][k]);
  return c;
}

/// `frames` poses from one seed. key_spacing = 1: independent random poses;
/// key_spacing = n > 1: random key poses every n frames with the frames in
/// between interpolated linearly in the controls (a smooth walk, as
/// in-betweens are drawn). Deterministic in (truth, seed, frames, ranges, key_spacing).
inline std::vector<Pose> random_sequence(const Puppet& truth, std::uint64_t seed, int frames,
                                         const PoseRanges& ranges = {}, int key_spacing = 1) {
  std::mt19937_64 rng(seed);
  std::vector<Pose> out;
  if (frames <= 0) return out;
  out.reserve(static_cast<std::size_t>(frames));
  const detail::synth::Rig rig = detail::synth::make_rig(truth);
  if (key_spacing <= 1) {
    for (int f = 0; f < frames; ++f)
      out.push_back(pose_from_controls(truth, random_controls(truth, rng, ranges, rig), rig));
    return out;
  }
  std::vector<PoseControls> keys;
  for (int i = 0; i <= (frames - 1) / key_spacing + 1; ++i) keys.push_back(random_controls(truth, rng, ranges, rig));
  for (int f = 0; f < frames; ++f) {
    const std::size_t i = static_cast<std::size_t>(f / key_spacing);
    out.push_back(
        pose_from_controls(truth, lerp_controls(keys[i], keys[i + 1], double(f % key_spacing) / key_spacing), rig));
  }
  return out;
}

}  // namespace lpuppet
