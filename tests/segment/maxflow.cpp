#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <lpuppet/segment/maxflow.hpp>
#include <random>
#include <vector>

// OpenCV's GCGraph header uses cv:: types without including them.
#include <opencv2/core.hpp>
#include <opencv2/imgproc/detail/gcgraph.hpp>

using namespace lpuppet;

namespace {

// A small s-t graph kept as plain lists, to build both our graph and the
// brute-force cut.
template <class Cap>
struct FlowProblem {
  int n = 0;
  std::vector<Cap> source, sink;  // per node, summed over all add_tedge calls
  struct E {
    int i, j;
    Cap cap, rev;
  };
  std::vector<E> edges;
  // The tedges as added (several per node, possibly negative).
  struct T {
    int i;
    Cap s, t;
  };
  std::vector<T> tedges;

  void add_tedge(int i, Cap s, Cap t) {
    tedges.push_back({i, s, t});
    source[static_cast<std::size_t>(i)] += s;
    sink[static_cast<std::size_t>(i)] += t;
  }

  // Cut value of a labelling (bit i of `sink_side` set: node i on the sink side).
  Cap cut(const std::vector<std::uint8_t>& side) const {
    Cap c = 0;
    for (int i = 0; i < n; ++i) c += side[static_cast<std::size_t>(i)] ? source[static_cast<std::size_t>(i)] : sink[static_cast<std::size_t>(i)];
    for (const E& e : edges) {
      if (!side[static_cast<std::size_t>(e.i)] && side[static_cast<std::size_t>(e.j)]) c += e.cap;
      if (side[static_cast<std::size_t>(e.i)] && !side[static_cast<std::size_t>(e.j)]) c += e.rev;
    }
    return c;
  }

  Cap brute_force_min_cut() const {
    Cap best = 0;
    std::vector<std::uint8_t> side(static_cast<std::size_t>(n));
    for (std::uint32_t mask = 0; mask < (1u << n); ++mask) {
      for (int i = 0; i < n; ++i) side[static_cast<std::size_t>(i)] = (mask >> i) & 1u;
      const Cap c = cut(side);
      if (mask == 0 || c < best) best = c;
    }
    return best;
  }

  void build(MaxFlow<Cap>& g) const {
    g.add_nodes(n);
    for (const T& t : tedges) g.add_tedge(t.i, t.s, t.t);
    for (const E& e : edges) g.add_edge(e.i, e.j, e.cap, e.rev);
  }
};

template <class Cap>
Cap random_cap(std::mt19937& rng, int hi) {
  if constexpr (std::is_integral_v<Cap>) {
    return static_cast<Cap>(std::uniform_int_distribution<int>(0, hi)(rng));
  } else {
    return static_cast<Cap>(std::uniform_real_distribution<double>(0, hi)(rng));
  }
}

// Random graph on n nodes: edges with probability `density` (some doubled,
// some zero), one to three tedges per node, some negative.
template <class Cap>
FlowProblem<Cap> random_problem(std::mt19937& rng, int n, double density) {
  FlowProblem<Cap> p;
  p.n = n;
  p.source.assign(static_cast<std::size_t>(n), 0);
  p.sink.assign(static_cast<std::size_t>(n), 0);
  std::uniform_real_distribution<double> u(0, 1);
  for (int i = 0; i < n; ++i) {
    const int k = 1 + static_cast<int>(u(rng) * 3);
    for (int t = 0; t < k; ++t) {
      Cap s = u(rng) < 0.3 ? Cap(0) : random_cap<Cap>(rng, 20);
      Cap c = u(rng) < 0.3 ? Cap(0) : random_cap<Cap>(rng, 20);
      if (u(rng) < 0.1) s = -s;  // energies: negative terminal terms are allowed
      p.add_tedge(i, s, c);
    }
  }
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      if (i == j || u(rng) > density) continue;
      const int copies = u(rng) < 0.1 ? 2 : 1;
      for (int c = 0; c < copies; ++c)
        p.edges.push_back({i, j, u(rng) < 0.15 ? Cap(0) : random_cap<Cap>(rng, 15), u(rng) < 0.5 ? Cap(0) : random_cap<Cap>(rng, 15)});
    }
  return p;
}

