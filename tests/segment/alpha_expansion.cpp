#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <lpuppet/segment/alpha_expansion.hpp>
#include <random>
#include <vector>

using namespace lpuppet;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

struct Tiny {
  int n = 0, L = 0;
  std::vector<double> unary;  // n x L
  std::vector<PairwiseTerm> edges;
};

// n nodes, L labels, random unaries in [0, 1] (some +inf when `restrict`),
// random edges (about half of all pairs) with weights in [0, wmax].
Tiny random_tiny(std::mt19937& rng, int n, int L, bool restrict = false, double wmax = 0.6) {
  std::uniform_real_distribution<double> u(0, 1);
  Tiny t;
  t.n = n;
  t.L = L;
  t.unary.resize(static_cast<std::size_t>(n) * L);
  for (double& c : t.unary) c = u(rng);
  if (restrict)
    for (int p = 0; p < n; ++p) {
      const int keep = static_cast<int>(u(rng) * L);  // always allowed
      for (int l = 0; l < L; ++l)
        if (l != keep && u(rng) < 0.4) t.unary[static_cast<std::size_t>(p) * L + l] = kInf;
    }
  for (int i = 0; i < n; ++i)
    for (int j = i + 1; j < n; ++j)
      if (u(rng) < 0.5) t.edges.push_back({i, j, wmax * u(rng)});
  return t;
}

// All L^n labellings; calls f(labels).
template <class F>
void for_all_labellings(int n, int L, F&& f) {
  std::vector<int> l(static_cast<std::size_t>(n), 0);
  for (;;) {
    f(l);
    int k = 0;
    while (k < n && ++l[static_cast<std::size_t>(k)] == L) l[static_cast<std::size_t>(k++)] = 0;
    if (k == n) return;
  }
}

template <class AE>
double global_minimum(const AE& ae, int n, int L) {
  double best = kInf;
  for_all_labellings(n, L, [&](const std::vector<int>& l) { best = std::min(best, ae.energy(l)); });
  return best;
}

// No α-expansion (over the nodes with band != 0) lowers E(labels): checked
// over every subset of the nodes that may switch to α.
template <class AE>
bool expansion_optimal(const AE& ae, const std::vector<int>& labels, const std::vector<std::uint8_t>& band,
                       double tol) {
  const int n = static_cast<int>(labels.size());
  const double e = ae.energy(labels);
  for (int alpha = 0; alpha < ae.labels(); ++alpha) {
    std::vector<int> movable;
    for (int p = 0; p < n; ++p)
      if ((band.empty() || band[static_cast<std::size_t>(p)]) && labels[static_cast<std::size_t>(p)] != alpha &&
          std::isfinite(ae.unary()(p, alpha)))
        movable.push_back(p);
    for (std::uint32_t mask = 1; mask < (1u << movable.size()); ++mask) {
      std::vector<int> l = labels;
      for (std::size_t k = 0; k < movable.size(); ++k)
        if (mask >> k & 1u) l[static_cast<std::size_t>(movable[k])] = alpha;
      if (ae.energy(l) < e - tol) return false;
    }
  }
  return true;
}

// Truncated linear distance min(|a - b|, 2): a metric.
struct TruncatedLinear {
  double operator()(int a, int b) const { return std::min(std::abs(a - b), 2) * 1.0; }
};

}  // namespace

TEST_CASE("energy() sums unary and pairwise terms") {
  const std::vector<double> unary = {0.0, 1.0, 2.0,  //
                                     3.0, 0.5, 0.0,  //
                                     1.0, 1.0, 1.0};
  const std::vector<PairwiseTerm> edges = {{0, 1, 2.0}, {1, 2, 0.5}, {0, 2, 1.5}, {1, 1, 9.0}};
  AlphaExpansion ae(3, 3, DenseUnary{unary.data(), 3}, edges);
  CHECK(ae.energy({0, 0, 0}) == doctest::Approx(0 + 3 + 1));
  CHECK(ae.energy({0, 1, 2}) == doctest::Approx(0 + 0.5 + 1 + 2.0 + 0.5 + 1.5));
  CHECK(ae.energy({2, 2, 1}) == doctest::Approx(2 + 0 + 1 + 0 + 0.5 + 1.5));
  AlphaExpansion tl(3, 3, DenseUnary{unary.data(), 3}, edges, TruncatedLinear{});
  CHECK(tl.energy({0, 1, 2}) == doctest::Approx(1.5 + 2.0 * 1 + 0.5 * 1 + 1.5 * 2));
  CHECK_THROWS_AS(ae.energy({0, 1}), std::invalid_argument);
  CHECK_THROWS_AS(ae.energy({0, 1, 3}), std::out_of_range);
}

