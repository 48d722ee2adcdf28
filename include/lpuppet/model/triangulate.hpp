#pragma once
/// @file triangulate.hpp
/// Self-written layer mesher (docs/method.md §2 "Meshing"): the opaque pixels dilated by
/// a margin, the region's boundary traced (marching squares) and simplified
/// (Douglas–Peucker), then Ruppert's Delaunay refinement of that PSLG:
/// Bowyer–Watson insertion, encroached subsegments split (concentric shells
/// around input vertices), circumcentres of bad or too-large triangles inserted.
#include <Eigen/Core>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <deque>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../core/image.hpp"
#include "mesh.hpp"

namespace lpuppet {

struct TriangulateOptions {
  /// transparent margin around the opaque pixels: fraction of the layer's
  /// opaque bounding-box diagonal (docs/method.md §2); at least 3 px
  double margin = 0.10;
  double max_edge = 0;    ///< longest edge, pixels; 0 = automatic: diagonal / 25 clamped to [4, 30]
  /// degrees; Ruppert's guarantee is about 20.7°, in practice up to about 33°
  /// works; beyond, refinement stops at an insertion cap with smaller angles
  double min_angle = 20;
};

/// Quality of a triangle mesh.
struct MeshQuality {
  double min_angle = 0;  ///< smallest angle of any face, degrees
  double max_angle = 0;  ///< largest angle of any face, degrees
  double min_edge = 0;   ///< shortest edge, pixels
  double max_edge = 0;   ///< longest edge, pixels
  std::vector<int> angle_histogram;  ///< faces by their smallest angle, 5-degree bins [0,5), ..., [55,60]
};

/// @param mesh  #V by 2 vertices, #F by 3 faces
/// @return angles and edge lengths over all faces (zeros for an empty mesh)
inline MeshQuality mesh_quality(const Mesh& mesh) {
  MeshQuality q;
  q.angle_histogram.assign(12, 0);
  if (mesh.face_count() == 0) return q;
  const double deg = 180.0 / 3.14159265358979323846;
  q.min_angle = q.min_edge = std::numeric_limits<double>::infinity();
  for (int f = 0; f < mesh.face_count(); ++f) {
    double face_min = 180;
    for (int k = 0; k < 3; ++k) {
      const Vec2d a = mesh.vertex(mesh.F(f, k));
      const Vec2d u = mesh.vertex(mesh.F(f, (k + 1) % 3)) - a, w = mesh.vertex(mesh.F(f, (k + 2) % 3)) - a;
      const double angle = std::atan2(std::abs(u.x() * w.y() - u.y() * w.x()), u.dot(w)) * deg;
      face_min = std::min(face_min, angle);
      q.max_angle = std::max(q.max_angle, angle);
      q.min_edge = std::min(q.min_edge, u.norm());
      q.max_edge = std::max(q.max_edge, u.norm());
    }
    q.min_angle = std::min(q.min_angle, face_min);
    ++q.angle_histogram[std::clamp(static_cast<int>(face_min / 5), 0, 11)];
  }
  return q;
}

/// The region a layer's mesh covers: opaque pixels dilated by `radius`
/// (Euclidean distance between pixel centres), then closed by a disc of
/// radius `closing` (fills gaps and holes narrower than about 2·closing),
/// clipped to the image (docs/method.md §2: the margin is where the texture can grow).
/// @param alpha    W by H, channel 0; opaque where >= 128
/// @param radius   dilation radius, pixels
/// @param closing  closing radius, pixels (0: none)
/// @return W by H by 1, 255 inside and 0 outside
inline Mask layer_region(const Mask& alpha, double radius, int closing = 2) {
  const int W = alpha.width, H = alpha.height;
  Mask out(W, H, 1, 0);
  if (alpha.empty()) return out;
  closing = std::max(0, closing);
  radius = std::max(0.0, radius);
  int x0 = W, y0 = H, x1 = -1, y1 = -1;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (alpha(x, y, 0) >= 128) {
        x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
      }
  if (x1 < 0) return out;
  // Canvas: the opaque bounding box plus what the dilation reaches, cut a little
  // outside the image (enough for the closing not to see the cut).
  const int pad = static_cast<int>(std::ceil(radius)) + closing + 2, outside = closing + 2;
  const int cx = std::max(x0 - pad, -outside), cy = std::max(y0 - pad, -outside);
  const int cw = std::min(x1 + pad, W - 1 + outside) - cx + 1, ch = std::min(y1 + pad, H - 1 + outside) - cy + 1;
  cv::Mat src(ch, cw, CV_8U, cv::Scalar(255));
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x)
      if (alpha(x, y, 0) >= 128) src.at<std::uint8_t>(y - cy, x - cx) = 0;
  cv::Mat dist;
  cv::distanceTransform(src, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE, CV_32F);
  cv::Mat region = dist <= static_cast<float>(radius + 1e-3);
  if (closing > 0)
    cv::morphologyEx(region, region, cv::MORPH_CLOSE,
                     cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * closing + 1, 2 * closing + 1)));
  for (int y = std::max(0, cy); y < std::min(H, cy + region.rows); ++y) {
    const std::uint8_t* row = region.ptr<std::uint8_t>(y - cy);
    for (int x = std::max(0, cx); x < std::min(W, cx + region.cols); ++x) out(x, y) = row[x - cx] ? 255 : 0;
  }
  return out;
}