// The sink side of each node (MaxFlow) or pixel (GridMaxFlow).
template <class Graph>
std::vector<std::uint8_t> segmentation(const Graph& g, int n, typename Graph::Segment free = Graph::SOURCE) {
  std::vector<std::uint8_t> side(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) side[static_cast<std::size_t>(i)] = g.what_segment(i, free) == Graph::SINK;
  return side;
}

template <class Cap>
void check_against_brute_force(int trials, std::uint32_t seed) {
  std::mt19937 rng(seed);
  for (int t = 0; t < trials; ++t) {
    const int n = 1 + t % 12;
    const double density = (t % 3 == 0) ? 0.15 : (t % 3 == 1 ? 0.35 : 0.7);
    const FlowProblem<Cap> p = random_problem<Cap>(rng, n, density);
    MaxFlow<Cap> g;
    if (t % 4 == 3) g.set_capacity_scaling(2 + t % 5, 1 + t % 3);  // Juan & Boykov's phases first
    p.build(g);
    const Cap flow = g.maxflow();
    const Cap best = p.brute_force_min_cut();
    const auto side = segmentation(g, n);
    const Cap cut = p.cut(side);
    // The sink-side default for free nodes is another minimum cut.
    std::vector<std::uint8_t> side2(static_cast<std::size_t>(n));
    for (int i = 0; i < n; ++i) side2[static_cast<std::size_t>(i)] = g.what_segment(i, MaxFlow<Cap>::SINK) == MaxFlow<Cap>::SINK;
    const Cap cut2 = p.cut(side2);
    if constexpr (std::is_integral_v<Cap>) {
      REQUIRE(flow == best);
      REQUIRE(cut == flow);
      REQUIRE(cut2 == flow);
    } else {
      const double tol = 1e-9 * (1 + std::abs(best));
      REQUIRE(std::abs(flow - best) <= tol);
      REQUIRE(std::abs(cut - flow) <= tol);
      REQUIRE(std::abs(cut2 - flow) <= tol);
    }
  }
}

// A random W x H grid; 4- or 8-connected; capacities as in segmentation.
template <class Cap>
FlowProblem<Cap> random_grid(std::mt19937& rng, int W, int H, bool eight) {
  FlowProblem<Cap> p;
  p.n = W * H;
  p.source.assign(static_cast<std::size_t>(p.n), 0);
  p.sink.assign(static_cast<std::size_t>(p.n), 0);
  std::uniform_real_distribution<double> u(0, 1);
  auto cap = [&](double v) {
    if constexpr (std::is_integral_v<Cap>)
      return static_cast<Cap>(std::lround(v * 100));
    else
      return static_cast<Cap>(v);
  };
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const bool left = x + 0.3 * W * std::sin(y * 0.2) < W / 2;
      const double pf = std::clamp((left ? 0.7 : 0.3) + 0.5 * (u(rng) - 0.5), 0.01, 0.99);
      p.add_tedge(y * W + x, cap(-std::log(1 - pf)), cap(-std::log(pf)));
    }
  const int dx[4] = {1, 0, 1, -1}, dy[4] = {0, 1, 1, 1};
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int k = 0; k < (eight ? 4 : 2); ++k) {
        const int X = x + dx[k], Y = y + dy[k];
        if (X < 0 || X >= W || Y >= H) continue;
        const double w = (k < 2 ? 1.0 : 0.7071) * 1.5 * std::exp(-3 * u(rng));
        p.edges.push_back({y * W + x, Y * W + X, cap(w), cap(w * (0.5 + u(rng)))});
      }
  return p;
}

template <class Cap>
Cap gcgraph_flow(const FlowProblem<Cap>& p) {
  cv::detail::GCGraph<Cap> g(static_cast<unsigned>(p.n), static_cast<unsigned>(2 * p.edges.size()));
  for (int i = 0; i < p.n; ++i) g.addVtx();
  for (const auto& t : p.tedges) g.addTermWeights(t.i, t.s, t.t);
  for (const auto& e : p.edges) g.addEdges(e.i, e.j, e.cap, e.rev);
  return g.maxFlow();
}

}  // namespace

