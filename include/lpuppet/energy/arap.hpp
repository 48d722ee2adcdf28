#pragma once
/// @file arap.hpp
/// E_arap (paper Eq. 10, SPEC §2.2): per face f of a layer, with λ, γ the
/// singular values of its 2×2 deformation gradient F,
///   E_f = λ² + λ⁻² + γ² + γ⁻² = ‖F‖² (1 + 1/det(F)²),
/// minimal (= 4) exactly for rotations, infinite for an inverted face.
/// Without an SVD it splits into three squares (F = [a b; c d], J = det F > 0):
///   E_f − 4 = ((a − d)² + (b + c)²)(1 + 1/J²) + 2 (√J − 1/√J)²,
/// the residuals a least-squares solver needs. The term is the rest-area
/// weighted mean over the faces [choice, SPEC §2.2].
#include <Eigen/Core>
#include <Eigen/LU>
#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "../model/puppet.hpp"
#include "../solve/problem.hpp"
#include "chained_cost.hpp"

namespace lpuppet {

/// E_f of a deformation gradient (+inf when det F ≤ 0).
template <class T>
T arap_face_energy(const Eigen::Matrix<T, 2, 2>& F) {
  const T J = F.determinant();
  if (!(J > T(0))) return T(std::numeric_limits<double>::infinity());
  const T n2 = F.squaredNorm();
  return n2 + n2 / (J * J);
}

/// The deformation gradient of a face: deformed edges times inverse rest edges.
/// @param rest_inverse  inverse of [x1 − x0, x2 − x0] at rest
template <class T>
Eigen::Matrix<T, 2, 2> deformation_gradient(const T* q0, const T* q1, const T* q2, const Eigen::Matrix2d& rest_inverse) {
  Eigen::Matrix<T, 2, 2> D;
  D << q1[0] - q0[0], q2[0] - q0[0], q1[1] - q0[1], q2[1] - q0[1];
  return D * rest_inverse.cast<T>();
}

/// Element: three points (x, y, angle each) → three residuals whose squares sum
/// to weight · (E_f − 4). Returns false for an inverted face (the step is rejected).
struct ArapElement {
  Eigen::Matrix2d rest_inverse = Eigen::Matrix2d::Identity();
  double sqrt_weight = 1.0;

  template <class T>
  bool operator()(const T* q, T* r) const {
    using std::sqrt;
    const Eigen::Matrix<T, 2, 2> F = deformation_gradient<T>(q, q + 3, q + 6, rest_inverse);
    const T J = F(0, 0) * F(1, 1) - F(0, 1) * F(1, 0);
    if (!(J > T(0))) return false;
    const T s = sqrt(T(1) + T(1) / (J * J)) * T(sqrt_weight);
    r[0] = (F(0, 0) - F(1, 1)) * s;
    r[1] = (F(0, 1) + F(1, 0)) * s;
    r[2] = T(std::sqrt(2.0) * sqrt_weight) * (J - T(1)) / sqrt(J);
    return true;
  }

  /// From the rest triangle; weight multiplies the face's energy.
  static ArapElement from_rest(const Vec2d& x0, const Vec2d& x1, const Vec2d& x2, double weight) {
    ArapElement e;
    Eigen::Matrix2d D;
    D << x1.x() - x0.x(), x2.x() - x0.x(), x1.y() - x0.y(), x2.y() - x0.y();
    e.rest_inverse = D.inverse();
    e.sqrt_weight = std::sqrt(weight);
    return e;
  }
};

/// Rest areas of a layer's faces.
inline Eigen::VectorXd face_areas(const Mesh& mesh) {
  Eigen::VectorXd a(mesh.face_count());
  for (int f = 0; f < mesh.face_count(); ++f)
    a[f] = 0.5 * orient2d<double>(mesh.vertex(mesh.F(f, 0)), mesh.vertex(mesh.F(f, 1)), mesh.vertex(mesh.F(f, 2)));
  return a;
}

/// E_arap of one layer at its posed vertices (#V by 2): the area-weighted mean of E_f.
inline double arap_energy(const Layer& layer, const Eigen::MatrixX2d& posed) {
  const Eigen::VectorXd area = face_areas(layer.mesh);
  double sum = 0;
  for (int f = 0; f < layer.mesh.face_count(); ++f) {
    const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
    Eigen::Matrix2d D, R;
    D << posed(j, 0) - posed(i, 0), posed(k, 0) - posed(i, 0), posed(j, 1) - posed(i, 1), posed(k, 1) - posed(i, 1);
    R << layer.mesh.V(j, 0) - layer.mesh.V(i, 0), layer.mesh.V(k, 0) - layer.mesh.V(i, 0),
        layer.mesh.V(j, 1) - layer.mesh.V(i, 1), layer.mesh.V(k, 1) - layer.mesh.V(i, 1);
    sum += area[f] * arap_face_energy<double>(D * R.inverse());
  }
  return sum / area.sum();
}

/// Whether every face of a layer keeps det F > 0 at its posed vertices.
inline bool no_inverted_face(const Layer& layer, const Eigen::MatrixX2d& posed) {
  for (int f = 0; f < layer.mesh.face_count(); ++f)
    if (!(orient2d<double>(posed.row(layer.mesh.F(f, 0)).transpose(), posed.row(layer.mesh.F(f, 1)).transpose(),
                           posed.row(layer.mesh.F(f, 2)).transpose()) > 0))
      return false;
  return true;
}

/// Adds τ_arap E_arap of a layer (one residual block a face, area-weighted mean).
/// @param params  the layer's 3·#handles parameters (a parameter block of the problem)
/// A rigid layer (one handle) has E_arap ≡ 4 and adds nothing.
inline void add_arap_residuals(Problem& problem, const Layer& layer, double* params, double tau = 1.0) {
  if (layer.handle_count() <= 1 || layer.mesh.face_count() == 0) return;
  const Eigen::VectorXd area = face_areas(layer.mesh);
  const double total = area.sum();
  const std::vector<LayerBlock> blocks = {LayerBlock{&layer.handles}};
  for (int f = 0; f < layer.mesh.face_count(); ++f) {
    const int v[3] = {layer.mesh.F(f, 0), layer.mesh.F(f, 1), layer.mesh.F(f, 2)};
    // ½ Σ r² is the solver's cost: weight 2 τ a_f / A so that Σ r² = 2 τ (E − 4).
    const ArapElement e =
        ArapElement::from_rest(layer.mesh.vertex(v[0]), layer.mesh.vertex(v[1]), layer.mesh.vertex(v[2]),
                               2.0 * tau * area[f] / total);
    std::array<SkinnedPoint, 3> pts = {make_vertex_point(layer, v[0]), make_vertex_point(layer, v[1]),
                                       make_vertex_point(layer, v[2])};
    problem.add_residual_block(std::make_shared<ChainedCost<ArapElement, 3, 3>>(e, pts, blocks), nullptr, params);
  }
}

}  // namespace lpuppet
