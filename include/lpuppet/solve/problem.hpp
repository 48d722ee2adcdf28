#pragma once
/// @file problem.hpp
/// A nonlinear least-squares problem, in the style a Ceres user knows:
/// parameter blocks (the user's own double arrays) and residual blocks over
/// them, each a CostFunction with an optional robust loss and a weight.
/// Cost = ½ Σ_blocks w ρ(‖r‖²) (ρ(s) = s without a loss).
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <stdexcept>
#include <vector>

#include "../core/parallel.hpp"
#include "cost.hpp"
#include "loss.hpp"

namespace lpuppet {

class Problem {
 public:
  struct ParameterBlock {
    double* values = nullptr;
    int size = 0;
    bool constant = false;
    int offset = -1;  ///< position in the vector of free parameters, -1 when constant
  };
  struct ResidualBlock {
    std::shared_ptr<const CostFunction> cost;
    std::shared_ptr<const LossFunction> loss;  ///< null: squared loss
    double weight = 1.0;
    std::vector<int> blocks;                   ///< indices into parameter_blocks()
    int residual_offset = 0;                   ///< first row in the stacked residual vector
    int jacobian_offset = 0;                   ///< first value in the Jacobian buffer
  };

  /// Registers a parameter block (again: no-op; a different size throws).
  int add_parameter_block(double* values, int size) {
    auto it = index_.find(values);
    if (it != index_.end()) {
      if (blocks_[it->second].size != size) throw std::invalid_argument("parameter block re-added with another size");
      return it->second;
    }
    const int id = static_cast<int>(blocks_.size());
    blocks_.push_back({values, size, false, -1});
    index_[values] = id;
    dirty_ = true;
    return id;
  }
  void set_parameter_block_constant(double* values) { block(values).constant = true, dirty_ = true; }
  void set_parameter_block_variable(double* values) { block(values).constant = false, dirty_ = true; }
  bool is_parameter_block_constant(double* values) { return block(values).constant; }

  /// Adds r(x_0, ..., x_k); unknown blocks are registered with the cost's sizes.
  /// @param loss    null for the squared loss
  /// @param weight  multiplies the block's cost (w ≥ 0)
  int add_residual_block(std::shared_ptr<const CostFunction> cost, std::shared_ptr<const LossFunction> loss,
                         const std::vector<double*>& parameters, double weight = 1.0) {
    const std::vector<int>& sizes = cost->parameter_block_sizes();
    if (sizes.size() != parameters.size()) throw std::invalid_argument("residual block: wrong number of parameter blocks");
    if (!(weight >= 0) || !std::isfinite(weight)) throw std::invalid_argument("residual block: weight must be finite and >= 0");
    ResidualBlock r;
    r.cost = std::move(cost);
    r.loss = std::move(loss);
    r.weight = weight;
    for (std::size_t b = 0; b < parameters.size(); ++b) r.blocks.push_back(add_parameter_block(parameters[b], sizes[b]));
    r.residual_offset = num_residuals_;
    r.jacobian_offset = num_jacobian_values_;
    num_residuals_ += r.cost->num_residuals();
    int total = 0;
    for (int s : sizes) total += s;
    num_jacobian_values_ += r.cost->num_residuals() * total;
    residuals_.push_back(std::move(r));
    return static_cast<int>(residuals_.size()) - 1;
  }
  template <class... Blocks>
  int add_residual_block(std::shared_ptr<const CostFunction> cost, std::shared_ptr<const LossFunction> loss,
                         Blocks*... parameters) {
    return add_residual_block(std::move(cost), std::move(loss), std::vector<double*>{parameters...});
  }

  const std::vector<ParameterBlock>& parameter_blocks() const { return blocks_; }
  const std::vector<ResidualBlock>& residual_blocks() const { return residuals_; }
  int num_residuals() const { return num_residuals_; }
  int num_jacobian_values() const { return num_jacobian_values_; }

