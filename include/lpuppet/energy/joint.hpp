#pragma once
/// @file joint.hpp
/// E_joint (docs/method.md §3): for each joint j of a layer to its parent,
/// ‖P_parent(Θ, j) − P_child(Θ, j)‖²; for a welded joint the compared vectors
/// are [x, y, r·θ], θ the local rotation of each skinned layer at the joint
/// (Σ_i w_i(j) θ_i) and r = 10 % of the child's bounding-box diagonal [choice].
/// The term is the mean over the joints. It is zero when the joint holds and
/// does not change under a common motion of parent and child.
#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "../model/puppet.hpp"
#include "../solve/problem.hpp"
#include "chained_cost.hpp"

namespace lpuppet {

/// Element: q = (parent x, y, angle, child x, y, angle) → 3 residuals (the
/// third zero for a hinge).
struct JointElement {
  bool welded = false;
  double radius = 1.0;      ///< r, pixels
  double sqrt_weight = 1.0;

  template <class T>
  bool operator()(const T* q, T* r) const {
    const T w(sqrt_weight);
    r[0] = w * (q[0] - q[3]);
    r[1] = w * (q[1] - q[4]);
    r[2] = welded ? w * T(radius) * (q[2] - q[5]) : T(0);
    return true;
  }
};

/// Bounding-box diagonal of a layer's opaque pixels.
inline double opaque_diagonal(const Layer& layer) {
  int x0 = layer.alpha.width, y0 = layer.alpha.height, x1 = -1, y1 = -1;
  for (int y = 0; y < layer.alpha.height; ++y)
    for (int x = 0; x < layer.alpha.width; ++x)
      if (opaque(layer.alpha, x, y)) {
        x0 = std::min(x0, x), x1 = std::max(x1, x);
        y0 = std::min(y0, y), y1 = std::max(y1, y);
      }
  return x1 < 0 ? 0.0 : std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0);
}

/// The joint element and its two skinned points (parent block 0, child block 1).
struct JointTerm {
  JointElement element;
  std::array<SkinnedPoint, 2> points;
};

inline std::vector<JointTerm> joint_terms(const Puppet& puppet, int child, double weight_each) {
  const Layer& c = puppet.layers[child];
  std::vector<JointTerm> out;
  if (c.parent < 0 || c.joints.empty()) return out;
  const Layer& p = puppet.layers[c.parent];
  const MeshLocator lp(p.mesh), lc(c.mesh);
  const double radius = 0.1 * opaque_diagonal(c);
  for (const Joint& j : c.joints) {
    JointTerm t;
    t.element.welded = j.type == JointType::welded;
    t.element.radius = radius;
    t.element.sqrt_weight = std::sqrt(weight_each);
    t.points = {make_skinned_point(p, lp, j.at, 0, false), make_skinned_point(c, lc, j.at, 1, false)};
    out.push_back(t);
  }
  return out;
}

/// E_joint of a layer to its parent at a pose (mean over its joints; 0 without joints).
inline double joint_energy(const Puppet& puppet, const Pose& pose, int child) {
  const std::vector<JointTerm> terms = joint_terms(puppet, child, 1.0);
  if (terms.empty()) return 0.0;
  const Layer& c = puppet.layers[child];
  double sum = 0;
  for (const JointTerm& t : terms) {
    const Eigen::Vector3d a = skinned_pose<double>(t.points[0], puppet.layers[c.parent].handles, pose.layers[c.parent].data());
    const Eigen::Vector3d b = skinned_pose<double>(t.points[1], c.handles, pose.layers[child].data());
    std::array<double, 6> q = {a[0], a[1], a[2], b[0], b[1], b[2]};
    double r[3];
    t.element(q.data(), r);
    sum += r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
  }
  return sum / static_cast<double>(terms.size());
}

/// Adds τ_joint E_joint of a layer to its parent. Hold the parent's block
/// constant (Problem::set_parameter_block_constant) to solve the child alone.
inline void add_joint_residuals(Problem& problem, const Puppet& puppet, int child, double* parent_params,
                                double* child_params, double tau = 1.0) {
  const Layer& c = puppet.layers[child];
  if (c.parent < 0 || c.joints.empty()) return;
  const std::vector<LayerBlock> blocks = {LayerBlock{&puppet.layers[c.parent].handles}, LayerBlock{&c.handles}};
  for (const JointTerm& t : joint_terms(puppet, child, 2.0 * tau / static_cast<double>(c.joints.size())))
    problem.add_residual_block(std::make_shared<ChainedCost<JointElement, 2, 3>>(t.element, t.points, blocks),
                               nullptr, parent_params, child_params);
}

}  // namespace lpuppet