TEST_CASE("max-flow equals the brute-force min cut on small random graphs (int)") {
  check_against_brute_force<int>(400, 12345u);
}

TEST_CASE("max-flow equals the brute-force min cut on small random graphs (double)") {
  check_against_brute_force<double>(400, 777u);
}

TEST_CASE("max-flow equals the brute-force min cut on small random graphs (float, long long)") {
  check_against_brute_force<long long>(100, 99u);
  std::mt19937 rng(5);
  for (int t = 0; t < 100; ++t) {
    const FlowProblem<float> p = random_problem<float>(rng, 1 + t % 10, 0.4);
    MaxFlow<float> g;
    p.build(g);
    const float flow = g.maxflow();
    const float best = p.brute_force_min_cut();
    CHECK(std::abs(flow - best) <= 1e-4f * (1 + std::abs(best)));
    CHECK(std::abs(p.cut(segmentation(g, p.n)) - flow) <= 1e-4f * (1 + std::abs(best)));
  }
}

TEST_CASE("max-flow agrees with OpenCV's GCGraph on random 50x50 grids") {
  for (int eight = 0; eight < 2; ++eight)
    for (std::uint32_t seed = 1; seed <= 4; ++seed) {
      CAPTURE(eight);
      CAPTURE(seed);
      std::mt19937 rng(seed);
      const FlowProblem<double> pd = random_grid<double>(rng, 50, 50, eight != 0);
      MaxFlow<double> gd;
      pd.build(gd);
      const double fd = gd.maxflow();
      const double cv_fd = gcgraph_flow(pd);
      CHECK(fd == doctest::Approx(cv_fd).epsilon(1e-9));
      CHECK(pd.cut(segmentation(gd, pd.n)) == doctest::Approx(fd).epsilon(1e-9));
      MaxFlow<double> gs;  // with capacity scaling
      gs.set_capacity_scaling(4, 2);
      pd.build(gs);
      CHECK(gs.maxflow() == doctest::Approx(cv_fd).epsilon(1e-9));
      CHECK(pd.cut(segmentation(gs, pd.n)) == doctest::Approx(fd).epsilon(1e-9));

      std::mt19937 rng2(seed + 100);
      const FlowProblem<int> pi = random_grid<int>(rng2, 50, 50, eight != 0);
      MaxFlow<int> gi;
      pi.build(gi);
      const int fi = gi.maxflow();
      CHECK(fi == gcgraph_flow(pi));
      CHECK(pi.cut(segmentation(gi, pi.n)) == fi);
    }
}

