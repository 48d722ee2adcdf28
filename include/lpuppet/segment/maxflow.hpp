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
#include <limits>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

namespace lpuppet {

/// Max-flow / min-cut with capacities of type Cap (a signed integer or a
/// floating-point type).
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
/// memory).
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
class MaxFlow {
  static_assert(std::is_arithmetic_v<Cap> && std::is_signed_v<Cap>, "MaxFlow: Cap must be a signed arithmetic type");

 public:
  enum Segment { SOURCE = 0, SINK = 1 };

  MaxFlow() = default;
  /// @param nodes, edges  expected numbers (see reserve)
  MaxFlow(int nodes, int edges) { reserve(nodes, edges); }

  /// Reserves memory for `nodes` nodes and `edges` edges (each edge is two arcs).
  void reserve(int nodes, int edges) {
    nodes_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    tr_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    first_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    arcs_.reserve(2 * static_cast<std::size_t>(std::max(edges, 0)));
  }

  /// Adds n nodes with no terminal capacity.
  /// @return the index of the first new node (nodes are numbered 0, 1, ... in order)
  int add_nodes(int n) {
    if (n < 0) throw std::invalid_argument("MaxFlow::add_nodes: negative count");
    structure_changes();
    const int first = node_count();
    nodes_.resize(nodes_.size() + static_cast<std::size_t>(n), Node());
    tr_.resize(nodes_.size(), Cap(0));
    first_.resize(nodes_.size(), -1);
    return first;
  }
  int add_node() { return add_nodes(1); }

  /// Adds terminal capacities of node i: cap_source on source->i (paid when i
  /// ends on the sink side) and cap_sink on i->sink (paid on the source side).
  /// Additive, may be called many times per node, values may be negative (see
  /// the class comment). After maxflow() the node is marked for maxflow(true).
  void add_tedge(int i, Cap cap_source, Cap cap_sink) {
    check_node(i, "add_tedge");
    Cap& tr = tr_[static_cast<std::size_t>(i)];
    if (tr > 0)
      cap_source += tr;
    else
      cap_sink -= tr;
    flow_ += std::min(cap_source, cap_sink);
    tr = cap_source - cap_sink;
    note_scale(tr);
    if (solved_) mark_node(i);
  }

  /// Adds the edge i->j with capacity cap and j->i with rev_cap (both >= 0).
  /// Edges may be parallel; i == j is ignored (never cut). Added after a
  /// maxflow(), the flow so far is kept and the search trees are rebuilt.
  void add_edge(int i, int j, Cap cap, Cap rev_cap) {
    check_node(i, "add_edge");
    check_node(j, "add_edge");
    if (!(cap >= 0) || !(rev_cap >= 0)) throw std::invalid_argument("MaxFlow::add_edge: negative or NaN capacity");
    if (i == j) return;
    structure_changes();
    const int a = static_cast<int>(arcs_.size());
    int& fi = first_[static_cast<std::size_t>(i)];
    int& fj = first_[static_cast<std::size_t>(j)];
    arcs_.push_back(Arc{j, fi, cap});
    fi = a;
    arcs_.push_back(Arc{i, fj, rev_cap});
    fj = a + 1;
    note_scale(cap > rev_cap ? cap : rev_cap);
  }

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

  /// The side of node i in the minimum cut of the last maxflow(): SOURCE for
  /// the nodes of the source tree, SINK for those of the sink tree, and
  /// default_segment for nodes in neither (both choices give a minimum cut).
  Segment what_segment(int i, Segment default_segment = SOURCE) const {
    check_node(i, "what_segment");
    const Node& v = nodes_[static_cast<std::size_t>(i)];
    if (v.parent == kFree) return default_segment;
    return v.sink ? SINK : SOURCE;
  }

  /// Marks node i as changed for the next maxflow(true) (add_tedge does so itself).
  void mark_node(int i) {
    check_node(i, "mark_node");
    Node& v = nodes_[static_cast<std::size_t>(i)];
    if (!v.marked) {
      v.marked = 1;
      marked_.push_back(i);
    }
  }

  /// Removes all nodes and edges; the memory is kept for the next graph.
  void clear() {
    nodes_.clear();
    tr_.clear();
    first_.clear();
    arcs_.clear();
    marked_.clear();
    orphans_.clear();
    solved_ = false;
    flow_ = 0;
    scale_ = 0;
  }
  /// The same as clear() (the name in Boykov & Kolmogorov's Graph).
  void reset() { clear(); }

  int node_count() const { return static_cast<int>(nodes_.size()); }
  int edge_count() const { return static_cast<int>(arcs_.size() / 2); }
  /// The flow so far (the value of the last maxflow(), plus later add_tedge constants).
  Cap flow() const { return flow_; }
  /// Residual terminal capacity of node i: > 0 towards the source, < 0 towards the sink.
  Cap terminal_residual(int i) const {
    check_node(i, "terminal_residual");
    return tr_[static_cast<std::size_t>(i)];
  }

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

 private:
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
  struct Arc {
    int head;  // the node it points to (its tail is the head of its sister a ^ 1)
    int next;  // next arc of the tail's list, -1 at the end
    Cap r;     // residual capacity
  };