TEST_CASE("Potts on tiny problems: within twice the global minimum, and expansion-optimal") {
  std::mt19937 rng(1);
  int exact = 0;
  const int trials = 150;
  for (int t = 0; t < trials; ++t) {
    const Tiny p = random_tiny(rng, 6, 3, false, t % 2 ? 0.6 : 2.0);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges);
    AlphaExpansionOptions opt;
    if (t % 3 == 0) opt.capacity_scaling = 4;  // the moves' max-flow with Juan & Boykov's scaling
    const AlphaExpansionResult r = ae.minimize(opt);
    const double best = global_minimum(ae, p.n, p.L);
    CHECK(r.converged);
    CHECK(r.energy == doctest::Approx(ae.energy(r.labels)));
    CHECK(r.energy <= 2 * best + 1e-9);  // Boykov, Veksler & Zabih 2001, Thm. 6.1 (c = 1 for Potts)
    CHECK(r.energy >= best - 1e-9);
    CHECK(expansion_optimal(ae, r.labels, {}, 1e-9));
    exact += r.energy <= best + 1e-9;
  }
  MESSAGE("global minimum reached on " << exact << " of " << trials);
  CHECK(exact > trials / 2);
}

TEST_CASE("a non-metric distance: moves stay safe (the energy never increases)") {
  struct Squared {
    double operator()(int a, int b) const { return double((a - b) * (a - b)); }
  };
  std::mt19937 rng(9);
  for (int t = 0; t < 60; ++t) {
    const Tiny p = random_tiny(rng, 6, 4, false, 1.0);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges, Squared{});
    AlphaExpansionOptions opt;
    opt.record_moves = true;
    opt.initial_labels.assign(static_cast<std::size_t>(p.n), t % p.L);
    const AlphaExpansionResult r = ae.minimize(opt);
    double prev = ae.energy(opt.initial_labels);
    for (double e : r.move_energy) {
      CHECK(e <= prev + 1e-12);
      prev = e;
    }
    CHECK(r.energy == doctest::Approx(ae.energy(r.labels)));
    CHECK(r.energy <= ae.energy(opt.initial_labels) + 1e-12);
  }
}

TEST_CASE("max_cycles stops early") {
  std::mt19937 rng(10);
  const Tiny p = random_tiny(rng, 8, 4, false, 1.5);
  AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges);
  AlphaExpansionOptions opt;
  opt.max_cycles = 1;
  const AlphaExpansionResult one = ae.minimize(opt);
  CHECK(one.cycles == 1);
  CHECK(one.moves == p.L);
  const AlphaExpansionResult all = ae.minimize();
  CHECK(all.converged);
  CHECK(all.energy <= one.energy + 1e-12);
  opt.max_cycles = 0;
  const AlphaExpansionResult none = ae.minimize(opt);
  CHECK(none.moves == 0);
  CHECK(none.labels == ae.cheapest_labels());
  CHECK_FALSE(none.converged);
}

TEST_CASE("two labels: α-expansion is exact (binary submodular)") {
  std::mt19937 rng(2);
  for (int t = 0; t < 200; ++t) {
    const Tiny p = random_tiny(rng, 3 + t % 6, 2);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges);
    const AlphaExpansionResult r = ae.minimize();
    REQUIRE(r.energy == doctest::Approx(global_minimum(ae, p.n, p.L)).epsilon(1e-12));
  }
}

TEST_CASE("a metric distance (truncated linear): within 2 max V / min V of the minimum, expansion-optimal") {
  std::mt19937 rng(3);
  for (int t = 0; t < 80; ++t) {
    const Tiny p = random_tiny(rng, 5, 4);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges, TruncatedLinear{});
    const AlphaExpansionResult r = ae.minimize();
    const double best = global_minimum(ae, p.n, p.L);
    CHECK(r.energy <= 2 * 2 * best + 1e-9);
    CHECK(expansion_optimal(ae, r.labels, {}, 1e-9));
  }
}