TEST_CASE("degenerate graphs") {
  SUBCASE("empty graph") {
    MaxFlow<int> g;
    CHECK(g.maxflow() == 0);
    CHECK(g.maxflow() == 0);
  }
  SUBCASE("single node") {
    MaxFlow<double> g;
    g.add_node();
    g.add_tedge(0, 3, 5);
    CHECK(g.maxflow() == 3);
    CHECK(g.what_segment(0) == MaxFlow<double>::SINK);  // 3 on the sink side, 5 on the source side
    MaxFlow<int> h;
    h.add_node();
    h.add_tedge(0, 7, 2);
    CHECK(h.maxflow() == 2);
    CHECK(h.what_segment(0) == MaxFlow<int>::SOURCE);
  }
  SUBCASE("no edges: the sum of per-node minima") {
    MaxFlow<int> g;
    g.add_nodes(5);
    int expect = 0;
    for (int i = 0; i < 5; ++i) {
      g.add_tedge(i, i + 1, 5 - i);
      expect += std::min(i + 1, 5 - i);
    }
    CHECK(g.maxflow() == expect);
    CHECK(g.what_segment(0) == MaxFlow<int>::SINK);    // 1 on the sink side, 5 on the source side
    CHECK(g.what_segment(4) == MaxFlow<int>::SOURCE);
  }
  SUBCASE("zero capacities everywhere") {
    MaxFlow<double> g;
    g.add_nodes(4);
    for (int i = 0; i < 4; ++i) g.add_tedge(i, 0, 0);
    g.add_edge(0, 1, 0, 0);
    g.add_edge(2, 3, 0, 0);
    CHECK(g.maxflow() == 0);
    for (int i = 0; i < 4; ++i) {
      CHECK(g.what_segment(i) == MaxFlow<double>::SOURCE);
      CHECK(g.what_segment(i, MaxFlow<double>::SINK) == MaxFlow<double>::SINK);
    }
  }
  SUBCASE("terminals in disconnected components") {
    MaxFlow<int> g;
    g.add_nodes(4);
    g.add_tedge(0, 10, 0);
    g.add_tedge(3, 0, 10);
    g.add_edge(0, 1, 5, 5);
    g.add_edge(2, 3, 5, 5);
    CHECK(g.maxflow() == 0);
    CHECK(g.what_segment(0) == MaxFlow<int>::SOURCE);
    CHECK(g.what_segment(1) == MaxFlow<int>::SOURCE);
    CHECK(g.what_segment(2) == MaxFlow<int>::SINK);
    CHECK(g.what_segment(3) == MaxFlow<int>::SINK);
  }
  SUBCASE("a chain: the smallest link") {
    MaxFlow<double> g;
    g.add_nodes(4);
    g.add_tedge(0, 9, 0);
    g.add_tedge(3, 0, 8);
    g.add_edge(0, 1, 4, 0);
    g.add_edge(1, 2, 1.5, 100);
    g.add_edge(2, 3, 6, 0);
    CHECK(g.maxflow() == doctest::Approx(1.5));
    CHECK(g.what_segment(1) == MaxFlow<double>::SOURCE);
    CHECK(g.what_segment(2) == MaxFlow<double>::SINK);
  }
  SUBCASE("self-consistency when called twice") {
    std::mt19937 rng(3);
    for (int t = 0; t < 50; ++t) {
      const FlowProblem<int> p = random_problem<int>(rng, 10, 0.4);
      MaxFlow<int> g;
      p.build(g);
      const int f1 = g.maxflow();
      const auto s1 = segmentation(g, p.n);
      CHECK(g.maxflow() == f1);
      CHECK(segmentation(g, p.n) == s1);
      CHECK(g.maxflow(true) == f1);
      CHECK(segmentation(g, p.n) == s1);
    }
  }
  SUBCASE("bad input") {
    MaxFlow<int> g;
    g.add_nodes(2);
    CHECK_THROWS_AS(g.add_edge(0, 2, 1, 1), std::out_of_range);
    CHECK_THROWS_AS(g.add_edge(0, 1, -1, 1), std::invalid_argument);
    CHECK_THROWS_AS(g.add_tedge(-1, 1, 1), std::out_of_range);
    CHECK_THROWS_AS(g.add_nodes(-1), std::invalid_argument);
  }
}

TEST_CASE("tree reuse after terminal changes equals a fresh solve") {
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(0, 1);
  for (int t = 0; t < 300; ++t) {
    const int n = 2 + t % 11;
    FlowProblem<int> p = random_problem<int>(rng, n, 0.4);
    MaxFlow<int> g;
    p.build(g);
    g.maxflow();
    for (int round = 0; round < 3; ++round) {
      // Change the terminal capacities of a few nodes (up and down).
      for (int i = 0; i < n; ++i) {
        if (u(rng) > 0.3) continue;
        const int s = static_cast<int>(u(rng) * 21) - 7, c = static_cast<int>(u(rng) * 21) - 7;
        p.add_tedge(i, s, c);
        g.add_tedge(i, s, c);
      }
      const int flow = g.maxflow(true);
      REQUIRE(flow == p.brute_force_min_cut());
      REQUIRE(p.cut(segmentation(g, n)) == flow);
    }
    // An edge added after a solve keeps the flow and rebuilds the trees.
    p.edges.push_back({0, n - 1, 4, 3});
    g.add_edge(0, n - 1, 4, 3);
    const int flow = g.maxflow(true);
    REQUIRE(flow == p.brute_force_min_cut());
    REQUIRE(p.cut(segmentation(g, n)) == flow);
  }
}