/// Douglas–Peucker simplification of a closed polyline.
/// @param loop       n points, the last joined to the first
/// @param tolerance  largest distance of a dropped point from the kept polyline, pixels
///                   (0: only exactly collinear points are dropped)
/// @param fixed      empty, or n flags: points that are always kept
/// @return the kept points, in order
inline std::vector<Vec2d> simplify_loop(const std::vector<Vec2d>& loop, double tolerance,
                                        const std::vector<char>& fixed = {}) {
  const int n = static_cast<int>(loop.size());
  if (n < 4) return loop;
  auto seg_dist = [](const Vec2d& p, const Vec2d& a, const Vec2d& b) {
    const Vec2d e = b - a;
    const double l = e.squaredNorm();
    const double t = l > 0 ? std::clamp((p - a).dot(e) / l, 0.0, 1.0) : 0.0;
    return (a + t * e - p).norm();
  };
  std::vector<int> anchors;
  for (int k = 0; k < n && fixed.size() == loop.size(); ++k)
    if (fixed[k]) anchors.push_back(k);
  if (anchors.size() < 2) {  // the first anchor (or point 0) and the point farthest from it
    const int a = anchors.empty() ? 0 : anchors[0];
    int far = a;
    for (int k = 0; k < n; ++k)
      if ((loop[k] - loop[a]).squaredNorm() >
          (loop[far] - loop[a]).squaredNorm())
        far = k;
    if (far == a) return {loop[a]};
    anchors = {std::min(a, far), std::max(a, far)};
  }
  std::vector<char> keep(static_cast<std::size_t>(n), 0);
  std::vector<std::array<int, 2>> stack;  // index ranges; index i + n is point i
  for (std::size_t k = 0; k < anchors.size(); ++k) {
    keep[anchors[k]] = 1;
    stack.push_back({anchors[k], k + 1 < anchors.size() ? anchors[k + 1] : anchors[0] + n});
  }
  const double tol = std::max(tolerance, 1e-9);
  while (!stack.empty()) {
    const auto [i, j] = stack.back();
    stack.pop_back();
    if (j - i < 2) continue;
    const Vec2d& a = loop[i % n];
    const Vec2d& b = loop[j % n];
    int best = -1;
    double best_d = tol;
    for (int k = i + 1; k < j; ++k) {
      const double d = seg_dist(loop[k % n], a, b);
      if (d > best_d) {
        best_d = d;
        best = k;
      }
    }
    if (best < 0) continue;
    keep[best % n] = 1;
    stack.push_back({i, best});
    stack.push_back({best, j});
  }
  std::vector<Vec2d> out;
  for (int k = 0; k < n; ++k)
    if (keep[k]) out.push_back(loop[k]);
  return out;
}

/// Boundary loops of a binary region by marching squares over pixel centres,
/// with vertices at the midpoints between inside and outside pixels (a straight
/// border of the region lies on the pixel border), then simplify_loop. Before
/// simplification the loops are simple and disjoint (diagonal neighbours count
/// as connected). Outer loops are counter-clockwise (orient2d > 0, the region
/// on their left), holes clockwise. Loops of fewer than 3 points are dropped.
/// @param region     W by H, inside where channel 0 > 0; outside the image is outside
/// @param tolerance  Douglas–Peucker tolerance, pixels
/// @return loops, each a list of points (the first not repeated)
inline std::vector<std::vector<Vec2d>> region_boundary(const Mask& region, double tolerance = 0.6) {
  std::vector<std::vector<Vec2d>> loops;
  if (region.empty()) return loops;
  const int W = region.width, H = region.height;
  int bx0 = W, by0 = H, bx1 = -1, by1 = -1;  // bounding box of the region
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (region(x, y, 0) > 0) {
        bx0 = std::min(bx0, x), bx1 = std::max(bx1, x), by0 = std::min(by0, y), by1 = std::max(by1, y);
      }
  if (bx1 < 0) return loops;
  // Grid node (gx, gy) is pixel (gx + ox, gy + oy), one pixel of outside all around.
  const int ox = bx0 - 1, oy = by0 - 1, gw = bx1 - bx0 + 3, gh = by1 - by0 + 3, nh = gw * gh;
  std::vector<std::uint8_t> in(static_cast<std::size_t>(nh), 0);  // 0/1 per grid node
  for (int y = by0; y <= by1; ++y)
    for (int x = bx0; x <= bx1; ++x)
      in[(y - oy) * gw + (x - ox)] = region(x, y, 0) > 0 ? 1 : 0;
  // Crack ids: horizontal (gx,gy)-(gx+1,gy), then vertical (gx,gy)-(gx,gy+1).
  auto pos = [&](int id) {
    if (id < nh) return Vec2d(id % gw + ox + 0.5, id / gw + oy);
    id -= nh;
    return Vec2d(id % gw + ox, id / gw + oy + 0.5);
  };
  std::vector<int> next(static_cast<std::size_t>(2 * nh), -1);
  for (int gy = 0; gy + 1 < gh; ++gy)
    for (int gx = 0; gx + 1 < gw; ++gx) {
      const int i0 = gy * gw + gx;
      const bool v[4] = {in[i0] != 0, in[i0 + 1] != 0, in[i0 + 1 + gw] != 0, in[i0 + gw] != 0};
      const int count = v[0] + v[1] + v[2] + v[3];
      if (count == 0 || count == 4) continue;
      const int e[4] = {gy * gw + gx, nh + gy * gw + gx + 1, (gy + 1) * gw + gx, nh + gy * gw + gx};
      const Vec2d corner[4] = {Vec2d(gx + ox, gy + oy), Vec2d(gx + ox + 1, gy + oy), Vec2d(gx + ox + 1, gy + oy + 1),
                               Vec2d(gx + ox, gy + oy + 1)};
      // Edge i joins corners i and i+1; orient so that the inside is on the left.
      auto link = [&](int i, int j) {
        const Vec2d p = pos(e[i]), q = pos(e[j]);
        const Vec2d& inside = v[i] ? corner[i] : corner[(i + 1) % 4];
        if (orient2d<double>(p, q, inside) > 0)
          next[e[i]] = e[j];
        else
          next[e[j]] = e[i];
      };
      int crossed[4], nc = 0;
      for (int i = 0; i < 4; ++i)
        if (v[i] != v[(i + 1) % 4]) crossed[nc++] = i;
      if (nc == 2) {
        link(crossed[0], crossed[1]);
      } else if (v[0]) {  // saddle, inside diagonal 0-2: cut off corners 1 and 3
        link(0, 1);
        link(2, 3);
      } else {  // saddle, inside diagonal 1-3: cut off corners 0 and 2
        link(3, 0);
        link(1, 2);
      }
    }
  std::vector<char> used(next.size(), 0);
  for (int id = 0; id < 2 * nh; ++id) {
    if (next[id] < 0 || used[id]) continue;
    std::vector<Vec2d> pts;
    int cur = id;
    while (cur >= 0 && !used[cur]) {
      used[cur] = 1;
      pts.push_back(pos(cur));
      cur = next[cur];
    }
    // Along the image border the region is cut exactly at the pixel border:
    // restore the image corners marching squares cuts off, and keep the ends of
    // border runs so that simplification never cuts into border pixels.
    auto lines = [&](const Vec2d& p) {
      return (p.x() == -0.5 ? 1 : 0) | (p.x() == W - 0.5 ? 2 : 0) | (p.y() == -0.5 ? 4 : 0) |
             (p.y() == H - 0.5 ? 8 : 0);
    };
    std::vector<Vec2d> with_corners;
    for (std::size_t k = 0; k < pts.size(); ++k) {
      const Vec2d& p = pts[k];
      const Vec2d& q = pts[(k + 1) % pts.size()];
      with_corners.push_back(p);
      const int lp = lines(p), lq = lines(q), both = lp | lq;
      if (lp && lq && !(lp & lq) && (both & 3) && (both & 12))
        with_corners.emplace_back((both & 1) ? -0.5 : W - 0.5, (both & 4) ? -0.5 : H - 0.5);
    }
    const std::size_t n = with_corners.size();
    std::vector<char> fixed(n, 0);
    for (std::size_t k = 0; k < n; ++k) {
      const int l = lines(with_corners[k]);
      fixed[k] = (l & ~lines(with_corners[(k + n - 1) % n])) || (l & ~lines(with_corners[(k + 1) % n]));
    }
    pts = simplify_loop(with_corners, tolerance, fixed);
    if (pts.size() >= 3) loops.push_back(std::move(pts));
  }
  return loops;
}