  /// Number of free parameters; assigns offsets to free blocks in order of addition.
  int num_free_parameters() {
    if (dirty_) {
      free_ = 0;
      for (ParameterBlock& b : blocks_) {
        b.offset = b.constant ? -1 : free_;
        if (!b.constant) free_ += b.size;
      }
      dirty_ = false;
    }
    return free_;
  }

  /// The free parameters, gathered from the user's arrays / scattered back.
  Eigen::VectorXd gather() {
    Eigen::VectorXd x(num_free_parameters());
    for (const ParameterBlock& b : blocks_)
      if (!b.constant) x.segment(b.offset, b.size) = Eigen::Map<const Eigen::VectorXd>(b.values, b.size);
    return x;
  }
  void scatter(const Eigen::VectorXd& x) {
    num_free_parameters();
    for (const ParameterBlock& b : blocks_)
      if (!b.constant) Eigen::Map<Eigen::VectorXd>(b.values, b.size) = x.segment(b.offset, b.size);
  }

  /// Evaluates every residual block at the user's arrays.
  /// @param residuals  out: num_residuals() values, each block's residual already
  ///                   corrected for its loss and weight (so ½‖r‖² is the model cost)
  /// @param jacobians  null, or out: num_jacobian_values() values; per residual block,
  ///                   for each of its parameter blocks a row-major num_residuals × size
  ///                   matrix, one after the other; corrected alike
  /// @param cost       out: ½ Σ w ρ(‖r‖²)
  /// @param chunks     the fixed work split, 0 = evaluation_chunks() (results do not depend on `threads`)
  /// @return false if any block failed or produced a non-finite value
  bool evaluate(Eigen::VectorXd& residuals, std::vector<double>* jacobians, double& cost, int threads = 1,
                int chunks = 0) const {
    residuals.resize(num_residuals_);
    if (jacobians) jacobians->resize(static_cast<std::size_t>(num_jacobian_values_));
    const int nblocks = static_cast<int>(residuals_.size());
    chunks = evaluation_chunks(chunks);
    std::vector<double>& chunk_cost = chunk_cost_;
    std::vector<char>& chunk_ok = chunk_ok_;
    chunk_cost.assign(static_cast<std::size_t>(chunks), 0.0);
    chunk_ok.assign(static_cast<std::size_t>(chunks), 1);
    parallel_for_chunks(chunks, threads, [&](int c) {
      const int begin = static_cast<int>(static_cast<long long>(nblocks) * c / chunks);
      const int end = static_cast<int>(static_cast<long long>(nblocks) * (c + 1) / chunks);
      std::vector<const double*> params;
      std::vector<double*> jac;
      double sum = 0;
      for (int i = begin; i < end; ++i) {
        const ResidualBlock& rb = residuals_[i];
        const int m = rb.cost->num_residuals();
        params.clear();
        jac.clear();
        // Jacobians are stored block after block, each row-major m × size.
        double* jv = jacobians ? jacobians->data() + rb.jacobian_offset : nullptr;
        int width = 0;
        for (int b : rb.blocks) {
          params.push_back(blocks_[b].values);
          if (jv) jac.push_back(jv + static_cast<std::size_t>(m) * width);
          width += blocks_[b].size;
        }
        double* r = residuals.data() + rb.residual_offset;
        if (!rb.cost->evaluate(params.data(), r, jv ? jac.data() : nullptr)) {
          chunk_ok[c] = 0;
          return;
        }
        sum += correct(rb, m, jac, r, jv);
        for (int row = 0; row < m; ++row)
          if (!std::isfinite(r[row])) {
            chunk_ok[c] = 0;
            return;
          }
      }
      chunk_cost[c] = sum;
    });
    cost = 0;
    for (int c = 0; c < chunks; ++c) {
      if (!chunk_ok[c]) return false;
      cost += chunk_cost[c];
    }
    if (!std::isfinite(cost)) return false;
    if (jacobians)
      for (double v : *jacobians)
        if (!std::isfinite(v)) return false;
    return true;
  }

