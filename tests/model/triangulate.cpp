// Tests of the self-written layer mesher (docs/method.md §2 "Meshing").
#include <doctest/doctest.h>

#include <lpuppet/model/triangulate.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <numeric>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

using namespace lpuppet;

namespace {

constexpr double kPi = 3.14159265358979323846;

void paint_disc(Mask& m, double cx, double cy, double r, std::uint8_t value = 255) {
  for (int y = 0; y < m.height; ++y)
    for (int x = 0; x < m.width; ++x)
      if ((x - cx) * (x - cx) + (y - cy) * (y - cy) <= r * r) m(x, y) = value;
}

void paint_rect(Mask& m, int x0, int y0, int x1, int y1) {  // inclusive
  for (int y = std::max(0, y0); y <= std::min(m.height - 1, y1); ++y)
    for (int x = std::max(0, x0); x <= std::min(m.width - 1, x1); ++x) m(x, y) = 255;
}

void paint_stroke(Mask& m, const Vec2d& a, const Vec2d& b, double half_width) {
  const Vec2d e = b - a;
  for (int y = 0; y < m.height; ++y)
    for (int x = 0; x < m.width; ++x) {
      const Vec2d p(x, y);
      const double t = std::clamp((p - a).dot(e) / e.squaredNorm(), 0.0, 1.0);
      if ((a + t * e - p).norm() <= half_width) m(x, y) = 255;
    }
}

/// The margin radius and edge bound documented for triangulate_layer.
struct Expected {
  double radius = 0, max_edge = 0;
};
Expected expected(const Mask& alpha, const TriangulateOptions& o) {
  int x0 = alpha.width, y0 = alpha.height, x1 = -1, y1 = -1;
  for (int y = 0; y < alpha.height; ++y)
    for (int x = 0; x < alpha.width; ++x)
      if (opaque(alpha, x, y)) {
        x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
      }
  const double diag = std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0);
  Expected e;
  e.radius = std::max(o.margin * diag, 3.0);
  e.max_edge = o.max_edge > 0 ? o.max_edge : std::clamp(diag / 25, 4.0, 30.0);
  return e;
}

/// Distance from p to the nearest opaque pixel centre (brute force over the
/// opaque pixels on the border of the opaque set).
struct OpaqueDistance {
  const Mask& alpha;
  std::vector<Vec2d> border;
  explicit OpaqueDistance(const Mask& a) : alpha(a) {
    for (int y = 0; y < a.height; ++y)
      for (int x = 0; x < a.width; ++x) {
        if (!opaque(a, x, y)) continue;
        const bool edge = x == 0 || y == 0 || x == a.width - 1 || y == a.height - 1 || !opaque(a, x - 1, y) ||
                          !opaque(a, x + 1, y) || !opaque(a, x, y - 1) || !opaque(a, x, y + 1);
        if (edge) border.emplace_back(x, y);
      }
  }
  double operator()(const Vec2d& p) const {
    const int x = static_cast<int>(std::lround(p.x())), y = static_cast<int>(std::lround(p.y()));
    if (alpha.contains(x, y) && opaque(alpha, x, y)) return 0;
    double best = 1e300;
    for (const Vec2d& q : border) best = std::min(best, (q - p).squaredNorm());
    return std::sqrt(best);
  }
};

std::string histogram(const MeshQuality& q) {
  std::ostringstream s;
  for (std::size_t b = 0; b < q.angle_histogram.size(); ++b)
    if (q.angle_histogram[b]) s << " [" << 5 * b << "," << 5 * b + 5 << "):" << q.angle_histogram[b];
  return s.str();
}

double face_area(const Mesh& m, int f) {
  return 0.5 * orient2d<double>(m.vertex(m.F(f, 0)), m.vertex(m.F(f, 1)), m.vertex(m.F(f, 2)));
}

constexpr int kAnyEuler = -1000;