namespace detail {

/// Closed segments [a, b] and [c, d] share a point.
inline bool segments_touch(const Vec2d& a, const Vec2d& b, const Vec2d& c, const Vec2d& d) {
  const double d1 = orient2d<double>(a, b, c), d2 = orient2d<double>(a, b, d);
  const double d3 = orient2d<double>(c, d, a), d4 = orient2d<double>(c, d, b);
  if (((d1 > 0 && d2 < 0) || (d1 < 0 && d2 > 0)) && ((d3 > 0 && d4 < 0) || (d3 < 0 && d4 > 0))) return true;
  auto on = [](const Vec2d& p, const Vec2d& q, const Vec2d& r) {
    return std::min(p.x(), q.x()) <= r.x() && r.x() <= std::max(p.x(), q.x()) && std::min(p.y(), q.y()) <= r.y() &&
           r.y() <= std::max(p.y(), q.y());
  };
  return (d1 == 0 && on(a, b, c)) || (d2 == 0 && on(a, b, d)) || (d3 == 0 && on(c, d, a)) || (d4 == 0 && on(c, d, b));
}

}  // namespace detail

/// Whether closed loops form a valid PSLG: each of at least 3 points with
/// non-zero area, no two segments sharing a point except consecutive segments
/// of a loop at their common vertex (and those not folding back).
/// @param loops  closed polylines
inline bool loops_are_simple(const std::vector<std::vector<Vec2d>>& loops) {
  struct Seg {
    Vec2d a, b;
    int loop, k, n;
  };
  std::vector<Seg> segs;
  Vec2d lo = Vec2d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  double total = 0;
  for (int l = 0; l < static_cast<int>(loops.size()); ++l) {
    const auto& L = loops[l];
    const int n = static_cast<int>(L.size());
    if (n < 3) return false;
    double area = 0;
    for (int k = 0; k < n; ++k) {
      const Vec2d& a = L[k];
      const Vec2d& b = L[(k + 1) % n];
      if (!a.allFinite() || a == b) return false;
      area += a.x() * b.y() - a.y() * b.x();
      segs.push_back({a, b, l, k, n});
      lo = lo.cwiseMin(a);
      hi = hi.cwiseMax(a);
      total += (b - a).norm();
    }
    if (std::abs(area) < 1e-9) return false;
  }
  if (segs.empty()) return true;
  const double cell = std::max(1.0, 2.0 * total / static_cast<double>(segs.size()));
  const int nx = static_cast<int>((hi.x() - lo.x()) / cell) + 1, ny = static_cast<int>((hi.y() - lo.y()) / cell) + 1;
  std::vector<std::vector<int>> grid(static_cast<std::size_t>(nx) * static_cast<std::size_t>(ny));
  auto cx = [&](double x) { return std::clamp(static_cast<int>((x - lo.x()) / cell), 0, nx - 1); };
  auto cy = [&](double y) { return std::clamp(static_cast<int>((y - lo.y()) / cell), 0, ny - 1); };
  for (int s = 0; s < static_cast<int>(segs.size()); ++s) {
    const Seg& g = segs[s];
    for (int y = cy(std::min(g.a.y(), g.b.y())); y <= cy(std::max(g.a.y(), g.b.y())); ++y)
      for (int x = cx(std::min(g.a.x(), g.b.x())); x <= cx(std::max(g.a.x(), g.b.x())); ++x)
        grid[y * nx + x].push_back(s);
  }
  for (const auto& c : grid)
    for (std::size_t i = 0; i < c.size(); ++i)
      for (std::size_t j = i + 1; j < c.size(); ++j) {
        const Seg& s = segs[c[i]];
        const Seg& t = segs[c[j]];
        const bool s_then_t = s.loop == t.loop && t.k == (s.k + 1) % s.n;
        const bool t_then_s = s.loop == t.loop && s.k == (t.k + 1) % s.n;
        if (s_then_t || t_then_s) {
          const Seg& u = s_then_t ? s : t;  // u.a -> u.b = w.a -> w.b
          const Seg& w = s_then_t ? t : s;
          if (orient2d<double>(u.a, u.b, w.b) == 0 && (u.a - u.b).dot(w.b - u.b) > 0) return false;  // folds back
          continue;
        }
        if (detail::segments_touch(s.a, s.b, t.a, t.b)) return false;
      }
  return true;
}

struct RefineOptions {
  double max_edge = 0;    ///< longest edge, pixels; 0: unbounded
  double min_angle = 20;  ///< degrees; guaranteed up to about 20.7°, usually works to about 30°
  int max_vertices = 0;   ///< cap on inserted vertices (0: automatic); refinement stops there
};

struct RefineReport {
  bool converged = true;  ///< false when the cap (or a numerical failure) stopped refinement
  int inserted = 0;       ///< Steiner vertices added
};

namespace detail {

/// Constrained Delaunay triangulation refined à la Ruppert (see refine_delaunay).
class Refiner {
 public:
  struct Tri {
    std::array<int, 3> v{{-1, -1, -1}};  ///< counter-clockwise (orient2d > 0)
    std::array<int, 3> n{{-1, -1, -1}};  ///< neighbour across edge i = (v[i+1], v[i+2])
    std::array<char, 3> c{{0, 0, 0}};    ///< edge i is a (sub)segment
    bool alive = false;
  };
  enum Where { kInside, kEdge, kVertex, kOutside, kBlocked, kFailed };
  struct Loc {
    Where where = kFailed;
    int tri = -1, idx = -1;  ///< edge or vertex index in tri
  };

  std::vector<Vec2d> P;
  std::vector<char> input;  ///< input vertex: centre of concentric shells
  std::vector<int> vtri;    ///< one alive triangle holding each vertex, or -1
  std::vector<Tri> T;

