#pragma once
/// @file dual.hpp
/// Forward-mode dual numbers: a value and its gradient with respect to N
/// parameters, `Dual<T, N>` (compile-time N) or `Dual<T, Eigen::Dynamic>`.
/// Each operation sits beside its derivative rule, as in Ceres' jet.h.
/// Eigen's NumTraits and ScalarBinaryOpTraits are specialised, so that
/// `Eigen::Matrix<Dual<double, 6>, 2, 2>` works and mixes with double.
#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <ostream>
#include <type_traits>

#include "scalar.hpp"

namespace lpuppet {

template <class T, int N>
struct Dual {
  using Gradient = Eigen::Matrix<T, N, 1>;
  T a = T(0);   ///< value
  Gradient v;   ///< gradient ∂a/∂x

  Dual() : v(zero_gradient(N == Eigen::Dynamic ? 0 : N)) {}
  /// A constant (zero gradient). Implicit, so that `Dual x = 2.0;` and `x * 3` work.
  Dual(const T& value) : a(value), v(zero_gradient(N == Eigen::Dynamic ? 0 : N)) {}  // NOLINT
  Dual(const T& value, const Gradient& grad) : a(value), v(grad) {}
  /// The i-th of n independent variables: value x, gradient e_i.
  static Dual variable(const T& x, int i, int n = N) {
    Dual d(x, zero_gradient(n));
    d.v[i] = T(1);
    return d;
  }

  Dual& operator+=(const Dual& o) { return *this = *this + o; }
  Dual& operator-=(const Dual& o) { return *this = *this - o; }
  Dual& operator*=(const Dual& o) { return *this = *this * o; }
  Dual& operator/=(const Dual& o) { return *this = *this / o; }
  Dual& operator+=(const T& s) { a += s; return *this; }
  Dual& operator-=(const T& s) { a -= s; return *this; }
  Dual& operator*=(const T& s) { a *= s; v *= s; return *this; }
  Dual& operator/=(const T& s) { const T inv = T(1) / s; a *= inv; v *= inv; return *this; }

