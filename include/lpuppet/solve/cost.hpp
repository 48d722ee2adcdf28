#pragma once
/// @file cost.hpp
/// Residual functions of a least-squares problem and their Jacobians.
/// A user writes a residual functor as a Ceres user does,
///   struct F { template <class T> bool operator()(const T* x, const T* y, T* r) const; };
/// and wraps it in AutoDiffCost<F, #residuals, #x, #y>; our dual numbers
/// differentiate it, each block seeding only its own parameters.
#include <Eigen/Core>
#include <array>
#include <cmath>
#include <memory>
#include <utility>
#include <vector>

#include "../core/dual.hpp"

namespace lpuppet {

/// r(x_0, ..., x_k) with its Jacobians. Row-major Jacobian per parameter block:
/// jacobians[b][i * size_b + j] = ∂r_i / ∂x_b[j] (as in Ceres).
class CostFunction {
 public:
  virtual ~CostFunction() = default;
  /// @param parameters  one pointer per parameter block
  /// @param residuals   num_residuals() values
  /// @param jacobians   null, or one pointer per block (a null entry: not needed)
  /// @return false if the residual cannot be evaluated here (the step is rejected)
  virtual bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const = 0;
  int num_residuals() const { return num_residuals_; }
  const std::vector<int>& parameter_block_sizes() const { return block_sizes_; }

 protected:
  int num_residuals_ = 0;
  std::vector<int> block_sizes_;
};

namespace detail {
template <int... Ns>
struct Sum;
template <>
struct Sum<> { static constexpr int value = 0; };
template <int N, int... Ns>
struct Sum<N, Ns...> { static constexpr int value = N + Sum<Ns...>::value; };

template <class Functor, class T, std::size_t... I>
bool call_functor(const Functor& f, T* const* blocks, T* residuals, std::index_sequence<I...>) {
  return f(static_cast<const T*>(blocks[I])..., residuals);
}
}  // namespace detail

/// Automatic differentiation of a functor with compile-time sizes.
/// @tparam NumResiduals  number of residuals
/// @tparam BlockSizes    size of each parameter block
template <class Functor, int NumResiduals, int... BlockSizes>
class AutoDiffCost : public CostFunction {
 public:
  static constexpr int kBlocks = sizeof...(BlockSizes);
  static constexpr int kParameters = detail::Sum<BlockSizes...>::value;
  using Jet = Dual<double, kParameters>;

  explicit AutoDiffCost(Functor f) : functor_(std::move(f)) {
    num_residuals_ = NumResiduals;
    block_sizes_ = {BlockSizes...};
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    if (!jacobians) {
      std::array<const double*, kBlocks> p;
      for (int b = 0; b < kBlocks; ++b) p[b] = parameters[b];
      return detail::call_functor(functor_, const_cast<double* const*>(p.data()), residuals,
                                  std::make_index_sequence<kBlocks>{});
    }
    std::array<Jet, kParameters> x;
    std::array<Jet*, kBlocks> blocks;
    constexpr std::array<int, kBlocks> sizes = {BlockSizes...};
    int offset = 0;
    for (int b = 0; b < kBlocks; ++b) {
      blocks[b] = x.data() + offset;
      for (int j = 0; j < sizes[b]; ++j) x[offset + j] = Jet::variable(parameters[b][j], offset + j);
      offset += sizes[b];
    }
    std::array<Jet, NumResiduals> r;
    if (!detail::call_functor(functor_, blocks.data(), r.data(), std::make_index_sequence<kBlocks>{})) return false;
    for (int i = 0; i < NumResiduals; ++i) residuals[i] = r[i].a;
    offset = 0;
    for (int b = 0; b < kBlocks; ++b) {
      if (jacobians[b])
        for (int i = 0; i < NumResiduals; ++i)
          for (int j = 0; j < sizes[b]; ++j) jacobians[b][i * sizes[b] + j] = r[i].v[offset + j];
      offset += sizes[b];
    }
    return true;
  }

  const Functor& functor() const { return functor_; }

 private:
  Functor functor_;
};

/// Automatic differentiation with sizes known at run time. The functor takes
/// `template <class T> bool operator()(T const* const* blocks, T* residuals) const`.
template <class Functor>
class DynamicAutoDiffCost : public CostFunction {
 public:
  using Jet = Dual<double, Eigen::Dynamic>;
  DynamicAutoDiffCost(Functor f, int num_residuals, std::vector<int> block_sizes) : functor_(std::move(f)) {
    num_residuals_ = num_residuals;
    block_sizes_ = std::move(block_sizes);
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const int nb = static_cast<int>(block_sizes_.size());
    if (!jacobians) return functor_(parameters, residuals);
    int n = 0;
    for (int s : block_sizes_) n += s;
    std::vector<Jet> x(static_cast<std::size_t>(n));
    std::vector<const Jet*> blocks(static_cast<std::size_t>(nb));
    int offset = 0;
    for (int b = 0; b < nb; ++b) {
      blocks[b] = x.data() + offset;
      for (int j = 0; j < block_sizes_[b]; ++j) x[offset + j] = Jet::variable(parameters[b][j], offset + j, n);
      offset += block_sizes_[b];
    }
    std::vector<Jet> r(static_cast<std::size_t>(num_residuals_));
    if (!functor_(blocks.data(), r.data())) return false;
    offset = 0;
    for (int i = 0; i < num_residuals_; ++i) residuals[i] = r[i].a;
    for (int b = 0; b < nb; ++b) {
      if (jacobians[b])
        for (int i = 0; i < num_residuals_; ++i)
          for (int j = 0; j < block_sizes_[b]; ++j)
            jacobians[b][i * block_sizes_[b] + j] = r[i].v.size() ? r[i].v[offset + j] : 0.0;
      offset += block_sizes_[b];
    }
    return true;
  }

 private:
  Functor functor_;
};

/// Makes an AutoDiffCost owned by a unique_ptr.
template <int NumResiduals, int... BlockSizes, class Functor>
std::unique_ptr<CostFunction> make_autodiff(Functor f) {
  return std::make_unique<AutoDiffCost<Functor, NumResiduals, BlockSizes...>>(std::move(f));
}

}  // namespace lpuppet
