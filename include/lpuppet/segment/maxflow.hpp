#pragma once
/// @file maxflow.hpp
/// Max-flow / min-cut on a directed graph with two terminals by the
/// augmenting-path algorithm of Boykov & Kolmogorov, "An experimental
/// comparison of min-cut/max-flow algorithms for energy minimization in
/// vision", PAMI 26(9), 2004: two search trees S and T grow from the source
/// and the sink, an arc joining them closes an augmenting path, saturated tree
/// arcs leave orphans, and the orphans are re-adopted (or freed) instead of
/// growing the trees from scratch.
///
/// The interface follows the authors' `Graph` class: add_nodes, add_tedge,
/// add_edge, maxflow, what_segment. After a maxflow() the terminal
/// capacities may be changed (add_tedge) and maxflow(true) continues from the
/// current flow and search trees (the authors' tree reuse; Kohli & Torr,
/// "Efficiently solving dynamic Markov random fields using graph cuts", ICCV
/// 2005); edges added after a maxflow() keep the flow but rebuild the trees.
#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

namespace lpuppet {

namespace detail {

/// The Boykov–Kolmogorov search of MaxFlow and GridMaxFlow over nodes
/// 0 .. node_count() - 1, the arcs kept by `Arcs` (ListArcs or GridArcs):
/// Arcs::View gives first(i) / next(a) (the arcs out of node i, next -1 at
/// the end), head(a), sister(a) (the reverse arc) and r(a) (the residual,
/// by reference), with raw pointers so that the loops below compile as if
/// written for one layout.
template <class Cap, class Arcs>
class BkMaxFlow {
  static_assert(std::is_arithmetic_v<Cap> && std::is_signed_v<Cap>, "MaxFlow, GridMaxFlow: Cap must be a signed arithmetic type");

 public:
  enum Segment { SOURCE = 0, SINK = 1 };

  /// Computes the maximum flow (the minimum cut value, including the
  /// constants of add_tedge). With reuse_trees, after a previous maxflow()
  /// and only terminal changes since (add_tedge, mark_node), the search trees
  /// are repaired around the changed nodes instead of being regrown from the
  /// terminals (Boykov & Kolmogorov 2004; Kohli & Torr 2005). Either way the
  /// flow found so far is kept.
  /// @return the flow value, the same as flow()
  Cap maxflow(bool reuse_trees = false) {
    if (reuse_trees && solved_ && time_ < std::numeric_limits<int>::max() / 2) {
      reuse_init();  // with the saturation threshold the trees were grown with
    } else {
      eps_ = saturation_epsilon();
      if (scaling_factor_ > 1) scaling_phases();
      fresh_init();
    }
    run();
    solved_ = true;
    return flow_;
  }

  /// The flow so far (the value of the last maxflow(), plus later add_tedge constants).
  Cap flow() const { return flow_; }

  /// Capacity scaling (Juan & Boykov, "Capacity scaling for graph cuts in
  /// vision", ICCV 2007): maxflow() first runs `phases` searches that only
  /// use residuals above U / factor, U / factor², ... (U the largest arc
  /// capacity), then the exact one. Fewer, fatter augmenting paths where
  /// many weak arcs would each take one (dense neighbourhoods with weights
  /// falling off with distance, as α-expansion moves on them); an extra
  /// search over the graph where they would not. factor <= 1: off (the
  /// default). The flow is the same; among several minimum cuts another may
  /// be returned.
  void set_capacity_scaling(double factor, int phases = 1) {
    scaling_factor_ = factor;
    scaling_phases_ = std::max(phases, 0);
  }

  /// Residuals at most eps count as saturated (floating point only; a
  /// negative value restores the default; integers always use 0).
  void set_epsilon(Cap eps) { user_eps_ = eps; }
  /// The saturation threshold the next maxflow() uses.
  Cap epsilon() const { return saturation_epsilon(); }

 protected:
  static constexpr int kFree = -1;      // in no tree
  static constexpr int kTerminal = -2;  // a tree root, attached to its terminal
  static constexpr int kOrphan = -3;    // lost its parent, waiting for adoption
  static constexpr int kInfiniteDistance = std::numeric_limits<int>::max();

