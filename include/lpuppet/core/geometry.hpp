#pragma once
/// @file geometry.hpp
/// 2-D rotations and points, templated on the scalar. R(θ) = [cos −sin; sin cos]
/// applied to (x, y) with y down: a positive θ turns clockwise on screen (docs/method.md §2).
#include <Eigen/Core>
#include <cmath>

namespace lpuppet {

template <class T>
using Vec2 = Eigen::Matrix<T, 2, 1>;
using Vec2d = Eigen::Vector2d;

/// R(θ) v
template <class T>
Vec2<T> rotate(const T& theta, const Vec2<T>& v) {
  using std::cos;
  using std::sin;
  const T c = cos(theta), s = sin(theta);
  return Vec2<T>(c * v.x() - s * v.y(), s * v.x() + c * v.y());
}

/// Twice the signed area of triangle (a, b, c); positive when a→b→c turns
/// counter-clockwise in the usual maths frame (clockwise on screen, y down).
template <class T>
T orient2d(const Vec2<T>& a, const Vec2<T>& b, const Vec2<T>& c) {
  return (b.x() - a.x()) * (c.y() - a.y()) - (b.y() - a.y()) * (c.x() - a.x());
}

/// Wrap an angle to (−π, π].
inline double wrap_angle(double a) {
  const double two_pi = 6.283185307179586476925286766559;
  a = std::fmod(a, two_pi);
  if (a <= -3.14159265358979323846) a += two_pi;
  if (a > 3.14159265358979323846) a -= two_pi;
  return a;
}

}  // namespace lpuppet
