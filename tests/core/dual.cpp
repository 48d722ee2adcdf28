#include <doctest/doctest.h>

#include <Eigen/Dense>
#include <cmath>
#include <functional>
#include <lpuppet/core/dual.hpp>
#include <lpuppet/core/geometry.hpp>
#include <lpuppet/core/image.hpp>

using namespace lpuppet;
using D2 = Dual<double, 2>;
using DX = Dual<double, Eigen::Dynamic>;

namespace {
// Central finite differences of f(x, y) against the dual gradient at (x, y).
void check_against_fd(const std::function<D2(const D2&, const D2&)>& f, double x, double y, double tol = 1e-6) {
  const D2 dx = D2::variable(x, 0), dy = D2::variable(y, 1);
  const D2 r = f(dx, dy);
  const double h = 1e-6;
  auto val = [&](double a, double b) { return f(D2(a), D2(b)).a; };
  const double gx = (val(x + h, y) - val(x - h, y)) / (2 * h);
  const double gy = (val(x, y + h) - val(x, y - h)) / (2 * h);
  CHECK(r.a == doctest::Approx(val(x, y)));
  CHECK(r.v[0] == doctest::Approx(gx).epsilon(tol).scale(1.0));
  CHECK(r.v[1] == doctest::Approx(gy).epsilon(tol).scale(1.0));
}
}  // namespace

TEST_CASE("dual arithmetic against finite differences") {
  for (double x : {-1.7, 0.3, 2.5})
    for (double y : {-0.9, 0.8, 3.1}) {
      check_against_fd([](const D2& a, const D2& b) { return a + b * 2.0 - 1.0; }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return a * b - b * b * a; }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return a / b + 2.0 / b - b / 3.0; }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return -a + (1.0 - b) + (a - 2.0); }, x, y);
      check_against_fd([](const D2& a, const D2& b) {
        D2 r = a;
        r += b;
        r *= a;
        r -= 2.0;
        r /= b;
        r *= 3.0;
        return r;
      }, x, y);
    }
}

TEST_CASE("dual functions against finite differences") {
  for (double x : {0.2, 1.3, 2.9})
    for (double y : {-2.2, -0.4, 0.7, 1.9}) {
      check_against_fd([](const D2& a, const D2& b) { return sqrt(a * a + b * b + 0.5); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return exp(a - b * 0.5); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return log(a + b * b); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return sin(a * b) + cos(a - b); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return tan(a * 0.3 + b * 0.1) + atan(a * b); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return atan2(b, a) + atan2(a, b); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return hypot(a, b); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return abs(b) * a; }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return pow(a, 2.5) + pow(2.0, b) + pow(a, b); }, x, y);
      check_against_fd([](const D2& a, const D2& b) { return fmax(a, b) * fmin(a, b); }, x, y);
    }
}

TEST_CASE("atan2 in all four quadrants and on the axes") {
  const double pi = 3.14159265358979323846;
  struct Case { double y, x, angle; };
  for (const Case& c : {Case{1, 1, pi / 4}, Case{1, -1, 3 * pi / 4}, Case{-1, -1, -3 * pi / 4},
                        Case{-1, 1, -pi / 4}, Case{0, 1, 0}, Case{1, 0, pi / 2}, Case{0, -1, pi}}) {
    const D2 r = atan2(D2::variable(c.y, 0), D2::variable(c.x, 1));
    CHECK(r.a == doctest::Approx(c.angle));
    const double n2 = c.x * c.x + c.y * c.y;
    CHECK(r.v[0] == doctest::Approx(c.x / n2));   // ∂/∂y
    CHECK(r.v[1] == doctest::Approx(-c.y / n2));  // ∂/∂x
  }
}

TEST_CASE("edge cases: sqrt(0), abs(0), floor") {
  const D2 s = sqrt(D2::variable(0.0, 0));
  CHECK(s.a == 0.0);
  CHECK(std::isinf(s.v[0]));
  CHECK_FALSE(isfinite(s));
  CHECK(isinf(s));
  CHECK_FALSE(isnan(s));
  const D2 f = floor(D2::variable(2.7, 0));
  CHECK(f.a == 2.0);
  CHECK(f.v.isZero());
  CHECK(value_of(f) == 2.0);
  const D2 z = abs(D2::variable(-0.0, 1));
  CHECK(z.a == 0.0);
  const D2 n = D2::variable(std::nan(""), 0);
  CHECK(isnan(n));
  CHECK(D2::variable(1.0, 0) < D2::variable(2.0, 1));
  CHECK(D2(3.0) == 3.0);
}

TEST_CASE("Eigen matrices of duals mix with double") {
  using D6 = Dual<double, 6>;
  Eigen::Matrix<D6, 2, 2> F;
  for (int i = 0; i < 4; ++i) F(i / 2, i % 2) = D6::variable(1.0 + i, i);
  const Eigen::Matrix2d A = Eigen::Matrix2d::Identity() * 2.0;
  const Eigen::Matrix<D6, 2, 2> G = F * A;                // dual × double
  const Eigen::Matrix<D6, 2, 2> H = A.cast<D6>() * F + F;  // cast and add
  CHECK(G(1, 1).a == doctest::Approx(8.0));
  CHECK(G(1, 1).v[3] == doctest::Approx(2.0));
  CHECK(H(0, 1).a == doctest::Approx(6.0));
  const D6 det = F.determinant();  // a d − b c: ∂/∂a = d
  CHECK(det.a == doctest::Approx(1 * 4 - 2 * 3));
  CHECK(det.v[0] == doctest::Approx(4.0));
  CHECK(det.v[3] == doctest::Approx(1.0));
  const D6 fro = F.squaredNorm();
  CHECK(fro.v[2] == doctest::Approx(2 * 3.0));
  const Vec2<D6> r = rotate<D6>(D6::variable(0.5, 4), Vec2<D6>(D6(1.0), D6(0.0)));
  CHECK(r.y().v[4] == doctest::Approx(std::cos(0.5)));
}

TEST_CASE("dynamic-size duals, with constants of empty gradient") {
  const DX x = DX::variable(2.0, 0, 3), y = DX::variable(-1.0, 2, 3);
  const DX c(5.0);  // a constant: empty gradient
  const DX r = x * y + c * x - c + sin(y) / x;
  REQUIRE(r.v.size() == 3);
  CHECK(r.v[0] == doctest::Approx(-1.0 + 5.0 - std::sin(-1.0) / 4.0));
  CHECK(r.v[1] == doctest::Approx(0.0));
  CHECK(r.v[2] == doctest::Approx(2.0 + std::cos(-1.0) / 2.0));
  const DX k = c * c;
  CHECK(k.a == 25.0);
}

TEST_CASE_TEMPLATE("bilinear sampling carries sub-pixel derivatives", S, Dual<double, 2>, Dual<float, 2>) {
  using T = decltype(S().a);
  ImageF img(5, 5, 1);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 5; ++x) img(x, y) = static_cast<float>(3 * x - 2 * y + x * y);
  S out;
  sample_bilinear<S>(img, S::variable(T(1.25), 0), S::variable(T(2.5), 1), &out);
  // f = 3x − 2y + xy inside a cell is bilinear, so exact: ∂f/∂x = 3 + y, ∂f/∂y = −2 + x.
  CHECK(double(out.a) == doctest::Approx(3 * 1.25 - 2 * 2.5 + 1.25 * 2.5).epsilon(1e-5));
  CHECK(double(out.v[0]) == doctest::Approx(3 + 2.5).epsilon(1e-5));
  CHECK(double(out.v[1]) == doctest::Approx(-2 + 1.25).epsilon(1e-5));
}
