#include <doctest/doctest.h>

#include <lpuppet/core/geometry.hpp>

using namespace lpuppet;

TEST_CASE_TEMPLATE("rotate: a positive angle turns clockwise on screen (y down)", T, float, double) {
  const Vec2<T> right(T(1), T(0));
  const Vec2<T> r = rotate<T>(T(1.5707963267948966), right);
  // (1, 0) → (0, 1): from pointing right to pointing down the screen.
  CHECK(double(r.x()) == doctest::Approx(0.0).epsilon(1e-6));
  CHECK(double(r.y()) == doctest::Approx(1.0).epsilon(1e-6));
  const Vec2<T> v(T(3), T(-2));
  CHECK(double(rotate<T>(T(0.7), v).norm()) == doctest::Approx(double(v.norm())).epsilon(1e-6));
}

TEST_CASE("orient2d and wrap_angle") {
  CHECK(orient2d<double>(Vec2d(0, 0), Vec2d(1, 0), Vec2d(0, 1)) == doctest::Approx(1.0));
  CHECK(orient2d<double>(Vec2d(0, 0), Vec2d(0, 1), Vec2d(1, 0)) == doctest::Approx(-1.0));
  CHECK(wrap_angle(3 * 3.14159265358979323846) == doctest::Approx(3.14159265358979323846));
  CHECK(wrap_angle(-0.5) == doctest::Approx(-0.5));
  CHECK(wrap_angle(7.0) == doctest::Approx(7.0 - 2 * 3.14159265358979323846));
}