/// Checks every property the mesher promises; returns the mesh.
/// euler: components - holes, the Euler characteristic V - E + F (kAnyEuler: unchecked).
Mesh check_layer(const std::string& name, const Mask& alpha, const std::vector<Vec2d>& handles,
                 const TriangulateOptions& options, int euler) {
  INFO(name);
  Mesh mesh;
  std::vector<int> pv;
  const auto t0 = std::chrono::steady_clock::now();
  triangulate_layer(alpha, handles, options, mesh, pv);
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const Expected ex = expected(alpha, options);
  const int nv = mesh.vertex_count(), nf = mesh.face_count();
  REQUIRE(nf > 0);
  REQUIRE(pv.size() == handles.size());

  // Handles are vertices, exactly.
  for (std::size_t i = 0; i < handles.size(); ++i) {
    REQUIRE(pv[i] >= 0);
    REQUIRE(pv[i] < nv);
    CHECK(mesh.V(pv[i], 0) == handles[i].x());
    CHECK(mesh.V(pv[i], 1) == handles[i].y());
  }

  // Faces: valid indices, counter-clockwise, not degenerate.
  int bad_faces = 0;
  for (int f = 0; f < nf; ++f) {
    for (int k = 0; k < 3; ++k) REQUIRE((mesh.F(f, k) >= 0 && mesh.F(f, k) < nv));
    if (!(face_area(mesh, f) > 1e-6)) ++bad_faces;
  }
  CHECK(bad_faces == 0);

  // No duplicate vertices; every vertex used.
  std::vector<int> order(static_cast<std::size_t>(nv));
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    return mesh.V(a, 0) < mesh.V(b, 0) || (mesh.V(a, 0) == mesh.V(b, 0) && mesh.V(a, 1) < mesh.V(b, 1));
  });
  int duplicates = 0;
  for (std::size_t i = 1; i < order.size(); ++i)
    if ((mesh.vertex(order[i]) - mesh.vertex(order[i - 1])).norm() < 1e-9) ++duplicates;
  CHECK(duplicates == 0);
  std::vector<int> used(static_cast<std::size_t>(nv), 0);
  for (int f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) ++used[static_cast<std::size_t>(mesh.F(f, k))];
  CHECK(std::count(used.begin(), used.end(), 0) == 0);

  // Manifold with boundary: each directed edge once; the link of every vertex one path or cycle.
  std::map<std::pair<int, int>, int> directed;
  std::vector<std::map<int, int>> link(static_cast<std::size_t>(nv));
  for (int f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) {
      const int a = mesh.F(f, k), b = mesh.F(f, (k + 1) % 3), c = mesh.F(f, (k + 2) % 3);
      ++directed[{a, b}];
      link[static_cast<std::size_t>(a)][b] = c;
    }
  int repeated = 0;
  for (const auto& [e, count] : directed)
    if (count != 1) ++repeated;
  CHECK(repeated == 0);
  int undirected = 0;
  for (const auto& [e, count] : directed)
    if (e.first < e.second || directed.count({e.second, e.first}) == 0) ++undirected;
  int non_manifold = 0;
  for (int v = 0; v < nv; ++v) {
    const auto& l = link[static_cast<std::size_t>(v)];
    std::map<int, int> indegree;
    for (const auto& [a, b] : l) ++indegree[b];
    int start = l.begin()->first, starts = 0;
    for (const auto& [a, b] : l)
      if (!indegree.count(a)) start = a, ++starts;
    std::size_t steps = 0;
    for (int cur = start; l.count(cur) && steps <= l.size();) {
      cur = l.at(cur);
      ++steps;
      if (cur == start) break;
    }
    if (starts > 1 || steps != l.size()) ++non_manifold;
  }
  CHECK(non_manifold == 0);
  if (euler != kAnyEuler) CHECK(nv - undirected + nf == euler);

  // Every opaque pixel centre, and its pixel square, is inside some face.
  const MeshLocator locator(mesh);
  int uncovered = 0;
  const double s = 0.49;
  const Vec2d offsets[5] = {Vec2d(0, 0), Vec2d(-s, -s), Vec2d(s, -s), Vec2d(s, s), Vec2d(-s, s)};
  for (int y = 0; y < alpha.height; ++y)
    for (int x = 0; x < alpha.width; ++x)
      if (opaque(alpha, x, y))
        for (const Vec2d& o : offsets)
          if (!locator.locate(Vec2d(x, y) + o).inside) ++uncovered;
  CHECK(uncovered == 0);

  // Every face centroid lies within the dilated region (1.5 px tolerance), inside the image.
  const OpaqueDistance distance(alpha);
  int outside = 0;
  for (int f = 0; f < nf; ++f) {
    const Vec2d g = (mesh.vertex(mesh.F(f, 0)) + mesh.vertex(mesh.F(f, 1)) + mesh.vertex(mesh.F(f, 2))) / 3;
    const bool in_image = g.x() >= -0.5 && g.y() >= -0.5 && g.x() <= alpha.width - 0.5 && g.y() <= alpha.height - 0.5;
    if (!in_image || distance(g) > ex.radius + 1.5) ++outside;
  }
  CHECK(outside == 0);

  // Total area close to the area of the dilated region clipped to the image.
  cv::Mat src(alpha.height, alpha.width, CV_8U, cv::Scalar(255)), dist;
  for (int y = 0; y < alpha.height; ++y)
    for (int x = 0; x < alpha.width; ++x)
      if (opaque(alpha, x, y)) src.at<std::uint8_t>(y, x) = 0;
  cv::distanceTransform(src, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE, CV_32F);
  // distanceTransform inside the image only sees opaque pixels in the image, which is all of them.
  const double region_area = cv::countNonZero(dist <= static_cast<float>(ex.radius + 1e-3));
  double area = 0;
  for (int f = 0; f < nf; ++f) area += face_area(mesh, f);
  // The boundary is traced at pixel-border accuracy and simplified by 0.6 px.
  double perimeter = 0;
  for (const auto& [e, count] : directed)
    if (directed.count({e.second, e.first}) == 0) perimeter += (mesh.vertex(e.first) - mesh.vertex(e.second)).norm();
  CHECK(std::abs(area - region_area) <= 0.4 * perimeter);
  if (region_area > 1000) CHECK(std::abs(area - region_area) <= 0.03 * region_area);

  // Quality.
  const MeshQuality q = mesh_quality(mesh);
  MESSAGE(name << ": " << nv << " vertices, " << nf << " faces, " << ms << " ms; min angle " << q.min_angle
                << ", max edge " << q.max_edge << " (bound " << ex.max_edge << "); area " << area << " vs "
                << region_area << "; smallest angle per face:" << histogram(q));
  CHECK(q.min_angle >= options.min_angle - 1e-9);
  CHECK(q.max_edge <= ex.max_edge * (1 + 1e-9));

  // Deterministic.
  Mesh again;
  std::vector<int> pv_again;
  triangulate_layer(alpha, handles, options, again, pv_again);
  CHECK(again.V.rows() == mesh.V.rows());
  CHECK(again.F.rows() == mesh.F.rows());
  if (again.V.rows() == mesh.V.rows() && again.F.rows() == mesh.F.rows()) {
    CHECK(again.V == mesh.V);
    CHECK(again.F == mesh.F);
  }
  CHECK(pv_again == pv);
  return mesh;
}

}  // namespace