  struct Node {  // the residual terminal capacity is in tr_ (not needed to grow the trees)
    int parent = kFree;       // arc to the parent in its tree, or kFree / kTerminal / kOrphan
    int next = -1;            // next in the active queue (itself when last, -1 when not queued)
    int ts = 0;               // time stamp of dist (the distance heuristic of Boykov & Kolmogorov)
    int dist = 0;             // distance to the terminal, valid at time ts
    std::uint8_t sink = 0;    // tree: 0 source, 1 sink
    std::uint8_t marked = 0;  // changed since the last maxflow()
  };

  int nodes() const { return static_cast<int>(nodes_.size()); }

  void resize_nodes(std::size_t n) {
    nodes_.resize(n, Node());
    tr_.resize(n, Cap(0));
  }

  // Terminal capacities of (internal) node i; see MaxFlow::add_tedge.
  void add_terminal(int i, Cap cap_source, Cap cap_sink) {
    Cap& tr = tr_[static_cast<std::size_t>(i)];
    if (tr > 0)
      cap_source += tr;
    else
      cap_sink -= tr;
    flow_ += std::min(cap_source, cap_sink);
    tr = cap_source - cap_sink;
    note_scale(tr);
    if (solved_) mark(i);
  }

  Segment segment_of(int i, Segment default_segment) const {
    const Node& v = nodes_[static_cast<std::size_t>(i)];
    if (v.parent == kFree) return default_segment;
    return v.sink ? SINK : SOURCE;
  }

  void mark(int i) {
    Node& v = nodes_[static_cast<std::size_t>(i)];
    if (!v.marked) {
      v.marked = 1;
      marked_.push_back(i);
    }
  }

  void clear_core() {
    nodes_.clear();
    tr_.clear();
    marked_.clear();
    orphans_.clear();
    solved_ = false;
    flow_ = 0;
    scale_ = 0;
  }

  void note_scale(Cap c) {
    if constexpr (std::is_floating_point_v<Cap>) {
      const Cap a = c < 0 ? -c : c;
      if (a > scale_) scale_ = a;
    } else {
      (void)c;
    }
  }

  // Before nodes or arcs are added to a solved graph: the residuals are the
  // capacities of the rest of the problem; the trees are regrown.
  void structure_changes() {
    solved_ = false;
    for (const int i : marked_) nodes_[static_cast<std::size_t>(i)].marked = 0;
    marked_.clear();
  }

  Arcs arcs_;
  std::vector<Node> nodes_;
  std::vector<Cap> tr_;  // residual terminal capacity: > 0 to the source, < 0 to the sink

 private:
  Cap saturation_epsilon() const {
    if constexpr (std::is_floating_point_v<Cap>) {
      if (user_eps_ >= 0) return user_eps_;
      return scale_ * Cap(64) * std::numeric_limits<Cap>::epsilon();
    } else {
      return Cap(0);
    }
  }

  // ---- active queue (FIFO; a node is queued iff next != -1) ----
  void set_active(int i) {
    Node& v = nodes_[static_cast<std::size_t>(i)];
    if (v.next != -1) {
      if (i == current_) rescan_ = true;
      return;
    }
    if (queue_last_ >= 0)
      nodes_[static_cast<std::size_t>(queue_last_)].next = i;
    else
      queue_first_ = i;
    queue_last_ = i;
    v.next = i;
  }
  int next_active() {
    for (;;) {
      const int i = queue_first_;
      if (i < 0) return -1;
      Node& v = nodes_[static_cast<std::size_t>(i)];
      if (v.next == i)
        queue_first_ = queue_last_ = -1;
      else
        queue_first_ = v.next;
      v.next = -1;
      if (v.parent != kFree) return i;  // only tree nodes grow
    }
  }
  void set_orphan(int i) {
    nodes_[static_cast<std::size_t>(i)].parent = kOrphan;
    orphans_.push_back(i);
  }

  void scaling_phases() {
    const Cap U = arcs_.max_residual();
    const Cap eps = eps_;
    double threshold = static_cast<double>(U);
    for (int k = 0; k < scaling_phases_; ++k) {
      threshold /= scaling_factor_;
      const Cap t = static_cast<Cap>(threshold);
      if (!(t > eps)) break;
      eps_ = t;
      fresh_init();
      run();
    }
    eps_ = eps;
  }