 private:
  static Gradient zero_gradient(int n) {
    if constexpr (N == Eigen::Dynamic) return Gradient::Zero(n);
    else { (void)n; return Gradient::Zero(); }
  }
};

namespace detail {
/// Sum of two gradients where a dynamic one may be empty (a constant).
template <class T, int N>
typename Dual<T, N>::Gradient grad_add(const typename Dual<T, N>::Gradient& x, const T& sx,
                                       const typename Dual<T, N>::Gradient& y, const T& sy) {
  if constexpr (N == Eigen::Dynamic) {
    if (x.size() == 0) return sy * y;
    if (y.size() == 0) return sx * x;
  }
  return sx * x + sy * y;
}
}  // namespace detail

template <class T, int N> double value_of(const Dual<T, N>& d) { return value_of(d.a); }

// ---- arithmetic ------------------------------------------------------------
template <class T, int N> Dual<T, N> operator+(const Dual<T, N>& x) { return x; }
// d(−x) = −dx
template <class T, int N> Dual<T, N> operator-(const Dual<T, N>& x) { return Dual<T, N>(-x.a, -x.v); }
// d(x + y) = dx + dy
template <class T, int N> Dual<T, N> operator+(const Dual<T, N>& x, const Dual<T, N>& y) {
  return Dual<T, N>(x.a + y.a, detail::grad_add<T, N>(x.v, T(1), y.v, T(1)));
}
template <class T, int N> Dual<T, N> operator+(const Dual<T, N>& x, const T& s) { return Dual<T, N>(x.a + s, x.v); }
template <class T, int N> Dual<T, N> operator+(const T& s, const Dual<T, N>& x) { return Dual<T, N>(s + x.a, x.v); }
// d(x − y) = dx − dy
template <class T, int N> Dual<T, N> operator-(const Dual<T, N>& x, const Dual<T, N>& y) {
  return Dual<T, N>(x.a - y.a, detail::grad_add<T, N>(x.v, T(1), y.v, T(-1)));
}
template <class T, int N> Dual<T, N> operator-(const Dual<T, N>& x, const T& s) { return Dual<T, N>(x.a - s, x.v); }
template <class T, int N> Dual<T, N> operator-(const T& s, const Dual<T, N>& x) { return Dual<T, N>(s - x.a, -x.v); }
// d(x y) = y dx + x dy
template <class T, int N> Dual<T, N> operator*(const Dual<T, N>& x, const Dual<T, N>& y) {
  return Dual<T, N>(x.a * y.a, detail::grad_add<T, N>(x.v, y.a, y.v, x.a));
}
template <class T, int N> Dual<T, N> operator*(const Dual<T, N>& x, const T& s) { return Dual<T, N>(x.a * s, x.v * s); }
template <class T, int N> Dual<T, N> operator*(const T& s, const Dual<T, N>& x) { return Dual<T, N>(s * x.a, s * x.v); }
// d(x / y) = dx / y − x dy / y² = (dx − (x/y) dy) / y
template <class T, int N> Dual<T, N> operator/(const Dual<T, N>& x, const Dual<T, N>& y) {
  const T inv = T(1) / y.a, q = x.a * inv;
  return Dual<T, N>(q, detail::grad_add<T, N>(x.v, inv, y.v, -q * inv));
}
template <class T, int N> Dual<T, N> operator/(const Dual<T, N>& x, const T& s) {
  const T inv = T(1) / s;
  return Dual<T, N>(x.a * inv, x.v * inv);
}
// d(s / y) = −s dy / y²
template <class T, int N> Dual<T, N> operator/(const T& s, const Dual<T, N>& y) {
  const T inv = T(1) / y.a;
  return Dual<T, N>(s * inv, y.v * (-s * inv * inv));
}

// ---- comparisons: on the value ---------------------------------------------
#define LPUPPET_DUAL_COMPARE(op)                                                                          \
  template <class T, int N> bool operator op(const Dual<T, N>& x, const Dual<T, N>& y) { return x.a op y.a; } \
  template <class T, int N> bool operator op(const Dual<T, N>& x, const T& s) { return x.a op s; }            \
  template <class T, int N> bool operator op(const T& s, const Dual<T, N>& x) { return s op x.a; }
LPUPPET_DUAL_COMPARE(<)
LPUPPET_DUAL_COMPARE(<=)
LPUPPET_DUAL_COMPARE(>)
LPUPPET_DUAL_COMPARE(>=)
LPUPPET_DUAL_COMPARE(==)
LPUPPET_DUAL_COMPARE(!=)
#undef LPUPPET_DUAL_COMPARE

// ---- functions -------------------------------------------------------------
// d sqrt(x) = dx / (2 sqrt x); at x = 0 the derivative is infinite (as in Ceres).
template <class T, int N> Dual<T, N> sqrt(const Dual<T, N>& x) {
  using std::sqrt;
  const T s = sqrt(x.a);
  if (s == T(0)) {  // +inf along the variables x depends on, 0 along the others (not 0·inf = NaN)
    typename Dual<T, N>::Gradient g = x.v;
    for (Eigen::Index i = 0; i < g.size(); ++i)
      g[i] = g[i] == T(0) ? T(0) : (g[i] > T(0) ? T(1) : T(-1)) * std::numeric_limits<T>::infinity();
    return Dual<T, N>(s, g);
  }
  return Dual<T, N>(s, x.v * (T(0.5) / s));
}
// d exp(x) = exp(x) dx
template <class T, int N> Dual<T, N> exp(const Dual<T, N>& x) {
  using std::exp;
  const T e = exp(x.a);
  return Dual<T, N>(e, x.v * e);
}
// d log(x) = dx / x
template <class T, int N> Dual<T, N> log(const Dual<T, N>& x) {
  using std::log;
  return Dual<T, N>(log(x.a), x.v * (T(1) / x.a));
}
// d sin(x) = cos(x) dx
template <class T, int N> Dual<T, N> sin(const Dual<T, N>& x) {
  using std::cos;
  using std::sin;
  return Dual<T, N>(sin(x.a), x.v * cos(x.a));
}
// d cos(x) = −sin(x) dx
template <class T, int N> Dual<T, N> cos(const Dual<T, N>& x) {
  using std::cos;
  using std::sin;
  return Dual<T, N>(cos(x.a), x.v * (-sin(x.a)));
}
// d tan(x) = (1 + tan² x) dx
template <class T, int N> Dual<T, N> tan(const Dual<T, N>& x) {
  using std::tan;
  const T t = tan(x.a);
  return Dual<T, N>(t, x.v * (T(1) + t * t));
}
// d atan(x) = dx / (1 + x²)
template <class T, int N> Dual<T, N> atan(const Dual<T, N>& x) {
  using std::atan;
  return Dual<T, N>(atan(x.a), x.v * (T(1) / (T(1) + x.a * x.a)));
}
// d atan2(y, x) = (x dy − y dx) / (x² + y²)
template <class T, int N> Dual<T, N> atan2(const Dual<T, N>& y, const Dual<T, N>& x) {
  using std::atan2;
  const T inv = T(1) / (x.a * x.a + y.a * y.a);
  return Dual<T, N>(atan2(y.a, x.a), detail::grad_add<T, N>(y.v, x.a * inv, x.v, -y.a * inv));
}
template <class T, int N> Dual<T, N> atan2(const Dual<T, N>& y, const T& x) { return atan2(y, Dual<T, N>(x)); }
template <class T, int N> Dual<T, N> atan2(const T& y, const Dual<T, N>& x) { return atan2(Dual<T, N>(y), x); }
// d hypot(x, y) = (x dx + y dy) / hypot(x, y)
template <class T, int N> Dual<T, N> hypot(const Dual<T, N>& x, const Dual<T, N>& y) {
  using std::hypot;
  const T h = hypot(x.a, y.a);
  return Dual<T, N>(h, detail::grad_add<T, N>(x.v, x.a / h, y.v, y.a / h));
}
// d |x| = sign(x) dx
template <class T, int N> Dual<T, N> abs(const Dual<T, N>& x) { return x.a < T(0) ? -x : x; }
template <class T, int N> Dual<T, N> fabs(const Dual<T, N>& x) { return abs(x); }
// floor and ceil are piecewise constant: zero derivative.
template <class T, int N> Dual<T, N> floor(const Dual<T, N>& x) {
  using std::floor;
  return Dual<T, N>(floor(x.a));
}
template <class T, int N> Dual<T, N> ceil(const Dual<T, N>& x) {
  using std::ceil;
  return Dual<T, N>(ceil(x.a));
}
// d x^p = p x^(p−1) dx
template <class T, int N> Dual<T, N> pow(const Dual<T, N>& x, const T& p) {
  using std::pow;
  return Dual<T, N>(pow(x.a, p), x.v * (p * pow(x.a, p - T(1))));
}
// d s^y = s^y log(s) dy
template <class T, int N> Dual<T, N> pow(const T& s, const Dual<T, N>& y) {
  using std::log;
  using std::pow;
  const T r = pow(s, y.a);
  return Dual<T, N>(r, y.v * (r * log(s)));
}
// d x^y = y x^(y−1) dx + x^y log(x) dy
template <class T, int N> Dual<T, N> pow(const Dual<T, N>& x, const Dual<T, N>& y) {
  using std::log;
  using std::pow;
  const T r = pow(x.a, y.a);
  return Dual<T, N>(r, detail::grad_add<T, N>(x.v, y.a * pow(x.a, y.a - T(1)), y.v, r * log(x.a)));
}
template <class T, int N> Dual<T, N> fmax(const Dual<T, N>& x, const Dual<T, N>& y) { return x.a >= y.a ? x : y; }
template <class T, int N> Dual<T, N> fmin(const Dual<T, N>& x, const Dual<T, N>& y) { return x.a <= y.a ? x : y; }

/// A dual is finite when its value and every derivative are.
template <class T, int N> bool isfinite(const Dual<T, N>& x) {
  using std::isfinite;
  if (!isfinite(x.a)) return false;
  for (Eigen::Index i = 0; i < x.v.size(); ++i)
    if (!isfinite(x.v[i])) return false;
  return true;
}
template <class T, int N> bool isnan(const Dual<T, N>& x) {
  using std::isnan;
  if (isnan(x.a)) return true;
  for (Eigen::Index i = 0; i < x.v.size(); ++i)
    if (isnan(x.v[i])) return true;
  return false;
}
template <class T, int N> bool isinf(const Dual<T, N>& x) { return !isfinite(x) && !isnan(x); }

template <class T, int N> std::ostream& operator<<(std::ostream& os, const Dual<T, N>& x) {
  return os << "[" << x.a << " ; " << x.v.transpose() << "]";
}

}  // namespace lpuppet