TEST_CASE("tree reuse on a grid (double) against GCGraph") {
  std::mt19937 rng(8);
  std::uniform_real_distribution<double> u(0, 1);
  FlowProblem<double> p = random_grid<double>(rng, 40, 40, true);
  MaxFlow<double> g;
  p.build(g);
  g.maxflow();
  for (int round = 0; round < 4; ++round) {
    for (int i = 0; i < p.n; ++i) {
      if (u(rng) > 0.05) continue;
      const double s = 2 * u(rng), c = 2 * u(rng) - 0.5;
      p.add_tedge(i, s, c);
      g.add_tedge(i, s, c);
    }
    const double flow = g.maxflow(true);
    CHECK(flow == doctest::Approx(gcgraph_flow(p)).epsilon(1e-9));
    CHECK(p.cut(segmentation(g, p.n)) == doctest::Approx(flow).epsilon(1e-9));
  }
}

TEST_CASE("one object reused for many graphs (clear) gives the results of fresh objects") {
  std::mt19937 rng(11);
  MaxFlow<double> g;
  for (int t = 0; t < 200; ++t) {
    const FlowProblem<double> p = random_problem<double>(rng, 1 + t % 12, 0.5);
    if (t % 2) g.clear(); else g.reset();
    p.build(g);
    const double flow = g.maxflow();
    MaxFlow<double> fresh;
    p.build(fresh);
    CHECK(flow == fresh.maxflow());
    CHECK(segmentation(g, p.n) == segmentation(fresh, p.n));
    CHECK(flow == doctest::Approx(p.brute_force_min_cut()).epsilon(1e-9));
  }
}

TEST_CASE("clear keeps working for a new graph; add_pairwise builds submodular terms") {
  MaxFlow<int> g;
  std::mt19937 rng(2);
  std::uniform_int_distribution<int> d(0, 9);
  for (int t = 0; t < 200; ++t) {
    g.clear();
    const int n = 2 + t % 6;
    g.add_nodes(n);
    // Binary energy: unary (a0, a1) and submodular pairs on a chain + one chord.
    std::vector<int> u0(static_cast<std::size_t>(n)), u1(static_cast<std::size_t>(n));
    for (int i = 0; i < n; ++i) {
      u0[static_cast<std::size_t>(i)] = d(rng);
      u1[static_cast<std::size_t>(i)] = d(rng);
      g.add_tedge(i, u1[static_cast<std::size_t>(i)], u0[static_cast<std::size_t>(i)]);
    }
    struct Pair {
      int i, j, A, B, C, D;
    };
    std::vector<Pair> pairs;
    for (int i = 0; i + 1 < n; ++i) {
      int A = d(rng), B = d(rng), C = d(rng), D = d(rng);
      if (B + C < A + D) std::swap(A, B), std::swap(C, D);
      if (B + C < A + D) B = A + D - C;
      pairs.push_back({i, i + 1, A, B, C, D});
    }
    pairs.push_back({0, n - 1, 0, 3, 5, 1});
    for (const Pair& q : pairs) add_pairwise(g, q.i, q.j, q.A, q.B, q.C, q.D);
    const int flow = g.maxflow();
    int best = 1 << 30;
    for (int mask = 0; mask < (1 << n); ++mask) {
      int e = 0;
      for (int i = 0; i < n; ++i) e += (mask >> i & 1) ? u1[static_cast<std::size_t>(i)] : u0[static_cast<std::size_t>(i)];
      for (const Pair& q : pairs) {
        const int xi = mask >> q.i & 1, xj = mask >> q.j & 1;
        e += xi ? (xj ? q.D : q.C) : (xj ? q.B : q.A);
      }
      best = std::min(best, e);
    }
    REQUIRE(flow == best);
  }
  CHECK_THROWS_AS(add_pairwise(g, 0, 1, 5, 0, 0, 5), std::invalid_argument);
}

