#pragma once
/// @file levenberg_marquardt.hpp
/// Our own trust-region Levenberg–Marquardt (and plain Gauss–Newton) over
/// the normal equations of a Problem: dense for small problems, sparse
/// (Eigen's simplicial Cholesky, pattern analysed once) for large ones; Jacobi
/// scaling; Ceres' gain-ratio radius control; a hook that may reject a step
/// (an inverted triangle); a residual that is NaN or inf rejects the step, so
/// the solver never returns NaN.
#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "problem.hpp"

namespace lpuppet {

struct SolverOptions {
  enum class Method { levenberg_marquardt, gauss_newton };
  enum class LinearSolver { automatic, dense, sparse };
  Method method = Method::levenberg_marquardt;
  LinearSolver linear_solver = LinearSolver::automatic;
  int dense_limit = 300;                 ///< automatic: dense up to this many free parameters
  int max_iterations = 50;
  double max_seconds = 1e9;
  double function_tolerance = 1e-6;      ///< |Δcost| ≤ tol · cost
  double gradient_tolerance = 1e-10;     ///< ‖g‖∞ ≤ tol
  double parameter_tolerance = 1e-8;     ///< ‖δ‖ ≤ tol (‖x‖ + tol)
  double initial_trust_region_radius = 1e4;
  double max_trust_region_radius = 1e16;
  double min_trust_region_radius = 1e-32;
  double min_relative_decrease = 1e-3;   ///< gain ratio needed to accept a step
  double min_lm_diagonal = 1e-6;
  double max_lm_diagonal = 1e32;
  bool jacobi_scaling = true;
  int num_threads = 1;                   ///< residual evaluation; results do not depend on it
  /// Called with the candidate written into the user's arrays; false rejects the step.
  std::function<bool()> step_check;
  /// Called after each iteration with (iteration, cost); false stops the solve.
  std::function<bool(int, double)> callback;
};

struct SolverSummary {
  enum class Termination { converged_function, converged_gradient, converged_parameter, max_iterations,
                           max_time, user_stop, no_progress, failure };
  Termination termination = Termination::failure;
  std::string message;
  double initial_cost = 0;
  double final_cost = 0;
  int iterations = 0;
  int successful_steps = 0;
  int unsuccessful_steps = 0;
  int rejected_steps = 0;               ///< by the step check or a non-finite residual
  double seconds = 0;
  bool dense = true;
  bool converged() const {
    return termination == Termination::converged_function || termination == Termination::converged_gradient ||
           termination == Termination::converged_parameter;
  }
};

inline const char* to_string(SolverSummary::Termination t) {
  using T = SolverSummary::Termination;
  switch (t) {
    case T::converged_function: return "converged (function tolerance)";
    case T::converged_gradient: return "converged (gradient tolerance)";
    case T::converged_parameter: return "converged (parameter tolerance)";
    case T::max_iterations: return "maximum number of iterations";
    case T::max_time: return "time limit";
    case T::user_stop: return "stopped by the callback";
    case T::no_progress: return "no further progress possible";
    default: return "failure";
  }
}

namespace detail {

/// The normal equations A = JᵀJ (lower triangle) and g = Jᵀr, assembled from
/// per-block Jacobians; dense or sparse with a fixed pattern.
class NormalEquations {
 public:
  NormalEquations(Problem& problem, bool dense) : problem_(problem), dense_(dense) {
    n_ = problem.num_free_parameters();
    const auto& pb = problem.parameter_blocks();
    const auto& rbs = problem.residual_blocks();
    if (dense_) {
      A_dense_.setZero(n_, n_);
      return;
    }
    // Pattern: for every residual block, every pair of its free parameter blocks.
    std::map<std::pair<int, int>, int> pairs;  // (row block, column block) → pair id
    std::vector<std::pair<int, int>> pair_list;
    block_pairs_.resize(rbs.size());
    for (std::size_t i = 0; i < rbs.size(); ++i) {
      const auto& blocks = rbs[i].blocks;
      for (std::size_t k1 = 0; k1 < blocks.size(); ++k1)
        for (std::size_t k2 = 0; k2 < blocks.size(); ++k2) {
          const int a = blocks[k1], b = blocks[k2];
          if (pb[a].constant || pb[b].constant || pb[a].offset < pb[b].offset) continue;
          auto ins = pairs.emplace(std::make_pair(a, b), static_cast<int>(pair_list.size()));
          if (ins.second) pair_list.push_back({a, b});
          block_pairs_[i].push_back({static_cast<int>(k1), static_cast<int>(k2), ins.first->second});
        }
    }
    std::vector<Eigen::Triplet<double>> trip;
    for (const auto& [a, b] : pair_list)
      for (int j = 0; j < pb[b].size; ++j)
        for (int i = (a == b ? j : 0); i < pb[a].size; ++i) trip.emplace_back(pb[a].offset + i, pb[b].offset + j, 0.0);
    for (int d = 0; d < n_; ++d) trip.emplace_back(d, d, 0.0);  // every diagonal, for the LM term
    A_sparse_.resize(n_, n_);
    A_sparse_.setFromTriplets(trip.begin(), trip.end());
    A_sparse_.makeCompressed();
    // Where each pair's columns start in the value array.
    pair_start_.resize(pair_list.size());
    for (std::size_t p = 0; p < pair_list.size(); ++p) {
      const auto [a, b] = pair_list[p];
      for (int j = 0; j < pb[b].size; ++j) {
        const int col = pb[b].offset + j, row0 = pb[a].offset + (a == b ? j : 0);
        const int* begin = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[col];
        const int* end = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[col + 1];
        pair_start_[p].push_back(static_cast<int>(std::lower_bound(begin, end, row0) - A_sparse_.innerIndexPtr()));
      }
    }
    diagonal_index_.resize(n_);
    for (int d = 0; d < n_; ++d) {
      const int* begin = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[d];
      const int* end = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[d + 1];
      diagonal_index_[d] = static_cast<int>(std::lower_bound(begin, end, d) - A_sparse_.innerIndexPtr());
    }
  }

