#pragma once
/// @file arap.hpp
/// E_arap (paper Eq. 10, docs/method.md §3): per face f of a layer, with λ, γ the
/// singular values of its 2×2 deformation gradient F,
///   E_f = λ² + λ⁻² + γ² + γ⁻² = ‖F‖² (1 + 1/det(F)²),
/// minimal (= 4) exactly for rotations, infinite for an inverted face.
/// Without an SVD it splits into three squares (F = [a b; c d], J = det F > 0):
///   E_f − 4 = ((a − d)² + (b + c)²)(1 + 1/J²) + 2 (√J − 1/√J)²,
/// the residuals a least-squares solver needs. The term is the rest-area
/// weighted mean over the faces [choice, docs/method.md §3].
#include <Eigen/Core>
#include <Eigen/LU>
#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "../core/dual.hpp"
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

/// τ_arap E_arap of a whole layer as one residual block (3 residuals a face):
/// the posed vertices and their derivatives by the handle parameters are
/// computed once per evaluation (LBS is linear in the vertex weights), then
/// each face's ArapElement runs on Dual<double, 6> over its three vertices
/// and is chained, J_f = ∂r/∂q · ∂q/∂Θ. Same residuals as one ChainedCost a
/// face, without the per-face skinning.
class BatchedArapCost : public CostFunction {
 public:
  BatchedArapCost(const Layer& layer, double tau) : layer_(layer) {
    const Eigen::VectorXd area = face_areas(layer.mesh);
    const double total = area.sum();
    for (int f = 0; f < layer.mesh.face_count(); ++f)
      elements_.push_back(ArapElement::from_rest(layer.mesh.vertex(layer.mesh.F(f, 0)),
                                                 layer.mesh.vertex(layer.mesh.F(f, 1)),
                                                 layer.mesh.vertex(layer.mesh.F(f, 2)), 2.0 * tau * area[f] / total));
    num_residuals_ = 3 * layer.mesh.face_count();
    block_sizes_ = {layer.parameter_count()};
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const double* p = parameters[0];
    const int V = layer_.mesh.vertex_count(), K = layer_.handle_count(), P = 3 * K;
    const bool want_j = jacobians && jacobians[0];
    // Posed vertices q_v = Σ_i w_vi (R(θ_i)(x_v − h_i) + h_i + t_i) and ∂q_v/∂Θ (2 by P each).
    Eigen::MatrixX2d q(V, 2);
    Eigen::MatrixXd dq;
    if (want_j) dq.setZero(2 * V, P);
    for (int v = 0; v < V; ++v) {
      const Vec2d x = layer_.mesh.vertex(v);
      Vec2d sum = Vec2d::Zero();
      for (int i = 0; i < K; ++i) {
        const double w = layer_.weights(v, i);
        if (w == 0) continue;
        const double c = std::cos(p[3 * i]), s = std::sin(p[3 * i]);
        const Vec2d d = x - layer_.handles[i];
        const Vec2d r(c * d.x() - s * d.y(), s * d.x() + c * d.y());
        sum += w * (r + layer_.handles[i] + Vec2d(p[3 * i + 1], p[3 * i + 2]));
        if (want_j) {
          dq(2 * v, 3 * i) = -w * r.y();  // ∂R(θ)d/∂θ = (−(R d)_y, (R d)_x)
          dq(2 * v + 1, 3 * i) = w * r.x();
          dq(2 * v, 3 * i + 1) = w;
          dq(2 * v + 1, 3 * i + 2) = w;
        }
      }
      q.row(v) = sum.transpose();
    }
    using D6 = Dual<double, 6>;
    for (int f = 0; f < layer_.mesh.face_count(); ++f) {
      const int vi[3] = {layer_.mesh.F(f, 0), layer_.mesh.F(f, 1), layer_.mesh.F(f, 2)};
      double* r = residuals + 3 * f;
      if (!want_j) {
        const double pts[9] = {q(vi[0], 0), q(vi[0], 1), 0, q(vi[1], 0), q(vi[1], 1), 0, q(vi[2], 0), q(vi[2], 1), 0};
        if (!elements_[static_cast<std::size_t>(f)](pts, r)) return false;
        continue;
      }
      D6 pts[9];
      for (int k = 0; k < 3; ++k) {
        pts[3 * k] = D6::variable(q(vi[k], 0), 2 * k);
        pts[3 * k + 1] = D6::variable(q(vi[k], 1), 2 * k + 1);
        pts[3 * k + 2] = D6(0.0);
      }
      D6 out[3];
      if (!elements_[static_cast<std::size_t>(f)](pts, out)) return false;
      for (int j = 0; j < 3; ++j) {
        r[j] = out[j].a;
        double* row = jacobians[0] + static_cast<std::size_t>(3 * f + j) * P;
        for (int c = 0; c < P; ++c) {
          double acc = 0;
          for (int k = 0; k < 3; ++k) acc += out[j].v[2 * k] * dq(2 * vi[k], c) + out[j].v[2 * k + 1] * dq(2 * vi[k] + 1, c);
          row[c] = acc;
        }
      }
    }
    return true;
  }

 private:
  const Layer& layer_;
  std::vector<ArapElement> elements_;
};

/// Adds τ_arap E_arap of a layer (one residual block a face, area-weighted mean).
/// @param params  the layer's 3·#handles parameters (a parameter block of the problem)
/// A rigid layer (one handle) has E_arap ≡ 4 and adds nothing.
/// @param batched  one BatchedArapCost for the layer (default) instead of one block a face
inline void add_arap_residuals(Problem& problem, const Layer& layer, double* params, double tau = 1.0,
                               bool batched = true) {
  if (layer.handle_count() <= 1 || layer.mesh.face_count() == 0) return;
  if (batched) {
    problem.add_residual_block(std::make_shared<BatchedArapCost>(layer, tau), nullptr, params);
    return;
  }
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