// ------------------------------------------------------------ GridMaxFlow

namespace {

using Offsets = std::vector<std::pair<int, int>>;

// Each neighbourhood of the grid tests, each pixel pair once.
std::vector<Offsets> neighbourhoods() {
  Offsets within3;
  for (int dy = 0; dy <= 3; ++dy)
    for (int dx = -3; dx <= 3; ++dx)
      if ((dy > 0 || dx > 0) && dx * dx + dy * dy <= 9) within3.emplace_back(dx, dy);
  return {Offsets{{1, 0}, {0, 1}},                    // 4-connected (2 offsets, 4 slots: a power of two)
          Offsets{{1, 0}, {0, 1}, {1, 1}, {-1, 1}},   // 8-connected
          within3,                                    // 14 offsets, 28 slots of 32
          Offsets{{2, 1}, {-1, 3}, {0, -2}}};         // odd ones, one pointing up
}

// A random problem on a W x H grid with the given neighbourhood, as a plain
// list (pixel p = y W + x), with the offset index of every edge.
template <class Cap>
struct GridProblem {
  FlowProblem<Cap> p;
  std::vector<int> offset;  // of each edge of p.edges
};

template <class Cap>
GridProblem<Cap> random_grid_problem(std::mt19937& rng, int W, int H, const Offsets& offsets) {
  std::uniform_real_distribution<double> u(0, 1);
  GridProblem<Cap> g;
  g.p.n = W * H;
  g.p.source.assign(static_cast<std::size_t>(g.p.n), Cap(0));
  g.p.sink.assign(static_cast<std::size_t>(g.p.n), Cap(0));
  for (int i = 0; i < g.p.n; ++i) {
    g.p.add_tedge(i, random_cap<Cap>(rng, 20), random_cap<Cap>(rng, 20));
    if (u(rng) < 0.2) g.p.add_tedge(i, -random_cap<Cap>(rng, 5), random_cap<Cap>(rng, 5));
  }
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int k = 0; k < static_cast<int>(offsets.size()); ++k) {
        const int X = x + offsets[static_cast<std::size_t>(k)].first, Y = y + offsets[static_cast<std::size_t>(k)].second;
        if (X < 0 || Y < 0 || X >= W || Y >= H || u(rng) < 0.1) continue;
        const int copies = u(rng) < 0.1 ? 2 : 1;  // add_edge is additive
        for (int c = 0; c < copies; ++c) {
          g.p.edges.push_back({y * W + x, Y * W + X, u(rng) < 0.1 ? Cap(0) : random_cap<Cap>(rng, 15),
                               u(rng) < 0.3 ? Cap(0) : random_cap<Cap>(rng, 15)});
          g.offset.push_back(k);
        }
      }
  return g;
}

template <class Cap>
void build_grid(const GridProblem<Cap>& g, GridMaxFlow<Cap>& G) {
  for (const auto& t : g.p.tedges) G.add_tedge(t.i, t.s, t.t);
  for (std::size_t e = 0; e < g.p.edges.size(); ++e)
    G.add_edge(g.p.edges[e].i, g.offset[e], g.p.edges[e].cap, g.p.edges[e].rev);
}