  void fresh_init() {
    queue_first_ = queue_last_ = -1;
    orphans_.clear();
    time_ = 0;
    for (std::size_t k = 0; k < nodes_.size(); ++k) {
      Node& v = nodes_[k];
      v.next = -1;
      v.ts = 0;
      v.marked = 0;
      const Cap tr = tr_[k];
      if (tr > eps_ || tr < -eps_) {
        v.sink = static_cast<std::uint8_t>(tr < 0);
        v.parent = kTerminal;
        v.dist = 1;
        set_active(static_cast<int>(k));
      } else {
        v.sink = 0;
        v.parent = kFree;
      }
    }
    marked_.clear();
  }

  // Repairs the trees of the last maxflow() around the nodes whose terminal
  // capacities changed: a node keeping a terminal capacity becomes a root of
  // the matching tree (its children orphaned when it switches trees), one
  // without becomes an orphan; then the orphans are adopted.
  void reuse_init() {
    const auto G = arcs_.view();
    queue_first_ = queue_last_ = -1;
    orphans_.clear();
    ++time_;
    for (const int i : marked_) {
      Node& v = nodes_[static_cast<std::size_t>(i)];
      v.marked = 0;
      set_active(i);
      const Cap tr = tr_[static_cast<std::size_t>(i)];
      if (tr <= eps_ && tr >= -eps_) {
        if (v.parent != kFree) set_orphan(i);
        continue;
      }
      const std::uint8_t to_sink = static_cast<std::uint8_t>(tr < 0);
      if (v.parent == kFree || v.sink != to_sink) {
        v.sink = to_sink;
        for (int a = G.first(i); a >= 0; a = G.next(a)) {
          const int j = G.head(a), s = G.sister(a);
          Node& u = nodes_[static_cast<std::size_t>(j)];
          if (u.marked) continue;
          if (u.parent == s) set_orphan(j);
          const Cap toward = to_sink ? G.r(s) : G.r(a);  // residual towards i's new terminal
          if (u.parent != kFree && u.sink != to_sink && toward > eps_) set_active(j);
        }
      }
      v.parent = kTerminal;
      v.ts = time_;
      v.dist = 1;
    }
    marked_.clear();
    adopt();
  }

  // The main loop: grow, augment, adopt (Boykov & Kolmogorov 2004, Sec. 3).
  // After an augmentation the node being grown resumes at the arc that
  // closed the path instead of rescanning its list from the start; it is
  // scanned again from the start only if it was activated meanwhile (a
  // neighbour became free). On dense neighbourhoods this saves most of the
  // arc scans.
  void run() {
    const auto G = arcs_.view();
    Node* const N = nodes_.data();
    const Cap eps = eps_;
    int resume = -1;  // arc of the current node to continue from
    current_ = -1;
    for (;;) {
      int i = current_;
      if (i >= 0 && N[i].parent == kFree) {  // it left the trees in the adoption
        N[i].next = -1;
        i = -1;
      }
      if (i < 0) {
        i = next_active();
        if (i < 0) {
          current_ = -1;
          break;
        }
        resume = G.first(i);
        rescan_ = false;
      }
      current_ = i;
      N[i].next = i;  // counts as queued while it is the current node
      // Growth: free neighbours join the tree of i; an arc into the other
      // tree closes an augmenting path.
      Node& vi = N[i];
      int middle = -1;  // arc from a source-tree node to a sink-tree node
      int a = resume;
      if (!vi.sink) {
        for (; a >= 0; a = G.next(a)) {
          if (!(G.r(a) > eps)) continue;
          const int j = G.head(a);
          Node& vj = N[j];
          if (vj.parent == kFree) {
            vj.sink = 0;
            vj.parent = G.sister(a);
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
            set_active(j);
          } else if (vj.sink) {
            middle = a;
            break;
          } else if (vj.ts <= vi.ts && vj.dist > vi.dist + 1) {
            vj.parent = G.sister(a);  // a strictly shorter way to the source
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
          }
        }
      } else {
        for (; a >= 0; a = G.next(a)) {
          const int s = G.sister(a);
          if (!(G.r(s) > eps)) continue;
          const int j = G.head(a);
          Node& vj = N[j];
          if (vj.parent == kFree) {
            vj.sink = 1;
            vj.parent = s;
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
            set_active(j);
          } else if (!vj.sink) {
            middle = s;
            break;
          } else if (vj.ts <= vi.ts && vj.dist > vi.dist + 1) {
            vj.parent = s;
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
          }
        }
      }
      ++time_;
      if (middle >= 0) {
        resume = a;  // the same arc may close another path
        augment(middle);
        adopt();
      } else {
        N[i].next = -1;
        current_ = -1;
        if (rescan_) set_active(i);
      }
    }
  }

