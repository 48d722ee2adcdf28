// Hard segmentation (docs/method.md §6): our Boykov–Kolmogorov max-flow (MaxFlow on
// the general graph, GridMaxFlow with the grid's structure implied) against
// OpenCV's cv::detail::GCGraph on an identical image graph (300 x 400, all
// pixel pairs within 3 px), and α-expansion for 8 labels on a 300 x 400 frame,
// with and without a band around the label boundaries.
// Usage: bench_segment [--quick]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <lpuppet/segment/alpha_expansion.hpp>
#include <lpuppet/segment/maxflow.hpp>
#include <random>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc/detail/gcgraph.hpp>

using namespace lpuppet;

namespace {

// Times are CPU seconds of this (single-threaded) process, so that other
// load on the machine does not count; main() prints the wall/CPU ratio.
struct Clock {
  static std::clock_t now() { return std::clock(); }
};
double since(std::clock_t t) { return static_cast<double>(std::clock() - t) / CLOCKS_PER_SEC; }
double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

constexpr int kW = 400, kH = 300;

// A smooth random colour image (low-frequency waves) with a few sharp-edged
// shapes on it, colours in [0, 1]; and the region each pixel belongs to.
struct Frame {
  std::vector<float> rgb;   // kW * kH * 3
  std::vector<int> region;  // kW * kH, 0..regions-1
};

Frame make_frame(int regions, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  Frame f;
  f.rgb.resize(static_cast<std::size_t>(kW) * kH * 3);
  f.region.resize(static_cast<std::size_t>(kW) * kH);
  // Regions: Voronoi cells of random seeds with wavy borders.
  std::vector<double> sx(regions), sy(regions);
  std::vector<double> col(static_cast<std::size_t>(regions) * 3);
  for (int r = 0; r < regions; ++r) {
    sx[r] = u(rng) * kW;
    sy[r] = u(rng) * kH;
    for (int c = 0; c < 3; ++c) col[static_cast<std::size_t>(r) * 3 + c] = 0.15 + 0.7 * u(rng);
  }
  double wave[3][4];
  for (auto& w : wave)
    for (double& v : w) v = u(rng);
  std::normal_distribution<double> noise(0, 0.02);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const double wx = x + 8 * std::sin(y * 0.05 + 1.3), wy = y + 8 * std::sin(x * 0.04 + 0.4);
      int best = 0;
      double bd = 1e30;
      for (int r = 0; r < regions; ++r) {
        const double d = (wx - sx[r]) * (wx - sx[r]) + (wy - sy[r]) * (wy - sy[r]);
        if (d < bd) bd = d, best = r;
      }
      const std::size_t p = static_cast<std::size_t>(y) * kW + x;
      f.region[p] = best;
      for (int c = 0; c < 3; ++c) {
        const double smooth = 0.12 * std::sin(x * (0.01 + 0.02 * wave[c][0]) + 6 * wave[c][1]) *
                              std::cos(y * (0.01 + 0.02 * wave[c][2]) + 6 * wave[c][3]);
        f.rgb[p * 3 + c] = static_cast<float>(std::clamp(col[static_cast<std::size_t>(best) * 3 + c] + smooth + noise(rng), 0.0, 1.0));
      }
    }
  return f;
}

// Pairwise terms for all pixel pairs within `radius` px (each pair once),
// weighted as docs/method.md §6 (without the contour factor):
// w_pair exp(-|Δc|² / σ_c²) exp(-|p - q|² / σ_e²).
std::vector<PairwiseTerm> neighbourhood(const Frame& f, double radius, double w_pair, double sigma_c, double sigma_e) {
  std::vector<std::pair<int, int>> offsets;
  const int r = static_cast<int>(std::floor(radius));
  for (int dy = 0; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx) {
      if (dy == 0 && dx <= 0) continue;
      if (dx * dx + dy * dy <= radius * radius) offsets.emplace_back(dx, dy);
    }
  std::vector<PairwiseTerm> edges;
  edges.reserve(static_cast<std::size_t>(kW) * kH * offsets.size());
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x)
      for (const auto& [dx, dy] : offsets) {
        const int X = x + dx, Y = y + dy;
        if (X < 0 || X >= kW || Y >= kH) continue;
        const int p = y * kW + x, q = Y * kW + X;
        double d2 = 0;
        for (int c = 0; c < 3; ++c) {
          const double d = f.rgb[static_cast<std::size_t>(p) * 3 + c] - f.rgb[static_cast<std::size_t>(q) * 3 + c];
          d2 += d * d;
        }
        const double w = w_pair * std::exp(-d2 / (sigma_c * sigma_c)) * std::exp(-(dx * dx + dy * dy) / (sigma_e * sigma_e));
        edges.push_back({p, q, w});
      }
  return edges;
}

