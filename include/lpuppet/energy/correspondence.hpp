#pragma once
/// @file correspondence.hpp
/// E_corrs (docs/method.md §3): Σ_q ω(q, corr q) ‖P(Θ, q) − corr(q)‖², q reference
/// points of the layer, P including the global scale (docs/method.md §2); the mean over
/// the correspondences.
#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "../model/puppet.hpp"
#include "../solve/loss.hpp"
#include "../solve/problem.hpp"
#include "chained_cost.hpp"

namespace lpuppet {

/// A sparse correspondence: a reference point of a layer, where it should land, and its weight ω.
struct Correspondence {
  int layer = 0;
  Vec2d reference = Vec2d::Zero();
  Vec2d target = Vec2d::Zero();
  double weight = 1.0;
};

/// Element: one scaled point → two residuals √w (P − target).
struct CorrespondenceElement {
  static constexpr int kPointValues = 2;  ///< reads (x, y), not the angle
  Vec2d target = Vec2d::Zero();
  double sqrt_weight = 1.0;
  template <class T>
  bool operator()(const T* q, T* r) const {
    r[0] = T(sqrt_weight) * (q[0] - T(target.x()));
    r[1] = T(sqrt_weight) * (q[1] - T(target.y()));
    return true;
  }
};

/// E_corrs of a layer's correspondences at a pose (mean; 0 without any).
inline double correspondence_energy(const Puppet& puppet, const Pose& pose, const std::vector<Correspondence>& corrs) {
  if (corrs.empty()) return 0.0;
  std::vector<MeshLocator> loc;
  for (const Layer& l : puppet.layers) loc.emplace_back(l.mesh);
  double sum = 0;
  for (const Correspondence& c : corrs) {
    const Layer& l = puppet.layers[c.layer];
    const SkinnedPoint p = make_skinned_point(l, loc[c.layer], c.reference);
    const Eigen::Vector3d v = skinned_pose<double>(p, l.handles, pose.layers[c.layer].data());
    const Vec2d x = apply_scale<double>(pose.scale, puppet.centroid, Vec2d(v[0], v[1]));
    sum += c.weight * (x - c.target).squaredNorm();
  }
  return sum / static_cast<double>(corrs.size());
}

/// Adds the share of τ_corrs E_corrs (the mean over all `corrs`, docs/method.md §3) that the correspondences of one layer carry.
/// @param scale  the global scale's parameter block (1 value), or null to keep s = 1
inline void add_correspondence_residuals(Problem& problem, const Puppet& puppet, int layer, const MeshLocator& locator,
                                         double* params, double* scale, const std::vector<Correspondence>& corrs,
                                         double tau = 1.0, double loss_scale_px = 0) {
  std::vector<const Correspondence*> mine;
  for (const Correspondence& c : corrs)
    if (c.layer == layer && c.weight > 0) mine.push_back(&c);
  if (mine.empty()) return;
  const Layer& l = puppet.layers[layer];
  const std::vector<LayerBlock> blocks = {LayerBlock{&l.handles}};
  // The residual is √(2τω/n)(P − corr): a Cauchy scale of s px on it is s·√(2τω/n).
  auto loss_for = [&](double sqrt_weight) -> std::shared_ptr<const LossFunction> {
    if (loss_scale_px <= 0) return nullptr;
    return std::make_shared<CauchyLoss>(loss_scale_px * sqrt_weight);
  };
  for (const Correspondence* c : mine) {
    CorrespondenceElement e;
    e.target = c->target;
    e.sqrt_weight = std::sqrt(2.0 * tau * c->weight / static_cast<double>(corrs.size()));
    std::array<SkinnedPoint, 1> pts = {make_skinned_point(l, locator, c->reference)};
    auto cost = std::make_shared<ChainedCost<CorrespondenceElement, 1, 2>>(e, pts, blocks, scale != nullptr,
                                                                             puppet.centroid);
    if (scale)
      problem.add_residual_block(cost, loss_for(e.sqrt_weight), params, scale);
    else
      problem.add_residual_block(cost, loss_for(e.sqrt_weight), params);
  }
}

}  // namespace lpuppet