  // Pushes the bottleneck along source -> ... -> tail(middle) -> head(middle)
  // -> ... -> sink; nodes whose tree arc (or terminal) saturates become orphans.
  void augment(int middle) {
    const auto G = arcs_.view();
    Node* const N = nodes_.data();
    const int ms = G.sister(middle);
    const int s0 = G.head(ms), t0 = G.head(middle);
    Cap b = G.r(middle);
    int i = s0;
    for (int p; (p = N[i].parent) != kTerminal; i = G.head(p)) b = std::min(b, G.r(G.sister(p)));
    Cap* const T = tr_.data();
    b = std::min(b, T[i]);
    i = t0;
    for (int p; (p = N[i].parent) != kTerminal; i = G.head(p)) b = std::min(b, G.r(p));
    b = std::min(b, -T[i]);

    G.r(ms) += b;
    G.r(middle) -= b;
    i = s0;
    for (;;) {
      const int p = N[i].parent;
      if (p == kTerminal) break;
      Cap& down = G.r(G.sister(p));
      G.r(p) += b;
      down -= b;
      const int next = G.head(p);
      if (!(down > eps_)) set_orphan(i);
      i = next;
    }
    T[i] -= b;
    if (!(T[i] > eps_)) set_orphan(i);
    i = t0;
    for (;;) {
      const int p = N[i].parent;
      if (p == kTerminal) break;
      G.r(p) -= b;
      G.r(G.sister(p)) += b;
      const int next = G.head(p);
      if (!(G.r(p) > eps_)) set_orphan(i);
      i = next;
    }
    T[i] += b;
    if (!(T[i] < -eps_)) set_orphan(i);
    flow_ += b;
  }

  void adopt() {
    for (std::size_t k = 0; k < orphans_.size(); ++k) process_orphan(orphans_[k]);
    orphans_.clear();
  }

  // Looks for a new parent of orphan i in its own tree, through an arc with
  // residual capacity towards i's terminal, from a node whose path to the
  // terminal is intact; the closest one by the distance heuristic. Without
  // one, i becomes free: its children become orphans and its tree neighbours
  // that could reach it are activated.
  void process_orphan(int i) {
    const auto G = arcs_.view();
    Node* const N = nodes_.data();
    const std::uint8_t sink = N[i].sink;
    int best = -1, best_d = kInfiniteDistance;
    for (int a = G.first(i); a >= 0; a = G.next(a)) {
      const Cap r = sink ? G.r(a) : G.r(G.sister(a));
      if (!(r > eps_)) continue;
      int j = G.head(a);
      if (N[j].sink != sink || N[j].parent == kFree) continue;
      int d = 0;
      for (;;) {
        Node& vj = N[j];
        if (vj.ts == time_) {
          d += vj.dist;
          break;
        }
        const int p = vj.parent;
        ++d;
        if (p == kTerminal) {
          vj.ts = time_;
          vj.dist = 1;
          break;
        }
        if (p == kOrphan) {
          d = kInfiniteDistance;
          break;
        }
        j = G.head(p);
      }
      if (d == kInfiniteDistance) continue;
      if (d < best_d) {
        best = a;
        best_d = d;
      }
      for (j = G.head(a); N[j].ts != time_; j = G.head(N[j].parent)) {
        N[j].ts = time_;
        N[j].dist = d--;
      }
    }
    Node& vi = N[i];
    if (best >= 0) {
      vi.parent = best;
      vi.ts = time_;
      vi.dist = best_d + 1;
      return;
    }
    vi.parent = kFree;
    for (int a = G.first(i); a >= 0; a = G.next(a)) {
      const int j = G.head(a);
      Node& vj = N[j];
      if (vj.sink != sink || vj.parent == kFree) continue;
      const Cap r = sink ? G.r(a) : G.r(G.sister(a));
      if (r > eps_) set_active(j);
      if (vj.parent >= 0 && G.head(vj.parent) == i) set_orphan(j);
    }
  }