TEST_CASE("the energy never increases from move to move") {
  std::mt19937 rng(4);
  for (int t = 0; t < 60; ++t) {
    const Tiny p = random_tiny(rng, 7, 4);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges);
    AlphaExpansionOptions opt;
    opt.record_moves = true;
    opt.initial_labels.assign(static_cast<std::size_t>(p.n), 0);
    for (int i = 0; i < p.n; ++i) opt.initial_labels[static_cast<std::size_t>(i)] = (i * 7 + t) % p.L;
    const AlphaExpansionResult r = ae.minimize(opt);
    REQUIRE(r.move_energy.size() == static_cast<std::size_t>(r.moves));
    REQUIRE(r.move_label.size() == static_cast<std::size_t>(r.moves));
    double prev = ae.energy(opt.initial_labels);
    for (double e : r.move_energy) {
      CHECK(e <= prev + 1e-12);
      prev = e;
    }
    CHECK(prev == doctest::Approx(r.energy).epsilon(1e-12));

    // The same with single moves, the energy recomputed from the labels.
    std::vector<int> l = opt.initial_labels;
    double e = ae.energy(l);
    for (int cycle = 0; cycle < 3; ++cycle)
      for (int alpha = 0; alpha < p.L; ++alpha) {
        const double delta = ae.expand(alpha, l);
        const double e2 = ae.energy(l);
        CHECK(delta <= 0);
        CHECK(e2 == doctest::Approx(e + delta).epsilon(1e-12));
        CHECK(e2 <= e + 1e-12);
        e = e2;
      }
  }
}

TEST_CASE("restricted labels (infinite unary cost) are honoured") {
  std::mt19937 rng(5);
  for (int t = 0; t < 80; ++t) {
    const Tiny p = random_tiny(rng, 6, 3, true);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges);
    const AlphaExpansionResult r = ae.minimize();
    for (int i = 0; i < p.n; ++i) CHECK(std::isfinite(p.unary[static_cast<std::size_t>(i) * p.L + r.labels[static_cast<std::size_t>(i)]]));
    CHECK(std::isfinite(r.energy));
    const double best = global_minimum(ae, p.n, p.L);
    CHECK(r.energy <= 2 * best + 1e-9);
    CHECK(expansion_optimal(ae, r.labels, {}, 1e-9));
    // A start on a forbidden label is moved to the node's cheapest label.
    AlphaExpansionOptions opt;
    opt.initial_labels.assign(static_cast<std::size_t>(p.n), 0);
    const AlphaExpansionResult r2 = ae.minimize(opt);
    for (int i = 0; i < p.n; ++i) CHECK(std::isfinite(p.unary[static_cast<std::size_t>(i) * p.L + r2.labels[static_cast<std::size_t>(i)]]));
  }
  // All labels forbidden somewhere: an error.
  std::vector<double> unary = {kInf, kInf, 0.0, 1.0};
  AlphaExpansion ae(2, 2, DenseUnary{unary.data(), 2}, {{0, 1, 1.0}});
  CHECK_THROWS_AS(ae.minimize(), std::invalid_argument);
}

TEST_CASE("a band: fixed nodes are untouched, the free ones expansion-optimal") {
  std::mt19937 rng(6);
  std::uniform_real_distribution<double> u(0, 1);
  for (int t = 0; t < 80; ++t) {
    const Tiny p = random_tiny(rng, 7, 3);
    AlphaExpansion ae(p.n, p.L, DenseUnary{p.unary.data(), p.L}, p.edges);
    AlphaExpansionOptions opt;
    opt.band.assign(static_cast<std::size_t>(p.n), 0);
    opt.initial_labels.assign(static_cast<std::size_t>(p.n), 0);
    for (int i = 0; i < p.n; ++i) {
      opt.band[static_cast<std::size_t>(i)] = u(rng) < 0.5;
      opt.initial_labels[static_cast<std::size_t>(i)] = static_cast<int>(u(rng) * p.L);
    }
    const AlphaExpansionResult r = ae.minimize(opt);
    for (int i = 0; i < p.n; ++i)
      if (!opt.band[static_cast<std::size_t>(i)]) CHECK(r.labels[static_cast<std::size_t>(i)] == opt.initial_labels[static_cast<std::size_t>(i)]);
    CHECK(r.energy <= ae.energy(opt.initial_labels) + 1e-12);
    CHECK(expansion_optimal(ae, r.labels, opt.band, 1e-9));
    // Within the band the result is as good as the best labelling of the free
    // nodes up to the factor 2 (the fixed nodes act as unary terms).
    double best = kInf;
    for_all_labellings(p.n, p.L, [&](const std::vector<int>& l) {
      for (int i = 0; i < p.n; ++i)
        if (!opt.band[static_cast<std::size_t>(i)] && l[static_cast<std::size_t>(i)] != opt.initial_labels[static_cast<std::size_t>(i)]) return;
      best = std::min(best, ae.energy(l));
    });
    CHECK(r.energy <= 2 * best + 1e-9);
  }
}