namespace Eigen {

template <class T, int N>
struct NumTraits<lpuppet::Dual<T, N>> : NumTraits<T> {
  using Real = lpuppet::Dual<T, N>;
  using NonInteger = lpuppet::Dual<T, N>;
  using Nested = lpuppet::Dual<T, N>;
  using Literal = lpuppet::Dual<T, N>;
  enum {
    IsComplex = 0,
    IsInteger = 0,
    IsSigned = 1,
    RequireInitialization = 1,
    ReadCost = 1,
    AddCost = 1 + (N == Eigen::Dynamic ? 8 : N),
    MulCost = 3 + 2 * (N == Eigen::Dynamic ? 8 : N)
  };
  static inline Real epsilon() { return Real(std::numeric_limits<T>::epsilon()); }
  static inline Real dummy_precision() { return Real(NumTraits<T>::dummy_precision()); }
  static inline Real highest() { return Real(std::numeric_limits<T>::max()); }
  static inline Real lowest() { return Real(std::numeric_limits<T>::lowest()); }
  static inline int digits10() { return NumTraits<T>::digits10(); }
};

// Dual ⊗ T and T ⊗ Dual give a Dual, so `Matrix<Dual> * Matrix<double>` works.
template <class T, int N, typename BinaryOp>
struct ScalarBinaryOpTraits<lpuppet::Dual<T, N>, T, BinaryOp> {
  using ReturnType = lpuppet::Dual<T, N>;
};
template <class T, int N, typename BinaryOp>
struct ScalarBinaryOpTraits<T, lpuppet::Dual<T, N>, BinaryOp> {
  using ReturnType = lpuppet::Dual<T, N>;
};

}  // namespace Eigen