  std::vector<int> marked_;
  std::vector<int> orphans_;
  int queue_first_ = -1, queue_last_ = -1;
  int current_ = -1;     // the node being grown
  bool rescan_ = false;  // it was activated while being grown
  int time_ = 0;
  Cap flow_ = 0;
  Cap scale_ = 0;
  Cap eps_ = 0;
  Cap user_eps_ = Cap(-1);
  double scaling_factor_ = 0;
  int scaling_phases_ = 1;
  bool solved_ = false;  // the trees belong to the current structure
};

// Arcs of a general graph, kept in pairs as they are added (the sister of
// arc a is a ^ 1, in the same cache line), each in a singly linked list of
// its tail: 16 bytes an arc for double, as the authors' Graph.
template <class Cap>
struct ListArcs {
  struct Arc {
    int head;  // the node it points to (its tail is the head of its sister a ^ 1)
    int next;  // next arc of the tail's list, -1 at the end
    Cap r;     // residual capacity
  };
  struct View {
    Arc* A;
    const int* F;
    int first(int i) const { return F[i]; }
    int next(int a) const { return A[a].next; }
    int head(int a) const { return A[a].head; }
    static int sister(int a) { return a ^ 1; }
    Cap& r(int a) const { return A[a].r; }
  };
  View view() { return View{arcs.data(), first.data()}; }
  Cap max_residual() const {
    Cap U = 0;
    for (const Arc& a : arcs) U = std::max(U, a.r);
    return U;
  }
  std::vector<int> first;  // first arc of each node's list, -1: none
  std::vector<Arc> arcs;   // 2k: i->j, 2k+1: j->i of the k-th edge
};

// Arcs of an image grid with one neighbourhood for every pixel: node i has
// one slot per neighbour offset k (in both directions), slot a = i·2^shift + k
// holding the residual of i -> i + delta[k]; heads and sisters follow from
// the offsets, so only the residuals are stored (8 bytes an arc for double,
// the arcs of a node contiguous). The grid is padded by the neighbourhood's
// radius so that every head is a node; the padding has no capacity and never
// joins a tree.
template <class Cap>
struct GridArcs {
  struct View {
    Cap* R;
    const int* delta;   // by slot: head - tail
    const int* opposite;  // by slot: the sister's slot in the head's row
    int shift, K;
    int first(int i) const { return i << shift; }
    int next(int a) const { return (a & ((1 << shift) - 1)) + 1 < K ? a + 1 : -1; }
    int head(int a) const { return (a >> shift) + delta[a & ((1 << shift) - 1)]; }
    int sister(int a) const { return (head(a) << shift) | opposite[a & ((1 << shift) - 1)]; }
    Cap& r(int a) const { return R[a]; }
  };
  View view() { return View{r.data(), delta.data(), opposite.data(), shift, K}; }
  Cap max_residual() const {
    Cap U = 0;
    for (const Cap c : r) U = std::max(U, c);
    return U;
  }
  std::vector<Cap> r;  // nodes << shift slots
  std::vector<int> delta, opposite;
  int shift = 0, K = 0;
};

}  // namespace detail

/// Max-flow / min-cut with capacities of type Cap (a signed integer or a
/// floating-point type), on any sparse graph.
///
/// Terminal capacities are energies: add_tedge(i, a, b) makes "i on the sink
/// side" cost a and "i on the source side" cost b; only a - b is stored, the
/// rest is a constant of every cut (so negative values are allowed). Edge
/// capacities must be non-negative. For floating point an arc counts as
/// saturated when its residual is at most epsilon() (by default 64 machine
/// epsilons times the largest capacity seen), so the returned cut exceeds the
/// flow by at most a few epsilons per cut arc.
///
/// Memory: the arcs are kept in pairs as they are added (sister of arc a is
/// a ^ 1), each in a list of its tail: 32 bytes per edge and 32 per node for
/// double, as the authors' Graph. clear() keeps the memory for the next graph
/// (on a fresh object most of the build time is the system handing out new
/// memory). On an image grid with one neighbourhood for every pixel,
/// GridMaxFlow is faster and smaller.
///
/// Example:
///
///     MaxFlow<double> g(2, 1);
///     g.add_nodes(2);
///     g.add_tedge(0, 3, 1);      // s->0: 3, 0->t: 1
///     g.add_tedge(1, 0, 4);      // 1->t: 4
///     g.add_edge(0, 1, 2, 0);    // 0->1: 2
///     double f = g.maxflow();    // 3
///     bool sink = g.what_segment(1) == MaxFlow<double>::SINK;  // true
template <class Cap>
class MaxFlow : public detail::BkMaxFlow<Cap, detail::ListArcs<Cap>> {
  using Base = detail::BkMaxFlow<Cap, detail::ListArcs<Cap>>;
  using Arc = typename detail::ListArcs<Cap>::Arc;