TEST_CASE("triangulate: mesh_quality of known triangles") {
  Mesh m;
  m.V.resize(4, 2);
  m.V << 0, 0, 2, 0, 1, std::sqrt(3.0), 1, -0.2;
  m.F.resize(2, 3);
  m.F << 0, 1, 2, 0, 3, 1;
  const MeshQuality q = mesh_quality(m);
  CHECK(q.max_angle == doctest::Approx(180 - 2 * std::atan(0.2) * 180 / kPi));
  CHECK(q.min_angle == doctest::Approx(std::atan(0.2) * 180 / kPi));
  CHECK(q.max_edge == doctest::Approx(2));
  REQUIRE(q.angle_histogram.size() == 12);
  CHECK(q.angle_histogram[11] == 1);  // equilateral: 60°
  CHECK(q.angle_histogram[2] == 1);   // 11.3°
}

TEST_CASE("triangulate: region boundary of a rectangle and of a frame") {
  Mask m(20, 20, 1, 0);
  paint_rect(m, 2, 3, 5, 7);  // 4 x 5 pixels
  auto loops = region_boundary(m, 0.0);
  REQUIRE(loops.size() == 1);
  auto signed_area = [](const std::vector<Vec2d>& l) {
    double a = 0;
    for (std::size_t i = 0; i < l.size(); ++i) {
      const Vec2d& p = l[i];
      const Vec2d& q = l[(i + 1) % l.size()];
      a += 0.5 * (p.x() * q.y() - p.y() * q.x());
    }
    return a;
  };
  // Straight sides on the pixel borders, the four corners cut by 1/8 px².
  CHECK(signed_area(loops[0]) == doctest::Approx(20 - 0.5));
  CHECK(loops[0].size() == 8);
  CHECK(loops_are_simple(loops));
  for (const Vec2d& p : loops[0]) {
    CHECK(p.x() >= 1.5);
    CHECK(p.x() <= 5.5);
    CHECK(p.y() >= 2.5);
    CHECK(p.y() <= 7.5);
  }
  // A frame: an outer loop counter-clockwise, a hole clockwise.
  Mask frame(30, 30, 1, 0);
  paint_rect(frame, 5, 5, 24, 24);
  for (int y = 10; y <= 19; ++y)
    for (int x = 10; x <= 19; ++x) frame(x, y) = 0;
  loops = region_boundary(frame, 0.6);
  REQUIRE(loops.size() == 2);
  CHECK(loops_are_simple(loops));
  const double a0 = signed_area(loops[0]), a1 = signed_area(loops[1]);
  // Simplified by 0.6 px: the area moves by less than 0.6 px times the perimeter.
  CHECK(std::abs(std::max(a0, a1) - (400 - 0.5)) < 0.6 * 80);
  CHECK(std::abs(std::min(a0, a1) + (100 - 0.5)) < 0.6 * 40);
  loops = region_boundary(frame, 0.0);
  REQUIRE(loops.size() == 2);
  CHECK(std::max(signed_area(loops[0]), signed_area(loops[1])) == doctest::Approx(400 - 0.5));
  CHECK(std::min(signed_area(loops[0]), signed_area(loops[1])) == doctest::Approx(-(100 - 0.5)));
  CHECK(loops[0].size() + loops[1].size() == 16);
  // At the image border the loop follows the pixel border exactly, corners included.
  Mask full(7, 5, 1, 255);
  loops = region_boundary(full, 0.6);
  REQUIRE(loops.size() == 1);
  CHECK(loops[0].size() == 4);
  CHECK(signed_area(loops[0]) == doctest::Approx(35));
  // Crossing loops are rejected.
  CHECK_FALSE(loops_are_simple({{Vec2d(0, 0), Vec2d(4, 0), Vec2d(0, 4), Vec2d(4, 4)}}));
  CHECK_FALSE(loops_are_simple({{Vec2d(0, 0), Vec2d(4, 0), Vec2d(0, 4)}, {Vec2d(1, 1), Vec2d(5, 1), Vec2d(1, 5)}}));
}