  void init(const Vec2d& lo, const Vec2d& hi) {
    const Vec2d c = 0.5 * (lo + hi);
    const double m = 20 * std::max(1.0, (hi - lo).maxCoeff());
    scale_ = std::max(1.0, (hi - lo).maxCoeff()) + c.cwiseAbs().maxCoeff();
    P = {c + Vec2d(-2 * m, -m), c + Vec2d(2 * m, -m), c + Vec2d(0, 2 * m)};
    input.assign(3, 0);
    const int t = alloc();
    T[t].v = {{0, 1, 2}};
    vtri.assign(3, t);
    hint_ = t;
  }

  static double incircle(const Vec2d& a, const Vec2d& b, const Vec2d& c, const Vec2d& d) {
    const double adx = a.x() - d.x(), ady = a.y() - d.y(), bdx = b.x() - d.x(), bdy = b.y() - d.y();
    const double cdx = c.x() - d.x(), cdy = c.y() - d.y();
    const double al = adx * adx + ady * ady, bl = bdx * bdx + bdy * bdy, cl = cdx * cdx + cdy * cdy;
    return al * (bdx * cdy - bdy * cdx) + bl * (cdx * ady - cdy * adx) + cl * (adx * bdy - ady * bdx);
  }
  static bool encroaches(const Vec2d& a, const Vec2d& b, const Vec2d& p) { return (a - p).dot(b - p) < 0; }
  /// orient2d(P[u], P[w], p), evaluated the same way for (u, w) and (w, u)
  /// so that the two triangles of an edge agree on which side p lies.
  double side(int u, int w, const Vec2d& p) const {
    return u < w ? orient2d<double>(P[u], P[w], p) : -orient2d<double>(P[w], P[u], p);
  }
  double edge_side(int t, int i, const Vec2d& p) const {
    return side(tri(t).v[(i + 1) % 3], tri(t).v[(i + 2) % 3], p);
  }
  const Vec2d& pt(int t, int k) const { return P[T[t].v[k]]; }
  Tri& tri(int t) { return T[t]; }
  const Tri& tri(int t) const { return T[t]; }

  /// Inserts a vertex anywhere in the triangulation (respecting segments).
  /// @return its index (an existing one if p coincides with it), -1 on failure
  int insert_free(const Vec2d& p) {
    if (!p.allFinite()) return -1;
    const Loc loc = locate(p, hint_);
    if (loc.where == kVertex) return tri(loc.tri).v[loc.idx];
    if (loc.where != kInside && loc.where != kEdge) return -1;
    if (loc.where == kEdge && tri(loc.tri).c[loc.idx]) return split(loc.tri, loc.idx, p);
    int seeds[2] = {loc.tri, -1};
    if (loc.where == kEdge) seeds[1] = tri(loc.tri).n[loc.idx];
    if (!cavity(p, seeds, -1, -1)) return -1;
    return commit(p, -1, -1);
  }

  /// Splits the segment on edge i of triangle t at p (a point on it).
  int split(int t, int i, const Vec2d& p) {
    const Tri& tr = tri(t);
    const int a = tr.v[(i + 1) % 3], b = tr.v[(i + 2) % 3];
    int seeds[2] = {t, tr.n[i]};
    if (!cavity(p, seeds, a, b)) return -1;
    return commit(p, a, b);
  }

  /// Triangle and edge index of the edge {a, b}.
  bool find_edge(int a, int b, int& t_out, int& i_out) const {
    const int start = vtri[a];
    if (start < 0 || !tri(start).alive) return false;
    auto test = [&](int t) {
      const Tri& tr = tri(t);
      for (int i = 0; i < 3; ++i) {
        const int u = tr.v[(i + 1) % 3], w = tr.v[(i + 2) % 3];
        if ((u == a && w == b) || (u == b && w == a)) {
          t_out = t;
          i_out = i;
          return true;
        }
      }
      return false;
    };
    auto index_of = [&](int t) {
      const Tri& tr = tri(t);
      return tr.v[0] == a ? 0 : tr.v[1] == a ? 1 : 2;
    };
    if (test(start)) return true;
    int t = start;
    for (int guard = 0; guard < 100000; ++guard) {  // rotate across edge a -> v[k+1]
      t = tri(t).n[(index_of(t) + 2) % 3];
      if (t < 0) break;
      if (t == start) return false;
      if (test(t)) return true;
    }
    t = start;
    for (int guard = 0; guard < 100000; ++guard) {  // the other way, across v[k+2] -> a
      t = tri(t).n[(index_of(t) + 1) % 3];
      if (t < 0 || t == start) return false;
      if (test(t)) return true;
    }
    return false;
  }

  /// Moves vertex v to p if every triangle around it stays counter-clockwise.
  bool move_vertex(int v, const Vec2d& p) {
    std::vector<int> around;
    const int start = vtri[v];
    if (start < 0) return false;
    auto index_of = [&](int t) {
      const Tri& tr = tri(t);
      return tr.v[0] == v ? 0 : tr.v[1] == v ? 1 : 2;
    };
    around.push_back(start);
    for (int dir = 2; dir >= 1; --dir)
      for (int t = start, guard = 0; guard < 100000; ++guard) {
        t = tri(t).n[(index_of(t) + dir) % 3];
        if (t < 0 || t == start) break;
        around.push_back(t);
      }
    for (int t : around) {
      const int k = index_of(t);
      const Vec2d& a = pt(t, (k + 1) % 3);
      const Vec2d& b = pt(t, (k + 2) % 3);
      if (!(orient2d<double>(p, a, b) > 0)) return false;
    }
    P[v] = p;
    return true;
  }

  void set_constrained(int t, int i) {
    tri(t).c[i] = 1;
    const int nb = tri(t).n[i];
    if (nb < 0) return;
    const int a = tri(t).v[(i + 1) % 3];
    for (int j = 0; j < 3; ++j)
      if (tri(nb).v[(j + 2) % 3] == a) tri(nb).c[j] = 1;
  }

  /// Keeps the triangles inside an odd number of segment loops, deletes the rest.
  void carve() {
    std::vector<int> label(T.size(), -1);
    std::deque<int> queue;
    const int start = vtri[0];
    label[start] = 0;
    queue.push_back(start);
    while (!queue.empty()) {
      const int t = queue.front();
      queue.pop_front();
      for (int i = 0; i < 3; ++i) {
        const int nb = tri(t).n[i];
        if (nb < 0 || label[nb] >= 0) continue;
        label[nb] = label[t] ^ (tri(t).c[i] ? 1 : 0);
        queue.push_back(nb);
      }
    }
    for (int t = 0; t < static_cast<int>(T.size()); ++t)
      if (tri(t).alive && label[t] != 1) kill(t);
    std::fill(vtri.begin(), vtri.end(), -1);
    for (int t = 0; t < static_cast<int>(T.size()); ++t) {
      if (!tri(t).alive) continue;
      for (int i = 0; i < 3; ++i) {
        int& nb = tri(t).n[i];
        if (nb >= 0 && !tri(nb).alive) nb = -1;
        vtri[tri(t).v[i]] = t;
      }
      hint_ = t;
    }
  }