  /// The work split of evaluation and assembly: about 256 residual blocks a
  /// chunk, at most 64 chunks; it depends on the problem only, never on threads.
  int evaluation_chunks(int requested = 0) const {
    const int nblocks = static_cast<int>(residuals_.size());
    const int c = requested > 0 ? requested : std::min(64, nblocks / 256 + 1);
    return std::max(1, std::min(c, std::max(1, nblocks)));
  }

  /// The cost at the user's arrays (residuals only); +inf if it cannot be evaluated.
  double cost(int threads = 1) const {
    Eigen::VectorXd r;
    double c = 0;
    return evaluate(r, nullptr, c, threads) ? c : std::numeric_limits<double>::infinity();
  }

 private:
  ParameterBlock& block(double* values) {
    auto it = index_.find(values);
    if (it == index_.end()) throw std::invalid_argument("unknown parameter block");
    return blocks_[it->second];
  }

  /// Applies loss and weight to a block's residual and Jacobian (Ceres' corrector,
  /// Triggs et al.), returning the block's cost ½ w ρ(s).
  static double correct(const ResidualBlock& rb, int m, const std::vector<double*>& jac, double* r, double* J) {
    double s = 0;
    for (int i = 0; i < m; ++i) s += r[i] * r[i];
    double block_cost = 0.5 * s;
    int width = 0;
    for (std::size_t k = 0; k < rb.blocks.size(); ++k) width += rb.cost->parameter_block_sizes()[k];
    if (rb.loss) {
      double rho[3];
      rb.loss->evaluate(s, rho);
      block_cost = 0.5 * rho[0];
      const double sqrt_rho1 = std::sqrt(std::max(rho[1], 0.0));
      double residual_scale = sqrt_rho1, alpha_sq_norm = 0.0;
      if (s != 0.0 && rho[2] > 0.0) {
        const double D = 1.0 + 2.0 * s * rho[2] / rho[1];
        const double alpha = 1.0 - std::sqrt(std::max(D, 0.0));
        residual_scale = sqrt_rho1 / (1 - alpha);
        alpha_sq_norm = alpha / s;
      }
      if (J) {
        if (alpha_sq_norm == 0.0) {
          for (int k = 0; k < m * width; ++k) J[k] *= sqrt_rho1;
        } else {
          // J ← √ρ' (J − α/s r (rᵀ J)), block by block
          for (std::size_t b = 0; b < jac.size(); ++b) {
            const int n = rb.cost->parameter_block_sizes()[b];
            double* Jb = jac[b];
            std::vector<double> rtJ(static_cast<std::size_t>(n), 0.0);
            for (int i = 0; i < m; ++i)
              for (int j = 0; j < n; ++j) rtJ[j] += r[i] * Jb[i * n + j];
            for (int i = 0; i < m; ++i)
              for (int j = 0; j < n; ++j) Jb[i * n + j] = sqrt_rho1 * (Jb[i * n + j] - alpha_sq_norm * r[i] * rtJ[j]);
          }
        }
      }
      for (int i = 0; i < m; ++i) r[i] *= residual_scale;
    }
    if (rb.weight != 1.0) {
      const double sw = std::sqrt(rb.weight);
      for (int i = 0; i < m; ++i) r[i] *= sw;
      if (J)
        for (int k = 0; k < m * width; ++k) J[k] *= sw;
      block_cost *= rb.weight;
    }
    return block_cost;
  }

  std::vector<ParameterBlock> blocks_;
  std::vector<ResidualBlock> residuals_;
  // Scratch of evaluate() (one evaluation of a problem at a time).
  mutable std::vector<double> chunk_cost_;
  mutable std::vector<char> chunk_ok_;
  std::map<const double*, int> index_;
  int num_residuals_ = 0;
  int num_jacobian_values_ = 0;
  int free_ = 0;
  bool dirty_ = true;
};

}  // namespace lpuppet