TEST_CASE("triangulate: refine_delaunay on a square with a square hole") {
  Eigen::MatrixX2d V(8, 2);
  V << 0, 0, 10, 0, 10, 10, 0, 10, 3, 3, 3, 7, 7, 7, 7, 3;
  Eigen::MatrixX2i E(8, 2);
  E << 0, 1, 1, 2, 2, 3, 3, 0, 4, 5, 5, 6, 6, 7, 7, 4;
  Mesh mesh;
  std::vector<int> pv;
  RefineOptions o;
  o.max_edge = 1.5;
  o.min_angle = 25;
  const std::vector<Vec2d> points = {Vec2d(1, 1), Vec2d(5, 5), Vec2d(5, 0), Vec2d(1.1, 1.05)};
  const RefineReport r = refine_delaunay(V, E, points, o, mesh, pv);
  CHECK(r.converged);
  double area = 0;
  for (int f = 0; f < mesh.face_count(); ++f) {
    CHECK(face_area(mesh, f) > 0);
    area += face_area(mesh, f);
  }
  CHECK(area == doctest::Approx(100 - 16));
  const MeshQuality q = mesh_quality(mesh);
  CHECK(q.min_angle >= 25);
  CHECK(q.max_edge <= 1.5 * (1 + 1e-9));
  REQUIRE(pv.size() == 4);
  CHECK(pv[0] >= 0);
  CHECK(pv[1] == -1);  // in the hole
  CHECK(pv[2] >= 0);   // on the outer segment
  CHECK(pv[3] >= 0);
  if (pv[2] >= 0) CHECK(mesh.vertex(pv[2]) == Vec2d(5, 0));
  if (pv[3] >= 0) CHECK(mesh.vertex(pv[3]) == Vec2d(1.1, 1.05));
  // No face inside the hole.
  for (int f = 0; f < mesh.face_count(); ++f) {
    const Vec2d g = (mesh.vertex(mesh.F(f, 0)) + mesh.vertex(mesh.F(f, 1)) + mesh.vertex(mesh.F(f, 2))) / 3;
    CHECK_FALSE((g.x() > 3 && g.x() < 7 && g.y() > 3 && g.y() < 7));
  }
}