  /// Ruppert refinement of the carved triangulation.
  RefineReport refine(double max_edge, double min_angle_deg, int cap) {
    RefineReport report;
    h2_ = max_edge > 0 ? max_edge * max_edge : std::numeric_limits<double>::infinity();
    sin_min_ = std::sin(std::clamp(min_angle_deg + 1e-6, 0.0, 60.0) * 3.14159265358979323846 / 180);
    refining_ = true;
    for (int t = 0; t < static_cast<int>(T.size()); ++t) {
      if (!tri(t).alive) continue;
      for (int i = 0; i < 3; ++i) {
        const int nb = tri(t).n[i];
        if (tri(t).c[i] && (nb < 0 || t < nb)) check_segment(t, i);
      }
      if (bad(t)) queue_triangle(t, 0);
    }
    long ops = 0;
    while (!segq_.empty() || !badq_.empty()) {
      if (report.inserted >= cap || ++ops > 4L * cap) {
        report.converged = false;
        break;
      }
      if (!segq_.empty()) {
        const auto s = segq_.front();
        segq_.pop_front();
        int t, i;
        if (!find_edge(s[0], s[1], t, i) || !tri(t).c[i]) continue;
        const int v = split(t, i, split_point(s[0], s[1]));
        if (v >= 0)
          ++report.inserted;
        else
          report.converged = false;
        continue;
      }
      const auto b = badq_.front();
      badq_.pop_front();
      const int t = b[0];
      if (!tri(t).alive || tri(t).v[0] != b[1] || tri(t).v[1] != b[2] || tri(t).v[2] != b[3] || !bad(t)) continue;
      const int r = insert_circumcentre(t);
      if (r == 0) {
        ++report.inserted;
      } else if (r == 1 && b[4] < 16) {
        queue_triangle(t, b[4] + 1);
      } else {
        report.converged = false;  // numerically stuck: leave this triangle
      }
    }
    refining_ = false;
    return report;
  }

  /// Area of the alive triangles.
  double area() const {
    double a = 0;
    for (int t = 0; t < static_cast<int>(T.size()); ++t)
      if (tri(t).alive) a += 0.5 * orient2d<double>(pt(t, 0), pt(t, 1), pt(t, 2));
    return a;
  }

 private:
  struct BEdge {
    int a, b, nb, owner;
    char c;
  };

  int alloc() {
    int t;
    if (!free_.empty()) {
      t = free_.back();
      free_.pop_back();
      T[t] = Tri();
    } else {
      t = static_cast<int>(T.size());
      T.emplace_back();
    }
    tri(t).alive = true;
    return t;
  }
  void kill(int t) {
    tri(t).alive = false;
    free_.push_back(t);
  }

  Loc classify(const Vec2d& p, int t) const {
    Loc loc{kInside, t, -1};
    const double tol = 1e-9 * scale_;
    for (int k = 0; k < 3; ++k)
      if ((pt(t, k) - p).cwiseAbs().maxCoeff() <= tol) return {kVertex, t, k};
    double best = std::numeric_limits<double>::infinity();
    for (int i = 0; i < 3; ++i) {
      const Vec2d& a = pt(t, (i + 1) % 3);
      const Vec2d& b = pt(t, (i + 2) % 3);
      const double rel = edge_side(t, i, p) / (b - a).squaredNorm();
      if (rel < 1e-12 && rel < best) {
        best = rel;
        loc = {kEdge, t, i};
      }
    }
    return loc;
  }

  /// Visibility walk from triangle `start` (through segments too).
  Loc locate(const Vec2d& p, int start) const {
    int t = (start >= 0 && start < static_cast<int>(T.size()) && tri(start).alive) ? start : -1;
    for (int s = 0; t < 0 && s < static_cast<int>(T.size()); ++s)
      if (tri(s).alive) t = s;
    if (t < 0) return {};
    for (int step = 0; step < 1000000; ++step) {
      int cross = -1;
      for (int j = 0; j < 3 && cross < 0; ++j) {
        const int i = (step + j) % 3;
        if (edge_side(t, i, p) < 0) cross = i;
      }
      if (cross < 0) return classify(p, t);
      const int nb = tri(t).n[cross];
      if (nb < 0) return {kOutside, t, cross};
      t = nb;
    }
    for (int s = 0; s < static_cast<int>(T.size()); ++s) {  // a cycle: scan
      if (!tri(s).alive) continue;
      bool in = true;
      for (int i = 0; i < 3 && in; ++i) in = edge_side(s, i, p) >= 0;
      if (in) return classify(p, s);
    }
    return {};
  }

  /// Straight walk from triangle t0's centroid to p, stopping at segments.
  Loc walk(int t0, const Vec2d& p) const {
    const Vec2d s = (pt(t0, 0) + pt(t0, 1) + pt(t0, 2)) / 3;
    int t = t0;
    for (int step = 0; step < 100000; ++step) {
      double o[3];
      for (int i = 0; i < 3; ++i) o[i] = edge_side(t, i, p);
      if (o[0] >= 0 && o[1] >= 0 && o[2] >= 0) return classify(p, t);
      int exit = -1;
      for (int i = 0; i < 3 && exit < 0; ++i) {
        if (o[i] >= 0) continue;
        const double oa = orient2d<double>(s, p, pt(t, (i + 1) % 3)), ob = orient2d<double>(s, p, pt(t, (i + 2) % 3));
        if ((oa <= 0 && ob >= 0) || (oa >= 0 && ob <= 0)) exit = i;
      }
      for (int i = 0; i < 3 && exit < 0; ++i)
        if (o[i] < 0) exit = i;
      if (tri(t).c[exit]) return {kBlocked, t, exit};
      const int nb = tri(t).n[exit];
      if (nb < 0) return {kOutside, t, exit};
      t = nb;
    }
    return {};
  }

  bool in_cavity(int t) const { return tstamp_[t] == sid_; }

