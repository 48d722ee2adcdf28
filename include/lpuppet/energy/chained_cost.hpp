#pragma once
/// @file chained_cost.hpp
/// The residual of an element energy over a few skinned points, differentiated
/// in two stages: the element by Dual<double, 3·#points> over the points'
/// (x, y, angle), LBS by Dual<double, 3> per handle; the chain rule joins them.
/// The dual size stays small however many handles a layer has (TinyAD-style
/// element-wise differentiation), and the element functor is the same one that
/// ElementFunctor (below) hands to a Ceres-style AutoDiffCost unchanged.
///
/// An element is `template <class T> bool operator()(const T* q, T* r) const`
/// with q = (x_0, y_0, a_0, x_1, y_1, a_1, ...) the points' positions and
/// local angles (after the global scale for scaled points).
#include <Eigen/Core>
#include <array>
#include <type_traits>
#include <memory>
#include <utility>
#include <vector>

#include "../core/dual.hpp"
#include "../solve/cost.hpp"
#include "skinned_point.hpp"

namespace lpuppet {

/// How many of a point's (x, y, angle) an element reads: `Element::kPointValues`
/// (2: position only) or, by default, 3.
template <class Element, class = void>
struct PointValues { static constexpr int value = 3; };
template <class Element>
struct PointValues<Element, std::void_t<decltype(Element::kPointValues)>> {
  static constexpr int value = Element::kPointValues;
};
template <class Element>
constexpr int point_values() { return PointValues<Element>::value; }

/// What a cost needs of each parameter block: the layer's handles.
struct LayerBlock {
  const std::vector<Vec2d>* handles = nullptr;
  int size() const { return 3 * static_cast<int>(handles->size()); }
};

/// @tparam Element       the element energy functor
/// @tparam NumPoints     skinned points it reads
/// @tparam NumResiduals  residuals it writes
/// Parameter blocks: one per layer (LayerBlock), then the global scale s if
/// `with_scale` (1 value, about `centre`).
template <class Element, int NumPoints, int NumResiduals>
class ChainedCost : public CostFunction {
 public:
  ChainedCost(Element element, std::array<SkinnedPoint, NumPoints> points, std::vector<LayerBlock> layers,
              bool with_scale = false, Vec2d centre = Vec2d::Zero())
      : element_(std::move(element)), points_(std::move(points)), layers_(std::move(layers)),
        with_scale_(with_scale), centre_(centre) {
    num_residuals_ = NumResiduals;
    for (const LayerBlock& l : layers_) block_sizes_.push_back(l.size());
    if (with_scale_) block_sizes_.push_back(1);
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    constexpr int NQ = 3 * NumPoints;
    using Jet = Dual<double, NQ>;
    const double s = with_scale_ ? parameters[layers_.size()][0] : 1.0;
    std::array<double, NQ> q;
    std::array<Eigen::MatrixXd, NumPoints> dq;  // 3 by block size, before scale
    std::array<Eigen::Vector3d, NumPoints> raw;  // unscaled positions
    for (int k = 0; k < NumPoints; ++k) {
      const SkinnedPoint& p = points_[k];
      const LayerBlock& l = layers_[p.block];
      Eigen::Vector3d v;
      if (jacobians) {
        dq[k].resize(3, l.size());
        v = skinned_pose_jacobian(p, *l.handles, parameters[p.block], dq[k]);
      } else {
        v = skinned_pose<double>(p, *l.handles, parameters[p.block]);
      }
      if (p.scaled) {
        q[3 * k] = centre_.x() + s * (v[0] - centre_.x());
        q[3 * k + 1] = centre_.y() + s * (v[1] - centre_.y());
        q[3 * k + 2] = v[2];
        raw[k] = v;
      } else {
        q[3 * k] = v[0];
        q[3 * k + 1] = v[1];
        q[3 * k + 2] = v[2];
      }
    }
    if (!jacobians) return element_(q.data(), residuals);
    std::array<Jet, NQ> qj;
    for (int i = 0; i < NQ; ++i) qj[i] = Jet::variable(q[i], i);
    std::array<Jet, NumResiduals> r;
    if (!element_(qj.data(), r.data())) return false;
    for (int i = 0; i < NumResiduals; ++i) residuals[i] = r[i].a;
    for (std::size_t b = 0; b < block_sizes_.size(); ++b)
      if (jacobians[b]) std::fill(jacobians[b], jacobians[b] + NumResiduals * block_sizes_[b], 0.0);
    for (int k = 0; k < NumPoints; ++k) {
      const SkinnedPoint& p = points_[k];
      double* J = jacobians[p.block];
      const double ps = p.scaled ? s : 1.0;
      if (J) {
        const int n = block_sizes_[p.block];
        for (int i = 0; i < NumResiduals; ++i)
          for (std::size_t h = 0; h < p.handles.size(); ++h)
            for (int c = 3 * p.handles[h]; c < 3 * p.handles[h] + 3; ++c)
              J[i * n + c] += r[i].v[3 * k] * ps * dq[k](0, c) + r[i].v[3 * k + 1] * ps * dq[k](1, c) +
                              r[i].v[3 * k + 2] * dq[k](2, c);
      }
      if (with_scale_ && p.scaled && jacobians[layers_.size()]) {
        double* Js = jacobians[layers_.size()];
        for (int i = 0; i < NumResiduals; ++i)
          Js[i] += r[i].v[3 * k] * (raw[k][0] - centre_.x()) + r[i].v[3 * k + 1] * (raw[k][1] - centre_.y());
      }
    }
    return true;
  }

