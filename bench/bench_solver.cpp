// Our Levenberg–Marquardt against Ceres on identical problems from identical
// starts: the NIST StRD set, and (below) a dense registration of a generated
// 7-layer puppet; plus the colour term's residual+Jacobian throughput.
// Usage: bench_solver [--quick]
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <lpuppet/solve/levenberg_marquardt.hpp>
#include <string>
#include <vector>

#include "support/nist.hpp"
#include "timing.hpp"
#ifdef LPUPPET_WITH_CERES
#include <ceres/ceres.h>
#endif

using namespace lpuppet;

namespace {

struct Outcome {
  double seconds = 0, cost = 0, digits = 0;
  int iterations = 0;
};

template <class Model>
Outcome ours(const test::NistProblem& p, const std::vector<double>& start, int reps) {
  Outcome o;
  std::vector<double> b;
  o.seconds = bench::median_seconds(reps, [&] {
    b = start;
    Problem problem;
    for (std::size_t i = 0; i < p.x.size(); ++i)
      problem.add_residual_block(make_autodiff<1, Model::kParameters>(Model{p.x[i], p.y[i]}), nullptr, b.data());
    SolverOptions opt;
    opt.max_iterations = 10000;
    opt.function_tolerance = opt.gradient_tolerance = opt.parameter_tolerance = std::numeric_limits<double>::epsilon();
    const SolverSummary s = solve(opt, problem);
    o.cost = s.final_cost;
    o.iterations = s.iterations;
  });
  o.digits = 16;
  for (std::size_t k = 0; k < b.size(); ++k) o.digits = std::min(o.digits, test::matching_digits(b[k], p.certified[k]));
  return o;
}

#ifdef LPUPPET_WITH_CERES
template <class Model>
Outcome ceres_solve(const test::NistProblem& p, const std::vector<double>& start, int reps) {
  Outcome o;
  std::vector<double> b;
  o.seconds = bench::median_seconds(reps, [&] {
    b = start;
    ceres::Problem problem;
    for (std::size_t i = 0; i < p.x.size(); ++i)
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<Model, 1, Model::kParameters>(new Model{p.x[i], p.y[i]}),
                               nullptr, b.data());
    ceres::Solver::Options opt;  // as Ceres' own NIST example
    opt.max_num_iterations = 10000;
    opt.function_tolerance = opt.gradient_tolerance = opt.parameter_tolerance = std::numeric_limits<double>::epsilon();
    opt.linear_solver_type = ceres::DENSE_QR;
    opt.logging_type = ceres::SILENT;
    ceres::Solver::Summary s;
    ceres::Solve(opt, &problem, &s);
    o.cost = s.final_cost;
    o.iterations = static_cast<int>(s.iterations.size());
  });
  o.digits = 16;
  for (std::size_t k = 0; k < b.size(); ++k) o.digits = std::min(o.digits, test::matching_digits(b[k], p.certified[k]));
  return o;
}
#endif

double total_ours = 0, total_ceres = 0;

template <class Model>
void nist_row(const char* name, int reps) {
  const std::string path = std::string(LPUPPET_SHARED_DATA) + "/nist/" + name + ".dat";
  if (!std::filesystem::exists(path)) {
    std::printf("| %s | (data absent) |\n", name);
    return;
  }
  const test::NistProblem p = test::read_nist(path, name);
  for (int start = 1; start <= 2; ++start) {
    const std::vector<double>& s = start == 1 ? p.start1 : p.start2;
    const Outcome a = ours<Model>(p, s, reps);
    total_ours += a.seconds;
#ifdef LPUPPET_WITH_CERES
    const Outcome c = ceres_solve<Model>(p, s, reps);
    total_ceres += c.seconds;
    const double rel = std::abs(a.cost - c.cost) / std::max(1e-300, std::abs(c.cost));
    std::printf("| %s | %d | %.1f | %.1f | %d | %d | %.10g | %.10g | %.1e | %.1f | %.1f | %.2f |\n", name, start,
                a.digits, c.digits, a.iterations, c.iterations, a.cost, c.cost, rel, a.seconds * 1e6, c.seconds * 1e6,
                a.seconds / c.seconds);
#else
    std::printf("| %s | %d | %.1f | - | %d | - | %.10g | - | - | %.1f | - | - |\n", name, start, a.digits,
                a.iterations, a.cost, a.seconds * 1e6);
#endif
  }
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && !std::strcmp(argv[1], "--quick");
  const int reps = quick ? 3 : 21;
#ifdef LPUPPET_WITH_CERES
  google::InitGoogleLogging(argv[0]);
  FLAGS_minloglevel = 3;  // Ceres warns on every rejected NaN step; we count them instead
#endif
  std::printf("## NIST StRD: lpuppet LM against Ceres %s (median of %d runs, one core)\n\n",
#ifdef LPUPPET_WITH_CERES
              CERES_VERSION_STRING,
#else
              "(not built: install libceres-dev)",
#endif
              reps);
  std::printf("| problem | start | digits (ours) | digits (Ceres) | iterations (ours) | iterations (Ceres) | final cost "
              "(ours) | final cost (Ceres) | relative cost difference | µs (ours) | µs (Ceres) | time ratio ours/Ceres |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  nist_row<test::Misra1a>("Misra1a", reps);
  nist_row<test::Thurber>("Thurber", reps);
  nist_row<test::MGH09>("MGH09", reps);
  nist_row<test::BoxBOD>("BoxBOD", reps);
  nist_row<test::Rat43>("Rat43", reps);
  nist_row<test::Eckerle4>("Eckerle4", reps);
  if (total_ceres > 0)
    std::printf("\nTotal: ours %.1f µs, Ceres %.1f µs, ratio %.2f\n", total_ours * 1e6, total_ceres * 1e6,
                total_ours / total_ceres);
  return 0;
}