  /// Bowyer–Watson cavity of p grown from the seeds without crossing
  /// segments, shrunk until star-shaped from p. (sa, sb): the segment p splits.
  bool cavity(const Vec2d& p, const int seeds[2], int sa, int sb) {
    if (tstamp_.size() < T.size()) tstamp_.resize(T.size(), 0);
    if (vstamp_.size() < P.size() + 1) {
      vstamp_.resize(P.size() + 1, 0);
      vslot_.resize(P.size() + 1, 0);
    }
    ++sid_;
    cav_.clear();
    for (int k = 0; k < 2; ++k)
      if (seeds[k] >= 0 && !in_cavity(seeds[k])) {
        tstamp_[seeds[k]] = sid_;
        cav_.push_back(seeds[k]);
      }
    const int nseeds = static_cast<int>(cav_.size());
    for (std::size_t k = 0; k < cav_.size(); ++k) {
      const int t = cav_[k];
      for (int i = 0; i < 3; ++i) {
        const int nb = tri(t).n[i];
        if (tri(t).c[i] || nb < 0 || in_cavity(nb)) continue;
        if (incircle(pt(nb, 0), pt(nb, 1), pt(nb, 2), p) > 0) {
          tstamp_[nb] = sid_;
          cav_.push_back(nb);
        }
      }
    }
    auto is_split = [&](int a, int b) { return sa >= 0 && ((a == sa && b == sb) || (a == sb && b == sa)); };
    for (int round = 0;; ++round) {
      if (round > 64) return false;
      bnd_.clear();
      int reject = -1;
      for (std::size_t k = 0; k < cav_.size() && reject < 0; ++k) {
        const int t = cav_[k];
        for (int i = 0; i < 3; ++i) {
          const int nb = tri(t).n[i];
          if (nb >= 0 && in_cavity(nb)) continue;
          const int a = tri(t).v[(i + 1) % 3], b = tri(t).v[(i + 2) % 3];
          if (is_split(a, b)) continue;
          const Vec2d& pa = P[a];
          const Vec2d& pb = P[b];
          if (!(side(a, b, p) > 1e-12 * (pb - pa).squaredNorm())) {
            reject = static_cast<int>(k);
            break;
          }
          bnd_.push_back({a, b, nb, t, tri(t).c[i]});
        }
      }
      if (reject < 0) break;
      if (reject < nseeds) return false;
      // Drop it and whatever is no longer connected to the seeds.
      tstamp_[cav_[reject]] = 0;
      const int old = sid_++;
      std::vector<int> kept(cav_.begin(), cav_.begin() + nseeds);
      for (int s : kept) tstamp_[s] = sid_;
      for (std::size_t k = 0; k < kept.size(); ++k) {
        const int t = kept[k];
        for (int i = 0; i < 3; ++i) {
          const int nb = tri(t).n[i];
          if (nb < 0 || tstamp_[nb] != old) continue;
          if (tri(t).c[i] &&
              !is_split(tri(t).v[(i + 1) % 3], tri(t).v[(i + 2) % 3]))
            continue;
          tstamp_[nb] = sid_;
          kept.push_back(nb);
        }
      }
      cav_ = std::move(kept);
    }
    if (bnd_.empty()) return false;
    // The boundary must be one cycle around p (or, splitting a segment with one
    // side, a chain from the far end of the segment back to its near end).
    for (std::size_t k = 0; k < bnd_.size(); ++k) {
      const int a = bnd_[k].a;
      if (vstamp_[a] == sid_) return false;
      vstamp_[a] = sid_;
      vslot_[a] = static_cast<int>(k);
    }
    int first = 0, last_end = -1;
    const bool chain = sa >= 0 && nseeds == 1;
    if (chain) {
      const Tri& s = tri(cav_[0]);
      int x = -1, y = -1;
      for (int i = 0; i < 3; ++i)
        if (is_split(s.v[(i + 1) % 3], s.v[(i + 2) % 3])) {
          x = s.v[(i + 1) % 3];
          y = s.v[(i + 2) % 3];
        }
      if (x < 0 || vstamp_[y] != sid_) return false;
      first = vslot_[y];
      last_end = x;
    }
    int k = first;
    for (std::size_t count = 1;; ++count) {
      const int b = bnd_[k].b;
      if (chain && b == last_end) {
        if (count != bnd_.size()) return false;
        break;
      }
      if (vstamp_[b] != sid_) return false;
      k = vslot_[b];
      if (!chain && k == first) {
        if (count != bnd_.size()) return false;
        break;
      }
      if (count > bnd_.size()) return false;
    }
    // No vertex may be swallowed by the cavity.
    for (int t : cav_)
      for (int v : tri(t).v)
        if (vstamp_[v] != sid_ && v != last_end) return false;
    return true;
  }

  /// Replaces the cavity by the fan from p. (sa, sb): the segment p splits.
  int commit(const Vec2d& p, int sa, int sb) {
    const int pv = static_cast<int>(P.size());
    P.push_back(p);
    input.push_back(0);
    vtri.push_back(-1);
    for (int t : cav_) kill(t);
    newt_.assign(bnd_.size(), -1);
    for (std::size_t k = 0; k < bnd_.size(); ++k) {
      const BEdge e = bnd_[k];
      const int nt = alloc();
      Tri& tr = tri(nt);
      tr.v = {{pv, e.a, e.b}};
      tr.n = {{e.nb, -1, -1}};
      tr.c = {{e.c, 0, 0}};
      if (sa >= 0) {
        if (e.b == sa || e.b == sb) tr.c[1] = 1;
        if (e.a == sa || e.a == sb) tr.c[2] = 1;
      }
      if (e.nb >= 0)
        for (int j = 0; j < 3; ++j)
          if (tri(e.nb).v[(j + 1) % 3] == e.b && tri(e.nb).v[(j + 2) % 3] == e.a)
            tri(e.nb).n[j] = nt;
      newt_[k] = nt;
      vtri[e.a] = nt;
      vtri[e.b] = nt;
    }
    for (std::size_t k = 0; k < bnd_.size(); ++k) {
      const int b = bnd_[k].b;
      if (vstamp_[b] != sid_) continue;
      const int nx = newt_[vslot_[b]];
      tri(newt_[k]).n[1] = nx;
      tri(nx).n[2] = newt_[k];
    }
    vtri[pv] = newt_[0];
    hint_ = newt_[0];
    if (refining_)
      for (int nt : newt_) {
        if (bad(nt)) queue_triangle(nt, 0);
        for (int i = 0; i < 3; ++i)
          if (tri(nt).c[i]) check_segment(nt, i);
      }
    return pv;
  }