// ---------------------------------------------------------------- (1) max-flow

void bench_maxflow(int reps) {
  const Frame f = make_frame(2, 7);
  const std::vector<PairwiseTerm> edges = neighbourhood(f, 3.0, 7.0, 0.5, 1.0);
  const int n = kW * kH;
  // Terminal costs from a noisy two-region model: P(fg) 0.7 / 0.3 plus noise.
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-0.25, 0.25);
  std::vector<double> cs(static_cast<std::size_t>(n)), ct(static_cast<std::size_t>(n));
  for (int p = 0; p < n; ++p) {
    const double pf = std::clamp((f.region[static_cast<std::size_t>(p)] ? 0.7 : 0.3) + u(rng), 0.02, 0.98);
    cs[static_cast<std::size_t>(p)] = -std::log(1 - pf);  // source->p: paid when p is background (sink)
    ct[static_cast<std::size_t>(p)] = -std::log(pf);
  }

  // The grid's offsets (each pair once) and the offset of every edge.
  std::vector<std::pair<int, int>> offsets;
  for (int dy = 0; dy <= 3; ++dy)
    for (int dx = -3; dx <= 3; ++dx)
      if ((dy > 0 || dx > 0) && dx * dx + dy * dy <= 9) offsets.emplace_back(dx, dy);
  std::vector<int> edge_offset(edges.size());
  for (std::size_t e = 0; e < edges.size(); ++e) {
    const int dx = edges[e].j % kW - edges[e].i % kW, dy = edges[e].j / kW - edges[e].i / kW;
    edge_offset[e] = static_cast<int>(std::find(offsets.begin(), offsets.end(), std::make_pair(dx, dy)) - offsets.begin());
  }

  std::vector<double> tb, tc, gb, gc, rb, rc, db, dc, eb, ec;
  double ours_flow = 0, cv_flow = 0, reused_flow = 0, grid_flow = 0, grid_reused_flow = 0;
  int ours_fg = 0, cv_fg = 0, grid_fg = 0;
  MaxFlow<double> reused(n, static_cast<int>(edges.size()));
  GridMaxFlow<double> grid_reused(kW, kH, offsets);
  // The node, terminal and edge calls of a build (the timed part).
  auto fill_list = [&](MaxFlow<double>& g) {
    g.add_nodes(n);
    for (int p = 0; p < n; ++p) g.add_tedge(p, cs[static_cast<std::size_t>(p)], ct[static_cast<std::size_t>(p)]);
    for (const PairwiseTerm& e : edges) g.add_edge(e.i, e.j, e.weight, e.weight);
  };
  auto fill_grid = [&](GridMaxFlow<double>& g) {
    for (int p = 0; p < n; ++p) g.add_tedge(p, cs[static_cast<std::size_t>(p)], ct[static_cast<std::size_t>(p)]);
    for (std::size_t e = 0; e < edges.size(); ++e) g.add_edge(edges[e].i, edge_offset[e], edges[e].weight, edges[e].weight);
  };
  for (int rep = 0; rep <= reps; ++rep) {  // rep 0: warm-up
    {
      auto t0 = Clock::now();
      MaxFlow<double> g(n, static_cast<int>(edges.size()));
      fill_list(g);
      const double b = since(t0);
      t0 = Clock::now();
      ours_flow = g.maxflow();
      const double c = since(t0);
      ours_fg = 0;
      for (int p = 0; p < n; ++p) ours_fg += g.what_segment(p) == MaxFlow<double>::SOURCE;
      if (rep) tb.push_back(b), tc.push_back(c);
    }
    {  // the same object for every run: clear() keeps the memory
      auto t0 = Clock::now();
      reused.clear();
      fill_list(reused);
      const double b = since(t0);
      t0 = Clock::now();
      reused_flow = reused.maxflow();
      const double c = since(t0);
      if (rep) rb.push_back(b), rc.push_back(c);
    }
    {  // the grid: a fresh object, then one object for every run
      auto t0 = Clock::now();
      GridMaxFlow<double> g(kW, kH, offsets);
      fill_grid(g);
      const double b = since(t0);
      t0 = Clock::now();
      grid_flow = g.maxflow();
      const double c = since(t0);
      grid_fg = 0;
      for (int p = 0; p < n; ++p) grid_fg += g.what_segment(p) == GridMaxFlow<double>::SOURCE;
      if (rep) db.push_back(b), dc.push_back(c);

      t0 = Clock::now();
      grid_reused.clear();
      fill_grid(grid_reused);
      const double b2 = since(t0);
      t0 = Clock::now();
      grid_reused_flow = grid_reused.maxflow();
      const double c2 = since(t0);
      if (rep) eb.push_back(b2), ec.push_back(c2);
    }
    {
      auto t0 = Clock::now();
      cv::detail::GCGraph<double> g(static_cast<unsigned>(n), static_cast<unsigned>(2 * edges.size()));
      for (int p = 0; p < n; ++p) g.addVtx();
      for (int p = 0; p < n; ++p) g.addTermWeights(p, cs[static_cast<std::size_t>(p)], ct[static_cast<std::size_t>(p)]);
      for (const PairwiseTerm& e : edges) g.addEdges(e.i, e.j, e.weight, e.weight);
      const double b = since(t0);
      t0 = Clock::now();
      cv_flow = g.maxFlow();
      const double c = since(t0);
      cv_fg = 0;
      for (int p = 0; p < n; ++p) cv_fg += g.inSourceSegment(p);
      if (rep) gb.push_back(b), gc.push_back(c);
    }
  }
  const double rel = std::max({std::abs(ours_flow - cv_flow), std::abs(reused_flow - cv_flow), std::abs(grid_flow - cv_flow),
                               std::abs(grid_reused_flow - cv_flow)}) /
                     std::abs(cv_flow);
  std::printf("### Max-flow: %d x %d grid, all pairs within 3 px (%zu edges), double capacities, median of %d\n\n", kH,
              kW, edges.size(), reps);
  std::printf("| | build (ms) | maxflow (ms) | total (ms) | flow | source side (px) |\n|---|---:|---:|---:|---:|---:|\n");
  std::printf("| lpuppet::MaxFlow | %.1f | %.1f | %.1f | %.6f | %d |\n", 1e3 * median(tb), 1e3 * median(tc),
              1e3 * (median(tb) + median(tc)), ours_flow, ours_fg);
  std::printf("| lpuppet::MaxFlow, object reused (clear) | %.1f | %.1f | %.1f | %.6f | |\n", 1e3 * median(rb),
              1e3 * median(rc), 1e3 * (median(rb) + median(rc)), reused_flow);
  std::printf("| lpuppet::GridMaxFlow | %.1f | %.1f | %.1f | %.6f | %d |\n", 1e3 * median(db), 1e3 * median(dc),
              1e3 * (median(db) + median(dc)), grid_flow, grid_fg);
  std::printf("| lpuppet::GridMaxFlow, object reused (clear) | %.1f | %.1f | %.1f | %.6f | |\n", 1e3 * median(eb),
              1e3 * median(ec), 1e3 * (median(eb) + median(ec)), grid_reused_flow);
  std::printf("| cv::detail::GCGraph | %.1f | %.1f | %.1f | %.6f | %d |\n", 1e3 * median(gb), 1e3 * median(gc),
              1e3 * (median(gb) + median(gc)), cv_flow, cv_fg);
  std::printf("\nagainst GCGraph (time ratio, lower is faster): MaxFlow %.2fx the cut, %.2fx with the build; GridMaxFlow %.2fx the "
              "cut, %.2fx with the build\n",
              median(tc) / median(gc), (median(tb) + median(tc)) / (median(gb) + median(gc)), median(dc) / median(gc),
              (median(db) + median(dc)) / (median(gb) + median(gc)));
  std::printf("\nrelative flow difference %.2e (%s); build = node, terminal and edge calls (capacities computed beforehand), "
              "fresh objects unless said otherwise\n\n", rel, rel <= 1e-6 ? "ok" : "MISMATCH");
}