TEST_CASE("triangulate: disc") {
  Mask m(200, 200, 1, 0);
  paint_disc(m, 100, 95, 60);
  check_layer("disc", m, {Vec2d(100, 95), Vec2d(130, 95), Vec2d(70, 120)}, {}, 1);
  TriangulateOptions fine;
  fine.max_edge = 6;
  fine.min_angle = 25;
  check_layer("disc, max_edge 6, min_angle 25", m, {Vec2d(100, 95)}, fine, 1);
}

TEST_CASE("triangulate: rectangle, handles on its corner pixels") {
  Mask m(160, 120, 1, 0);
  paint_rect(m, 30, 20, 129, 89);
  check_layer("rectangle", m, {Vec2d(30, 20), Vec2d(129, 20), Vec2d(129, 89), Vec2d(30, 89), Vec2d(80.25, 55.5)}, {},
              1);
}

TEST_CASE("triangulate: L shape") {
  Mask m(200, 200, 1, 0);
  paint_rect(m, 40, 30, 79, 169);
  paint_rect(m, 40, 130, 169, 169);
  TriangulateOptions o;
  o.margin = 0.03;
  check_layer("L", m, {Vec2d(60, 50), Vec2d(60, 150), Vec2d(150, 150)}, o, 1);
}

TEST_CASE("triangulate: ring has a hole") {
  Mask m(260, 260, 1, 0);
  paint_disc(m, 130, 130, 90);
  paint_disc(m, 130, 130, 55, 0);
  const TriangulateOptions o;
  const Mesh mesh = check_layer("ring", m, {Vec2d(130, 55), Vec2d(205, 130)}, o, 0);
  // The margin (about 25 px) leaves a hole of radius about 30 px around the centre.
  const double hole = 55 - expected(m, o).radius - 1.5;
  REQUIRE(hole > 10);
  int in_hole = 0;
  for (int f = 0; f < mesh.face_count(); ++f) {
    const Vec2d g = (mesh.vertex(mesh.F(f, 0)) + mesh.vertex(mesh.F(f, 1)) + mesh.vertex(mesh.F(f, 2))) / 3;
    if ((g - Vec2d(130, 130)).norm() < hole) ++in_hole;
  }
  CHECK(in_hole == 0);
  CHECK(MeshLocator(mesh).locate(Vec2d(130, 130)).inside == false);
  // A handle in the hole is off the region.
  Mesh out;
  std::vector<int> pv;
  CHECK_THROWS_AS(triangulate_layer(m, {Vec2d(130, 55), Vec2d(130, 130)}, o, out, pv), lpuppet::Error);
}