  bool bad(int t) const {
    const Vec2d& a = pt(t, 0);
    const Vec2d& b = pt(t, 1);
    const Vec2d& c = pt(t, 2);
    double l[3] = {(b - c).squaredNorm(), (c - a).squaredNorm(), (a - b).squaredNorm()};
    std::sort(l, l + 3);
    if (l[2] > h2_) return true;
    // The smallest angle lies between the two longest edges.
    return orient2d<double>(a, b, c) < sin_min_ * std::sqrt(l[1] * l[2]);
  }

  void queue_triangle(int t, int tries) {
    badq_.push_back({t, tri(t).v[0], tri(t).v[1], tri(t).v[2], tries});
  }

  /// Queues the segment on edge i of t if an adjacent apex encroaches it or it is too long.
  void check_segment(int t, int i) {
    const int a = tri(t).v[(i + 1) % 3], b = tri(t).v[(i + 2) % 3];
    const Vec2d& pa = P[a];
    const Vec2d& pb = P[b];
    bool split_it = (pb - pa).squaredNorm() > h2_ || encroaches(pa, pb, pt(t, i));
    const int nb = tri(t).n[i];
    if (!split_it && nb >= 0)
      for (int k = 0; k < 3; ++k) {
        const int v = tri(nb).v[k];
        if (v != a && v != b) split_it = encroaches(pa, pb, P[v]);
      }
    if (split_it) segq_.push_back({a, b});
  }

  /// Midpoint, or the power-of-two shell around an input endpoint (Ruppert's
  /// fix for small input angles).
  Vec2d split_point(int a, int b) const {
    const bool ia = input[a] != 0, ib = input[b] != 0;
    const Vec2d& pa = P[a];
    const Vec2d& pb = P[b];
    if (ia == ib) return 0.5 * (pa + pb);
    const Vec2d& o = ia ? pa : pb;
    const Vec2d& e = ia ? pb : pa;
    const double len = (e - o).norm();
    double s = 1;
    while (len > 3 * s) s *= 2;
    while (len < 1.5 * s) s *= 0.5;
    return o + (e - o) * (s / len);
  }

  /// 0: inserted; 1: deferred (encroached segments queued); 2: failed.
  int insert_circumcentre(int t) {
    const Vec2d& a = pt(t, 0);
    const Vec2d ba = pt(t, 1) - a, ca = pt(t, 2) - a;
    const double d = 2 * (ba.x() * ca.y() - ba.y() * ca.x());
    const double b2 = ba.squaredNorm(), c2 = ca.squaredNorm();
    const Vec2d c = a + Vec2d((ca.y() * b2 - ba.y() * c2) / d, (ba.x() * c2 - ca.x() * b2) / d);
    if (!(d > 0) || !c.allFinite()) return 2;
    const Loc loc = walk(t, c);
    if (loc.where == kBlocked) {
      segq_.push_back({tri(loc.tri).v[(loc.idx + 1) % 3],
                       tri(loc.tri).v[(loc.idx + 2) % 3]});
      return 1;
    }
    if (loc.where != kInside && loc.where != kEdge) return 2;
    int seeds[2] = {loc.tri, -1};
    if (loc.where == kEdge) {
      const Tri& tr = tri(loc.tri);
      if (tr.c[loc.idx]) {
        segq_.push_back({tr.v[(loc.idx + 1) % 3], tr.v[(loc.idx + 2) % 3]});
        return 1;
      }
      seeds[1] = tr.n[loc.idx];
    }
    if (!cavity(c, seeds, -1, -1)) return 2;
    bool encroached = false;
    for (const BEdge& e : bnd_)
      if (e.c && encroaches(P[e.a], P[e.b], c)) {
        segq_.push_back({e.a, e.b});
        encroached = true;
      }
    if (encroached) return 1;
    commit(c, -1, -1);
    return 0;
  }

  std::vector<int> free_;
  int hint_ = 0;
  double scale_ = 1;
  double h2_ = std::numeric_limits<double>::infinity();
  double sin_min_ = 0;
  bool refining_ = false;
  std::deque<std::array<int, 2>> segq_;
  std::deque<std::array<int, 5>> badq_;  // triangle, its vertices, deferrals
  std::vector<int> cav_, newt_, tstamp_, vstamp_, vslot_;
  std::vector<BEdge> bnd_;
  int sid_ = 0;
};

}  // namespace detail