  /// Builds A and g from the stacked residuals and Jacobians of Problem::evaluate.
  void assemble(const Eigen::VectorXd& r, const std::vector<double>& J, int threads) {
    const auto& pb = problem_.parameter_blocks();
    const auto& rbs = problem_.residual_blocks();
    g_.setZero(n_);
    if (dense_) {
      // Fixed chunks, each a dense slab of rows and a rank update; summed in order.
      const int nblocks = static_cast<int>(rbs.size());
      const int chunks = problem_.evaluation_chunks();
      std::vector<Eigen::MatrixXd>& Ac = chunk_A_;
      std::vector<Eigen::VectorXd>& gc = chunk_g_;
      Ac.resize(static_cast<std::size_t>(chunks));
      gc.resize(static_cast<std::size_t>(chunks));
      // Per residual block, the products of its free blocks' Jacobians
      // (row-major m × size, mapped in place), added at the blocks' offsets.
      parallel_for_chunks(chunks, threads, [&](int c) {
        using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
        const int begin = static_cast<int>(static_cast<long long>(nblocks) * c / chunks);
        const int end = static_cast<int>(static_cast<long long>(nblocks) * (c + 1) / chunks);
        Ac[c].setZero(n_, n_);
        gc[c].setZero(n_);
        std::vector<const double*> jk;
        std::vector<int> bk;
        for (int i = begin; i < end; ++i) {
          const auto& rb = rbs[i];
          const int m = rb.cost->num_residuals();
          const double* jb = J.data() + rb.jacobian_offset;
          jk.clear();
          bk.clear();
          for (int b : rb.blocks) {
            if (!pb[b].constant) jk.push_back(jb), bk.push_back(b);
            jb += static_cast<std::size_t>(m) * pb[b].size;
          }
          const Eigen::Map<const Eigen::VectorXd> rv(r.data() + rb.residual_offset, m);
          for (std::size_t a = 0; a < jk.size(); ++a) {
            const Eigen::Map<const RowMajor> Ja(jk[a], m, pb[bk[a]].size);
            const int oa = pb[bk[a]].offset;
            gc[c].segment(oa, Ja.cols()).noalias() += Ja.transpose() * rv;
            Ac[c].block(oa, oa, Ja.cols(), Ja.cols()).selfadjointView<Eigen::Lower>().rankUpdate(Ja.transpose());
            for (std::size_t b = 0; b < jk.size(); ++b) {
              const int ob = pb[bk[b]].offset;
              if (ob >= oa) continue;  // the lower triangle: rows of the later block
              const Eigen::Map<const RowMajor> Jb(jk[b], m, pb[bk[b]].size);
              Ac[c].block(oa, ob, Ja.cols(), Jb.cols()).noalias() += Ja.transpose() * Jb;
            }
          }
        }
      });
      A_dense_ = Ac[0];
      g_ = gc[0];
      for (int c = 1; c < chunks; ++c) {
        A_dense_ += Ac[c];
        g_ += gc[c];
      }
      return;
    }
    std::fill(A_sparse_.valuePtr(), A_sparse_.valuePtr() + A_sparse_.nonZeros(), 0.0);
    double* val = A_sparse_.valuePtr();
    for (std::size_t i = 0; i < rbs.size(); ++i) {
      const auto& rb = rbs[i];
      const int m = rb.cost->num_residuals();
      std::vector<const double*> jk(rb.blocks.size());  // each block's m × size Jacobian
      const double* jb = J.data() + rb.jacobian_offset;
      for (std::size_t k = 0; k < rb.blocks.size(); ++k) {
        jk[k] = jb;
        jb += static_cast<std::size_t>(m) * pb[rb.blocks[k]].size;
      }
      const double* rr = r.data() + rb.residual_offset;
      for (std::size_t k = 0; k < rb.blocks.size(); ++k) {
        const auto& b = pb[rb.blocks[k]];
        if (b.constant) continue;
        for (int j = 0; j < b.size; ++j) {
          double s = 0;
          for (int row = 0; row < m; ++row) s += jk[k][row * b.size + j] * rr[row];
          g_[b.offset + j] += s;
        }
      }
      for (const BlockPair& bp : block_pairs_[i]) {
        const auto& a = pb[rb.blocks[bp.k1]];
        const auto& b = pb[rb.blocks[bp.k2]];
        const bool diag = rb.blocks[bp.k1] == rb.blocks[bp.k2];
        const std::vector<int>& start = pair_start_[bp.pair];
        for (int j = 0; j < b.size; ++j)
          for (int ii = diag ? j : 0; ii < a.size; ++ii) {
            double s = 0;
            for (int row = 0; row < m; ++row) s += jk[bp.k1][row * a.size + ii] * jk[bp.k2][row * b.size + j];
            val[start[j] + ii - (diag ? j : 0)] += s;
          }
      }
    }
  }

