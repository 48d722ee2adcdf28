#pragma once
/// @file lbs.hpp
/// Linear blend skinning P(Θ, x) (docs/method.md §2), templated on the scalar so that
/// dual numbers flow through it:
///   T_i(x) = R(θ_i)(x − h_i) + h_i + t_i,   x' = Σ_i w_i(x) T_i(x),
/// then the global scale x'' = c + s (x' − c).
#include <Eigen/Core>
#include <vector>

#include "../core/geometry.hpp"
#include "mesh.hpp"
#include "pose.hpp"
#include "puppet.hpp"

namespace lpuppet {

/// T_i(x) for one handle. @param params  θ, tx, ty of the handle
template <class T>
Vec2<T> handle_transform(const T* params, const Vec2d& handle, const Vec2<T>& x) {
  const Vec2<T> h = handle.cast<T>();
  return rotate<T>(params[0], x - h) + h + Vec2<T>(params[1], params[2]);
}

/// x' = Σ_i w_i T_i(x) for a point with known weights.
/// @param params   3 * #handles parameters of the layer
/// @param weights  #handles weights of the point, summing to one
template <class T, class DerivedW>
Vec2<T> blend(const T* params, const std::vector<Vec2d>& handles, const Eigen::MatrixBase<DerivedW>& weights,
              const Vec2d& x) {
  Vec2<T> out(T(0), T(0));
  const Vec2<T> xt = x.cast<T>();
  for (std::size_t i = 0; i < handles.size(); ++i) {
    const double w = weights(static_cast<Eigen::Index>(i));
    if (w == 0.0) continue;
    out += T(w) * handle_transform<T>(params + 3 * i, handles[i], xt);
  }
  return out;
}

/// Skinned positions of all mesh vertices of a layer.
/// @param params  3 * #handles
/// @param out     #V by 2
template <class T>
void skin_vertices(const Layer& layer, const T* params, Eigen::Matrix<T, Eigen::Dynamic, 2>& out) {
  const int nv = layer.mesh.vertex_count();
  out.resize(nv, 2);
  for (int v = 0; v < nv; ++v) {
    const Vec2<T> p = blend<T>(params, layer.handles, layer.weights.row(v).transpose(), layer.mesh.vertex(v));
    out(v, 0) = p.x();
    out(v, 1) = p.y();
  }
}

/// Skinned position of a point given by its face and barycentric coordinates
/// (the affine map of that face; for an off-mesh point its extension).
template <class T>
Vec2<T> skin_point(const Layer& layer, const T* params, const MeshPoint& mp) {
  Vec2<T> out(T(0), T(0));
  for (int k = 0; k < 3; ++k) {
    const int v = layer.mesh.F(mp.face, k);
    out += T(mp.bary[k]) * blend<T>(params, layer.handles, layer.weights.row(v).transpose(), layer.mesh.vertex(v));
  }
  return out;
}

/// The global scale about the puppet's centroid: x'' = c + s (x' − c).
template <class T>
Vec2<T> apply_scale(const T& s, const Vec2d& c, const Vec2<T>& x) {
  const Vec2<T> ct = c.cast<T>();
  return ct + s * (x - ct);
}

/// Posed vertices of every layer (double), with the global scale applied.
inline std::vector<Eigen::MatrixX2d> posed_vertices(const Puppet& puppet, const Pose& pose) {
  std::vector<Eigen::MatrixX2d> out(puppet.layers.size());
  for (int l = 0; l < puppet.layer_count(); ++l) {
    Eigen::Matrix<double, Eigen::Dynamic, 2> v;
    skin_vertices<double>(puppet.layers[l], pose.layers[l].data(), v);
    for (int i = 0; i < v.rows(); ++i) {
      const Vec2d p = apply_scale<double>(pose.scale, puppet.centroid, v.row(i).transpose());
      v.row(i) = p.transpose();
    }
    out[l] = v;
  }
  return out;
}

}  // namespace lpuppet
