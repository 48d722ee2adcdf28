#include <doctest/doctest.h>

#include <lpuppet/model/lbs.hpp>

#include "../support/hand_puppet.hpp"

using namespace lpuppet;

TEST_CASE_TEMPLATE("handle_transform rotates about the handle, then translates", T, float, double) {
  const Vec2d h(10, 20);
  const T p[3] = {T(1.5707963267948966), T(3), T(-4)};
  const Vec2<T> x = handle_transform<T>(p, h, Vec2<T>(T(12), T(20)));
  // (2, 0) from the handle turns to (0, 2) (clockwise on screen), then + t.
  CHECK(double(x.x()) == doctest::Approx(10 + 0 + 3).epsilon(1e-6));
  CHECK(double(x.y()) == doctest::Approx(20 + 2 - 4).epsilon(1e-6));
  const Vec2<T> fixed = handle_transform<T>(p, h, h.cast<T>());
  CHECK(double(fixed.x()) == doctest::Approx(13).epsilon(1e-6));
  CHECK(double(fixed.y()) == doctest::Approx(16).epsilon(1e-6));
}

TEST_CASE("LBS: zero parameters are the identity; a common rigid motion of all handles is rigid") {
  const Layer l = test::rect_layer("a", 64, 48, 8, 6, 50, 40, 1, {Vec2d(12, 10), Vec2d(45, 30), Vec2d(20, 35)});
  Eigen::VectorXd zero = Eigen::VectorXd::Zero(9);
  Eigen::Matrix<double, Eigen::Dynamic, 2> V;
  skin_vertices<double>(l, zero.data(), V);
  CHECK((V - l.mesh.V).cwiseAbs().maxCoeff() < 1e-12);

  // A rigid motion x → R(θ)x + b expressed per handle: θ_i = θ, t_i = R h_i + b − h_i.
  const double th = 0.4;
  const Vec2d b(5, -3);
  Eigen::VectorXd p(9);
  for (int i = 0; i < 3; ++i) {
    const Vec2d t = rotate<double>(th, l.handles[i]) + b - l.handles[i];
    p.segment<3>(3 * i) << th, t.x(), t.y();
  }
  skin_vertices<double>(l, p.data(), V);
  for (int v = 0; v < l.mesh.vertex_count(); ++v) {
    const Vec2d want = rotate<double>(th, l.mesh.vertex(v)) + b;
    CHECK((V.row(v).transpose() - want).norm() < 1e-9);
  }
}

TEST_CASE("skin_point interpolates skinned vertices, on and off the mesh") {
  const Layer l = test::rect_layer("a", 64, 48, 8, 6, 50, 40, 1, {Vec2d(12, 10), Vec2d(45, 30)});
  const MeshLocator loc(l.mesh);
  Eigen::VectorXd p(6);
  p << 0.3, 2, 1, -0.2, -4, 3;
  Eigen::Matrix<double, Eigen::Dynamic, 2> V;
  skin_vertices<double>(l, p.data(), V);
  for (const Vec2d& x : {Vec2d(20.3, 17.9), Vec2d(8, 6), Vec2d(-10, 25)}) {
    const MeshPoint mp = loc.locate(x);
    REQUIRE(mp.face >= 0);
    Vec2d want = Vec2d::Zero();
    for (int k = 0; k < 3; ++k) want += mp.bary[k] * V.row(l.mesh.F(mp.face, k)).transpose();
    const Vec2d got = skin_point<double>(l, p.data(), mp);
    CHECK((got - want).norm() < 1e-9);
    const Vec2<float> gotf = skin_point<float>(l, p.cast<float>().eval().data(), mp);
    CHECK((gotf.cast<double>() - want).norm() < 1e-3);
  }
}

TEST_CASE("apply_scale scales about the centre") {
  const Vec2d c(100, 50);
  const Vec2d x = apply_scale<double>(1.5, c, Vec2d(110, 40));
  CHECK(x.x() == doctest::Approx(115));
  CHECK(x.y() == doctest::Approx(35));
  CHECK((apply_scale<double>(2.0, c, c) - c).norm() == 0.0);
}