TEST_CASE("triangulate: two separate blobs, one without a handle") {
  Mask m(300, 160, 1, 0);
  paint_disc(m, 60, 80, 35);
  paint_rect(m, 180, 40, 260, 120);
  check_layer("two blobs", m, {Vec2d(60, 80)}, {}, 2);
  // Close enough that their margins merge: one component.
  Mask near(300, 160, 1, 0);
  paint_disc(near, 60, 80, 35);
  paint_rect(near, 120, 40, 200, 120);
  check_layer("two blobs, merged margins", near, {Vec2d(60, 80), Vec2d(160, 80)}, {}, 1);
}

TEST_CASE("triangulate: thin 3-px stroke") {
  Mask m(220, 180, 1, 0);
  paint_stroke(m, Vec2d(20, 30), Vec2d(190, 150), 1.5);
  check_layer("stroke", m, {Vec2d(20, 30), Vec2d(105, 90), Vec2d(190, 150)}, {}, 1);
  TriangulateOptions tight;
  tight.margin = 0;
  check_layer("stroke, no margin", m, {Vec2d(20, 30), Vec2d(190, 150)}, tight, 1);
  // A curved stroke (an arc) with no margin: concave and convex boundary.
  Mask arc(200, 200, 1, 0);
  paint_disc(arc, 100, 100, 71.5);
  paint_disc(arc, 100, 100, 68.5, 0);
  for (int y = 100; y < 200; ++y)
    for (int x = 0; x < 200; ++x) arc(x, y) = 0;
  check_layer("arc, no margin", arc, {Vec2d(30.5, 95), Vec2d(100, 30)}, tight, 1);
}

TEST_CASE("triangulate: layer touching the image border") {
  Mask m(200, 150, 1, 0);
  paint_disc(m, 5, 5, 40);
  paint_rect(m, 150, 60, 199, 149);
  check_layer("border", m, {Vec2d(0, 0), Vec2d(199, 149), Vec2d(199, 60)}, {}, 2);
  Mask full(64, 48, 1, 255);
  check_layer("fully opaque", full, {Vec2d(0, 0), Vec2d(63, 47), Vec2d(31.5, 20)}, {}, 1);
}

TEST_CASE("triangulate: tiny layers") {
  Mask one(20, 20, 1, 0);
  one(10, 10) = 255;
  check_layer("one pixel", one, {Vec2d(10, 10)}, {}, 1);
  Mask corner(20, 20, 1, 0);
  corner(0, 19) = 255;
  check_layer("one corner pixel", corner, {}, {}, 1);
}

TEST_CASE("triangulate: errors") {
  Mesh mesh;
  std::vector<int> pv;
  Mask empty(50, 40, 1, 0);
  for (int y = 0; y < 40; ++y)
    for (int x = 0; x < 50; ++x) empty(x, y) = 127;  // below the opacity threshold
  CHECK_THROWS_AS(triangulate_layer(empty, {}, {}, mesh, pv), lpuppet::Error);
  Mask m(100, 100, 1, 0);
  paint_disc(m, 30, 30, 10);
  CHECK_THROWS_AS(triangulate_layer(m, {Vec2d(30, 30), Vec2d(90, 90)}, {}, mesh, pv), lpuppet::Error);
  CHECK_THROWS_AS(triangulate_layer(m, {Vec2d(-500, 30)}, {}, mesh, pv), lpuppet::Error);
  CHECK_THROWS_AS(triangulate_layer(m, {Vec2d(std::nan(""), 30)}, {}, mesh, pv), lpuppet::Error);
  CHECK_NOTHROW(triangulate_layer(m, {Vec2d(30, 30), Vec2d(30, 42)}, {}, mesh, pv));  // in the margin
}

