#pragma once
/// @file alpha_expansion.hpp
/// Multi-label energy minimisation by α-expansion (Boykov, Veksler & Zabih,
/// "Fast approximate energy minimization via graph cuts", PAMI 23(11), 2001):
///
///     E(f) = Σ_p D_p(f_p) + Σ_(p,q) w_pq V(f_p, f_q)
///
/// with a metric V (Potts by default). An α-expansion move lets every node
/// either keep its label or take α; the best such move is a minimum cut
/// (MaxFlow), the binary energy being submodular when V is a metric
/// (Kolmogorov & Zabih, PAMI 2004, whose construction is used here: no
/// auxiliary nodes). Moves are cycled over the labels until none improves;
/// the result is within a factor 2 max V / min V of the global minimum
/// (2 for Potts).
///
/// For images: the graph of one move holds only the nodes that may change in
/// it (in the band, not labelled α, α allowed), every other node's pairwise
/// terms become unary terms of its free neighbours, and the graph's memory
/// is reused from move to move and from call to call.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <utility>
#include <vector>

#include "maxflow.hpp"

namespace lpuppet {

/// A pairwise term w · V(f_i, f_j) of the energy.
struct PairwiseTerm {
  int i = 0, j = 0;
  double weight = 0;  ///< >= 0
};

/// The Potts distance: 0 for equal labels, 1 otherwise.
struct Potts {
  double operator()(int a, int b) const { return a == b ? 0.0 : 1.0; }
};

/// Unary costs from a dense row-major array (not copied; it must outlive the use).
struct DenseUnary {
  const double* costs = nullptr;  ///< nodes by labels, row-major; +inf: label not allowed
  int labels = 0;
  double operator()(int node, int label) const {
    return costs[static_cast<std::size_t>(node) * static_cast<std::size_t>(labels) + static_cast<std::size_t>(label)];
  }
};

struct AlphaExpansionOptions {
  /// Starting labels, one per node; empty: each node's cheapest allowed label.
  /// A free node starting on a label it may not take starts on its cheapest one.
  std::vector<int> initial_labels;
  /// Empty, or one flag per node: only nodes with band[p] != 0 may change; the
  /// others keep their starting labels (their pairwise terms act as unary
  /// terms of the free nodes).
  std::vector<std::uint8_t> band;
  int max_cycles = 100;      ///< cycles over all labels, at most
  bool record_moves = false; ///< keep the label and energy after each move
  /// A move is taken when it lowers the energy by more than
  /// tolerance · (1 + |E|).
  double tolerance = 1e-12;
  /// Capacity scaling of the moves' max-flow (MaxFlow::set_capacity_scaling):
  /// < 0 automatic: factor 16 for a move when the nodes have 12 or more
  /// neighbours on average and at least a tenth of the move's nodes prefer α
  /// on their own (dense neighbourhoods with many weak terms, much flow to
  /// route: measured 1.5-2 times faster there, slower elsewhere); 0 off; > 1
  /// the factor.
  double capacity_scaling = -1;
};

struct AlphaExpansionResult {
  std::vector<int> labels;  ///< one per node
  double energy = 0;        ///< E(labels)
  int cycles = 0;           ///< cycles over the labels with at least one move solved
  int moves = 0;            ///< expansion moves solved (min cuts)
  int improving_moves = 0;  ///< moves that lowered the energy
  bool converged = false;   ///< no expansion move can lower the energy (within tolerance)
  std::vector<int> move_label;       ///< with record_moves: α of each solved move
  std::vector<double> move_energy;   ///< with record_moves: E after each solved move
};

/// α-expansion over `nodes` nodes and `labels` labels.
///
/// Unary: a functor double(int node, int label) (DenseUnary, a lambda, ...);
/// +inf marks a label the node may not take. Distance: a functor
/// double(int a, int b), a metric (V(a,a) = 0, symmetric, non-negative,
/// triangle inequality); for a non-metric the non-submodular part of a move
/// is dropped and only moves that lower the true energy are taken.
///
/// Example (a grid with Potts weights w):
///
///     std::vector<PairwiseTerm> edges = ...;          // (p, q, w)
///     AlphaExpansion ae(n, L, DenseUnary{costs.data(), L}, edges);
///     AlphaExpansionResult r = ae.minimize();
///
/// The object keeps the adjacency and the graph memory: call minimize()
/// again (after changing the costs behind the unary, or with set_unary) to
/// reuse them.
template <class Unary, class Distance = Potts>
class AlphaExpansion {
 public:
  /// @param nodes    number of nodes n
  /// @param labels   number of labels L
  /// @param unary    D_p(l), see the class comment
  /// @param edges    #E pairwise terms (i, j, w), 0 <= i, j < n, w >= 0; i == j ignored
  /// @param distance V(a, b)
  AlphaExpansion(int nodes, int labels, Unary unary, const std::vector<PairwiseTerm>& edges,
                 Distance distance = Distance())
      : n_(nodes), L_(labels), unary_(std::move(unary)), V_(std::move(distance)) {
    if (nodes < 0 || labels < 1) throw std::invalid_argument("AlphaExpansion: need nodes >= 0 and labels >= 1");
    // Adjacency (both directions), edges in input order per node.
    first_.assign(static_cast<std::size_t>(n_) + 1, 0);
    for (const PairwiseTerm& e : edges) {
      if (e.i < 0 || e.i >= n_ || e.j < 0 || e.j >= n_)
        throw std::out_of_range("AlphaExpansion: edge node index out of range");
      if (!(e.weight >= 0) || !std::isfinite(e.weight))
        throw std::invalid_argument("AlphaExpansion: edge weight must be finite and >= 0");
      if (e.i == e.j) continue;
      ++first_[static_cast<std::size_t>(e.i) + 1];
      ++first_[static_cast<std::size_t>(e.j) + 1];
    }
    for (std::size_t p = 0; p < static_cast<std::size_t>(n_); ++p) first_[p + 1] += first_[p];
    adj_.resize(static_cast<std::size_t>(first_.back()));
    std::vector<int> pos(first_.begin(), first_.end() - 1);
    for (const PairwiseTerm& e : edges) {
      if (e.i == e.j) continue;
      adj_[static_cast<std::size_t>(pos[static_cast<std::size_t>(e.i)]++)] = Neighbour{e.j, e.weight};
      adj_[static_cast<std::size_t>(pos[static_cast<std::size_t>(e.j)]++)] = Neighbour{e.i, e.weight};
    }
    local_.assign(static_cast<std::size_t>(n_), -1);
  }