  Eigen::VectorXd diagonal() const {
    if (dense_) return A_dense_.diagonal();
    Eigen::VectorXd d(n_);
    for (int i = 0; i < n_; ++i) d[i] = A_sparse_.valuePtr()[diagonal_index_[i]];
    return d;
  }

  /// Solves (S A S + diag(lm)) y = −S g, returns δ = S y; false if it fails.
  bool solve(const Eigen::VectorXd& scale, const Eigen::VectorXd& lm, Eigen::VectorXd& delta) {
    const Eigen::VectorXd rhs = -(scale.array() * g_.array()).matrix();
    if (dense_) {
      Eigen::MatrixXd& M = dense_M_;
      M = A_dense_.selfadjointView<Eigen::Lower>();
      M = scale.asDiagonal() * M * scale.asDiagonal();
      M.diagonal() += lm;
      dense_ldlt_.compute(M);
      if (dense_ldlt_.info() != Eigen::Success) return false;
      delta = scale.cwiseProduct(dense_ldlt_.solve(rhs));
    } else {
      Eigen::SparseMatrix<double> M = A_sparse_;
      for (int col = 0; col < n_; ++col)
        for (Eigen::SparseMatrix<double>::InnerIterator it(M, col); it; ++it) it.valueRef() *= scale[it.row()] * scale[col];
      for (int i = 0; i < n_; ++i) M.valuePtr()[diagonal_index_[i]] += lm[i];
      if (!analysed_) {
        ldlt_.analyzePattern(M);
        analysed_ = true;
      }
      ldlt_.factorize(M);
      if (ldlt_.info() != Eigen::Success) return false;
      delta = scale.cwiseProduct(ldlt_.solve(rhs));
    }
    return delta.allFinite();
  }

