#pragma once
// Checks a CostFunction's Jacobians against central finite differences.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <lpuppet/solve/cost.hpp>
#include <vector>

namespace lpuppet::test {

/// @return the largest |analytic − numeric| / max(1, |numeric|) over all entries
inline double jacobian_error(const CostFunction& cost, std::vector<std::vector<double>> params, double h = 1e-6) {
  const int m = cost.num_residuals();
  const auto& sizes = cost.parameter_block_sizes();
  const int nb = static_cast<int>(sizes.size());
  std::vector<const double*> ptr(nb);
  for (int b = 0; b < nb; ++b) ptr[b] = params[b].data();
  std::vector<std::vector<double>> jac(nb);
  std::vector<double*> jp(nb);
  for (int b = 0; b < nb; ++b) {
    jac[b].assign(static_cast<std::size_t>(m) * sizes[b], 0.0);
    jp[b] = jac[b].data();
  }
  std::vector<double> r(m), rp(m), rm(m);
  REQUIRE(cost.evaluate(ptr.data(), r.data(), jp.data()));
  std::vector<double> r2(m);
  REQUIRE(cost.evaluate(ptr.data(), r2.data(), nullptr));
  for (int i = 0; i < m; ++i) CHECK(r2[i] == doctest::Approx(r[i]).epsilon(1e-12));
  double worst = 0;
  for (int b = 0; b < nb; ++b)
    for (int j = 0; j < sizes[b]; ++j) {
      const double keep = params[b][j];
      params[b][j] = keep + h;
      REQUIRE(cost.evaluate(ptr.data(), rp.data(), nullptr));
      params[b][j] = keep - h;
      REQUIRE(cost.evaluate(ptr.data(), rm.data(), nullptr));
      params[b][j] = keep;
      for (int i = 0; i < m; ++i) {
        const double num = (rp[i] - rm[i]) / (2 * h);
        worst = std::max(worst, std::abs(jac[b][i * sizes[b] + j] - num) / std::max(1.0, std::abs(num)));
      }
    }
  return worst;
}

}  // namespace lpuppet::test