template <class Cap>
void check_grid_against_list(std::uint32_t seed, int trials) {
  std::mt19937 rng(seed);
  const std::vector<Offsets> hoods = neighbourhoods();
  const int sizes[][2] = {{1, 1}, {1, 9}, {9, 1}, {7, 5}, {23, 17}, {40, 31}};
  for (int t = 0; t < trials; ++t) {
    const Offsets& offsets = hoods[static_cast<std::size_t>(t) % hoods.size()];
    const int W = sizes[t / 4 % 6][0], H = sizes[t / 4 % 6][1];
    CAPTURE(t);
    CAPTURE(W);
    CAPTURE(H);
    const GridProblem<Cap> g = random_grid_problem<Cap>(rng, W, H, offsets);
    MaxFlow<Cap> list;
    g.p.build(list);
    GridMaxFlow<Cap> grid(W, H, offsets);
    if (t % 5 == 4) grid.set_capacity_scaling(4, 1);
    build_grid(g, grid);
    const Cap f_list = list.maxflow(), f_grid = grid.maxflow();
    const Cap cut = g.p.cut(segmentation(grid, g.p.n));
    const Cap cut_sink = g.p.cut(segmentation(grid, g.p.n, GridMaxFlow<Cap>::SINK));  // free pixels on the other side
    if constexpr (std::is_integral_v<Cap>) {
      REQUIRE(f_grid == f_list);
      REQUIRE(cut == f_grid);
      REQUIRE(cut_sink == f_grid);
    } else {
      const double tol = (std::is_same_v<Cap, float> ? 1e-4 : 1e-9) * (1 + std::abs(static_cast<double>(f_list)));
      REQUIRE(std::abs(static_cast<double>(f_grid - f_list)) <= tol);
      REQUIRE(std::abs(static_cast<double>(cut - f_grid)) <= tol);
      REQUIRE(std::abs(static_cast<double>(cut_sink - f_grid)) <= tol);
    }
    if (W * H <= 12) {
      const Cap best = g.p.brute_force_min_cut();
      REQUIRE(std::abs(static_cast<double>(f_grid - best)) <= 1e-4 * (1 + std::abs(static_cast<double>(best))));
    }
  }
}

}  // namespace

TEST_CASE("GridMaxFlow equals MaxFlow on random grids (4-, 8-connected, within 3 px, odd offsets; int, double, float)") {
  check_grid_against_list<int>(1, 48);
  check_grid_against_list<double>(2, 48);
  check_grid_against_list<float>(3, 24);
  check_grid_against_list<long long>(4, 24);
}

TEST_CASE("GridMaxFlow agrees with OpenCV's GCGraph on a 60x50 grid, all pairs within 3 px") {
  std::mt19937 rng(9);
  const GridProblem<double> g = random_grid_problem<double>(rng, 60, 50, neighbourhoods()[2]);
  GridMaxFlow<double> grid(60, 50, neighbourhoods()[2]);
  build_grid(g, grid);
  const double flow = grid.maxflow();
  CHECK(flow == doctest::Approx(gcgraph_flow(g.p)).epsilon(1e-9));
  CHECK(g.p.cut(segmentation(grid, g.p.n)) == doctest::Approx(flow).epsilon(1e-9));
}