  int nodes() const { return n_; }
  int labels() const { return L_; }
  const Unary& unary() const { return unary_; }
  void set_unary(Unary unary) { unary_ = std::move(unary); }
  const Distance& distance() const { return V_; }

  /// E(labels) = Σ_p D_p(l_p) + Σ_edges w V(l_i, l_j).
  /// @param labels  n labels in [0, L)
  double energy(const std::vector<int>& labels) const {
    check_labels(labels);
    double e = 0;
    for (int p = 0; p < n_; ++p) {
      const int a = labels[static_cast<std::size_t>(p)];
      e += unary_(p, a);
      for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k) {
        const Neighbour& nb = adj_[static_cast<std::size_t>(k)];
        if (nb.node > p) e += nb.weight * V_(a, labels[static_cast<std::size_t>(nb.node)]);
      }
    }
    return e;
  }

  /// Each node's cheapest allowed label (the lowest one among ties).
  std::vector<int> cheapest_labels() const {
    std::vector<int> f(static_cast<std::size_t>(n_), 0);
    for (int p = 0; p < n_; ++p) f[static_cast<std::size_t>(p)] = cheapest(p);
    return f;
  }

  /// Cycles α-expansion moves over the labels 0..L-1 until no move improves
  /// (or max_cycles). The move for α is skipped while it
  /// cannot improve: after it was tried, until another move changes a label
  /// at or next to a node that may take α (its binary problem is the same).
  AlphaExpansionResult minimize(const AlphaExpansionOptions& options = AlphaExpansionOptions()) {
    set_scaling(options.capacity_scaling);
    AlphaExpansionResult res;
    res.labels = start_labels(options);
    std::vector<int>& f = res.labels;
    if (!options.band.empty() && options.band.size() != static_cast<std::size_t>(n_))
      throw std::invalid_argument("AlphaExpansion::minimize: band needs one flag per node");
    free_.clear();
    for (int p = 0; p < n_; ++p)
      if (options.band.empty() || options.band[static_cast<std::size_t>(p)]) free_.push_back(p);
    // Labels each node may take in a move (free, finite cost), as bits.
    const bool track = L_ <= 64;
    if (track) {
      may_take_.assign(static_cast<std::size_t>(n_), 0);
      for (const int p : free_)
        for (int l = 0; l < L_; ++l)
          if (unary_(p, l) < std::numeric_limits<double>::infinity()) may_take_[static_cast<std::size_t>(p)] |= std::uint64_t(1) << l;
    }
    std::vector<std::uint8_t> dirty(static_cast<std::size_t>(L_), 1);
    double E = energy(f);
    auto any_dirty = [&] { return std::find(dirty.begin(), dirty.end(), std::uint8_t(1)) != dirty.end(); };
    for (int cycle = 0; cycle < options.max_cycles && any_dirty(); ++cycle) {
      for (int alpha = 0; alpha < L_; ++alpha) {
        if (!dirty[static_cast<std::size_t>(alpha)]) continue;
        const double tol = options.tolerance * (1 + (std::isfinite(E) ? std::abs(E) : 0.0));
        const double delta = expand_nodes(alpha, f, free_, tol);
        ++res.moves;
        if (delta < 0) {
          E += delta;
          ++res.improving_moves;
          // Moves whose problem the change touches may improve again.
          if (track) {
            std::uint64_t touched = 0;
            for (const int p : changed_) {
              touched |= may_take_[static_cast<std::size_t>(p)];
              for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k)
                touched |= may_take_[static_cast<std::size_t>(adj_[static_cast<std::size_t>(k)].node)];
            }
            for (int l = 0; l < L_; ++l)
              if (touched >> l & 1u) dirty[static_cast<std::size_t>(l)] = 1;
          } else {
            std::fill(dirty.begin(), dirty.end(), std::uint8_t(1));
          }
        }
        // After its own move α cannot improve (the new α-expansion
        // neighbourhood is part of the old one).
        dirty[static_cast<std::size_t>(alpha)] = 0;
        if (options.record_moves) {
          res.move_label.push_back(alpha);
          res.move_energy.push_back(E);
        }
      }
      res.cycles = cycle + 1;
    }
    res.converged = !any_dirty();
    res.energy = energy(f);
    return res;
  }

  /// One α-expansion move from `labels` over the nodes with band[p] != 0
  /// (all nodes when band is empty): labels is updated when the move lowers
  /// the energy by more than tolerance (capacity_scaling: as in the options).
  /// @return the change of energy (< 0 when taken, else 0)
  double expand(int alpha, std::vector<int>& labels, const std::vector<std::uint8_t>& band = {},
                double tolerance = 0, double capacity_scaling = -1) {
    if (alpha < 0 || alpha >= L_) throw std::out_of_range("AlphaExpansion::expand: label");
    check_labels(labels);
    set_scaling(capacity_scaling);
    std::vector<int> nodes;
    for (int p = 0; p < n_; ++p)
      if (band.empty() || band.at(static_cast<std::size_t>(p))) nodes.push_back(p);
    return expand_nodes(alpha, labels, nodes, tolerance);
  }

 private:
  struct Neighbour {
    int node;
    double weight;
  };

  void set_scaling(double factor) { scaling_ = factor; }

  void check_labels(const std::vector<int>& labels) const {
    if (labels.size() != static_cast<std::size_t>(n_))
      throw std::invalid_argument("AlphaExpansion: need one label per node");
    for (int l : labels)
      if (l < 0 || l >= L_) throw std::out_of_range("AlphaExpansion: label out of range");
  }

  int cheapest(int p) const {
    int best = -1;
    double best_cost = std::numeric_limits<double>::infinity();
    for (int l = 0; l < L_; ++l) {
      const double c = unary_(p, l);
      if (c < best_cost) {
        best_cost = c;
        best = l;
      }
    }
    if (best < 0) throw std::invalid_argument("AlphaExpansion: a node has no allowed label (all unary costs infinite)");
    return best;
  }

  std::vector<int> start_labels(const AlphaExpansionOptions& options) const {
    if (options.initial_labels.empty()) return cheapest_labels();
    std::vector<int> f = options.initial_labels;
    check_labels(f);
    const bool all_free = options.band.empty();
    for (int p = 0; p < n_; ++p) {
      const bool free = all_free || (static_cast<std::size_t>(p) < options.band.size() && options.band[static_cast<std::size_t>(p)]);
      if (free && !(unary_(p, f[static_cast<std::size_t>(p)]) < std::numeric_limits<double>::infinity()))
        f[static_cast<std::size_t>(p)] = cheapest(p);
    }
    return f;
  }

  // The α-expansion move over the candidate nodes: x_p = 0 keeps f_p
  // (source side), x_p = 1 takes α (sink side). Nodes that cannot change
  // (f_p = α, α not allowed, not a candidate) are constants; a pairwise term
  // with one of them is a unary term of the other node. A term between two
  // changing nodes, A = wV(a,b), B = wV(a,α), C = wV(α,b), D = 0, is
  // submodular for a metric (B + C >= A); it becomes an edge of capacity
  // (B + C - A) / 2 each way plus unary terms (Kolmogorov & Zabih 2004).
  double expand_nodes(int alpha, std::vector<int>& f, const std::vector<int>& candidates, double tol) {
    active_.clear();
    for (const int p : candidates) {
      if (f[static_cast<std::size_t>(p)] == alpha) continue;
      if (!(unary_(p, alpha) < std::numeric_limits<double>::infinity())) continue;
      local_[static_cast<std::size_t>(p)] = static_cast<int>(active_.size());
      active_.push_back(p);
    }
    const int m = static_cast<int>(active_.size());
    if (m == 0) return 0;
    graph_.clear();
    graph_.add_nodes(m);
    e0_.assign(static_cast<std::size_t>(m), 0.0);  // cost of keeping
    e1_.assign(static_cast<std::size_t>(m), 0.0);  // cost of taking α
    for (int u = 0; u < m; ++u) {
      const int p = active_[static_cast<std::size_t>(u)];
      const int a = f[static_cast<std::size_t>(p)];
      double k0 = unary_(p, a), k1 = unary_(p, alpha);
      for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k) {
        const Neighbour& nb = adj_[static_cast<std::size_t>(k)];
        const int q = nb.node, b = f[static_cast<std::size_t>(q)], v = local_[static_cast<std::size_t>(q)];
        if (v < 0) {
          k0 += nb.weight * V_(a, b);
          k1 += nb.weight * V_(alpha, b);
        } else if (v > u) {
          const double A = nb.weight * V_(a, b), B = nb.weight * V_(a, alpha), C = nb.weight * V_(alpha, b);
          double c = 0.5 * (B + C - A);
          if (!(c > 0)) c = 0;  // non-metric V: the non-submodular part is dropped
          k1 += C - A - c;
          e1_[static_cast<std::size_t>(v)] += B - A - c;
          if (c > 0) graph_.add_edge(u, v, c, c);
        }
      }
      e0_[static_cast<std::size_t>(u)] += k0;
      e1_[static_cast<std::size_t>(u)] += k1;
    }
    int prefer_alpha = 0;
    for (int u = 0; u < m; ++u) {
      const double k0 = e0_[static_cast<std::size_t>(u)], k1 = e1_[static_cast<std::size_t>(u)];
      const double lo = k0 < k1 ? k0 : k1;
      graph_.add_tedge(u, k1 - lo, k0 - lo);
      prefer_alpha += k1 < k0;
    }
    double factor = scaling_;
    if (factor < 0)
      factor = adj_.size() >= 12 * static_cast<std::size_t>(n_) && 10 * prefer_alpha >= m ? 16.0 : 0.0;
    graph_.set_capacity_scaling(factor, 1);
    graph_.maxflow();

    // The exact change of energy of the cut's move, from the nodes it switches.
    switched_.assign(static_cast<std::size_t>(m), 0);
    for (int u = 0; u < m; ++u)
      switched_[static_cast<std::size_t>(u)] = graph_.what_segment(u) == MaxFlow<double>::SINK ? 1 : 0;
    double delta = 0;
    for (int u = 0; u < m; ++u) {
      if (!switched_[static_cast<std::size_t>(u)]) continue;
      const int p = active_[static_cast<std::size_t>(u)];
      const int a = f[static_cast<std::size_t>(p)];
      delta += unary_(p, alpha) - unary_(p, a);
      for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k) {
        const Neighbour& nb = adj_[static_cast<std::size_t>(k)];
        const int q = nb.node, b = f[static_cast<std::size_t>(q)], v = local_[static_cast<std::size_t>(q)];
        if (v >= 0 && switched_[static_cast<std::size_t>(v)]) {
          if (v > u) delta += nb.weight * (V_(alpha, alpha) - V_(a, b));
        } else {
          delta += nb.weight * (V_(alpha, b) - V_(a, b));
        }
      }
    }
    const bool take = delta < -tol;
    changed_.clear();
    for (int u = 0; u < m; ++u) {
      const int p = active_[static_cast<std::size_t>(u)];
      local_[static_cast<std::size_t>(p)] = -1;
      if (take && switched_[static_cast<std::size_t>(u)]) {
        f[static_cast<std::size_t>(p)] = alpha;
        changed_.push_back(p);
      }
    }
    return take ? delta : 0.0;
  }

  int n_, L_;
  Unary unary_;
  Distance V_;
  std::vector<int> first_;      // node -> first neighbour; n + 1 entries
  std::vector<Neighbour> adj_;  // each pairwise term twice
  MaxFlow<double> graph_;
  double scaling_ = -1;         // capacity scaling option of the current call
  std::vector<int> local_;      // node -> graph node of the current move, or -1
  std::vector<int> active_;     // graph node -> node
  std::vector<int> free_;
  std::vector<double> e0_, e1_;
  std::vector<std::uint8_t> switched_;
  std::vector<int> changed_;              // nodes the last taken move switched
  std::vector<std::uint64_t> may_take_;   // per node: labels it may take, as bits
};