/// Conforming Delaunay refinement (Ruppert) of a planar straight-line graph of
/// closed loops: the domain is where a point is enclosed by an odd number of
/// loops (holes and islands by parity). Every face has orient2d > 0, every angle
/// is at least min_angle and every edge at most max_edge (unless the cap stops
/// refinement: see the report).
/// @param V  #V by 2 loop vertices
/// @param E  #E by 2 segments, indices into V; they may meet only at shared
///           endpoints (see loops_are_simple)
/// @param points  free points that must become vertices (may lie on segments)
/// @param options  edge length, angle, cap
/// @param mesh  out: the triangulated domain; its vertices are those used by faces
/// @param point_vertex  out: mesh vertex of each point, -1 for one off the domain
/// @return whether refinement converged, and how many vertices it added.
///         Throws lpuppet::Error if a segment cannot be recovered (crossing input).
inline RefineReport refine_delaunay(const Eigen::MatrixX2d& V, const Eigen::MatrixX2i& E,
                                    const std::vector<Vec2d>& points, const RefineOptions& options, Mesh& mesh,
                                    std::vector<int>& point_vertex) {
  mesh = Mesh();
  mesh.V.resize(0, 2);
  mesh.F.resize(0, 3);
  point_vertex.assign(points.size(), -1);
  if (V.rows() < 3 || E.rows() < 3) return {false, 0};
  const Vec2d lo = V.colwise().minCoeff().transpose(), hi = V.colwise().maxCoeff().transpose();
  if (!lo.allFinite() || !hi.allFinite()) throw Error("", "non-finite boundary vertex");
  detail::Refiner r;
  r.init(lo, hi);
  const double h = options.max_edge > 0 ? options.max_edge : std::numeric_limits<double>::infinity();
  // Input vertices, then segments pre-split to length <= max_edge, inserted along the loops.
  std::vector<int> vid(static_cast<std::size_t>(V.rows()), -1);
  auto input_vertex = [&](int i) {
    if (vid[i] < 0) {
      vid[i] = r.insert_free(V.row(i).transpose());
      if (vid[i] < 0) throw Error("", "could not insert a boundary vertex");
      r.input[vid[i]] = 1;
    }
    return vid[i];
  };
  std::vector<std::array<int, 2>> subsegments;
  for (int e = 0; e < E.rows(); ++e) {
    const int i = E(e, 0), j = E(e, 1);
    if (i < 0 || j < 0 || i >= V.rows() || j >= V.rows()) throw Error("", "segment index out of range");
    const int a = input_vertex(i);
    const Vec2d pa = V.row(i).transpose(), pb = V.row(j).transpose();
    const int pieces = std::isfinite(h) ? std::max(1, static_cast<int>(std::ceil((pb - pa).norm() / h - 1e-9))) : 1;
    int prev = a;
    for (int k = 1; k < pieces; ++k) {
      const int m = r.insert_free(pa + (pb - pa) * (static_cast<double>(k) / pieces));
      if (m < 0) throw Error("", "could not insert a boundary vertex");
      subsegments.push_back({prev, m});
      prev = m;
    }
    subsegments.push_back({prev, input_vertex(j)});
  }
  // Recover the segments by splitting them until each is an edge.
  const int recovery_cap = 64 * static_cast<int>(subsegments.size()) + 10000;
  for (int guard = 0; !subsegments.empty(); ++guard) {
    if (guard > recovery_cap) throw Error("", "could not recover the boundary segments");
    const auto s = subsegments.back();
    subsegments.pop_back();
    if (s[0] == s[1]) continue;
    int t, i;
    if (r.find_edge(s[0], s[1], t, i)) {
      r.set_constrained(t, i);
      continue;
    }
    const int m = r.insert_free(0.5 * (r.P[s[0]] + r.P[s[1]]));
    if (m < 0 || m == s[0] || m == s[1]) throw Error("", "could not recover the boundary segments");
    subsegments.push_back({s[0], m});
    subsegments.push_back({m, s[1]});
  }
  const double slack = 1e-6 * (1 + (hi - lo).maxCoeff());
  for (std::size_t k = 0; k < points.size(); ++k) {
    const Vec2d& p = points[k];
    if (!p.allFinite() || (p.array() < lo.array() - slack).any() || (p.array() > hi.array() + slack).any()) continue;
    const int v = r.insert_free(p);
    point_vertex[k] = v;
    // A point within rounding of an existing vertex shares it: make it exact
    // unless an earlier point claimed it.
    if (v >= 0 && r.P[v] != p &&
        std::find(point_vertex.begin(), point_vertex.begin() + static_cast<std::ptrdiff_t>(k), v) ==
            point_vertex.begin() + static_cast<std::ptrdiff_t>(k))
      r.move_vertex(v, p);
  }
  r.carve();
  for (int& v : point_vertex)
    if (v >= 0 && r.vtri[v] < 0) v = -1;
  int cap = options.max_vertices;
  if (cap <= 0) {
    const double est = std::isfinite(h) ? r.area() / (0.2 * h * h) : 0.0;
    cap = static_cast<int>(std::min(5e7, std::max(20000.0, 20.0 * static_cast<double>(r.P.size()) + 20 * est)));
  }
  const RefineReport report = r.refine(options.max_edge, options.min_angle, cap);
  // Output: the vertices used by faces, in insertion order.
  std::vector<int> remap(r.P.size(), -1);
  int nf = 0;
  for (const auto& t : r.T)
    if (t.alive) {
      ++nf;
      for (int v : t.v) remap[v] = 0;
    }
  int nv = 0;
  for (int& m : remap)
    if (m == 0) m = nv++;
  mesh.V.resize(nv, 2);
  mesh.F.resize(nf, 3);
  for (std::size_t v = 0; v < remap.size(); ++v)
    if (remap[v] >= 0) mesh.V.row(remap[v]) = r.P[v].transpose();
  int f = 0;
  for (const auto& t : r.T)
    if (t.alive) {
      for (int k = 0; k < 3; ++k) mesh.F(f, k) = remap[t.v[k]];
      ++f;
    }
  for (int& v : point_vertex)
    if (v >= 0) v = remap[v];
  return report;
}

/// Meshes a layer (docs/method.md §2): the region is its opaque pixels dilated by the
/// margin (at least 3 px, so every opaque pixel square is covered), closed by
/// a 2-px disc and clipped to the image; its boundary loops are simplified to
/// 0.6 px and refined to the minimum angle and edge length. Holes and several
/// components are meshed (a component needs no point).
/// @param alpha   W by H layer alpha (channel 0); opaque where >= 128
/// @param points  #P points that must become mesh vertices (the handles), reference pixels
/// @param options margin, edge length, angle
/// @param mesh    out: covers every opaque pixel centre (and its pixel square) plus the margin
/// @param point_vertex out: #P vertex index of each point (same order)
/// Throws lpuppet::Error for a layer with no opaque pixel, or a point off the region.
inline void triangulate_layer(const Mask& alpha, const std::vector<Vec2d>& points, const TriangulateOptions& options,
                              Mesh& mesh, std::vector<int>& point_vertex) {
  int x0 = alpha.width, y0 = alpha.height, x1 = -1, y1 = -1;
  for (int y = 0; y < alpha.height; ++y)
    for (int x = 0; x < alpha.width; ++x)
      if (alpha.channels > 0 && alpha(x, y, 0) >= 128) {
        x0 = std::min(x0, x);
        x1 = std::max(x1, x);
        y0 = std::min(y0, y);
        y1 = std::max(y1, y);
      }
  if (x1 < 0) throw Error("", "layer has no opaque pixel");
  const double diag = std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0);
  const double radius = std::max(options.margin * diag, 3.0);
  const double max_edge = options.max_edge > 0 ? options.max_edge : std::clamp(diag / 25, 4.0, 30.0);
  const Mask region = layer_region(alpha, radius);
  std::vector<std::vector<Vec2d>> loops;
  for (double tolerance : {0.6, 0.3, 0.0}) {  // 0: the marching-squares loops, simple by construction
    loops = region_boundary(region, tolerance);
    if (loops_are_simple(loops)) break;
  }
  int n = 0;
  for (const auto& l : loops) n += static_cast<int>(l.size());
  Eigen::MatrixX2d V(n, 2);
  Eigen::MatrixX2i E(n, 2);
  int k = 0;
  for (const auto& l : loops) {
    const int start = k, m = static_cast<int>(l.size());
    for (int i = 0; i < m; ++i, ++k) {
      V.row(k) = l[i].transpose();
      E.row(k) << k, start + (i + 1) % m;
    }
  }
  RefineOptions refine;
  refine.max_edge = max_edge;
  refine.min_angle = options.min_angle;
  refine_delaunay(V, E, points, refine, mesh, point_vertex);
  for (std::size_t i = 0; i < points.size(); ++i)
    if (point_vertex[i] < 0) {
      std::ostringstream s;
      s << "point (" << points[i].x() << ", " << points[i].y() << ") is off the layer's region";
      throw Error("", s.str());
    }
}

}  // namespace lpuppet