 public:
  using Segment = typename Base::Segment;
  using Base::SINK;
  using Base::SOURCE;

  MaxFlow() = default;
  /// @param nodes, edges  expected numbers (see reserve)
  MaxFlow(int nodes, int edges) { reserve(nodes, edges); }

  /// Reserves memory for `nodes` nodes and `edges` edges (each edge is two arcs).
  void reserve(int nodes, int edges) {
    this->nodes_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    this->tr_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    this->arcs_.first.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    this->arcs_.arcs.reserve(2 * static_cast<std::size_t>(std::max(edges, 0)));
  }

  /// Adds n nodes with no terminal capacity.
  /// @return the index of the first new node (nodes are numbered 0, 1, ... in order)
  int add_nodes(int n) {
    if (n < 0) throw std::invalid_argument("MaxFlow::add_nodes: negative count");
    this->structure_changes();
    const int first = node_count();
    this->resize_nodes(this->nodes_.size() + static_cast<std::size_t>(n));
    this->arcs_.first.resize(this->nodes_.size(), -1);
    return first;
  }
  int add_node() { return add_nodes(1); }

  /// Adds terminal capacities of node i: cap_source on source->i (paid when i
  /// ends on the sink side) and cap_sink on i->sink (paid on the source side).
  /// Additive, may be called many times per node, values may be negative (see
  /// the class comment). After maxflow() the node is marked for maxflow(true).
  void add_tedge(int i, Cap cap_source, Cap cap_sink) {
    check_node(i, "add_tedge");
    this->add_terminal(i, cap_source, cap_sink);
  }

  /// Adds the edge i->j with capacity cap and j->i with rev_cap (both >= 0).
  /// Edges may be parallel; i == j is ignored (never cut). Added after a
  /// maxflow(), the flow so far is kept and the search trees are rebuilt.
  void add_edge(int i, int j, Cap cap, Cap rev_cap) {
    check_node(i, "add_edge");
    check_node(j, "add_edge");
    if (!(cap >= 0) || !(rev_cap >= 0)) throw std::invalid_argument("MaxFlow::add_edge: negative or NaN capacity");
    if (i == j) return;
    this->structure_changes();
    std::vector<Arc>& arcs = this->arcs_.arcs;
    const int a = static_cast<int>(arcs.size());
    int& fi = this->arcs_.first[static_cast<std::size_t>(i)];
    int& fj = this->arcs_.first[static_cast<std::size_t>(j)];
    arcs.push_back(Arc{j, fi, cap});
    fi = a;
    arcs.push_back(Arc{i, fj, rev_cap});
    fj = a + 1;
    this->note_scale(cap > rev_cap ? cap : rev_cap);
  }

  /// The side of node i in the minimum cut of the last maxflow(): SOURCE for
  /// the nodes of the source tree, SINK for those of the sink tree, and
  /// default_segment for nodes in neither (both choices give a minimum cut).
  Segment what_segment(int i, Segment default_segment = SOURCE) const {
    check_node(i, "what_segment");
    return this->segment_of(i, default_segment);
  }

  /// Marks node i as changed for the next maxflow(true) (add_tedge does so itself).
  void mark_node(int i) {
    check_node(i, "mark_node");
    this->mark(i);
  }

  /// Removes all nodes and edges; the memory is kept for the next graph.
  void clear() {
    this->clear_core();
    this->arcs_.first.clear();
    this->arcs_.arcs.clear();
  }
  /// The same as clear() (the name in Boykov & Kolmogorov's Graph).
  void reset() { clear(); }

  int node_count() const { return this->nodes(); }
  int edge_count() const { return static_cast<int>(this->arcs_.arcs.size() / 2); }
  /// Residual terminal capacity of node i: > 0 towards the source, < 0 towards the sink.
  Cap terminal_residual(int i) const {
    check_node(i, "terminal_residual");
    return this->tr_[static_cast<std::size_t>(i)];
  }