  void check_node(int i, const char* what) const {
    if (i < 0 || i >= node_count()) throw std::out_of_range(std::string("MaxFlow::") + what + ": node index");
  }

  void note_scale(Cap c) {
    if constexpr (std::is_floating_point_v<Cap>) {
      const Cap a = c < 0 ? -c : c;
      if (a > scale_) scale_ = a;
    } else {
      (void)c;
    }
  }
  Cap saturation_epsilon() const {
    if constexpr (std::is_floating_point_v<Cap>) {
      if (user_eps_ >= 0) return user_eps_;
      return scale_ * Cap(64) * std::numeric_limits<Cap>::epsilon();
    } else {
      return Cap(0);
    }
  }

  // Before nodes or edges are added to a solved graph: the residuals are
  // the capacities of the rest of the problem; the trees are regrown.
  void structure_changes() {
    solved_ = false;
    for (const int i : marked_) nodes_[static_cast<std::size_t>(i)].marked = 0;
    marked_.clear();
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
    Cap U = 0;
    for (const Arc& a : arcs_) U = std::max(U, a.r);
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
    Arc* const A = arcs_.data();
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
        for (int a = first_[static_cast<std::size_t>(i)]; a >= 0; a = A[a].next) {
          const int j = A[a].head, s = a ^ 1;
          Node& u = nodes_[static_cast<std::size_t>(j)];
          if (u.marked) continue;
          if (u.parent == s) set_orphan(j);
          const Cap toward = to_sink ? A[s].r : A[a].r;  // residual towards i's new terminal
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
    Arc* const A = arcs_.data();
    Node* const N = nodes_.data();
    const int* const F = first_.data();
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
        resume = F[i];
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
        for (; a >= 0; a = A[a].next) {
          if (!(A[a].r > eps)) continue;
          Node& vj = N[A[a].head];
          if (vj.parent == kFree) {
            vj.sink = 0;
            vj.parent = a ^ 1;
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
            set_active(A[a].head);
          } else if (vj.sink) {
            middle = a;
            break;
          } else if (vj.ts <= vi.ts && vj.dist > vi.dist + 1) {
            vj.parent = a ^ 1;  // a strictly shorter way to the source
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
          }
        }
      } else {
        for (; a >= 0; a = A[a].next) {
          const int s = a ^ 1;
          if (!(A[s].r > eps)) continue;
          Node& vj = N[A[a].head];
          if (vj.parent == kFree) {
            vj.sink = 1;
            vj.parent = s;
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
            set_active(A[a].head);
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
    Arc* const A = arcs_.data();
    Node* const N = nodes_.data();
    const int ms = middle ^ 1;
    const int s0 = A[ms].head, t0 = A[middle].head;
    Cap b = A[middle].r;
    int i = s0;
    for (int p; (p = N[i].parent) != kTerminal; i = A[p].head) b = std::min(b, A[p ^ 1].r);
    Cap* const T = tr_.data();
    b = std::min(b, T[i]);
    i = t0;
    for (int p; (p = N[i].parent) != kTerminal; i = A[p].head) b = std::min(b, A[p].r);
    b = std::min(b, -T[i]);

    A[ms].r += b;
    A[middle].r -= b;
    i = s0;
    for (;;) {
      const int p = N[i].parent;
      if (p == kTerminal) break;
      Arc& down = A[p ^ 1];
      A[p].r += b;
      down.r -= b;
      const int next = A[p].head;
      if (!(down.r > eps_)) set_orphan(i);
      i = next;
    }
    T[i] -= b;
    if (!(T[i] > eps_)) set_orphan(i);
    i = t0;
    for (;;) {
      const int p = N[i].parent;
      if (p == kTerminal) break;
      A[p].r -= b;
      A[p ^ 1].r += b;
      const int next = A[p].head;
      if (!(A[p].r > eps_)) set_orphan(i);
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
    Arc* const A = arcs_.data();
    Node* const N = nodes_.data();
    const std::uint8_t sink = N[i].sink;
    int best = -1, best_d = kInfiniteDistance;
    for (int a = first_[static_cast<std::size_t>(i)]; a >= 0; a = A[a].next) {
      const Cap r = sink ? A[a].r : A[a ^ 1].r;
      if (!(r > eps_)) continue;
      int j = A[a].head;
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
        j = A[p].head;
      }
      if (d == kInfiniteDistance) continue;
      if (d < best_d) {
        best = a;
        best_d = d;
      }
      for (j = A[a].head; N[j].ts != time_; j = A[N[j].parent].head) {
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
    for (int a = first_[static_cast<std::size_t>(i)]; a >= 0; a = A[a].next) {
      const int j = A[a].head;
      Node& vj = N[j];
      if (vj.sink != sink || vj.parent == kFree) continue;
      const Cap r = sink ? A[a].r : A[a ^ 1].r;
      if (r > eps_) set_active(j);
      if (vj.parent >= 0 && A[vj.parent].head == i) set_orphan(j);
    }
  }

  std::vector<Node> nodes_;
  std::vector<Cap> tr_;     // residual terminal capacity: > 0 to the source, < 0 to the sink
  std::vector<int> first_;  // first arc of each node's list, -1: none
  std::vector<Arc> arcs_;   // 2k: i->j, 2k+1: j->i of the k-th edge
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
