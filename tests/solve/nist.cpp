#include <doctest/doctest.h>

#include <filesystem>
#include <limits>
#include <lpuppet/solve/levenberg_marquardt.hpp>

#include "../support/nist.hpp"

using namespace lpuppet;

namespace {
template <class Model>
double solve_nist(const test::NistProblem& p, const std::vector<double>& start, std::vector<double>& b) {
  b = start;
  Problem problem;
  for (std::size_t i = 0; i < p.x.size(); ++i)
    problem.add_residual_block(make_autodiff<1, Model::kParameters>(Model{p.x[i], p.y[i]}), nullptr, b.data());
  SolverOptions o;
  // As Ceres' own NIST example: up to 10⁴ iterations, tolerances at machine epsilon.
  o.max_iterations = 10000;
  o.function_tolerance = o.gradient_tolerance = o.parameter_tolerance = std::numeric_limits<double>::epsilon();
  const SolverSummary s = solve(o, problem);
  double digits = 16;
  for (std::size_t k = 0; k < b.size(); ++k) digits = std::min(digits, test::matching_digits(b[k], p.certified[k]));
  MESSAGE(p.name << ": " << s.iterations << " iterations, cost " << s.final_cost << " (certified RSS/2 "
                  << p.certified_rss / 2 << "), " << digits << " matching digits, " << s.message);
  return digits;
}

template <class Model>
void check_nist(const char* name, bool start1_required = true) {
  const std::string path = std::string(LPUPPET_SHARED_DATA) + "/nist/" + name + ".dat";
  if (!std::filesystem::exists(path)) {
    MESSAGE("skipped: " << path << " is absent");
    return;
  }
  const test::NistProblem p = test::read_nist(path, name);
  REQUIRE(p.ok);
  REQUIRE(p.certified.size() == static_cast<std::size_t>(Model::kParameters));
  std::vector<double> b;
  const double d1 = solve_nist<Model>(p, p.start1, b);
  if (start1_required) CHECK(d1 >= 6);
  const double d2 = solve_nist<Model>(p, p.start2, b);
  CHECK(d2 >= 6);
}
}  // namespace

TEST_CASE("NIST StRD: Misra1a (lower difficulty)") { check_nist<test::Misra1a>("Misra1a"); }
TEST_CASE("NIST StRD: Thurber (higher difficulty)") { check_nist<test::Thurber>("Thurber"); }
TEST_CASE("NIST StRD: MGH09 (higher difficulty)") { check_nist<test::MGH09>("MGH09"); }
// Ceres 2.1 fails BoxBOD from start 1; required only from start 2 (reported either way).
TEST_CASE("NIST StRD: BoxBOD (higher difficulty)") { check_nist<test::BoxBOD>("BoxBOD", false); }
TEST_CASE("NIST StRD: Rat43 (higher difficulty)") { check_nist<test::Rat43>("Rat43"); }
TEST_CASE("NIST StRD: Eckerle4 (higher difficulty)") { check_nist<test::Eckerle4>("Eckerle4"); }