 private:
  void check_node(int i, const char* what) const {
    if (i < 0 || i >= node_count()) throw std::out_of_range(std::string("MaxFlow::") + what + ": node index");
  }
};

/// Max-flow / min-cut on a width × height image grid where every pixel has
/// the same neighbourhood (4- or 8-connected, all pixels within r px, ...):
/// the algorithm of MaxFlow, with the graph's structure implied by the
/// offsets instead of stored. Each pixel keeps one residual per neighbour
/// (both directions), in a row of its own, so a tree grows from a pixel by
/// reading one run of memory, and no lists are built: 8 bytes per slot for
/// double, 2 · #offsets slots a pixel rounded up to a power of two (28 of 32
/// for all pixels within 3 px), the grid padded by the largest offset
/// (MaxFlow: 16 bytes per arc in lists spread over the graph).
///
/// Pixels are numbered p = y · width + x. `offsets` lists each neighbour
/// pair once: (dx, dy) and (-dx, -dy) must not both appear; edge k of pixel p
/// joins p and the pixel at offset k, with a capacity each way. Terminal
/// capacities, reuse of the trees (maxflow(true)), epsilon and capacity
/// scaling are as in MaxFlow.
///
/// Example (4-connected):
///
///     GridMaxFlow<double> g(400, 300, {{1, 0}, {0, 1}});
///     g.add_tedge(p, cost_if_sink, cost_if_source);
///     if (x + 1 < 400) g.add_edge(p, 0, w, w);   // p and p + 1
///     g.maxflow();
template <class Cap>
class GridMaxFlow : public detail::BkMaxFlow<Cap, detail::GridArcs<Cap>> {
  using Base = detail::BkMaxFlow<Cap, detail::GridArcs<Cap>>;

 public:
  using Segment = typename Base::Segment;
  using Base::SINK;
  using Base::SOURCE;

  /// @param width, height  the grid (each >= 1)
  /// @param offsets  #K neighbour offsets (dx, dy), each pair of pixels once, none (0, 0)
  GridMaxFlow(int width, int height, const std::vector<std::pair<int, int>>& offsets)
      : width_(width), height_(height), offsets_(offsets) {
    if (width < 1 || height < 1) throw std::invalid_argument("GridMaxFlow: empty grid");
    if (offsets.empty()) throw std::invalid_argument("GridMaxFlow: no neighbour offsets");
    if (offsets.size() > (std::size_t{1} << 20)) throw std::length_error("GridMaxFlow: too many neighbour offsets");
    long long pad = 0;
    for (std::size_t k = 0; k < offsets.size(); ++k) {
      const auto [dx, dy] = offsets[k];
      if (dx == 0 && dy == 0) throw std::invalid_argument("GridMaxFlow: offset (0, 0)");
      for (std::size_t l = 0; l < offsets.size(); ++l)
        if (l != k && ((offsets[l].first == dx && offsets[l].second == dy) ||
                       (offsets[l].first == -dx && offsets[l].second == -dy)))
          throw std::invalid_argument("GridMaxFlow: an offset is listed twice (or with its negative)");
      pad = std::max({pad, std::llabs(static_cast<long long>(dx)), std::llabs(static_cast<long long>(dy))});
    }
    const int K = 2 * static_cast<int>(offsets.size());  // slot k: +offset k/2 (even), -offset (odd)
    int shift = 0;
    while ((1 << shift) < K) ++shift;
    // Every slot index (nodes << shift) must fit an int, and so every head.
    const long long most = std::numeric_limits<int>::max(), stride = width + 2 * pad, rows = height + 2 * pad;
    if (stride > most || rows > most || stride * rows > (most >> shift))
      throw std::length_error("GridMaxFlow: the grid has too many arcs for int indices");
    pad_ = static_cast<int>(pad);
    stride_ = static_cast<int>(stride);
    detail::GridArcs<Cap>& G = this->arcs_;
    G.shift = shift;
    G.K = K;
    G.delta.assign(std::size_t{1} << shift, 0);
    G.opposite.assign(std::size_t{1} << shift, 0);
    for (int k = 0; k < K; ++k) {
      const auto [dx, dy] = offsets[static_cast<std::size_t>(k / 2)];
      const int d = dy * stride_ + dx;
      G.delta[static_cast<std::size_t>(k)] = k % 2 ? -d : d;
      G.opposite[static_cast<std::size_t>(k)] = k ^ 1;
    }
    const std::size_t nodes = static_cast<std::size_t>(stride * rows);
    this->resize_nodes(nodes);
    G.r.assign(nodes << shift, Cap(0));
  }

  int width() const { return width_; }
  int height() const { return height_; }
  int pixel_count() const { return width_ * height_; }
  /// The neighbour offsets, as given.
  const std::vector<std::pair<int, int>>& offsets() const { return offsets_; }