// ------------------------------------------------------------ (2) α-expansion

void bench_alpha_expansion(int reps, double radius, const char* neighbourhood_name) {
  const int L = 8, n = kW * kH;
  const Frame f = make_frame(L, 21);
  const std::vector<PairwiseTerm> edges = neighbourhood(f, radius, 7.0, 0.5, 1.0);
  // Noisy unaries in [0, 1]: the true region cheap, the others dear, with
  // noise strong enough that the per-pixel argmin is wrong on ~10% of pixels.
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<double> unary(static_cast<std::size_t>(n) * L);
  for (int p = 0; p < n; ++p)
    for (int l = 0; l < L; ++l)
      unary[static_cast<std::size_t>(p) * L + l] =
          std::clamp((l == f.region[static_cast<std::size_t>(p)] ? 0.25 : 0.65) + 0.5 * (u(rng) - 0.5), 0.0, 1.0);

  const auto tc = Clock::now();
  AlphaExpansion ae(n, L, DenseUnary{unary.data(), L}, edges);
  const double construct = since(tc);

  // A start as the pipeline has one (e.g. the labels of the rendered puppet):
  // the true regions displaced by up to 3 px along waves.
  std::vector<int> start(static_cast<std::size_t>(n));
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const int X = std::clamp(x + static_cast<int>(std::lround(3 * std::sin(y * 0.07))), 0, kW - 1);
      const int Y = std::clamp(y + static_cast<int>(std::lround(3 * std::cos(x * 0.05))), 0, kH - 1);
      start[static_cast<std::size_t>(y) * kW + x] = f.region[static_cast<std::size_t>(Y) * kW + X];
    }
  auto off = [&](const std::vector<int>& l) {
    int k = 0;
    for (int p = 0; p < n; ++p) k += l[static_cast<std::size_t>(p)] != f.region[static_cast<std::size_t>(p)];
    return k;
  };
  // The band: pixels within 4 px of a boundary of the start (the others
  // keep their labels); "nearby labels": a band pixel may take only the
  // labels of the start within 4 px of it (+inf elsewhere).
  const int R = 5;
  std::vector<std::uint8_t> band(static_cast<std::size_t>(n), 0);
  std::vector<double> restricted = unary;
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const std::size_t p = static_cast<std::size_t>(y) * kW + x;
      std::uint32_t near = 0;
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          const int X = x + dx, Y = y + dy;
          if (dx * dx + dy * dy > R * R || X < 0 || Y < 0 || X >= kW || Y >= kH) continue;
          near |= 1u << start[static_cast<std::size_t>(Y) * kW + X];
        }
      band[p] = near != (1u << start[p]);
      for (int l = 0; l < L; ++l)
        if (!(near >> l & 1u)) restricted[p * L + l] = std::numeric_limits<double>::infinity();
    }

  struct Row {
    const char* name;
    int free = 0, cycles = 0, moves = 0, wrong = 0;
    double cycle_ms = 0, total_ms = 0, e = 0;
  };
  std::vector<Row> rows;
  auto run = [&](const char* name, bool use_band, bool nearby, int runs) {
    Row row;
    row.name = name;
    AlphaExpansionOptions opt;
    opt.initial_labels = start;
    if (use_band) opt.band = band;
    row.free = use_band ? static_cast<int>(std::count(band.begin(), band.end(), 1)) : n;
    ae.set_unary(DenseUnary{(nearby ? restricted : unary).data(), L});
    std::vector<double> t1, tall;
    AlphaExpansionResult r;
    for (int rep = 0; rep <= runs; ++rep) {
      AlphaExpansionOptions one = opt;
      one.max_cycles = 1;
      auto t0 = Clock::now();
      ae.minimize(one);
      const double a = since(t0);
      t0 = Clock::now();
      r = ae.minimize(opt);
      const double b = since(t0);
      if (rep || runs == 0) t1.push_back(a), tall.push_back(b);
    }
    row.cycle_ms = 1e3 * median(t1);
    row.total_ms = 1e3 * median(tall);
    row.cycles = r.cycles;
    row.moves = r.moves;
    ae.set_unary(DenseUnary{unary.data(), L});
    row.e = ae.energy(r.labels);
    row.wrong = off(r.labels);
    rows.push_back(row);
  };
  run("whole frame (1 run)", false, false, 0);
  run("band", true, false, reps);
  run("band, nearby labels only", true, true, reps);

  std::printf("### α-expansion: %d labels, %d x %d, %s (%zu terms), Potts with contrast; median of %d\n\n", L, kH, kW,
              neighbourhood_name, edges.size(), reps);
  std::printf("start: %d px off the true regions (E = %.1f); band: within %d px of its boundaries; setup (adjacency) %.1f ms\n\n",
              off(start), ae.energy(start), R, 1e3 * construct);
  std::printf("| | free px | first cycle (ms) | to convergence (ms) | cycles | moves | E | px off |\n");
  std::printf("|---|---:|---:|---:|---:|---:|---:|---:|\n");
  for (const Row& r : rows)
    std::printf("| %s | %d | %.1f | %.1f | %d | %d | %.1f | %d |\n", r.name, r.free, r.cycle_ms, r.total_ms, r.cycles,
                r.moves, r.e, r.wrong);
  std::printf("\n");
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && std::strcmp(argv[1], "--quick") == 0;
  const auto wall0 = std::chrono::steady_clock::now();
  const std::clock_t cpu0 = std::clock();
  bench_maxflow(quick ? 1 : 5);
  bench_alpha_expansion(quick ? 1 : 5, 1.5, "8-connected");
  bench_alpha_expansion(quick ? 1 : 5, 3.0, "all pairs within 3 px");
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  std::printf("Times: CPU time of this single-threaded process (median of the runs); wall/CPU over the whole run %.2f.\n",
              wall / std::max(1e-9, since(cpu0)));
  return 0;
}
