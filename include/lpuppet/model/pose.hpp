#pragma once
/// @file pose.hpp
/// Θ: per layer, [θ, tx, ty] for each handle (docs/method.md §2), and the global scale s.
#include <Eigen/Core>
#include <vector>

#include "puppet.hpp"

namespace lpuppet {

struct Pose {
  double scale = 1.0;                  ///< global scale s about Puppet::centroid
  std::vector<Eigen::VectorXd> layers; ///< per layer, 3 * #handles: θ0, tx0, ty0, θ1, ...

  /// The reference pose: every handle at rest, s = 1.
  static Pose reference(const Puppet& p) {
    Pose pose;
    pose.layers.reserve(p.layers.size());
    for (const Layer& l : p.layers) pose.layers.push_back(Eigen::VectorXd::Zero(l.parameter_count()));
    return pose;
  }
  bool fits(const Puppet& p) const {
    if (layers.size() != p.layers.size()) return false;
    for (std::size_t i = 0; i < layers.size(); ++i)
      if (layers[i].size() != p.layers[i].parameter_count()) return false;
    return true;
  }
};

}  // namespace lpuppet