TEST_CASE("GridMaxFlow: tree reuse, edges added after a maxflow, clear") {
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> u(0, 1);
  const Offsets offsets = neighbourhoods()[1];
  SUBCASE("tree reuse after terminal changes equals a fresh solve") {
    GridProblem<double> g = random_grid_problem<double>(rng, 30, 20, offsets);
    GridMaxFlow<double> grid(30, 20, offsets);
    build_grid(g, grid);
    grid.maxflow();
    for (int round = 0; round < 5; ++round) {
      for (int i = 0; i < g.p.n; ++i) {
        if (u(rng) > 0.08) continue;
        const double s = 3 * u(rng), c = 3 * u(rng) - 1;
        g.p.add_tedge(i, s, c);
        grid.add_tedge(i, s, c);
      }
      const double flow = grid.maxflow(true);
      MaxFlow<double> fresh;
      g.p.build(fresh);
      CHECK(flow == doctest::Approx(fresh.maxflow()).epsilon(1e-9));
      CHECK(g.p.cut(segmentation(grid, g.p.n)) == doctest::Approx(flow).epsilon(1e-9));
    }
  }
  SUBCASE("an edge added after a maxflow keeps the flow and adds capacity") {
    GridProblem<int> g = random_grid_problem<int>(rng, 12, 9, offsets);
    GridMaxFlow<int> grid(12, 9, offsets);
    build_grid(g, grid);
    const int before = grid.maxflow();
    for (int e = 0; e < 20; ++e) {
      const int x = static_cast<int>(u(rng) * 11), y = static_cast<int>(u(rng) * 8);  // (x + 1, y + 1) on the grid
      const int k = static_cast<int>(u(rng) * 3);                                      // offsets (1,0), (0,1), (1,1)
      const int p = y * 12 + x, q = p + (k == 0 ? 1 : k == 1 ? 12 : 13);
      g.p.edges.push_back({p, q, 7, 3});
      g.offset.push_back(k);
      grid.add_edge(p, k, 7, 3);
    }
    const int after = grid.maxflow();
    MaxFlow<int> fresh;
    g.p.build(fresh);
    CHECK(after == fresh.maxflow());
    CHECK(after >= before);
    CHECK(g.p.cut(segmentation(grid, g.p.n)) == after);
  }
  SUBCASE("clear: one object for many problems gives the results of fresh objects") {
    GridMaxFlow<double> reused(17, 13, offsets);
    for (int t = 0; t < 10; ++t) {
      const GridProblem<double> g = random_grid_problem<double>(rng, 17, 13, offsets);
      reused.clear();
      build_grid(g, reused);
      GridMaxFlow<double> fresh(17, 13, offsets);
      build_grid(g, fresh);
      // After clear() there are no trees to reuse: maxflow(true) solves afresh.
      CHECK(reused.maxflow(t % 2 == 1) == fresh.maxflow());
      CHECK(segmentation(reused, g.p.n) == segmentation(fresh, g.p.n));
    }
  }
  SUBCASE("terminal_residual and mark_node address the pixel given") {
    const GridProblem<int> g = random_grid_problem<int>(rng, 9, 7, offsets);
    GridMaxFlow<int> grid(9, 7, offsets);
    build_grid(g, grid);
    for (int p = 0; p < g.p.n; ++p)  // before a maxflow: what was added, source minus sink
      CHECK(grid.terminal_residual(p) == g.p.source[static_cast<std::size_t>(p)] - g.p.sink[static_cast<std::size_t>(p)]);
    const int flow = grid.maxflow();
    for (int p = 0; p < g.p.n; p += 5) grid.mark_node(p);
    CHECK(grid.maxflow(true) == flow);  // nothing changed: the same flow, the same cut
    CHECK(g.p.cut(segmentation(grid, g.p.n)) == flow);
  }
}

TEST_CASE("GridMaxFlow rejects bad grids, offsets, pixels and capacities") {
  CHECK_THROWS_AS(GridMaxFlow<int>(0, 5, {{1, 0}}), std::invalid_argument);
  CHECK_THROWS_AS(GridMaxFlow<int>(5, 5, {}), std::invalid_argument);
  CHECK_THROWS_AS(GridMaxFlow<int>(5, 5, {{0, 0}}), std::invalid_argument);
  CHECK_THROWS_AS(GridMaxFlow<int>(5, 5, {{1, 0}, {-1, 0}}), std::invalid_argument);  // the same pairs twice
  CHECK_THROWS_AS(GridMaxFlow<int>(5, 5, {{1, 0}, {1, 0}}), std::invalid_argument);
  GridMaxFlow<int> g(5, 4, {{1, 0}, {0, 1}});
  CHECK_THROWS_AS(g.add_edge(4, 0, 1, 1), std::out_of_range);   // (5, 0) is off the grid
  CHECK_THROWS_AS(g.add_edge(15, 1, 1, 1), std::out_of_range);  // (0, 4) is off the grid
  CHECK_THROWS_AS(g.add_edge(0, 2, 1, 1), std::out_of_range);   // no offset 2
  CHECK_THROWS_AS(g.add_edge(0, 0, -1, 1), std::invalid_argument);
  CHECK_THROWS_AS(g.add_tedge(20, 1, 1), std::out_of_range);
  CHECK_THROWS_AS(g.what_segment(-1), std::out_of_range);
  CHECK(g.maxflow() == 0);  // no capacity at all
  g.add_tedge(0, 5, 0);
  g.add_tedge(1, 0, 4);
  g.add_edge(0, 0, 3, 0);
  CHECK(g.maxflow() == 3);
  CHECK(g.what_segment(0) == GridMaxFlow<int>::SOURCE);
  CHECK(g.what_segment(1) == GridMaxFlow<int>::SINK);
}