  /// δᵀ A δ
  double quadratic(const Eigen::VectorXd& d) const {
    if (dense_) return d.dot(A_dense_.selfadjointView<Eigen::Lower>() * d);
    return d.dot(A_sparse_.selfadjointView<Eigen::Lower>() * d);
  }
  const Eigen::VectorXd& gradient() const { return g_; }

 private:
  struct BlockPair { int k1, k2, pair; };
  Problem& problem_;
  bool dense_;
  int n_ = 0;
  Eigen::MatrixXd A_dense_;
  Eigen::SparseMatrix<double> A_sparse_;
  std::vector<std::vector<BlockPair>> block_pairs_;
  std::vector<std::vector<int>> pair_start_;
  std::vector<int> diagonal_index_;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>, Eigen::Lower> ldlt_;
  std::vector<Eigen::MatrixXd> chunk_A_;
  std::vector<Eigen::VectorXd> chunk_g_;
  Eigen::MatrixXd dense_M_;
  Eigen::LDLT<Eigen::MatrixXd> dense_ldlt_;
  bool analysed_ = false;
  Eigen::VectorXd g_;
};

}  // namespace detail

/// Minimises the problem's cost over its free parameter blocks, in place.
inline SolverSummary solve(const SolverOptions& options, Problem& problem) {
  using Clock = std::chrono::steady_clock;
  using Term = SolverSummary::Termination;
  const auto t0 = Clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(Clock::now() - t0).count(); };
  SolverSummary summary;
  const int n = problem.num_free_parameters();
  const bool dense = options.linear_solver == SolverOptions::LinearSolver::dense ||
                     (options.linear_solver == SolverOptions::LinearSolver::automatic && n <= options.dense_limit);
  summary.dense = dense;
  Eigen::VectorXd x = problem.gather();
  Eigen::VectorXd r;
  std::vector<double> J;
  double cost = 0;
  if (!problem.evaluate(r, &J, cost, options.num_threads)) {
    summary.termination = Term::failure;
    summary.message = "the residuals cannot be evaluated at the starting point";
    summary.initial_cost = summary.final_cost = std::numeric_limits<double>::infinity();
    summary.seconds = elapsed();
    return summary;
  }
  summary.initial_cost = summary.final_cost = cost;
  if (n == 0) {
    summary.termination = Term::converged_parameter;
    summary.message = "no free parameters";
    summary.seconds = elapsed();
    return summary;
  }
  detail::NormalEquations ne(problem, dense);
  ne.assemble(r, J, options.num_threads);
  double radius = options.initial_trust_region_radius, decrease = 2.0;
  const bool gauss_newton = options.method == SolverOptions::Method::gauss_newton;
  Eigen::VectorXd delta, candidate, r_new, scale;
  std::vector<double> J_new;
  summary.termination = Term::max_iterations;
  for (int it = 0; it < options.max_iterations; ++it) {
    if (elapsed() > options.max_seconds) {
      summary.termination = Term::max_time;
      break;
    }
    const Eigen::VectorXd& g = ne.gradient();
    if (g.lpNorm<Eigen::Infinity>() <= options.gradient_tolerance) {
      summary.termination = Term::converged_gradient;
      break;
    }
    ++summary.iterations;
    const Eigen::VectorXd diag = ne.diagonal();
    // Jacobi scaling from the first Jacobian's column norms, then kept (as Ceres does).
    if (summary.iterations == 1)
      scale = options.jacobi_scaling ? Eigen::VectorXd((1.0 / (1.0 + diag.array().max(0.0).sqrt())).matrix())
                                     : Eigen::VectorXd::Ones(n);
    const Eigen::VectorXd sdiag = (diag.array() * scale.array().square())
                                      .max(options.min_lm_diagonal)
                                      .min(options.max_lm_diagonal)
                                      .matrix();
    const Eigen::VectorXd lm = gauss_newton ? Eigen::VectorXd(sdiag * 1e-12) : Eigen::VectorXd(sdiag / radius);
    if (!ne.solve(scale, lm, delta)) {
      ++summary.unsuccessful_steps;
      if (gauss_newton) {
        summary.termination = Term::failure;
        summary.message = "the normal equations cannot be solved";
        break;
      }
      radius /= decrease;
      decrease *= 2;
      if (radius < options.min_trust_region_radius) {
        summary.termination = Term::no_progress;
        break;
      }
      continue;
    }
    if (delta.norm() <= (x.norm() + options.parameter_tolerance) * options.parameter_tolerance) {
      summary.termination = Term::converged_parameter;
      break;
    }
    // Gauss–Newton backtracks along δ; LM tries the step once and adapts the radius.
    double step = 1.0, new_cost = std::numeric_limits<double>::infinity();
    bool accepted = false;
    for (int tries = 0; tries < (gauss_newton ? 30 : 1); ++tries, step *= 0.5) {
      candidate = x + step * delta;
      problem.scatter(candidate);
      bool valid = !options.step_check || options.step_check();
      double c = 0;
      // Residuals and Jacobian at once: most steps are accepted, and the dual
      // numbers yield the residual anyway.
      if (valid) valid = problem.evaluate(r_new, &J_new, c, options.num_threads);
      if (!valid) {
        ++summary.rejected_steps;
        continue;
      }
      const Eigen::VectorXd sd = step * delta;
      const double model_change = -(ne.gradient().dot(sd) + 0.5 * ne.quadratic(sd));
      const double rho = (cost - c) / model_change;
      if (gauss_newton ? c < cost : (model_change > 0 && rho > options.min_relative_decrease)) {
        new_cost = c;
        accepted = true;
        if (!gauss_newton) {
          radius = std::min(options.max_trust_region_radius,
                            radius / std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * rho - 1.0, 3)));
          decrease = 2.0;
        }
        break;
      }
    }
    if (!accepted) {
      problem.scatter(x);
      ++summary.unsuccessful_steps;
      if (gauss_newton) {
        summary.termination = Term::no_progress;
        break;
      }
      radius /= decrease;
      decrease *= 2;
      if (radius < options.min_trust_region_radius) {
        summary.termination = Term::no_progress;
        break;
      }
      if (options.callback && !options.callback(it, cost)) {
        summary.termination = Term::user_stop;
        break;
      }
      continue;
    }
    ++summary.successful_steps;
    const double change = cost - new_cost;
    x = candidate;
    cost = new_cost;
    std::swap(r, r_new);
    std::swap(J, J_new);
    ne.assemble(r, J, options.num_threads);
    if (options.callback && !options.callback(it, cost)) {
      summary.termination = Term::user_stop;
      break;
    }
    if (change <= options.function_tolerance * (cost + change)) {
      summary.termination = Term::converged_function;
      break;
    }
  }
  problem.scatter(x);
  summary.final_cost = cost;
  summary.seconds = elapsed();
  if (summary.message.empty()) summary.message = to_string(summary.termination);
  return summary;
}

}  // namespace lpuppet