TEST_CASE("triangulate: a 300x400 layer (time reported, measured in bench_model)") {
  // A body with limbs filling the layer.
  Mask m(300, 400, 1, 0);
  paint_disc(m, 150, 80, 55);
  paint_disc(m, 150, 220, 80);
  paint_stroke(m, Vec2d(150, 220), Vec2d(20, 160), 14);
  paint_stroke(m, Vec2d(150, 220), Vec2d(280, 150), 14);
  paint_stroke(m, Vec2d(120, 260), Vec2d(90, 390), 18);
  paint_stroke(m, Vec2d(180, 260), Vec2d(215, 390), 18);
  const std::vector<Vec2d> handles = {Vec2d(150, 80), Vec2d(150, 220), Vec2d(25, 162), Vec2d(275, 152),
                                      Vec2d(92, 380), Vec2d(212, 380)};
  const Mesh mesh = check_layer("300x400 figure", m, handles, {}, 1);
  double best = 1e300;
  for (int run = 0; run < 5; ++run) {
    Mesh out;
    std::vector<int> pv;
    const auto t0 = std::chrono::steady_clock::now();
    triangulate_layer(m, handles, {}, out, pv);
    best = std::min(best, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  MESSAGE("300x400 layer: " << mesh.vertex_count() << " vertices, best of 5: " << best << " ms");
  CHECK(mesh.vertex_count() >= 300);
  CHECK(mesh.vertex_count() <= 4000);
}

TEST_CASE("triangulate: a real child drawing (animated-drawings char1)") {
  const std::string path = std::string(LPUPPET_SHARED_DATA) + "/animated-drawings/char1/mask.png";
  if (!std::ifstream(path).good()) {
    MESSAGE("skipped: " << path << " is absent");
    return;
  }
  const cv::Mat img = cv::imread(path, cv::IMREAD_UNCHANGED);
  REQUIRE(!img.empty());
  cv::Mat gray;
  if (img.channels() == 4)
    cv::extractChannel(img, gray, 3);
  else if (img.channels() == 3)
    cv::cvtColor(img, gray, cv::COLOR_BGR2GRAY);
  else
    gray = img;
  REQUIRE(gray.type() == CV_8U);
  Mask m(gray.cols, gray.rows, 1, 0);
  for (int y = 0; y < gray.rows; ++y)
    for (int x = 0; x < gray.cols; ++x) m(x, y) = gray.at<std::uint8_t>(y, x);
  // Joints of its skeleton (char_cfg.yaml) as handles.
  const std::vector<Vec2d> handles = {Vec2d(264, 397), Vec2d(247, 232), Vec2d(231, 119), Vec2d(151, 245),
                                      Vec2d(99, 278),  Vec2d(46, 311),  Vec2d(343, 218), Vec2d(396, 245),
                                      Vec2d(449, 278), Vec2d(191, 404), Vec2d(165, 476), Vec2d(138, 556),
                                      Vec2d(337, 390), Vec2d(376, 456), Vec2d(409, 549)};
  Mesh mesh = check_layer("char1", m, handles, {}, kAnyEuler);
  CHECK(mesh.vertex_count() > 100);
  TriangulateOptions tight;
  tight.margin = 0;
  tight.max_edge = 8;
  check_layer("char1, no margin, max_edge 8", m, handles, tight, kAnyEuler);
}