  const Element& element() const { return element_; }
  const std::array<SkinnedPoint, NumPoints>& points() const { return points_; }

 private:
  Element element_;
  std::array<SkinnedPoint, NumPoints> points_;
  std::vector<LayerBlock> layers_;
  bool with_scale_;
  Vec2d centre_;
};

/// Many single-point elements of one layer in one residual block (the colour
/// term has one a pixel): the per-block overhead of the solver is paid once a
/// batch. Parameter blocks: the layer, then the scale if `with_scale`.
template <class Element, int NumResiduals>
class BatchedPointCost : public CostFunction {
 public:
  BatchedPointCost(std::vector<Element> elements, std::vector<SkinnedPoint> points, const std::vector<Vec2d>* handles,
                   bool with_scale = false, Vec2d centre = Vec2d::Zero())
      : elements_(std::move(elements)), points_(std::move(points)), handles_(handles), with_scale_(with_scale),
        centre_(centre) {
    num_residuals_ = NumResiduals * static_cast<int>(points_.size());
    block_sizes_ = {3 * static_cast<int>(handles_->size())};
    if (with_scale_) block_sizes_.push_back(1);
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    // Elements that ignore the angle are differentiated in (x, y) only.
    constexpr int NV = point_values<Element>();
    using Jet = Dual<double, NV>;
    const double s = with_scale_ ? parameters[1][0] : 1.0;
    const int n = block_sizes_[0];
    const int nh = static_cast<int>(handles_->size());
    const double* params = parameters[0];
    double* J = jacobians ? jacobians[0] : nullptr;
    double* Js = jacobians && with_scale_ ? jacobians[1] : nullptr;
    if (J) std::fill(J, J + num_residuals_ * n, 0.0);
    // Per handle, once a batch: R(θ_i) and dR/dθ_i by a one-variable dual.
    std::vector<Rot> rot(static_cast<std::size_t>(nh));
    for (int i = 0; i < nh; ++i) {
      using std::cos;
      using std::sin;
      const Dual<double, 1> th = Dual<double, 1>::variable(params[3 * i], 0);
      const Dual<double, 1> c = cos(th), sn = sin(th);
      rot[i] = {c.a, sn.a, c.v[0], sn.v[0]};
    }
    for (std::size_t k = 0; k < points_.size(); ++k) {
      const SkinnedPoint& p = points_[k];
      double* r = residuals + NumResiduals * k;
      // P = Σ w_i (R_i (x − h_i) + h_i + t_i), a = Σ w_i θ_i, and their derivatives.
      double v[3] = {0, 0, 0};
      for (std::size_t m = 0; m < p.handles.size(); ++m) {
        const int i = p.handles[m];
        const double w = p.weights[m];
        const Vec2d d = p.rest - (*handles_)[i];
        const Rot& R = rot[i];
        v[0] += w * (R.c * d.x() - R.s * d.y() + (*handles_)[i].x() + params[3 * i + 1]);
        v[1] += w * (R.s * d.x() + R.c * d.y() + (*handles_)[i].y() + params[3 * i + 2]);
        v[2] += w * params[3 * i];
      }
      const double ps = p.scaled ? s : 1.0;
      const double q[3] = {p.scaled ? centre_.x() + s * (v[0] - centre_.x()) : v[0],
                           p.scaled ? centre_.y() + s * (v[1] - centre_.y()) : v[1], v[2]};
      if (!J && !Js) {
        if (!elements_[k](q, r)) return false;
        continue;
      }
      Jet qj[3];
      for (int c = 0; c < 3; ++c) qj[c] = c < NV ? Jet::variable(q[c], c) : Jet(q[c]);
      Jet rj[NumResiduals];
      if (!elements_[k](qj, rj)) return false;
      for (int i = 0; i < NumResiduals; ++i) {
        r[i] = rj[i].a;
        const double gx = rj[i].v[0] * ps, gy = rj[i].v[1] * ps;
        double ga = 0.0;
        if constexpr (NV > 2) ga = rj[i].v[2];
        if (J) {
          double* row = J + (NumResiduals * k + i) * n;
          for (std::size_t m = 0; m < p.handles.size(); ++m) {
            const int h = p.handles[m];
            const double w = p.weights[m];
            const Vec2d d = p.rest - (*handles_)[h];
            const Rot& R = rot[h];
            // ∂P/∂θ_h = w (dR/dθ) (x − h), ∂P/∂t_h = w I, ∂a/∂θ_h = w
            row[3 * h] += w * (gx * (R.dc * d.x() - R.ds * d.y()) + gy * (R.ds * d.x() + R.dc * d.y()) + ga);
            row[3 * h + 1] += w * gx;
            row[3 * h + 2] += w * gy;
          }
        }
        if (Js)
          Js[NumResiduals * k + i] =
              p.scaled ? rj[i].v[0] * (v[0] - centre_.x()) + rj[i].v[1] * (v[1] - centre_.y()) : 0.0;
      }
    }
    return true;
  }