/// Minimises E by α-expansion; see AlphaExpansion.
/// @param nodes, labels  n and L
/// @param unary   D_p(l) functor, +inf where not allowed
/// @param edges   #E pairwise terms (i, j, w)
template <class Unary, class Distance = Potts>
AlphaExpansionResult alpha_expansion(int nodes, int labels, Unary unary, const std::vector<PairwiseTerm>& edges,
                                     const AlphaExpansionOptions& options = AlphaExpansionOptions(),
                                     Distance distance = Distance()) {
  AlphaExpansion<Unary, Distance> ae(nodes, labels, std::move(unary), edges, std::move(distance));
  return ae.minimize(options);
}

/// Nodes within `hops` edges of a label boundary (an edge whose ends have
/// different labels), as a band for AlphaExpansionOptions::band: the nodes
/// far from every boundary keep their labels.
/// @param nodes   n
/// @param labels  n labels
/// @param edges   #E pairwise terms (the weights are not used)
/// @param hops    >= 0; 0: only the ends of boundary edges
/// @return n flags
inline std::vector<std::uint8_t> boundary_band(int nodes, const std::vector<int>& labels,
                                               const std::vector<PairwiseTerm>& edges, int hops) {
  if (labels.size() != static_cast<std::size_t>(nodes)) throw std::invalid_argument("boundary_band: need one label per node");
  std::vector<std::uint8_t> band(static_cast<std::size_t>(nodes), 0);
  for (const PairwiseTerm& e : edges)
    if (labels[static_cast<std::size_t>(e.i)] != labels[static_cast<std::size_t>(e.j)])
      band[static_cast<std::size_t>(e.i)] = band[static_cast<std::size_t>(e.j)] = 1;
  for (int h = 0; h < hops; ++h) {
    std::vector<std::uint8_t> grown = band;
    for (const PairwiseTerm& e : edges) {
      if (band[static_cast<std::size_t>(e.i)]) grown[static_cast<std::size_t>(e.j)] = 1;
      if (band[static_cast<std::size_t>(e.j)]) grown[static_cast<std::size_t>(e.i)] = 1;
    }
    band.swap(grown);
  }
  return band;
}

}  // namespace lpuppet