TEST_CASE("boundary_band marks the nodes within some hops of a label boundary") {
  // A path 0-1-2-3-4-5-6 with labels 0 0 0 1 1 1 1: boundary between 2 and 3.
  std::vector<PairwiseTerm> edges;
  for (int i = 0; i < 6; ++i) edges.push_back({i, i + 1, 1.0});
  const std::vector<int> labels = {0, 0, 0, 1, 1, 1, 1};
  CHECK(boundary_band(7, labels, edges, 0) == std::vector<std::uint8_t>{0, 0, 1, 1, 0, 0, 0});
  CHECK(boundary_band(7, labels, edges, 1) == std::vector<std::uint8_t>{0, 1, 1, 1, 1, 0, 0});
  CHECK(boundary_band(7, labels, edges, 5) == std::vector<std::uint8_t>{1, 1, 1, 1, 1, 1, 1});
}

TEST_CASE("a noisy grid: four regions recovered, deterministic, the object reusable") {
  const int W = 40, H = 30, L = 4, n = W * H;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<int> truth(static_cast<std::size_t>(n));
  std::vector<double> unary(static_cast<std::size_t>(n) * L);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const int p = y * W + x, l = (x >= W / 2) + 2 * (y >= H / 2);
      truth[static_cast<std::size_t>(p)] = l;
      for (int k = 0; k < L; ++k) unary[static_cast<std::size_t>(p) * L + k] = (k == l ? 0.3 : 0.6) + 0.6 * (u(rng) - 0.5);
    }
  std::vector<PairwiseTerm> edges;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (x + 1 < W) edges.push_back({y * W + x, y * W + x + 1, 0.5});
      if (y + 1 < H) edges.push_back({y * W + x, (y + 1) * W + x, 0.5});
      if (x + 1 < W && y + 1 < H) edges.push_back({y * W + x, (y + 1) * W + x + 1, 0.25});
    }
  AlphaExpansion ae(n, L, DenseUnary{unary.data(), L}, edges);
  const std::vector<int> start = ae.cheapest_labels();
  int start_wrong = 0;
  for (int p = 0; p < n; ++p) start_wrong += start[static_cast<std::size_t>(p)] != truth[static_cast<std::size_t>(p)];
  const AlphaExpansionResult r = ae.minimize();
  int wrong = 0;
  for (int p = 0; p < n; ++p) wrong += r.labels[static_cast<std::size_t>(p)] != truth[static_cast<std::size_t>(p)];
  CHECK(start_wrong > n / 10);
  CHECK(wrong < n / 100);
  CHECK(r.converged);
  CHECK(r.energy < ae.energy(start));
  const AlphaExpansionResult again = ae.minimize();
  CHECK(again.labels == r.labels);
  CHECK(again.energy == r.energy);
  // The free function gives the same.
  const AlphaExpansionResult f = alpha_expansion(n, L, DenseUnary{unary.data(), L}, edges);
  CHECK(f.labels == r.labels);
  // A band around the boundaries of the start leaves the rest as it was.
  AlphaExpansionOptions opt;
  opt.initial_labels = truth;
  opt.band = boundary_band(n, truth, edges, 1);
  const AlphaExpansionResult b = ae.minimize(opt);
  for (int p = 0; p < n; ++p)
    if (!opt.band[static_cast<std::size_t>(p)]) CHECK(b.labels[static_cast<std::size_t>(p)] == truth[static_cast<std::size_t>(p)]);
  CHECK(b.energy <= ae.energy(truth));
  // Capacity scaling in the moves' max-flow (forced on): as good.
  AlphaExpansionOptions scaled;
  scaled.capacity_scaling = 16;
  const AlphaExpansionResult s = ae.minimize(scaled);
  int wrong_s = 0;
  for (int p = 0; p < n; ++p) wrong_s += s.labels[static_cast<std::size_t>(p)] != truth[static_cast<std::size_t>(p)];
  CHECK(wrong_s < n / 100);
  CHECK(s.energy == doctest::Approx(r.energy).epsilon(1e-3));
}

TEST_CASE("a functor unary and bad input") {
  // Costs from a lambda: node p prefers label p % 3.
  auto cost = [](int p, int l) { return l == p % 3 ? 0.0 : 1.0; };
  AlphaExpansion ae(9, 3, cost, {{0, 1, 0.1}, {1, 2, 0.1}});
  const AlphaExpansionResult r = ae.minimize();
  for (int p = 0; p < 9; ++p) CHECK(r.labels[static_cast<std::size_t>(p)] == p % 3);
  CHECK_THROWS_AS(AlphaExpansion(2, 2, cost, {{0, 2, 1.0}}), std::out_of_range);
  CHECK_THROWS_AS(AlphaExpansion(2, 2, cost, {{0, 1, -1.0}}), std::invalid_argument);
  AlphaExpansionOptions opt;
  opt.band = {1};
  CHECK_THROWS_AS(ae.minimize(opt), std::invalid_argument);
}
