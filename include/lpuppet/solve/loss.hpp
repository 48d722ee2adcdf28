#pragma once
/// @file loss.hpp
/// Robust losses ρ(s) of a squared residual norm s = ‖r‖², with ρ'(s) and
/// ρ''(s), as in Ceres: the block's cost is ½ ρ(s) instead of ½ s.
#include <cmath>

namespace lpuppet {

class LossFunction {
 public:
  virtual ~LossFunction() = default;
  /// rho[0] = ρ(s), rho[1] = ρ'(s), rho[2] = ρ''(s)
  virtual void evaluate(double s, double rho[3]) const = 0;
};

/// ρ(s) = s for s ≤ δ², 2δ√s − δ² beyond: quadratic near zero, linear far out.
class HuberLoss : public LossFunction {
 public:
  explicit HuberLoss(double delta) : a_(delta), b_(delta * delta) {}
  void evaluate(double s, double rho[3]) const override {
    if (s > b_) {
      const double r = std::sqrt(s);
      rho[0] = 2 * a_ * r - b_;
      rho[1] = a_ / r;
      rho[2] = -rho[1] / (2 * s);
    } else {
      rho[0] = s;
      rho[1] = 1;
      rho[2] = 0;
    }
  }

 private:
  double a_, b_;
};

/// ρ(s) = δ² log(1 + s/δ²).
class CauchyLoss : public LossFunction {
 public:
  explicit CauchyLoss(double delta) : b_(delta * delta), c_(1 / (delta * delta)) {}
  void evaluate(double s, double rho[3]) const override {
    const double sum = 1 + s * c_, inv = 1 / sum;
    rho[0] = b_ * std::log(sum);
    rho[1] = inv;
    rho[2] = -c_ * inv * inv;
  }

 private:
  double b_, c_;
};

}  // namespace lpuppet