  /// Terminal capacities of pixel p, as MaxFlow::add_tedge.
  void add_tedge(int p, Cap cap_source, Cap cap_sink) { this->add_terminal(node(p, "add_tedge"), cap_source, cap_sink); }

  /// Adds capacity between pixel p and its neighbour at offset k: cap from p
  /// to it, rev_cap back (both >= 0; additive). The neighbour must be on the
  /// grid. Added after a maxflow(), the flow is kept and the trees rebuilt.
  void add_edge(int p, int k, Cap cap, Cap rev_cap) {
    check_pixel(p, "add_edge");
    if (k < 0 || k >= static_cast<int>(offsets_.size())) throw std::out_of_range("GridMaxFlow::add_edge: offset index");
    const int x = p % width_, y = p / width_;
    const int qx = x + offsets_[static_cast<std::size_t>(k)].first, qy = y + offsets_[static_cast<std::size_t>(k)].second;
    if (qx < 0 || qy < 0 || qx >= width_ || qy >= height_) throw std::out_of_range("GridMaxFlow::add_edge: the neighbour is off the grid");
    const int i = node_at(x, y);
    if (!(cap >= 0) || !(rev_cap >= 0)) throw std::invalid_argument("GridMaxFlow::add_edge: negative or NaN capacity");
    this->structure_changes();
    detail::GridArcs<Cap>& G = this->arcs_;
    const int a = (i << G.shift) | (2 * k);
    Cap& forward = G.r[static_cast<std::size_t>(a)];
    Cap& backward = G.r[static_cast<std::size_t>(G.view().sister(a))];
    forward += cap;
    backward += rev_cap;
    this->note_scale(std::max(forward, backward));  // additive: the epsilon follows the sum
  }

  /// The side of pixel p in the minimum cut, as MaxFlow::what_segment.
  Segment what_segment(int p, Segment default_segment = SOURCE) const {
    return this->segment_of(node(p, "what_segment"), default_segment);
  }
  /// Marks pixel p as changed for the next maxflow(true) (add_tedge does so itself).
  void mark_node(int p) { this->mark(node(p, "mark_node")); }
  /// Residual terminal capacity of pixel p: > 0 towards the source, < 0 towards the sink.
  Cap terminal_residual(int p) const { return this->tr_[static_cast<std::size_t>(node(p, "terminal_residual"))]; }

  /// Sets every capacity to zero, for a new problem on the same grid (no memory is freed or taken).
  void clear() {
    const std::size_t nodes = this->nodes_.size();
    this->clear_core();
    this->resize_nodes(nodes);
    std::fill(this->arcs_.r.begin(), this->arcs_.r.end(), Cap(0));
  }

 private:
  void check_pixel(int p, const char* what) const {
    if (p < 0 || p >= pixel_count()) throw std::out_of_range(std::string("GridMaxFlow::") + what + ": pixel index");
  }
  int node_at(int x, int y) const { return (y + pad_) * stride_ + x + pad_; }
  int node(int p, const char* what) const {
    check_pixel(p, what);
    return node_at(p % width_, p / width_);
  }

  int width_, height_;
  std::vector<std::pair<int, int>> offsets_;
  int pad_ = 0, stride_ = 0;
};

/// Adds a pairwise term of a binary energy over nodes i and j, x = 0 on the
/// source side and x = 1 on the sink side: E(0,0) = A, E(0,1) = B,
/// E(1,0) = C, E(1,1) = D. It must be submodular, B + C >= A + D (Kolmogorov &
/// Zabih, "What energy functions can be minimized via graph cuts?", PAMI
/// 2004); the edge takes (B + C - A - D) / 2 each way and the rest goes to
/// terminal capacities and the constant.
template <class Cap>
void add_pairwise(MaxFlow<Cap>& g, int i, int j, Cap A, Cap B, Cap C, Cap D) {
  const Cap s = B + C - A - D;
  if (s < 0) throw std::invalid_argument("add_pairwise: not submodular (B + C < A + D)");
  const Cap c = s / 2, c2 = s - c;  // c + c2 = s also for integers
  // E = A + u_i x_i + u_j x_j + c [x_i=0, x_j=1] + c2 [x_i=1, x_j=0]
  g.add_tedge(i, C - A - c2, 0);
  g.add_tedge(j, B - A - c, 0);
  g.add_tedge(i, A, A);  // the constant A (x_i on either side)
  g.add_edge(i, j, c, c2);
}

}  // namespace lpuppet
