#pragma once
/// @file skinned_point.hpp
/// A reference point of a layer, followed through LBS (docs/method.md §2): its blended
/// handle weights, so that P(Θ, x) = Σ_i w_i(x) T_i(x) and the local angle
/// Σ_i w_i(x) θ_i can be evaluated with their derivatives.
#include <Eigen/Core>
#include <vector>

#include "../core/dual.hpp"
#include "../model/lbs.hpp"
#include "../model/mesh.hpp"
#include "../model/puppet.hpp"

namespace lpuppet {

struct SkinnedPoint {
  Vec2d rest = Vec2d::Zero();   ///< reference position x
  int block = 0;                ///< which parameter block (layer) of a cost it moves with
  std::vector<int> handles;     ///< handles with a non-zero weight at x
  std::vector<double> weights;  ///< their weights w_i(x) (barycentric blend of vertex weights)
  bool scaled = true;           ///< apply the global scale (colour, correspondences) or not (ARAP, joints)
};

/// The skinned point of a layer at reference position x (located on its mesh;
/// off the mesh: the affine extension of the nearest face, docs/method.md §2).
inline SkinnedPoint make_skinned_point(const Layer& layer, const MeshLocator& locator, const Vec2d& x,
                                       int block = 0, bool scaled = true) {
  SkinnedPoint p;
  p.rest = x;
  p.block = block;
  p.scaled = scaled;
  const int k = layer.handle_count();
  if (k == 1) {
    p.handles = {0};
    p.weights = {1.0};
    return p;
  }
  const MeshPoint mp = locator.locate(x);
  Eigen::VectorXd w = Eigen::VectorXd::Zero(k);
  if (mp.face >= 0)
    for (int c = 0; c < 3; ++c) w += mp.bary[c] * layer.weights.row(layer.mesh.F(mp.face, c)).transpose();
  for (int i = 0; i < k; ++i)
    if (w[i] != 0.0) {
      p.handles.push_back(i);
      p.weights.push_back(w[i]);
    }
  return p;
}

/// The skinned point of mesh vertex v (exact vertex weights).
inline SkinnedPoint make_vertex_point(const Layer& layer, int v, int block = 0, bool scaled = false) {
  SkinnedPoint p;
  p.rest = layer.mesh.vertex(v);
  p.block = block;
  p.scaled = scaled;
  for (int i = 0; i < layer.handle_count(); ++i)
    if (layer.weights(v, i) != 0.0) {
      p.handles.push_back(i);
      p.weights.push_back(layer.weights(v, i));
    }
  return p;
}

/// Position (x, y) and local angle of a skinned point, templated on the scalar
/// (params: the block's 3·#handles parameters). Without global scale.
template <class T>
Eigen::Matrix<T, 3, 1> skinned_pose(const SkinnedPoint& p, const std::vector<Vec2d>& handles, const T* params) {
  Eigen::Matrix<T, 3, 1> out(T(0), T(0), T(0));
  const Vec2<T> x = p.rest.cast<T>();
  for (std::size_t k = 0; k < p.handles.size(); ++k) {
    const int i = p.handles[k];
    const T w(p.weights[k]);
    const Vec2<T> t = handle_transform<T>(params + 3 * i, handles[i], x);
    out[0] += w * t.x();
    out[1] += w * t.y();
    out[2] += w * params[3 * i];
  }
  return out;
}

/// The same with its Jacobian: q = (x, y, angle), dq (3 by 3·#handles,
/// non-zero only in the columns of the point's handles), by Dual<double, 3> per handle.
inline Eigen::Vector3d skinned_pose_jacobian(const SkinnedPoint& p, const std::vector<Vec2d>& handles,
                                             const double* params, Eigen::Ref<Eigen::MatrixXd> dq) {
  using D3 = Dual<double, 3>;
  Eigen::Vector3d q = Eigen::Vector3d::Zero();
  dq.setZero();
  const Vec2<D3> x(D3(p.rest.x()), D3(p.rest.y()));
  for (std::size_t k = 0; k < p.handles.size(); ++k) {
    const int i = p.handles[k];
    const double w = p.weights[k];
    const D3 h[3] = {D3::variable(params[3 * i], 0), D3::variable(params[3 * i + 1], 1),
                     D3::variable(params[3 * i + 2], 2)};
    const Vec2<D3> t = handle_transform<D3>(h, handles[i], x);
    q[0] += w * t.x().a;
    q[1] += w * t.y().a;
    q[2] += w * params[3 * i];
    dq.block<1, 3>(0, 3 * i) = w * t.x().v.transpose();
    dq.block<1, 3>(1, 3 * i) = w * t.y().v.transpose();
    dq(2, 3 * i) = w;
  }
  return q;
}

}  // namespace lpuppet