 private:
  struct Rot {
    double c, s, dc, ds;  ///< cos θ, sin θ and their derivatives
  };
  std::vector<Element> elements_;
  std::vector<SkinnedPoint> points_;
  const std::vector<Vec2d>* handles_;
  bool with_scale_;
  Vec2d centre_;
};

/// The same residual as one Ceres-style functor over a single layer's
/// parameters (and the scale): `template <class T> bool operator()(const T*
/// params, [const T* scale,] T* r) const`, for AutoDiffCost, Ceres'
/// AutoDiffCostFunction, or a user's own solver.
template <class Element, int NumPoints>
struct ElementFunctor {
  Element element;
  std::array<SkinnedPoint, NumPoints> points;
  const std::vector<Vec2d>* handles;
  Vec2d centre = Vec2d::Zero();

  template <class T>
  bool operator()(const T* params, T* r) const {
    return eval(params, static_cast<const T*>(nullptr), r);
  }
  template <class T>
  bool operator()(const T* params, const T* scale, T* r) const {
    return eval(params, scale, r);
  }

 private:
  template <class T>
  bool eval(const T* params, const T* scale, T* r) const {
    std::array<T, 3 * NumPoints> q;
    for (int k = 0; k < NumPoints; ++k) {
      const Eigen::Matrix<T, 3, 1> v = skinned_pose<T>(points[k], *handles, params);
      if (scale && points[k].scaled) {
        q[3 * k] = T(centre.x()) + scale[0] * (v[0] - T(centre.x()));
        q[3 * k + 1] = T(centre.y()) + scale[0] * (v[1] - T(centre.y()));
      } else {
        q[3 * k] = v[0];
        q[3 * k + 1] = v[1];
      }
      q[3 * k + 2] = v[2];
    }
    return element(q.data(), r);
  }
};

}  // namespace lpuppet
