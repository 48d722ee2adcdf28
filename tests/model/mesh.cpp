#include <doctest/doctest.h>

#include <lpuppet/model/mesh.hpp>
#include <random>

#include "../support/hand_puppet.hpp"

using namespace lpuppet;

using test::grid_mesh;

TEST_CASE("grid helper faces are counter-clockwise by orient2d") {
  const Mesh m = grid_mesh(3, 2, 5);
  for (int f = 0; f < m.face_count(); ++f)
    CHECK(orient2d<double>(m.vertex(m.F(f, 0)), m.vertex(m.F(f, 1)), m.vertex(m.F(f, 2))) > 0);
}

TEST_CASE("barycentric coordinates reproduce the point, also outside the triangle") {
  const Vec2d a(0, 0), b(4, 1), c(1, 5);
  for (const Vec2d& p : {Vec2d(1, 1), Vec2d(-3, 2), Vec2d(10, 10)}) {
    const Eigen::Vector3d l = barycentric(p, a, b, c);
    CHECK(l.sum() == doctest::Approx(1.0));
    const Vec2d q = l[0] * a + l[1] * b + l[2] * c;
    CHECK((q - p).norm() == doctest::Approx(0.0).epsilon(1e-12));
  }
}

TEST_CASE("MeshLocator agrees with brute force inside and off the mesh") {
  // Two grids (two components) with a gap.
  Mesh a = grid_mesh(6, 4, 7.5, 10, 20), b = grid_mesh(3, 3, 4, 80, 30);
  Mesh m;
  m.V.resize(a.V.rows() + b.V.rows(), 2);
  m.V << a.V, b.V;
  m.F.resize(a.F.rows() + b.F.rows(), 3);
  m.F << a.F, (b.F.array() + static_cast<int>(a.V.rows())).matrix();
  const MeshLocator loc(m);
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> ux(-20, 120), uy(0, 80);
  int inside = 0, outside = 0;
  for (int t = 0; t < 2000; ++t) {
    const Vec2d p(ux(rng), uy(rng));
    const MeshPoint mp = loc.locate(p);
    REQUIRE(mp.face >= 0);
    double best = 1e300;
    for (int f = 0; f < m.face_count(); ++f)
      best = std::min(best, distance2_to_triangle(p, m.vertex(m.F(f, 0)), m.vertex(m.F(f, 1)), m.vertex(m.F(f, 2))));
    const double got = distance2_to_triangle(p, m.vertex(m.F(mp.face, 0)), m.vertex(m.F(mp.face, 1)),
                                             m.vertex(m.F(mp.face, 2)));
    CHECK(got == doctest::Approx(best).epsilon(1e-9));
    CHECK(mp.inside == (best == 0.0));
    (mp.inside ? inside : outside)++;
    // The barycentric coordinates reproduce the point (affine extension off the mesh).
    const Vec2d q = mp.bary[0] * m.vertex(m.F(mp.face, 0)) + mp.bary[1] * m.vertex(m.F(mp.face, 1)) +
                    mp.bary[2] * m.vertex(m.F(mp.face, 2));
    CHECK((q - p).norm() < 1e-9);
  }
  CHECK(inside > 100);
  CHECK(outside > 100);
}
