// lpuppet: pose capture of hand-drawn cartoon characters with layered puppets.
// GENERATED FILE, DO NOT EDIT. It is made by tools/amalgamate from
// include/lpuppet/lpuppet.hpp; edit the headers under include/ and run
// tools/amalgamate again.
#pragma once
// ---- begin lpuppet/lpuppet.hpp ----
/// @file lpuppet.hpp
/// Umbrella header: the whole toolkit, stage by stage. It is also the root of
/// the generated single header (tools/amalgamate).

// core: dual numbers, images, geometry, errors, threads
// ---- begin lpuppet/core/dual.hpp ----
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

// ---- begin lpuppet/core/scalar.hpp ----
/// @file scalar.hpp
/// value_of(s): the plain value of a scalar, for branching (floor, comparisons,
/// cell choice) in code templated on the scalar. Dual numbers overload it.
namespace lpuppet {
inline double value_of(double v) { return v; }
inline double value_of(float v) { return static_cast<double>(v); }
}  // namespace lpuppet
// ---- end lpuppet/core/scalar.hpp ----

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
// ---- end lpuppet/core/dual.hpp ----
// ---- begin lpuppet/core/error.hpp ----
/// @file error.hpp
/// One exception type for every bad input: it names the file and the problem,
/// so the command-line tool prints one line `file: problem` and exits non-zero.
#include <stdexcept>
#include <string>
#include <utility>

namespace lpuppet {

class Error : public std::runtime_error {
 public:
  /// @param file     the file (or folder, or option) the problem is in; may be empty
  /// @param problem  what is wrong, in a few words
  Error(std::string file, std::string problem)
      : std::runtime_error(file.empty() ? problem : file + ": " + problem),
        file_(std::move(file)),
        problem_(std::move(problem)) {}
  const std::string& file() const noexcept { return file_; }
  const std::string& problem() const noexcept { return problem_; }

 private:
  std::string file_;
  std::string problem_;
};

}  // namespace lpuppet
// ---- end lpuppet/core/error.hpp ----
// ---- begin lpuppet/core/filter.hpp ----
/// @file filter.hpp
/// Separable Gaussian blur of an image (all channels), border clamped.
#include <algorithm>
#include <vector>

// ---- begin lpuppet/core/image.hpp ----
/// @file image.hpp
/// A plain row-major image with interleaved channels, and bilinear sampling
/// templated on the scalar so that dual numbers carry sub-pixel derivatives.
/// Coordinates: integer (x, y) at pixel centres, x right, y down (SPEC §1).
#include <cstdint>


namespace lpuppet {

template <class P>
struct Image {
  int width = 0;
  int height = 0;
  int channels = 0;
  std::vector<P> data;

  Image() = default;
  Image(int w, int h, int c, P fill = P(0))
      : width(w), height(h), channels(c),
        data(static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * static_cast<std::size_t>(c), fill) {}

  bool empty() const { return width <= 0 || height <= 0 || data.empty(); }
  bool contains(int x, int y) const { return x >= 0 && y >= 0 && x < width && y < height; }
  std::size_t index(int x, int y, int c = 0) const {
    return (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) *
               static_cast<std::size_t>(channels) + static_cast<std::size_t>(c);
  }
  P& operator()(int x, int y, int c = 0) { return data[index(x, y, c)]; }
  const P& operator()(int x, int y, int c = 0) const { return data[index(x, y, c)]; }
  P* pixel(int x, int y) { return data.data() + index(x, y); }
  const P* pixel(int x, int y) const { return data.data() + index(x, y); }
  void fill(P v) { std::fill(data.begin(), data.end(), v); }
};

using ImageF = Image<float>;         ///< colours in [0, 1]
using Mask = Image<std::uint8_t>;    ///< 0..255; opaque where >= 128 (SPEC §1)
using LabelImage = Image<int>;       ///< per-pixel index, -1 for none


/// Bilinear sample of all channels of `img` at (x, y), clamped to the border.
/// @param out  img.channels values of type S
/// Derivatives with respect to x and y flow through S (the cell is chosen on the value).
template <class S, class P>
void sample_bilinear(const Image<P>& img, const S& x, const S& y, S* out) {
  using std::floor;
  const double vx = value_of(x), vy = value_of(y);
  int x0 = static_cast<int>(floor(vx)), y0 = static_cast<int>(floor(vy));
  // Clamp the cell into the image; outside it the sample is the border value
  // (constant, so its derivative is zero there).
  S fx = x - S(x0), fy = y - S(y0);
  if (x0 < 0) { x0 = 0; fx = S(0); }
  if (y0 < 0) { y0 = 0; fy = S(0); }
  if (x0 >= img.width - 1) { x0 = img.width > 1 ? img.width - 2 : 0; fx = img.width > 1 ? S(1) : S(0); }
  if (y0 >= img.height - 1) { y0 = img.height > 1 ? img.height - 2 : 0; fy = img.height > 1 ? S(1) : S(0); }
  const int x1 = img.width > 1 ? x0 + 1 : x0, y1 = img.height > 1 ? y0 + 1 : y0;
  const P* p00 = img.pixel(x0, y0);
  const P* p10 = img.pixel(x1, y0);
  const P* p01 = img.pixel(x0, y1);
  const P* p11 = img.pixel(x1, y1);
  const S one(1);
  for (int c = 0; c < img.channels; ++c) {
    const S top = S(double(p00[c])) * (one - fx) + S(double(p10[c])) * fx;
    const S bottom = S(double(p01[c])) * (one - fx) + S(double(p11[c])) * fx;
    out[c] = top * (one - fy) + bottom * fy;
  }
}

/// Whether a mask pixel is opaque (alpha >= 128, SPEC §1).
inline bool opaque(const Mask& alpha, int x, int y) { return alpha(x, y) >= 128; }

}  // namespace lpuppet
// ---- end lpuppet/core/image.hpp ----

namespace lpuppet {

/// @param sigma  standard deviation in pixels (≤ 0: a copy)
inline ImageF gaussian_blur(const ImageF& in, double sigma) {
  if (sigma <= 0 || in.empty()) return in;
  const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
  std::vector<float> k(2 * r + 1);
  double sum = 0;
  for (int i = -r; i <= r; ++i) sum += k[i + r] = static_cast<float>(std::exp(-0.5 * i * i / (sigma * sigma)));
  for (float& v : k) v = static_cast<float>(v / sum);
  ImageF tmp(in.width, in.height, in.channels), out(in.width, in.height, in.channels);
  for (int y = 0; y < in.height; ++y)
    for (int x = 0; x < in.width; ++x)
      for (int c = 0; c < in.channels; ++c) {
        float s = 0;
        for (int i = -r; i <= r; ++i) s += k[i + r] * in(std::clamp(x + i, 0, in.width - 1), y, c);
        tmp(x, y, c) = s;
      }
  for (int y = 0; y < in.height; ++y)
    for (int x = 0; x < in.width; ++x)
      for (int c = 0; c < in.channels; ++c) {
        float s = 0;
        for (int i = -r; i <= r; ++i) s += k[i + r] * tmp(x, std::clamp(y + i, 0, in.height - 1), c);
        out(x, y, c) = s;
      }
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/core/filter.hpp ----
// ---- begin lpuppet/core/geometry.hpp ----
/// @file geometry.hpp
/// 2-D rotations and points, templated on the scalar. R(θ) = [cos −sin; sin cos]
/// applied to (x, y) with y down: a positive θ turns clockwise on screen (SPEC §1).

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
// ---- end lpuppet/core/geometry.hpp ----
// ---- begin lpuppet/core/parallel.hpp ----
/// @file parallel.hpp
/// parallel_for over a fixed number of chunks: the split of work does not
/// depend on the thread count, so results that are combined chunk by chunk in
/// order are the same on any number of threads.
#include <atomic>
#include <exception>
#include <thread>

namespace lpuppet {

/// Calls body(chunk) for chunk = 0..chunks-1 on up to `threads` threads.
/// An exception thrown by a body is rethrown on the calling thread.
template <class Body>
void parallel_for_chunks(int chunks, int threads, Body&& body) {
  threads = std::max(1, std::min(threads, chunks));
  if (threads == 1) {
    for (int c = 0; c < chunks; ++c) body(c);
    return;
  }
  std::atomic<int> next{0};
  std::exception_ptr error;
  std::atomic<bool> failed{false};
  auto worker = [&] {
    for (int c = next++; c < chunks && !failed; c = next++) {
      try {
        body(c);
      } catch (...) {
        if (!failed.exchange(true)) error = std::current_exception();
      }
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(threads - 1));
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (std::thread& t : pool) t.join();
  if (error) std::rethrow_exception(error);
}

}  // namespace lpuppet
// ---- end lpuppet/core/parallel.hpp ----

// model: the puppet, its meshes, weights and skinning (SPEC §1)
// ---- begin lpuppet/model/build.hpp ----
/// @file build.hpp
/// Builds what a puppet derives from its layers: per layer a mesh over the
/// opaque pixels plus margin (handles as vertices), skinning weights (one
/// handle: rigid; several: bounded biharmonic weights), and the centroid of
/// the global scale (SPEC §1).
// ---- begin lpuppet/model/puppet.hpp ----
/// @file puppet.hpp
/// The puppet (SPEC §1): a tree of layers, each with texture and alpha in
/// reference-frame pixels, a depth (smaller is nearer), handles, joints to its
/// parent, a mesh and skinning weights.

// ---- begin lpuppet/model/mesh.hpp ----
/// @file mesh.hpp
/// A 2-D triangle mesh (libigl layout) and point location on it.


namespace lpuppet {

/// V: #V by 2 rest positions in reference pixels (also the texture coordinates);
/// F: #F by 3 vertex indices, every face with orient2d(a, b, c) > 0.
struct Mesh {
  Eigen::MatrixX2d V;
  Eigen::MatrixX3i F;
  int vertex_count() const { return static_cast<int>(V.rows()); }
  int face_count() const { return static_cast<int>(F.rows()); }
  Vec2d vertex(int i) const { return V.row(i).transpose(); }
};

/// Barycentric coordinates of p in triangle (a, b, c); they may be negative
/// (the affine extension of the triangle outside it).
inline Eigen::Vector3d barycentric(const Vec2d& p, const Vec2d& a, const Vec2d& b, const Vec2d& c) {
  const double d = orient2d<double>(a, b, c);
  if (std::abs(d) < 1e-300) return Eigen::Vector3d(1.0 / 3, 1.0 / 3, 1.0 / 3);
  const double l0 = orient2d<double>(p, b, c) / d;
  const double l1 = orient2d<double>(a, p, c) / d;
  return Eigen::Vector3d(l0, l1, 1.0 - l0 - l1);
}

/// Squared distance from p to the closed triangle (a, b, c).
inline double distance2_to_triangle(const Vec2d& p, const Vec2d& a, const Vec2d& b, const Vec2d& c) {
  const Eigen::Vector3d l = barycentric(p, a, b, c);
  if (l.minCoeff() >= 0) return 0.0;
  auto seg = [&](const Vec2d& u, const Vec2d& v) {
    const Vec2d e = v - u;
    const double n = e.squaredNorm();
    const double t = n > 0 ? std::clamp((p - u).dot(e) / n, 0.0, 1.0) : 0.0;
    return (u + t * e - p).squaredNorm();
  };
  return std::min({seg(a, b), seg(b, c), seg(c, a)});
}

/// Where a reference point sits on a mesh: a face and barycentric coordinates.
struct MeshPoint {
  int face = -1;
  Eigen::Vector3d bary = Eigen::Vector3d::Zero();
  bool inside = false;  ///< false: the affine extension of the nearest face (SPEC §1)
};

/// Point location by a uniform grid over face bounding boxes. For a point off
/// the mesh, the nearest face (SPEC §1: its affine extension).
class MeshLocator {
 public:
  MeshLocator() = default;
  explicit MeshLocator(const Mesh& mesh, double cell = 0) : mesh_(&mesh) {
    if (mesh.face_count() == 0) return;
    lo_ = mesh.V.colwise().minCoeff().transpose();
    const Vec2d hi = mesh.V.colwise().maxCoeff().transpose();
    if (cell <= 0) {
      double mean_edge = 0;
      for (int f = 0; f < mesh.face_count(); ++f)
        mean_edge += (mesh.vertex(mesh.F(f, 0)) - mesh.vertex(mesh.F(f, 1))).norm();
      cell = std::max(1.0, 2.0 * mean_edge / mesh.face_count());
    }
    cell_ = cell;
    nx_ = std::max(1, static_cast<int>(std::ceil((hi.x() - lo_.x()) / cell_)) + 1);
    ny_ = std::max(1, static_cast<int>(std::ceil((hi.y() - lo_.y()) / cell_)) + 1);
    cells_.assign(static_cast<std::size_t>(nx_) * ny_, {});
    for (int f = 0; f < mesh.face_count(); ++f) {
      Vec2d bmin = mesh.vertex(mesh.F(f, 0)), bmax = bmin;
      for (int k = 1; k < 3; ++k) {
        bmin = bmin.cwiseMin(mesh.vertex(mesh.F(f, k)));
        bmax = bmax.cwiseMax(mesh.vertex(mesh.F(f, k)));
      }
      const int x0 = cx(bmin.x()), x1 = cx(bmax.x()), y0 = cy(bmin.y()), y1 = cy(bmax.y());
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) cells_[static_cast<std::size_t>(y) * nx_ + x].push_back(f);
    }
  }

  /// @param p  a reference point (pixels)
  MeshPoint locate(const Vec2d& p) const {
    MeshPoint out;
    if (!mesh_ || mesh_->face_count() == 0) return out;
    const int x = cx(p.x()), y = cy(p.y());
    const bool in_grid = p.x() >= lo_.x() - cell_ && p.y() >= lo_.y() - cell_ &&
                         p.x() <= lo_.x() + nx_ * cell_ && p.y() <= lo_.y() + ny_ * cell_;
    if (in_grid) {
      for (int f : cells_[static_cast<std::size_t>(y) * nx_ + x]) {
        const Eigen::Vector3d l = bary(f, p);
        if (l.minCoeff() >= -1e-12) {
          out.face = f;
          out.bary = l;
          out.inside = true;
          return out;
        }
      }
    }
    // Off the mesh: search rings of cells outward for the nearest face.
    double best = std::numeric_limits<double>::infinity();
    const int max_ring = std::max(nx_, ny_) + 1;
    for (int r = 0; r <= max_ring; ++r) {
      for (int yy = y - r; yy <= y + r; ++yy)
        for (int xx = x - r; xx <= x + r; ++xx) {
          if (std::max(std::abs(xx - x), std::abs(yy - y)) != r) continue;
          if (xx < 0 || yy < 0 || xx >= nx_ || yy >= ny_) continue;
          for (int f : cells_[static_cast<std::size_t>(yy) * nx_ + xx]) {
            const double d = distance2_to_triangle(p, v(f, 0), v(f, 1), v(f, 2));
            if (d < best) {
              best = d;
              out.face = f;
            }
          }
        }
      // Faces within ring r are at least (r - 1) cells away from p's cell border.
      if (out.face >= 0 && best <= (r * cell_) * (r * cell_)) break;
    }
    if (out.face >= 0) out.bary = bary(out.face, p);
    return out;
  }

  const Mesh* mesh() const { return mesh_; }

 private:
  Vec2d v(int f, int k) const { return mesh_->vertex(mesh_->F(f, k)); }
  Eigen::Vector3d bary(int f, const Vec2d& p) const { return barycentric(p, v(f, 0), v(f, 1), v(f, 2)); }
  int cx(double x) const { return std::clamp(static_cast<int>(std::floor((x - lo_.x()) / cell_)), 0, nx_ - 1); }
  int cy(double y) const { return std::clamp(static_cast<int>(std::floor((y - lo_.y()) / cell_)), 0, ny_ - 1); }

  const Mesh* mesh_ = nullptr;
  Vec2d lo_ = Vec2d::Zero();
  double cell_ = 1;
  int nx_ = 0, ny_ = 0;
  std::vector<std::vector<int>> cells_;
};

}  // namespace lpuppet
// ---- end lpuppet/model/mesh.hpp ----

namespace lpuppet {

enum class JointType { hinge, welded };

inline const char* to_string(JointType t) { return t == JointType::hinge ? "hinge" : "welded"; }

/// A joint of a layer to its parent: a reference point followed on both layers.
struct Joint {
  Vec2d at = Vec2d::Zero();
  JointType type = JointType::hinge;
};

struct Layer {
  std::string name;
  std::string image;              ///< file name of its PNG inside the puppet folder
  int depth = 0;                  ///< smaller is nearer the viewer
  int parent = -1;                ///< index into Puppet::layers, -1 for the root
  std::vector<Vec2d> handles;     ///< rest positions h_i
  std::vector<Joint> joints;      ///< joints to the parent

  ImageF texture;                 ///< RGB in [0, 1], reference frame size
  Mask alpha;                     ///< 0..255, reference frame size
  Mask textured;                  ///< 255 where the texture is known (opaque or completed)

  Mesh mesh;                      ///< covers the opaque pixels plus a transparent margin
  std::vector<int> handle_vertex; ///< mesh vertex of each handle
  Eigen::MatrixXd weights;        ///< #V by #handles, rows sum to one (BBW, SPEC §1)

  int handle_count() const { return static_cast<int>(handles.size()); }
  int parameter_count() const { return 3 * handle_count(); }
};

struct Puppet {
  int width = 0;                  ///< reference frame size
  int height = 0;
  std::vector<Layer> layers;
  Vec2d centroid = Vec2d::Zero(); ///< centre of the global scale (SPEC §1)

  int layer_count() const { return static_cast<int>(layers.size()); }
  int find_layer(const std::string& name) const {
    for (int i = 0; i < layer_count(); ++i)
      if (layers[i].name == name) return i;
    return -1;
  }
  int root() const {
    for (int i = 0; i < layer_count(); ++i)
      if (layers[i].parent < 0) return i;
    return -1;
  }
  /// Layers in tree order: every parent before its children (breadth first from the root).
  std::vector<int> tree_order() const {
    std::vector<int> order;
    for (int i = 0; i < layer_count(); ++i)
      if (layers[i].parent < 0) order.push_back(i);
    for (std::size_t k = 0; k < order.size(); ++k)
      for (int i = 0; i < layer_count(); ++i)
        if (layers[i].parent == order[k]) order.push_back(i);
    return order;
  }
  /// Layers from back (largest depth) to front; ties by index.
  std::vector<int> back_to_front() const {
    std::vector<int> order(layers.size());
    for (int i = 0; i < layer_count(); ++i) order[i] = i;
    std::stable_sort(order.begin(), order.end(),
                     [&](int a, int b) { return layers[a].depth > layers[b].depth; });
    return order;
  }
};

/// Centroid of all opaque pixels of all layers (the centre of the global scale).
inline Vec2d opaque_centroid(const Puppet& p) {
  Vec2d sum = Vec2d::Zero();
  double n = 0;
  for (const Layer& l : p.layers)
    for (int y = 0; y < l.alpha.height; ++y)
      for (int x = 0; x < l.alpha.width; ++x)
        if (opaque(l.alpha, x, y)) {
          sum += Vec2d(x, y);
          n += 1;
        }
  return n > 0 ? Vec2d(sum / n) : Vec2d(0.5 * (p.width - 1), 0.5 * (p.height - 1));
}

}  // namespace lpuppet
// ---- end lpuppet/model/puppet.hpp ----
// ---- begin lpuppet/model/triangulate.hpp ----
/// @file triangulate.hpp
/// Self-written layer mesher (SPEC §1 "Meshing"): the opaque pixels dilated by
/// a margin, the region's boundary traced (marching squares) and simplified
/// (Douglas–Peucker), then Ruppert's Delaunay refinement of that PSLG:
/// Bowyer–Watson insertion, encroached subsegments split (concentric shells
/// around input vertices), circumcentres of bad or too-large triangles inserted.
#include <opencv2/imgproc.hpp>

#include <array>
#include <deque>
#include <sstream>


namespace lpuppet {

struct TriangulateOptions {
  /// transparent margin around the opaque pixels: fraction of the layer's
  /// opaque bounding-box diagonal (SPEC §1); at least 3 px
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
/// clipped to the image (SPEC §1: the margin is where the texture can grow).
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

/// Meshes a layer (SPEC §1): the region is its opaque pixels dilated by the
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
// ---- end lpuppet/model/triangulate.hpp ----
// ---- begin lpuppet/model/weights.hpp ----
/// @file weights.hpp
/// Skinning weights of a layer (SPEC §1): bounded biharmonic weights
/// (Jacobson, Baran, Popović, Sorkine: "Bounded Biharmonic Weights for
/// Real-Time Deformation", SIGGRAPH 2011) on a 2-D triangle mesh, with the
/// cotangent Laplacian and lumped mass they are built from. libigl layout:
/// V #V by 2 positions, F #F by 3 vertex indices.
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <cstddef>
#include <numeric>

namespace lpuppet {

namespace bbw_detail {

/// Whether face f is too thin to carry cotangent weights: twice its area is
/// below 1e-12 times its longest squared edge (a 20°-quality mesh never is).
/// @param cross  twice the signed area of the face
inline bool degenerate_face(double cross, double e0, double e1, double e2) {
  return !(std::abs(cross) > 1e-12 * std::max({e0, e1, e2}));
}

/// The corners of face f of V and its doubled area, for the functions below.
template <class DV, class DF>
bool face_geometry(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F, Eigen::Index f,
                   int idx[3], double p[3][2], double& cross) {
  for (int k = 0; k < 3; ++k) {
    idx[k] = static_cast<int>(F(f, k));
    p[k][0] = static_cast<double>(V(idx[k], 0));
    p[k][1] = static_cast<double>(V(idx[k], 1));
  }
  cross = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]);
  auto sq = [&](int a, int b) {
    const double dx = p[a][0] - p[b][0], dy = p[a][1] - p[b][1];
    return dx * dx + dy * dy;
  };
  return !degenerate_face(cross, sq(0, 1), sq(1, 2), sq(2, 0));
}

/// Union-find with path halving; the representative of a set is its smallest
/// element, so labels are deterministic.
struct DisjointSets {
  std::vector<int> parent;
  explicit DisjointSets(int n) : parent(static_cast<std::size_t>(n)) { std::iota(parent.begin(), parent.end(), 0); }
  int find(int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  void unite(int a, int b) {
    a = find(a);
    b = find(b);
    if (a == b) return;
    if (a < b) std::swap(a, b);
    parent[a] = b;
  }
};

}  // namespace bbw_detail

/// Cotangent Laplacian of a 2-D triangle mesh (libigl's sign convention):
/// L_ij = ½ (cot α_ij + cot β_ij) for an edge ij (α, β the angles opposite it),
/// L_ii = −Σ_j L_ij. L is symmetric and NEGATIVE semi-definite (−L is the P1
/// finite-element stiffness matrix), its rows sum to zero and L·(any affine
/// function) vanishes at interior vertices. Degenerate faces (see
/// bbw_detail::degenerate_face) contribute nothing; face orientation does not matter.
/// @param V  #V by 2 vertex positions
/// @param F  #F by 3 vertex indices into V
/// @param L  output: #V by #V
template <class DV, class DF>
void cotangent_laplacian(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F,
                         Eigen::SparseMatrix<double>& L) {
  const Eigen::Index nv = V.rows();
  std::vector<Eigen::Triplet<double>> t;
  t.reserve(static_cast<std::size_t>(F.rows()) * 12);
  for (Eigen::Index f = 0; f < F.rows(); ++f) {
    int idx[3];
    double p[3][2], cross;
    if (!bbw_detail::face_geometry(V, F, f, idx, p, cross)) continue;
    const double inv2a = 1.0 / std::abs(cross);
    for (int k = 0; k < 3; ++k) {
      // Corner k, opposite edge (i, j): cot = (e_ki · e_kj) / |e_ki × e_kj|.
      const int i = (k + 1) % 3, j = (k + 2) % 3;
      const double ax = p[i][0] - p[k][0], ay = p[i][1] - p[k][1];
      const double bx = p[j][0] - p[k][0], by = p[j][1] - p[k][1];
      const double w = 0.5 * (ax * bx + ay * by) * inv2a;
      t.emplace_back(idx[i], idx[j], w);
      t.emplace_back(idx[j], idx[i], w);
      t.emplace_back(idx[i], idx[i], -w);
      t.emplace_back(idx[j], idx[j], -w);
    }
  }
  L.resize(nv, nv);
  L.setFromTriplets(t.begin(), t.end());
}

/// Lumped (barycentric) mass: each vertex gets one third of the area of every
/// face around it, so M sums to the mesh area. Degenerate faces count zero;
/// a vertex in no face gets zero.
/// @param V  #V by 2 vertex positions
/// @param F  #F by 3 vertex indices into V
/// @param M  output: #V masses (areas)
template <class DV, class DF>
void lumped_mass(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F, Eigen::VectorXd& M) {
  M = Eigen::VectorXd::Zero(V.rows());
  for (Eigen::Index f = 0; f < F.rows(); ++f) {
    int idx[3];
    double p[3][2], cross;
    if (!bbw_detail::face_geometry(V, F, f, idx, p, cross)) continue;
    const double third = std::abs(cross) / 6.0;
    for (int k = 0; k < 3; ++k) M(idx[k]) += third;
  }
}

/// Options of bounded_biharmonic_weights.
struct BBWOptions {
  int max_active_set_iterations = 60;  ///< per handle; then the iterate is clamped to [0, 1]
  double tolerance = 1e-9;             ///< bound violation (and relative multiplier sign) tolerance
};

namespace bbw_detail {
/// Active-set solve of min ½ xᵀKx − rᵀx subject to 0 ≤ x ≤ 1 (Jacobson et al.
/// 2011 solve the same QP with MOSEK; this follows libigl's active_set): solve
/// with the active bounds as equalities, add the violated bounds, release the
/// active bounds whose multiplier has the wrong sign, until nothing changes.
/// K is symmetric positive definite. Each subproblem is the principal block
/// K_II of the inactive variables, eliminated in `order` (the fill-reducing
/// order of all of K, computed once: the order it induces on a subset fills
/// no more than K's own factor restricted to it, so no per-iteration AMD).
/// @param order  the variables in elimination order (a permutation of 0..n−1)
/// @param fixed  n flags: variables held at 0 throughout (other mesh components,
///               decoupled from this problem since K is block-diagonal)
/// @param x      in: the unconstrained minimiser (warm start: its bound
///               violations are the first active set); out: the solution,
///               clamped to [0, 1]
/// @return false if a factorisation fails
inline bool bounded_qp(const Eigen::SparseMatrix<double>& K, const Eigen::VectorXd& r, const std::vector<int>& order,
                       const std::vector<char>& fixed, const BBWOptions& options, Eigen::VectorXd& x) {
  using SpMat = Eigen::SparseMatrix<double>;
  const int n = static_cast<int>(K.rows());
  const double tol = options.tolerance;
  // Multipliers are gradients of the quadratic: compare them on K's scale.
  const double gtol = tol * std::max(1e-300, K.diagonal().cwiseAbs().maxCoeff());
  // −1 at 0, +1 at 1, 0 free, 2 fixed at 0
  std::vector<signed char> state(static_cast<std::size_t>(n), 0);
  bool any = false;
  for (int k = 0; k < n; ++k) {
    if (fixed[k]) state[k] = 2, x(k) = 0.0;
    else if (x(k) < -tol) state[k] = -1, any = true;
    else if (x(k) > 1 + tol) state[k] = 1, any = true;
  }
  Eigen::SimplicialLDLT<SpMat, Eigen::Upper, Eigen::NaturalOrdering<int>> solver;
  std::vector<int> sub(static_cast<std::size_t>(n), -1), inactive, outer;
  SpMat A;
  Eigen::VectorXd b, y, g(n);
  for (int it = 0; any && it < options.max_active_set_iterations; ++it) {
    // Equality-constrained subproblem: K_II x_I = r_I − K_IU 1 (U: active at 1).
    inactive.clear();
    for (int v : order)
      if (state[v] == 0) sub[v] = static_cast<int>(inactive.size()), inactive.push_back(v);
      else sub[v] = -1;
    const int m = static_cast<int>(inactive.size());
    if (m > 0) {
      // Upper triangle of K_II in compressed columns, assembled directly: entry
      // (c, j), c ≤ j, is appended to column j while c ascends, so rows come sorted.
      outer.assign(static_cast<std::size_t>(m) + 1, 0);
      for (int c = 0; c < m; ++c)
        for (SpMat::InnerIterator e(K, inactive[c]); e; ++e)
          if (sub[e.row()] >= c) ++outer[static_cast<std::size_t>(sub[e.row()]) + 1];
      for (int j = 0; j < m; ++j) outer[j + 1] += outer[j];
      A.resize(m, m);
      A.resizeNonZeros(outer[m]);
      std::copy(outer.begin(), outer.end(), A.outerIndexPtr());
      b.resize(m);
      for (int c = 0; c < m; ++c) {
        b(c) = r(inactive[c]);
        for (SpMat::InnerIterator e(K, inactive[c]); e; ++e) {
          const int i = static_cast<int>(e.row());
          if (sub[i] >= c) {
            const int q = outer[sub[i]]++;
            A.innerIndexPtr()[q] = c;
            A.valuePtr()[q] = e.value();
          } else if (state[i] == 1) {
            b(c) -= e.value();
          }
        }
      }
      solver.compute(A);  // natural (pre-applied) order: a cheap symbolic pass
      if (solver.info() != Eigen::Success) return false;
      y = solver.solve(b);
      if (solver.info() != Eigen::Success || !y.allFinite()) return false;
    }
    for (int v = 0; v < n; ++v) x(v) = state[v] == 0 ? y(sub[v]) : (state[v] == 1 ? 1.0 : 0.0);
    g.noalias() = K * x - r;  // gradient; at an active bound it is the multiplier
    bool changed = false;
    for (int k = 0; k < n; ++k) {
      signed char& s = state[k];
      if (s == 0) {
        if (x(k) < -tol) s = -1, changed = true;         // add violated lower bound
        else if (x(k) > 1 + tol) s = 1, changed = true;  // add violated upper bound
      } else if ((s == -1 && g(k) < -gtol) || (s == 1 && g(k) > gtol)) {
        s = 0, changed = true;  // wrong-sign multiplier: the bound holds x back, release it
      }
    }
    if (!changed) break;
  }
  x = x.cwiseMax(0.0).cwiseMin(1.0);
  return true;
}

}  // namespace bbw_detail

/// Bounded biharmonic weights (Jacobson et al. 2011; SPEC §1): for each handle i,
/// w_i minimises ½ wᵀ L M⁻¹ L w (L: cotangent_laplacian, M: lumped_mass) subject
/// to w_i(h_j) = δ_ij and 0 ≤ w_i ≤ 1, by an active-set QP warm-started from the
/// unconstrained biharmonic solution; then every row is normalised to sum to one.
/// Per connected component of the mesh (vertices joined by non-degenerate faces):
/// with two or more handles, the QP above; with exactly one handle, w = 1 for it
/// (rigid); with none, w = 1 for the Euclidean-nearest handle (lowest index on a
/// tie) — there the QP would be singular. One handle: W ≡ 1. Deterministic.
/// @param V                #V by 2 rest positions
/// @param F                #F by 3 vertex indices into V
/// @param handle_vertices  #H distinct vertex indices, the handles
/// @param W                output: #V by #H weights, 0 ≤ w ≤ 1, rows summing to one,
///                         W(handle_vertices[j], i) = δ_ij
/// @param options          active-set iteration limit and tolerance
/// @return false if it cannot produce valid weights: no handle, a handle or face
///         index out of range, two handles on one vertex, non-finite positions,
///         or a failed factorisation
template <class DV, class DF, class DW>
bool bounded_biharmonic_weights(const Eigen::MatrixBase<DV>& V, const Eigen::MatrixBase<DF>& F,
                                const std::vector<int>& handle_vertices, Eigen::PlainObjectBase<DW>& W,
                                const BBWOptions& options = {}) {
  using SpMat = Eigen::SparseMatrix<double>;
  const int nv = static_cast<int>(V.rows());
  const int nh = static_cast<int>(handle_vertices.size());
  if (nh == 0 || V.cols() < 2 || F.cols() != 3) return false;
  for (Eigen::Index f = 0; f < F.rows(); ++f)
    for (int k = 0; k < 3; ++k)
      if (F(f, k) < 0 || F(f, k) >= nv) return false;
  for (int i = 0; i < nv; ++i)
    if (!std::isfinite(static_cast<double>(V(i, 0))) || !std::isfinite(static_cast<double>(V(i, 1)))) return false;
  std::vector<int> handle_of(static_cast<std::size_t>(nv), -1);  // vertex -> handle, or −1
  for (int j = 0; j < nh; ++j) {
    const int h = handle_vertices[j];
    if (h < 0 || h >= nv || handle_of[h] >= 0) return false;
    handle_of[h] = j;
  }
  W.setZero(nv, nh);
  if (nh == 1) {
    W.setOnes(nv, 1);
    return true;
  }

  // Components through the faces the Laplacian sees (non-degenerate ones): on
  // each, L's null space is the constants, so Q_ff below is definite once a
  // component holds a fixed value.
  bbw_detail::DisjointSets sets(nv);
  for (Eigen::Index f = 0; f < F.rows(); ++f) {
    int idx[3];
    double p[3][2], cross;
    if (!bbw_detail::face_geometry(V, F, f, idx, p, cross)) continue;
    sets.unite(idx[0], idx[1]);
    sets.unite(idx[1], idx[2]);
  }
  std::vector<int> handles_in(static_cast<std::size_t>(nv), 0), first_handle(static_cast<std::size_t>(nv), -1);
  for (int j = 0; j < nh; ++j) {
    const int c = sets.find(handle_vertices[j]);
    if (handles_in[c]++ == 0) first_handle[c] = j;
  }
  // The Euclidean-nearest handle (lowest index on a tie), if `component` >= 0 among its handles.
  auto nearest_handle = [&](int v, int component) {
    int best = 0;
    double bd = std::numeric_limits<double>::infinity();
    for (int j = 0; j < nh; ++j) {
      if (component >= 0 && sets.find(handle_vertices[j]) != component) continue;
      const double dx = static_cast<double>(V(v, 0)) - static_cast<double>(V(handle_vertices[j], 0));
      const double dy = static_cast<double>(V(v, 1)) - static_cast<double>(V(handle_vertices[j], 1));
      const double d = dx * dx + dy * dy;
      if (d < bd) bd = d, best = j;
    }
    return best;
  };

  // QP variables: the non-handle vertices of components with ≥ 2 handles.
  std::vector<int> free_index(static_cast<std::size_t>(nv), -1), free_vertex;
  bool qp_needed = false;
  for (int v = 0; v < nv; ++v) {
    const int c = sets.find(v);
    if (handle_of[v] >= 0) {
      W(v, handle_of[v]) = 1.0;
      qp_needed = qp_needed || handles_in[c] >= 2;
    } else if (handles_in[c] == 0) {
      W(v, nearest_handle(v, -1)) = 1.0;
    } else if (handles_in[c] == 1) {
      W(v, first_handle[c]) = 1.0;
    } else {
      free_index[v] = static_cast<int>(free_vertex.size());
      free_vertex.push_back(v);
    }
  }
  const int nf = static_cast<int>(free_vertex.size());
  if (!qp_needed || nf == 0) return true;

  // Q = L M⁻¹ L (Jacobson et al. 2011 Eq. 4, the discrete biharmonic energy).
  SpMat L;
  cotangent_laplacian(V, F, L);
  Eigen::VectorXd M;
  lumped_mass(V, F, M);
  Eigen::VectorXd Minv(nv);
  for (int v = 0; v < nv; ++v) Minv(v) = M(v) > 0 ? 1.0 / M(v) : 0.0;  // M = 0 only where L's row is 0
  const SpMat Q = (L * Minv.asDiagonal() * L).pruned();

  // Split Q into K = Q_ff and, per handle, r_i = −Q(free, h_i) (w_b = e_i).
  std::vector<Eigen::Triplet<double>> kt;
  kt.reserve(static_cast<std::size_t>(Q.nonZeros()));
  Eigen::MatrixXd R = Eigen::MatrixXd::Zero(nf, nh);
  for (int v = 0; v < nv; ++v) {
    for (SpMat::InnerIterator it(Q, v); it; ++it) {
      const int fi = free_index[it.row()];
      if (fi < 0) continue;
      if (free_index[v] >= 0) kt.emplace_back(fi, free_index[v], it.value());
      else if (handle_of[v] >= 0) R(fi, handle_of[v]) = -it.value();
    }
  }
  SpMat K(nf, nf);
  K.setFromTriplets(kt.begin(), kt.end());
  K.makeCompressed();

  // One fill-reducing (AMD) ordering for every solve: the unconstrained
  // biharmonic solutions (the warm starts) use it directly, the active-set
  // subproblems the order it induces on their free variables.
  Eigen::SimplicialLDLT<SpMat> solver;
  solver.analyzePattern(K);
  solver.factorize(K);
  if (solver.info() != Eigen::Success) return false;
  Eigen::MatrixXd X = solver.solve(R);
  if (solver.info() != Eigen::Success || !X.allFinite()) return false;

  // Elimination order of K for the active-set subproblems (P maps a variable to its position).
  std::vector<int> order(static_cast<std::size_t>(nf));
  for (int k = 0; k < nf; ++k) order[solver.permutationP().indices()(k)] = k;

  Eigen::VectorXd x, r;
  std::vector<char> fixed(static_cast<std::size_t>(nf));
  for (int i = 0; i < nh; ++i) {
    const int c = sets.find(handle_vertices[i]);
    if (handles_in[c] < 2) continue;  // rigid component: done above, zero elsewhere
    for (int k = 0; k < nf; ++k) fixed[k] = sets.find(free_vertex[k]) != c;
    x = X.col(i);
    r = R.col(i);
    if (!bbw_detail::bounded_qp(K, r, order, fixed, options, x)) return false;
    for (int k = 0; k < nf; ++k) W(free_vertex[k], i) = x(k);
  }

  // Partition of unity (SPEC §1: normalised after the QP). A row clamped to all
  // zeros (not seen in practice) falls back to the nearest handle of its component.
  for (int k = 0; k < nf; ++k) {
    const int v = free_vertex[k];
    const double s = W.row(v).sum();
    if (s > 1e-12) {
      W.row(v) /= s;
    } else {
      W.row(v).setZero();
      W(v, nearest_handle(v, sets.find(v))) = 1.0;
    }
  }
  return true;
}

}  // namespace lpuppet
// ---- end lpuppet/model/weights.hpp ----

namespace lpuppet {

struct BuildOptions {
  TriangulateOptions mesh;
  BBWOptions weights;
};

/// Meshes one layer and computes its weights. Throws lpuppet::Error naming the layer.
inline void build_layer(Layer& layer, const BuildOptions& options = {}) {
  triangulate_layer(layer.alpha, layer.handles, options.mesh, layer.mesh, layer.handle_vertex);
  if (layer.handle_count() <= 1) {
    layer.weights = Eigen::MatrixXd::Ones(layer.mesh.vertex_count(), layer.handle_count());
  } else if (!bounded_biharmonic_weights(layer.mesh.V, layer.mesh.F, layer.handle_vertex, layer.weights,
                                         options.weights)) {
    throw Error(layer.image, "could not compute skinning weights for layer '" + layer.name + "'");
  }
  if (layer.textured.empty()) {
    layer.textured = Mask(layer.alpha.width, layer.alpha.height, 1, 0);
    for (std::size_t i = 0; i < layer.alpha.data.size(); ++i) layer.textured.data[i] = layer.alpha.data[i] >= 128 ? 255 : 0;
  }
}

/// Builds every layer and sets the centroid.
inline void build_puppet(Puppet& puppet, const BuildOptions& options = {}) {
  for (Layer& l : puppet.layers) build_layer(l, options);
  puppet.centroid = opaque_centroid(puppet);
}

}  // namespace lpuppet
// ---- end lpuppet/model/build.hpp ----
// ---- begin lpuppet/model/lbs.hpp ----
/// @file lbs.hpp
/// Linear blend skinning P(Θ, x) (SPEC §1), templated on the scalar so that
/// dual numbers flow through it:
///   T_i(x) = R(θ_i)(x − h_i) + h_i + t_i,   x' = Σ_i w_i(x) T_i(x),
/// then the global scale x'' = c + s (x' − c).

// ---- begin lpuppet/model/pose.hpp ----
/// @file pose.hpp
/// Θ: per layer, [θ, tx, ty] for each handle (SPEC §1), and the global scale s.


namespace lpuppet {

struct Pose {
  double scale = 1.0;                  ///< global scale s about Puppet::centroid
  std::vector<Eigen::VectorXd> layers; ///< per layer, 3 * #handles: θ0, tx0, ty0, θ1, ...

  /// The reference pose: every handle at rest, s = 1.
  static Pose reference(const Puppet& p) {
    Pose pose;
    pose.layers.reserve(p.layers.size());
    for (const Layer& l : p.layers) pose.layers.push_back(Eigen::VectorXd::Zero(l.parameter_count()));
    return pose;
  }
  bool fits(const Puppet& p) const {
    if (layers.size() != p.layers.size()) return false;
    for (std::size_t i = 0; i < layers.size(); ++i)
      if (layers[i].size() != p.layers[i].parameter_count()) return false;
    return true;
  }
};

}  // namespace lpuppet
// ---- end lpuppet/model/pose.hpp ----

namespace lpuppet {

/// T_i(x) for one handle. @param params  θ, tx, ty of the handle
template <class T>
Vec2<T> handle_transform(const T* params, const Vec2d& handle, const Vec2<T>& x) {
  const Vec2<T> h = handle.cast<T>();
  return rotate<T>(params[0], x - h) + h + Vec2<T>(params[1], params[2]);
}

/// x' = Σ_i w_i T_i(x) for a point with known weights.
/// @param params   3 * #handles parameters of the layer
/// @param weights  #handles weights of the point, summing to one
template <class T, class DerivedW>
Vec2<T> blend(const T* params, const std::vector<Vec2d>& handles, const Eigen::MatrixBase<DerivedW>& weights,
              const Vec2d& x) {
  Vec2<T> out(T(0), T(0));
  const Vec2<T> xt = x.cast<T>();
  for (std::size_t i = 0; i < handles.size(); ++i) {
    const double w = weights(static_cast<Eigen::Index>(i));
    if (w == 0.0) continue;
    out += T(w) * handle_transform<T>(params + 3 * i, handles[i], xt);
  }
  return out;
}

/// Skinned positions of all mesh vertices of a layer.
/// @param params  3 * #handles
/// @param out     #V by 2
template <class T>
void skin_vertices(const Layer& layer, const T* params, Eigen::Matrix<T, Eigen::Dynamic, 2>& out) {
  const int nv = layer.mesh.vertex_count();
  out.resize(nv, 2);
  for (int v = 0; v < nv; ++v) {
    const Vec2<T> p = blend<T>(params, layer.handles, layer.weights.row(v).transpose(), layer.mesh.vertex(v));
    out(v, 0) = p.x();
    out(v, 1) = p.y();
  }
}

/// Skinned position of a point given by its face and barycentric coordinates
/// (the affine map of that face; for an off-mesh point its extension).
template <class T>
Vec2<T> skin_point(const Layer& layer, const T* params, const MeshPoint& mp) {
  Vec2<T> out(T(0), T(0));
  for (int k = 0; k < 3; ++k) {
    const int v = layer.mesh.F(mp.face, k);
    out += T(mp.bary[k]) * blend<T>(params, layer.handles, layer.weights.row(v).transpose(), layer.mesh.vertex(v));
  }
  return out;
}

/// The global scale about the puppet's centroid: x'' = c + s (x' − c).
template <class T>
Vec2<T> apply_scale(const T& s, const Vec2d& c, const Vec2<T>& x) {
  const Vec2<T> ct = c.cast<T>();
  return ct + s * (x - ct);
}

/// Posed vertices of every layer (double), with the global scale applied.
inline std::vector<Eigen::MatrixX2d> posed_vertices(const Puppet& puppet, const Pose& pose) {
  std::vector<Eigen::MatrixX2d> out(puppet.layers.size());
  for (int l = 0; l < puppet.layer_count(); ++l) {
    Eigen::Matrix<double, Eigen::Dynamic, 2> v;
    skin_vertices<double>(puppet.layers[l], pose.layers[l].data(), v);
    for (int i = 0; i < v.rows(); ++i) {
      const Vec2d p = apply_scale<double>(pose.scale, puppet.centroid, v.row(i).transpose());
      v.row(i) = p.transpose();
    }
    out[l] = v;
  }
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/model/lbs.hpp ----

// render: P(Θ) with the inverse map (SPEC §1)
// ---- begin lpuppet/render/rasterize.hpp ----
/// @file rasterize.hpp
/// Rendering P(Θ) (SPEC §1): layers rasterised from back (largest depth) to
/// front, texture-mapped through the rest/deformed vertex pairs and
/// alpha-composited. Alongside the colour a rendering holds, per output pixel,
/// the visible layer and its reference point (the inverse map P⁻¹).


namespace lpuppet {

struct Rendering {
  ImageF color;        ///< W by H by 3, RGB in [0, 1] (straight, over transparent black)
  Mask alpha;          ///< W by H, composite coverage 0..255
  LabelImage layer;    ///< W by H, front-most layer opaque (alpha >= 128) at the pixel, -1 for none
  ImageF reference;    ///< W by H by 2, reference point of `layer` at the pixel (NaN where none)
};

struct RenderOptions {
  int width = 0;       ///< output size; 0: the puppet's reference size
  int height = 0;
};

namespace detail {

/// Rasterise one triangle: calls shade(x, y, bary) for every pixel centre inside
/// (closed test with a small tolerance; callers keep the first hit per pixel).
template <class Shade>
void rasterize_triangle(const Vec2d& a, const Vec2d& b, const Vec2d& c, int width, int height, Shade&& shade) {
  const double area = orient2d<double>(a, b, c);
  if (!(std::abs(area) > 1e-12)) return;  // degenerate, or NaN
  const double inv = 1.0 / area;
  const int x0 = std::max(0, static_cast<int>(std::ceil(std::min({a.x(), b.x(), c.x()}) - 1e-9)));
  const int x1 = std::min(width - 1, static_cast<int>(std::floor(std::max({a.x(), b.x(), c.x()}) + 1e-9)));
  const int y0 = std::max(0, static_cast<int>(std::ceil(std::min({a.y(), b.y(), c.y()}) - 1e-9)));
  const int y1 = std::min(height - 1, static_cast<int>(std::floor(std::max({a.y(), b.y(), c.y()}) + 1e-9)));
  if (x0 > x1 || y0 > y1) return;
  const double eps = -1e-9;
  // Edge functions are affine in (x, y): step them incrementally along a row.
  const double d0x = (c.y() - b.y()) * inv, d1x = (a.y() - c.y()) * inv;
  for (int y = y0; y <= y1; ++y) {
    const Vec2d p0(x0, y);
    double l0 = orient2d<double>(p0, b, c) * inv;
    double l1 = orient2d<double>(a, p0, c) * inv;
    for (int x = x0; x <= x1; ++x, l0 -= d0x, l1 -= d1x) {
      const double l2 = 1.0 - l0 - l1;
      if (l0 >= eps && l1 >= eps && l2 >= eps) shade(x, y, l0, l1, l2);
    }
  }
}

}  // namespace detail

/// Renders posed vertices (one #V by 2 matrix per layer, output pixels).
inline Rendering render_vertices(const Puppet& puppet, const std::vector<Eigen::MatrixX2d>& posed,
                                 const RenderOptions& options = {}) {
  const int W = options.width > 0 ? options.width : puppet.width;
  const int H = options.height > 0 ? options.height : puppet.height;
  Rendering out;
  out.color = ImageF(W, H, 3, 0.f);
  out.alpha = Mask(W, H, 1, 0);
  out.layer = LabelImage(W, H, 1, -1);
  out.reference = ImageF(W, H, 2, std::numeric_limits<float>::quiet_NaN());
  std::vector<float> coverage(static_cast<std::size_t>(W) * H, 0.f);
  std::vector<int> stamp(static_cast<std::size_t>(W) * H, -1);  // first triangle per pixel per layer
  for (int l : puppet.back_to_front()) {
    const Layer& layer = puppet.layers[l];
    const Eigen::MatrixX2d& P = posed[l];
    const Eigen::MatrixX2d& R = layer.mesh.V;
    for (int f = 0; f < layer.mesh.face_count(); ++f) {
      const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
      const Vec2d a = P.row(i).transpose(), b = P.row(j).transpose(), c = P.row(k).transpose();
      detail::rasterize_triangle(a, b, c, W, H, [&](int x, int y, double l0, double l1, double l2) {
        const std::size_t idx = static_cast<std::size_t>(y) * W + x;
        if (stamp[idx] == l) return;
        stamp[idx] = l;
        const double rx = l0 * R(i, 0) + l1 * R(j, 0) + l2 * R(k, 0);
        const double ry = l0 * R(i, 1) + l1 * R(j, 1) + l2 * R(k, 1);
        if (rx < -0.5 || ry < -0.5 || rx > layer.alpha.width - 0.5 || ry > layer.alpha.height - 0.5) return;
        double a_s;
        sample_bilinear<double>(layer.alpha, rx, ry, &a_s);
        const float alpha = static_cast<float>(a_s / 255.0);
        if (alpha <= 0.f) return;
        double rgb[3];
        sample_bilinear<double>(layer.texture, rx, ry, rgb);
        float* dst = out.color.pixel(x, y);
        for (int ch = 0; ch < 3; ++ch) {
          // Straight alpha "over": C = (a c + (1 − a) A_d C_d) / A
          const float num = alpha * static_cast<float>(rgb[ch]) + (1.f - alpha) * coverage[idx] * dst[ch];
          const float den = alpha + (1.f - alpha) * coverage[idx];
          dst[ch] = den > 0.f ? num / den : 0.f;
        }
        coverage[idx] = alpha + (1.f - alpha) * coverage[idx];
        if (a_s >= 127.5) {
          out.layer(x, y) = l;
          out.reference(x, y, 0) = static_cast<float>(rx);
          out.reference(x, y, 1) = static_cast<float>(ry);
        }
      });
    }
  }
  for (std::size_t i = 0; i < coverage.size(); ++i)
    out.alpha.data[i] = static_cast<std::uint8_t>(std::lround(std::clamp(coverage[i], 0.f, 1.f) * 255.f));
  return out;
}

/// Renders the puppet at a pose (global scale included).
/// @param pose  must fit the puppet (Pose::fits)
inline Rendering render(const Puppet& puppet, const Pose& pose, const RenderOptions& options = {}) {
  return render_vertices(puppet, posed_vertices(puppet, pose), options);
}

/// Composites the reference layers directly (no mesh): what the reference pose
/// must reproduce, and the reference frame f_0 of the pipeline.
inline Rendering composite_reference(const Puppet& puppet) {
  const int W = puppet.width, H = puppet.height;
  Rendering out;
  out.color = ImageF(W, H, 3, 0.f);
  out.alpha = Mask(W, H, 1, 0);
  out.layer = LabelImage(W, H, 1, -1);
  out.reference = ImageF(W, H, 2, std::numeric_limits<float>::quiet_NaN());
  std::vector<float> coverage(static_cast<std::size_t>(W) * H, 0.f);
  for (int l : puppet.back_to_front()) {
    const Layer& layer = puppet.layers[l];
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const std::size_t idx = static_cast<std::size_t>(y) * W + x;
        const float alpha = layer.alpha(x, y) / 255.f;
        if (alpha <= 0.f) continue;
        float* dst = out.color.pixel(x, y);
        const float* src = layer.texture.pixel(x, y);
        for (int ch = 0; ch < 3; ++ch) {
          const float num = alpha * src[ch] + (1.f - alpha) * coverage[idx] * dst[ch];
          const float den = alpha + (1.f - alpha) * coverage[idx];
          dst[ch] = den > 0.f ? num / den : 0.f;
        }
        coverage[idx] = alpha + (1.f - alpha) * coverage[idx];
        if (layer.alpha(x, y) >= 128) {
          out.layer(x, y) = l;
          out.reference(x, y, 0) = static_cast<float>(x);
          out.reference(x, y, 1) = static_cast<float>(y);
        }
      }
  }
  for (std::size_t i = 0; i < coverage.size(); ++i)
    out.alpha.data[i] = static_cast<std::uint8_t>(std::lround(std::clamp(coverage[i], 0.f, 1.f) * 255.f));
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/render/rasterize.hpp ----

// solve: residual blocks, robust losses, Levenberg–Marquardt
// ---- begin lpuppet/solve/cost.hpp ----
/// @file cost.hpp
/// Residual functions of a least-squares problem and their Jacobians.
/// A user writes a residual functor as a Ceres user does,
///   struct F { template <class T> bool operator()(const T* x, const T* y, T* r) const; };
/// and wraps it in AutoDiffCost<F, #residuals, #x, #y>; our dual numbers
/// differentiate it, each block seeding only its own parameters.
#include <memory>


namespace lpuppet {

/// r(x_0, ..., x_k) with its Jacobians. Row-major Jacobian per parameter block:
/// jacobians[b][i * size_b + j] = ∂r_i / ∂x_b[j] (as in Ceres).
class CostFunction {
 public:
  virtual ~CostFunction() = default;
  /// @param parameters  one pointer per parameter block
  /// @param residuals   num_residuals() values
  /// @param jacobians   null, or one pointer per block (a null entry: not needed)
  /// @return false if the residual cannot be evaluated here (the step is rejected)
  virtual bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const = 0;
  int num_residuals() const { return num_residuals_; }
  const std::vector<int>& parameter_block_sizes() const { return block_sizes_; }

 protected:
  int num_residuals_ = 0;
  std::vector<int> block_sizes_;
};

namespace detail {
template <int... Ns>
struct Sum;
template <>
struct Sum<> { static constexpr int value = 0; };
template <int N, int... Ns>
struct Sum<N, Ns...> { static constexpr int value = N + Sum<Ns...>::value; };

template <class Functor, class T, std::size_t... I>
bool call_functor(const Functor& f, T* const* blocks, T* residuals, std::index_sequence<I...>) {
  return f(static_cast<const T*>(blocks[I])..., residuals);
}
}  // namespace detail

/// Automatic differentiation of a functor with compile-time sizes.
/// @tparam NumResiduals  number of residuals
/// @tparam BlockSizes    size of each parameter block
template <class Functor, int NumResiduals, int... BlockSizes>
class AutoDiffCost : public CostFunction {
 public:
  static constexpr int kBlocks = sizeof...(BlockSizes);
  static constexpr int kParameters = detail::Sum<BlockSizes...>::value;
  using Jet = Dual<double, kParameters>;

  explicit AutoDiffCost(Functor f) : functor_(std::move(f)) {
    num_residuals_ = NumResiduals;
    block_sizes_ = {BlockSizes...};
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    if (!jacobians) {
      std::array<const double*, kBlocks> p;
      for (int b = 0; b < kBlocks; ++b) p[b] = parameters[b];
      return detail::call_functor(functor_, const_cast<double* const*>(p.data()), residuals,
                                  std::make_index_sequence<kBlocks>{});
    }
    std::array<Jet, kParameters> x;
    std::array<Jet*, kBlocks> blocks;
    constexpr std::array<int, kBlocks> sizes = {BlockSizes...};
    int offset = 0;
    for (int b = 0; b < kBlocks; ++b) {
      blocks[b] = x.data() + offset;
      for (int j = 0; j < sizes[b]; ++j) x[offset + j] = Jet::variable(parameters[b][j], offset + j);
      offset += sizes[b];
    }
    std::array<Jet, NumResiduals> r;
    if (!detail::call_functor(functor_, blocks.data(), r.data(), std::make_index_sequence<kBlocks>{})) return false;
    for (int i = 0; i < NumResiduals; ++i) residuals[i] = r[i].a;
    offset = 0;
    for (int b = 0; b < kBlocks; ++b) {
      if (jacobians[b])
        for (int i = 0; i < NumResiduals; ++i)
          for (int j = 0; j < sizes[b]; ++j) jacobians[b][i * sizes[b] + j] = r[i].v[offset + j];
      offset += sizes[b];
    }
    return true;
  }

  const Functor& functor() const { return functor_; }

 private:
  Functor functor_;
};

/// Automatic differentiation with sizes known at run time. The functor takes
/// `template <class T> bool operator()(T const* const* blocks, T* residuals) const`.
template <class Functor>
class DynamicAutoDiffCost : public CostFunction {
 public:
  using Jet = Dual<double, Eigen::Dynamic>;
  DynamicAutoDiffCost(Functor f, int num_residuals, std::vector<int> block_sizes) : functor_(std::move(f)) {
    num_residuals_ = num_residuals;
    block_sizes_ = std::move(block_sizes);
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const int nb = static_cast<int>(block_sizes_.size());
    if (!jacobians) return functor_(parameters, residuals);
    int n = 0;
    for (int s : block_sizes_) n += s;
    std::vector<Jet> x(static_cast<std::size_t>(n));
    std::vector<const Jet*> blocks(static_cast<std::size_t>(nb));
    int offset = 0;
    for (int b = 0; b < nb; ++b) {
      blocks[b] = x.data() + offset;
      for (int j = 0; j < block_sizes_[b]; ++j) x[offset + j] = Jet::variable(parameters[b][j], offset + j, n);
      offset += block_sizes_[b];
    }
    std::vector<Jet> r(static_cast<std::size_t>(num_residuals_));
    if (!functor_(blocks.data(), r.data())) return false;
    offset = 0;
    for (int i = 0; i < num_residuals_; ++i) residuals[i] = r[i].a;
    for (int b = 0; b < nb; ++b) {
      if (jacobians[b])
        for (int i = 0; i < num_residuals_; ++i)
          for (int j = 0; j < block_sizes_[b]; ++j)
            jacobians[b][i * block_sizes_[b] + j] = r[i].v.size() ? r[i].v[offset + j] : 0.0;
      offset += block_sizes_[b];
    }
    return true;
  }

 private:
  Functor functor_;
};

/// Makes an AutoDiffCost owned by a unique_ptr.
template <int NumResiduals, int... BlockSizes, class Functor>
std::unique_ptr<CostFunction> make_autodiff(Functor f) {
  return std::make_unique<AutoDiffCost<Functor, NumResiduals, BlockSizes...>>(std::move(f));
}

}  // namespace lpuppet
// ---- end lpuppet/solve/cost.hpp ----
// ---- begin lpuppet/solve/levenberg_marquardt.hpp ----
/// @file levenberg_marquardt.hpp
/// Our own trust-region Levenberg–Marquardt (and plain Gauss–Newton) over
/// the normal equations of a Problem: dense for small problems, sparse
/// (Eigen's simplicial Cholesky, pattern analysed once) for large ones; Jacobi
/// scaling; Ceres' gain-ratio radius control; a hook that may reject a step
/// (an inverted triangle); a residual that is NaN or inf rejects the step, so
/// the solver never returns NaN.
#include <Eigen/Cholesky>
#include <chrono>
#include <functional>
#include <map>

// ---- begin lpuppet/solve/problem.hpp ----
/// @file problem.hpp
/// A nonlinear least-squares problem, in the style a Ceres user knows:
/// parameter blocks (the user's own double arrays) and residual blocks over
/// them, each a CostFunction with an optional robust loss and a weight.
/// Cost = ½ Σ_blocks w ρ(‖r‖²) (ρ(s) = s without a loss).

// ---- begin lpuppet/solve/loss.hpp ----
/// @file loss.hpp
/// Robust losses ρ(s) of a squared residual norm s = ‖r‖², with ρ'(s) and
/// ρ''(s), as in Ceres: the block's cost is ½ ρ(s) instead of ½ s.

namespace lpuppet {

class LossFunction {
 public:
  virtual ~LossFunction() = default;
  /// rho[0] = ρ(s), rho[1] = ρ'(s), rho[2] = ρ''(s)
  virtual void evaluate(double s, double rho[3]) const = 0;
};

/// ρ(s) = s for s ≤ δ², 2δ√s − δ² beyond: quadratic near zero, linear far out.
class HuberLoss : public LossFunction {
 public:
  explicit HuberLoss(double delta) : a_(delta), b_(delta * delta) {}
  void evaluate(double s, double rho[3]) const override {
    if (s > b_) {
      const double r = std::sqrt(s);
      rho[0] = 2 * a_ * r - b_;
      rho[1] = a_ / r;
      rho[2] = -rho[1] / (2 * s);
    } else {
      rho[0] = s;
      rho[1] = 1;
      rho[2] = 0;
    }
  }

 private:
  double a_, b_;
};

/// ρ(s) = δ² log(1 + s/δ²).
class CauchyLoss : public LossFunction {
 public:
  explicit CauchyLoss(double delta) : b_(delta * delta), c_(1 / (delta * delta)) {}
  void evaluate(double s, double rho[3]) const override {
    const double sum = 1 + s * c_, inv = 1 / sum;
    rho[0] = b_ * std::log(sum);
    rho[1] = inv;
    rho[2] = -c_ * inv * inv;
  }

 private:
  double b_, c_;
};

}  // namespace lpuppet
// ---- end lpuppet/solve/loss.hpp ----

namespace lpuppet {

class Problem {
 public:
  struct ParameterBlock {
    double* values = nullptr;
    int size = 0;
    bool constant = false;
    int offset = -1;  ///< position in the vector of free parameters, -1 when constant
  };
  struct ResidualBlock {
    std::shared_ptr<const CostFunction> cost;
    std::shared_ptr<const LossFunction> loss;  ///< null: squared loss
    double weight = 1.0;
    std::vector<int> blocks;                   ///< indices into parameter_blocks()
    int residual_offset = 0;                   ///< first row in the stacked residual vector
    int jacobian_offset = 0;                   ///< first value in the Jacobian buffer
  };

  /// Registers a parameter block (again: no-op; a different size throws).
  int add_parameter_block(double* values, int size) {
    auto it = index_.find(values);
    if (it != index_.end()) {
      if (blocks_[it->second].size != size) throw std::invalid_argument("parameter block re-added with another size");
      return it->second;
    }
    const int id = static_cast<int>(blocks_.size());
    blocks_.push_back({values, size, false, -1});
    index_[values] = id;
    dirty_ = true;
    return id;
  }
  void set_parameter_block_constant(double* values) { block(values).constant = true, dirty_ = true; }
  void set_parameter_block_variable(double* values) { block(values).constant = false, dirty_ = true; }
  bool is_parameter_block_constant(double* values) { return block(values).constant; }

  /// Adds r(x_0, ..., x_k); unknown blocks are registered with the cost's sizes.
  /// @param loss    null for the squared loss
  /// @param weight  multiplies the block's cost (w ≥ 0)
  int add_residual_block(std::shared_ptr<const CostFunction> cost, std::shared_ptr<const LossFunction> loss,
                         const std::vector<double*>& parameters, double weight = 1.0) {
    const std::vector<int>& sizes = cost->parameter_block_sizes();
    if (sizes.size() != parameters.size()) throw std::invalid_argument("residual block: wrong number of parameter blocks");
    if (!(weight >= 0) || !std::isfinite(weight)) throw std::invalid_argument("residual block: weight must be finite and >= 0");
    ResidualBlock r;
    r.cost = std::move(cost);
    r.loss = std::move(loss);
    r.weight = weight;
    for (std::size_t b = 0; b < parameters.size(); ++b) r.blocks.push_back(add_parameter_block(parameters[b], sizes[b]));
    r.residual_offset = num_residuals_;
    r.jacobian_offset = num_jacobian_values_;
    num_residuals_ += r.cost->num_residuals();
    int total = 0;
    for (int s : sizes) total += s;
    num_jacobian_values_ += r.cost->num_residuals() * total;
    residuals_.push_back(std::move(r));
    return static_cast<int>(residuals_.size()) - 1;
  }
  template <class... Blocks>
  int add_residual_block(std::shared_ptr<const CostFunction> cost, std::shared_ptr<const LossFunction> loss,
                         Blocks*... parameters) {
    return add_residual_block(std::move(cost), std::move(loss), std::vector<double*>{parameters...});
  }

  const std::vector<ParameterBlock>& parameter_blocks() const { return blocks_; }
  const std::vector<ResidualBlock>& residual_blocks() const { return residuals_; }
  int num_residuals() const { return num_residuals_; }
  int num_jacobian_values() const { return num_jacobian_values_; }

  /// Number of free parameters; assigns offsets to free blocks in order of addition.
  int num_free_parameters() {
    if (dirty_) {
      free_ = 0;
      for (ParameterBlock& b : blocks_) {
        b.offset = b.constant ? -1 : free_;
        if (!b.constant) free_ += b.size;
      }
      dirty_ = false;
    }
    return free_;
  }

  /// The free parameters, gathered from the user's arrays / scattered back.
  Eigen::VectorXd gather() {
    Eigen::VectorXd x(num_free_parameters());
    for (const ParameterBlock& b : blocks_)
      if (!b.constant) x.segment(b.offset, b.size) = Eigen::Map<const Eigen::VectorXd>(b.values, b.size);
    return x;
  }
  void scatter(const Eigen::VectorXd& x) {
    num_free_parameters();
    for (const ParameterBlock& b : blocks_)
      if (!b.constant) Eigen::Map<Eigen::VectorXd>(b.values, b.size) = x.segment(b.offset, b.size);
  }

  /// Evaluates every residual block at the user's arrays.
  /// @param residuals  out: num_residuals() values, each block's residual already
  ///                   corrected for its loss and weight (so ½‖r‖² is the model cost)
  /// @param jacobians  null, or out: num_jacobian_values() values; per residual block,
  ///                   for each of its parameter blocks a row-major num_residuals × size
  ///                   matrix, one after the other; corrected alike
  /// @param cost       out: ½ Σ w ρ(‖r‖²)
  /// @param chunks     the fixed work split, 0 = evaluation_chunks() (results do not depend on `threads`)
  /// @return false if any block failed or produced a non-finite value
  bool evaluate(Eigen::VectorXd& residuals, std::vector<double>* jacobians, double& cost, int threads = 1,
                int chunks = 0) const {
    residuals.resize(num_residuals_);
    if (jacobians) jacobians->resize(static_cast<std::size_t>(num_jacobian_values_));
    const int nblocks = static_cast<int>(residuals_.size());
    chunks = evaluation_chunks(chunks);
    std::vector<double> chunk_cost(static_cast<std::size_t>(chunks), 0.0);
    std::vector<char> chunk_ok(static_cast<std::size_t>(chunks), 1);
    parallel_for_chunks(chunks, threads, [&](int c) {
      const int begin = static_cast<int>(static_cast<long long>(nblocks) * c / chunks);
      const int end = static_cast<int>(static_cast<long long>(nblocks) * (c + 1) / chunks);
      std::vector<const double*> params;
      std::vector<double*> jac;
      double sum = 0;
      for (int i = begin; i < end; ++i) {
        const ResidualBlock& rb = residuals_[i];
        const int m = rb.cost->num_residuals();
        params.clear();
        jac.clear();
        // Jacobians are stored block after block, each row-major m × size.
        double* jv = jacobians ? jacobians->data() + rb.jacobian_offset : nullptr;
        int width = 0;
        for (int b : rb.blocks) {
          params.push_back(blocks_[b].values);
          if (jv) jac.push_back(jv + static_cast<std::size_t>(m) * width);
          width += blocks_[b].size;
        }
        double* r = residuals.data() + rb.residual_offset;
        if (!rb.cost->evaluate(params.data(), r, jv ? jac.data() : nullptr)) {
          chunk_ok[c] = 0;
          return;
        }
        sum += correct(rb, m, jac, r, jv);
        for (int row = 0; row < m; ++row)
          if (!std::isfinite(r[row])) {
            chunk_ok[c] = 0;
            return;
          }
      }
      chunk_cost[c] = sum;
    });
    cost = 0;
    for (int c = 0; c < chunks; ++c) {
      if (!chunk_ok[c]) return false;
      cost += chunk_cost[c];
    }
    if (!std::isfinite(cost)) return false;
    if (jacobians)
      for (double v : *jacobians)
        if (!std::isfinite(v)) return false;
    return true;
  }

  /// The work split of evaluation and assembly: about 256 residual blocks a
  /// chunk, at most 64 chunks; it depends on the problem only, never on threads.
  int evaluation_chunks(int requested = 0) const {
    const int nblocks = static_cast<int>(residuals_.size());
    const int c = requested > 0 ? requested : std::min(64, nblocks / 256 + 1);
    return std::max(1, std::min(c, std::max(1, nblocks)));
  }

  /// The cost at the user's arrays (residuals only); +inf if it cannot be evaluated.
  double cost(int threads = 1) const {
    Eigen::VectorXd r;
    double c = 0;
    return evaluate(r, nullptr, c, threads) ? c : std::numeric_limits<double>::infinity();
  }

 private:
  ParameterBlock& block(double* values) {
    auto it = index_.find(values);
    if (it == index_.end()) throw std::invalid_argument("unknown parameter block");
    return blocks_[it->second];
  }

  /// Applies loss and weight to a block's residual and Jacobian (Ceres' corrector,
  /// Triggs et al.), returning the block's cost ½ w ρ(s).
  static double correct(const ResidualBlock& rb, int m, const std::vector<double*>& jac, double* r, double* J) {
    double s = 0;
    for (int i = 0; i < m; ++i) s += r[i] * r[i];
    double block_cost = 0.5 * s;
    int width = 0;
    for (std::size_t k = 0; k < rb.blocks.size(); ++k) width += rb.cost->parameter_block_sizes()[k];
    if (rb.loss) {
      double rho[3];
      rb.loss->evaluate(s, rho);
      block_cost = 0.5 * rho[0];
      const double sqrt_rho1 = std::sqrt(std::max(rho[1], 0.0));
      double residual_scale = sqrt_rho1, alpha_sq_norm = 0.0;
      if (s != 0.0 && rho[2] > 0.0) {
        const double D = 1.0 + 2.0 * s * rho[2] / rho[1];
        const double alpha = 1.0 - std::sqrt(std::max(D, 0.0));
        residual_scale = sqrt_rho1 / (1 - alpha);
        alpha_sq_norm = alpha / s;
      }
      if (J) {
        if (alpha_sq_norm == 0.0) {
          for (int k = 0; k < m * width; ++k) J[k] *= sqrt_rho1;
        } else {
          // J ← √ρ' (J − α/s r (rᵀ J)), block by block
          for (std::size_t b = 0; b < jac.size(); ++b) {
            const int n = rb.cost->parameter_block_sizes()[b];
            double* Jb = jac[b];
            std::vector<double> rtJ(static_cast<std::size_t>(n), 0.0);
            for (int i = 0; i < m; ++i)
              for (int j = 0; j < n; ++j) rtJ[j] += r[i] * Jb[i * n + j];
            for (int i = 0; i < m; ++i)
              for (int j = 0; j < n; ++j) Jb[i * n + j] = sqrt_rho1 * (Jb[i * n + j] - alpha_sq_norm * r[i] * rtJ[j]);
          }
        }
      }
      for (int i = 0; i < m; ++i) r[i] *= residual_scale;
    }
    if (rb.weight != 1.0) {
      const double sw = std::sqrt(rb.weight);
      for (int i = 0; i < m; ++i) r[i] *= sw;
      if (J)
        for (int k = 0; k < m * width; ++k) J[k] *= sw;
      block_cost *= rb.weight;
    }
    return block_cost;
  }

  std::vector<ParameterBlock> blocks_;
  std::vector<ResidualBlock> residuals_;
  std::map<const double*, int> index_;
  int num_residuals_ = 0;
  int num_jacobian_values_ = 0;
  int free_ = 0;
  bool dirty_ = true;
};

}  // namespace lpuppet
// ---- end lpuppet/solve/problem.hpp ----

namespace lpuppet {

struct SolverOptions {
  enum class Method { levenberg_marquardt, gauss_newton };
  enum class LinearSolver { automatic, dense, sparse };
  Method method = Method::levenberg_marquardt;
  LinearSolver linear_solver = LinearSolver::automatic;
  int dense_limit = 300;                 ///< automatic: dense up to this many free parameters
  int max_iterations = 50;
  double max_seconds = 1e9;
  double function_tolerance = 1e-6;      ///< |Δcost| ≤ tol · cost
  double gradient_tolerance = 1e-10;     ///< ‖g‖∞ ≤ tol
  double parameter_tolerance = 1e-8;     ///< ‖δ‖ ≤ tol (‖x‖ + tol)
  double initial_trust_region_radius = 1e4;
  double max_trust_region_radius = 1e16;
  double min_trust_region_radius = 1e-32;
  double min_relative_decrease = 1e-3;   ///< gain ratio needed to accept a step
  double min_lm_diagonal = 1e-6;
  double max_lm_diagonal = 1e32;
  bool jacobi_scaling = true;
  int num_threads = 1;                   ///< residual evaluation; results do not depend on it
  /// Called with the candidate written into the user's arrays; false rejects the step.
  std::function<bool()> step_check;
  /// Called after each iteration with (iteration, cost); false stops the solve.
  std::function<bool(int, double)> callback;
};

struct SolverSummary {
  enum class Termination { converged_function, converged_gradient, converged_parameter, max_iterations,
                           max_time, user_stop, no_progress, failure };
  Termination termination = Termination::failure;
  std::string message;
  double initial_cost = 0;
  double final_cost = 0;
  int iterations = 0;
  int successful_steps = 0;
  int unsuccessful_steps = 0;
  int rejected_steps = 0;               ///< by the step check or a non-finite residual
  double seconds = 0;
  bool dense = true;
  bool converged() const {
    return termination == Termination::converged_function || termination == Termination::converged_gradient ||
           termination == Termination::converged_parameter;
  }
};

inline const char* to_string(SolverSummary::Termination t) {
  using T = SolverSummary::Termination;
  switch (t) {
    case T::converged_function: return "converged (function tolerance)";
    case T::converged_gradient: return "converged (gradient tolerance)";
    case T::converged_parameter: return "converged (parameter tolerance)";
    case T::max_iterations: return "maximum number of iterations";
    case T::max_time: return "time limit";
    case T::user_stop: return "stopped by the callback";
    case T::no_progress: return "no further progress possible";
    default: return "failure";
  }
}

namespace detail {

/// The normal equations A = JᵀJ (lower triangle) and g = Jᵀr, assembled from
/// per-block Jacobians; dense or sparse with a fixed pattern.
class NormalEquations {
 public:
  NormalEquations(Problem& problem, bool dense) : problem_(problem), dense_(dense) {
    n_ = problem.num_free_parameters();
    const auto& pb = problem.parameter_blocks();
    const auto& rbs = problem.residual_blocks();
    if (dense_) {
      A_dense_.setZero(n_, n_);
      return;
    }
    // Pattern: for every residual block, every pair of its free parameter blocks.
    std::map<std::pair<int, int>, int> pairs;  // (row block, column block) → pair id
    std::vector<std::pair<int, int>> pair_list;
    block_pairs_.resize(rbs.size());
    for (std::size_t i = 0; i < rbs.size(); ++i) {
      const auto& blocks = rbs[i].blocks;
      for (std::size_t k1 = 0; k1 < blocks.size(); ++k1)
        for (std::size_t k2 = 0; k2 < blocks.size(); ++k2) {
          const int a = blocks[k1], b = blocks[k2];
          if (pb[a].constant || pb[b].constant || pb[a].offset < pb[b].offset) continue;
          auto ins = pairs.emplace(std::make_pair(a, b), static_cast<int>(pair_list.size()));
          if (ins.second) pair_list.push_back({a, b});
          block_pairs_[i].push_back({static_cast<int>(k1), static_cast<int>(k2), ins.first->second});
        }
    }
    std::vector<Eigen::Triplet<double>> trip;
    for (const auto& [a, b] : pair_list)
      for (int j = 0; j < pb[b].size; ++j)
        for (int i = (a == b ? j : 0); i < pb[a].size; ++i) trip.emplace_back(pb[a].offset + i, pb[b].offset + j, 0.0);
    for (int d = 0; d < n_; ++d) trip.emplace_back(d, d, 0.0);  // every diagonal, for the LM term
    A_sparse_.resize(n_, n_);
    A_sparse_.setFromTriplets(trip.begin(), trip.end());
    A_sparse_.makeCompressed();
    // Where each pair's columns start in the value array.
    pair_start_.resize(pair_list.size());
    for (std::size_t p = 0; p < pair_list.size(); ++p) {
      const auto [a, b] = pair_list[p];
      for (int j = 0; j < pb[b].size; ++j) {
        const int col = pb[b].offset + j, row0 = pb[a].offset + (a == b ? j : 0);
        const int* begin = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[col];
        const int* end = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[col + 1];
        pair_start_[p].push_back(static_cast<int>(std::lower_bound(begin, end, row0) - A_sparse_.innerIndexPtr()));
      }
    }
    diagonal_index_.resize(n_);
    for (int d = 0; d < n_; ++d) {
      const int* begin = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[d];
      const int* end = A_sparse_.innerIndexPtr() + A_sparse_.outerIndexPtr()[d + 1];
      diagonal_index_[d] = static_cast<int>(std::lower_bound(begin, end, d) - A_sparse_.innerIndexPtr());
    }
  }

  /// Builds A and g from the stacked residuals and Jacobians of Problem::evaluate.
  void assemble(const Eigen::VectorXd& r, const std::vector<double>& J, int threads) {
    const auto& pb = problem_.parameter_blocks();
    const auto& rbs = problem_.residual_blocks();
    g_.setZero(n_);
    if (dense_) {
      // Fixed chunks, each a dense slab of rows and a rank update; summed in order.
      const int nblocks = static_cast<int>(rbs.size());
      const int chunks = problem_.evaluation_chunks();
      std::vector<Eigen::MatrixXd>& Ac = chunk_A_;
      std::vector<Eigen::VectorXd>& gc = chunk_g_;
      Ac.resize(static_cast<std::size_t>(chunks));
      gc.resize(static_cast<std::size_t>(chunks));
      parallel_for_chunks(chunks, threads, [&](int c) {
        const int begin = static_cast<int>(static_cast<long long>(nblocks) * c / chunks);
        const int end = static_cast<int>(static_cast<long long>(nblocks) * (c + 1) / chunks);
        int rows = 0;
        for (int i = begin; i < end; ++i) rows += rbs[i].cost->num_residuals();
        Eigen::MatrixXd Jc = Eigen::MatrixXd::Zero(rows, n_);
        Eigen::VectorXd rc(rows);
        int row = 0;
        for (int i = begin; i < end; ++i) {
          const auto& rb = rbs[i];
          const int m = rb.cost->num_residuals();
          const double* jb = J.data() + rb.jacobian_offset;
          for (int b : rb.blocks) {
            if (!pb[b].constant)
              for (int k = 0; k < m; ++k)
                for (int j = 0; j < pb[b].size; ++j) Jc(row + k, pb[b].offset + j) += jb[k * pb[b].size + j];
            jb += static_cast<std::size_t>(m) * pb[b].size;
          }
          rc.segment(row, m) = r.segment(rb.residual_offset, m);
          row += m;
        }
        Ac[c].setZero(n_, n_);
        Ac[c].selfadjointView<Eigen::Lower>().rankUpdate(Jc.transpose());
        gc[c] = Jc.transpose() * rc;
      });
      A_dense_ = Ac[0];
      g_ = gc[0];
      for (int c = 1; c < chunks; ++c) {
        A_dense_ += Ac[c];
        g_ += gc[c];
      }
      return;
    }
    std::fill(A_sparse_.valuePtr(), A_sparse_.valuePtr() + A_sparse_.nonZeros(), 0.0);
    double* val = A_sparse_.valuePtr();
    for (std::size_t i = 0; i < rbs.size(); ++i) {
      const auto& rb = rbs[i];
      const int m = rb.cost->num_residuals();
      std::vector<const double*> jk(rb.blocks.size());  // each block's m × size Jacobian
      const double* jb = J.data() + rb.jacobian_offset;
      for (std::size_t k = 0; k < rb.blocks.size(); ++k) {
        jk[k] = jb;
        jb += static_cast<std::size_t>(m) * pb[rb.blocks[k]].size;
      }
      const double* rr = r.data() + rb.residual_offset;
      for (std::size_t k = 0; k < rb.blocks.size(); ++k) {
        const auto& b = pb[rb.blocks[k]];
        if (b.constant) continue;
        for (int j = 0; j < b.size; ++j) {
          double s = 0;
          for (int row = 0; row < m; ++row) s += jk[k][row * b.size + j] * rr[row];
          g_[b.offset + j] += s;
        }
      }
      for (const BlockPair& bp : block_pairs_[i]) {
        const auto& a = pb[rb.blocks[bp.k1]];
        const auto& b = pb[rb.blocks[bp.k2]];
        const bool diag = rb.blocks[bp.k1] == rb.blocks[bp.k2];
        const std::vector<int>& start = pair_start_[bp.pair];
        for (int j = 0; j < b.size; ++j)
          for (int ii = diag ? j : 0; ii < a.size; ++ii) {
            double s = 0;
            for (int row = 0; row < m; ++row) s += jk[bp.k1][row * a.size + ii] * jk[bp.k2][row * b.size + j];
            val[start[j] + ii - (diag ? j : 0)] += s;
          }
      }
    }
  }

  Eigen::VectorXd diagonal() const {
    if (dense_) return A_dense_.diagonal();
    Eigen::VectorXd d(n_);
    for (int i = 0; i < n_; ++i) d[i] = A_sparse_.valuePtr()[diagonal_index_[i]];
    return d;
  }

  /// Solves (S A S + diag(lm)) y = −S g, returns δ = S y; false if it fails.
  bool solve(const Eigen::VectorXd& scale, const Eigen::VectorXd& lm, Eigen::VectorXd& delta) {
    const Eigen::VectorXd rhs = -(scale.array() * g_.array()).matrix();
    if (dense_) {
      Eigen::MatrixXd M = A_dense_.selfadjointView<Eigen::Lower>();
      M = scale.asDiagonal() * M * scale.asDiagonal();
      M.diagonal() += lm;
      Eigen::LDLT<Eigen::MatrixXd> ldlt(M);
      if (ldlt.info() != Eigen::Success) return false;
      delta = scale.cwiseProduct(ldlt.solve(rhs));
    } else {
      Eigen::SparseMatrix<double> M = A_sparse_;
      for (int col = 0; col < n_; ++col)
        for (Eigen::SparseMatrix<double>::InnerIterator it(M, col); it; ++it) it.valueRef() *= scale[it.row()] * scale[col];
      for (int i = 0; i < n_; ++i) M.valuePtr()[diagonal_index_[i]] += lm[i];
      if (!analysed_) {
        ldlt_.analyzePattern(M);
        analysed_ = true;
      }
      ldlt_.factorize(M);
      if (ldlt_.info() != Eigen::Success) return false;
      delta = scale.cwiseProduct(ldlt_.solve(rhs));
    }
    return delta.allFinite();
  }

  /// δᵀ A δ
  double quadratic(const Eigen::VectorXd& d) const {
    if (dense_) return d.dot(A_dense_.selfadjointView<Eigen::Lower>() * d);
    return d.dot(A_sparse_.selfadjointView<Eigen::Lower>() * d);
  }
  const Eigen::VectorXd& gradient() const { return g_; }

 private:
  struct BlockPair { int k1, k2, pair; };
  Problem& problem_;
  bool dense_;
  int n_ = 0;
  Eigen::MatrixXd A_dense_;
  Eigen::SparseMatrix<double> A_sparse_;
  std::vector<std::vector<BlockPair>> block_pairs_;
  std::vector<std::vector<int>> pair_start_;
  std::vector<int> diagonal_index_;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>, Eigen::Lower> ldlt_;
  std::vector<Eigen::MatrixXd> chunk_A_;
  std::vector<Eigen::VectorXd> chunk_g_;
  bool analysed_ = false;
  Eigen::VectorXd g_;
};

}  // namespace detail

/// Minimises the problem's cost over its free parameter blocks, in place.
inline SolverSummary solve(const SolverOptions& options, Problem& problem) {
  using Clock = std::chrono::steady_clock;
  using Term = SolverSummary::Termination;
  const auto t0 = Clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(Clock::now() - t0).count(); };
  SolverSummary summary;
  const int n = problem.num_free_parameters();
  const bool dense = options.linear_solver == SolverOptions::LinearSolver::dense ||
                     (options.linear_solver == SolverOptions::LinearSolver::automatic && n <= options.dense_limit);
  summary.dense = dense;
  Eigen::VectorXd x = problem.gather();
  Eigen::VectorXd r;
  std::vector<double> J;
  double cost = 0;
  if (!problem.evaluate(r, &J, cost, options.num_threads)) {
    summary.termination = Term::failure;
    summary.message = "the residuals cannot be evaluated at the starting point";
    summary.initial_cost = summary.final_cost = std::numeric_limits<double>::infinity();
    summary.seconds = elapsed();
    return summary;
  }
  summary.initial_cost = summary.final_cost = cost;
  if (n == 0) {
    summary.termination = Term::converged_parameter;
    summary.message = "no free parameters";
    summary.seconds = elapsed();
    return summary;
  }
  detail::NormalEquations ne(problem, dense);
  ne.assemble(r, J, options.num_threads);
  double radius = options.initial_trust_region_radius, decrease = 2.0;
  const bool gauss_newton = options.method == SolverOptions::Method::gauss_newton;
  Eigen::VectorXd delta, candidate, r_new, scale;
  std::vector<double> J_new;
  summary.termination = Term::max_iterations;
  for (int it = 0; it < options.max_iterations; ++it) {
    if (elapsed() > options.max_seconds) {
      summary.termination = Term::max_time;
      break;
    }
    const Eigen::VectorXd& g = ne.gradient();
    if (g.lpNorm<Eigen::Infinity>() <= options.gradient_tolerance) {
      summary.termination = Term::converged_gradient;
      break;
    }
    ++summary.iterations;
    const Eigen::VectorXd diag = ne.diagonal();
    // Jacobi scaling from the first Jacobian's column norms, then kept (as Ceres does).
    if (summary.iterations == 1)
      scale = options.jacobi_scaling ? Eigen::VectorXd((1.0 / (1.0 + diag.array().max(0.0).sqrt())).matrix())
                                     : Eigen::VectorXd::Ones(n);
    const Eigen::VectorXd sdiag = (diag.array() * scale.array().square())
                                      .max(options.min_lm_diagonal)
                                      .min(options.max_lm_diagonal)
                                      .matrix();
    const Eigen::VectorXd lm = gauss_newton ? Eigen::VectorXd(sdiag * 1e-12) : Eigen::VectorXd(sdiag / radius);
    if (!ne.solve(scale, lm, delta)) {
      ++summary.unsuccessful_steps;
      if (gauss_newton) {
        summary.termination = Term::failure;
        summary.message = "the normal equations cannot be solved";
        break;
      }
      radius /= decrease;
      decrease *= 2;
      if (radius < options.min_trust_region_radius) {
        summary.termination = Term::no_progress;
        break;
      }
      continue;
    }
    if (delta.norm() <= (x.norm() + options.parameter_tolerance) * options.parameter_tolerance) {
      summary.termination = Term::converged_parameter;
      break;
    }
    // Gauss–Newton backtracks along δ; LM tries the step once and adapts the radius.
    double step = 1.0, new_cost = std::numeric_limits<double>::infinity();
    bool accepted = false;
    for (int tries = 0; tries < (gauss_newton ? 30 : 1); ++tries, step *= 0.5) {
      candidate = x + step * delta;
      problem.scatter(candidate);
      bool valid = !options.step_check || options.step_check();
      double c = 0;
      // Residuals and Jacobian at once: most steps are accepted, and the dual
      // numbers yield the residual anyway.
      if (valid) valid = problem.evaluate(r_new, &J_new, c, options.num_threads);
      if (!valid) {
        ++summary.rejected_steps;
        continue;
      }
      const Eigen::VectorXd sd = step * delta;
      const double model_change = -(ne.gradient().dot(sd) + 0.5 * ne.quadratic(sd));
      const double rho = (cost - c) / model_change;
      if (gauss_newton ? c < cost : (model_change > 0 && rho > options.min_relative_decrease)) {
        new_cost = c;
        accepted = true;
        if (!gauss_newton) {
          radius = std::min(options.max_trust_region_radius,
                            radius / std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * rho - 1.0, 3)));
          decrease = 2.0;
        }
        break;
      }
    }
    if (!accepted) {
      problem.scatter(x);
      ++summary.unsuccessful_steps;
      if (gauss_newton) {
        summary.termination = Term::no_progress;
        break;
      }
      radius /= decrease;
      decrease *= 2;
      if (radius < options.min_trust_region_radius) {
        summary.termination = Term::no_progress;
        break;
      }
      if (options.callback && !options.callback(it, cost)) {
        summary.termination = Term::user_stop;
        break;
      }
      continue;
    }
    ++summary.successful_steps;
    const double change = cost - new_cost;
    x = candidate;
    cost = new_cost;
    std::swap(r, r_new);
    std::swap(J, J_new);
    ne.assemble(r, J, options.num_threads);
    if (options.callback && !options.callback(it, cost)) {
      summary.termination = Term::user_stop;
      break;
    }
    if (change <= options.function_tolerance * (cost + change)) {
      summary.termination = Term::converged_function;
      break;
    }
  }
  problem.scatter(x);
  summary.final_cost = cost;
  summary.seconds = elapsed();
  if (summary.message.empty()) summary.message = to_string(summary.termination);
  return summary;
}

}  // namespace lpuppet
// ---- end lpuppet/solve/levenberg_marquardt.hpp ----

// energy: the terms of the dense registration (SPEC §2.2)
// ---- begin lpuppet/energy/arap.hpp ----
/// @file arap.hpp
/// E_arap (paper Eq. 10, SPEC §2.2): per face f of a layer, with λ, γ the
/// singular values of its 2×2 deformation gradient F,
///   E_f = λ² + λ⁻² + γ² + γ⁻² = ‖F‖² (1 + 1/det(F)²),
/// minimal (= 4) exactly for rotations, infinite for an inverted face.
/// Without an SVD it splits into three squares (F = [a b; c d], J = det F > 0):
///   E_f − 4 = ((a − d)² + (b + c)²)(1 + 1/J²) + 2 (√J − 1/√J)²,
/// the residuals a least-squares solver needs. The term is the rest-area
/// weighted mean over the faces [choice, SPEC §2.2].
#include <Eigen/LU>

// ---- begin lpuppet/energy/chained_cost.hpp ----
/// @file chained_cost.hpp
/// The residual of an element energy over a few skinned points, differentiated
/// in two stages: the element by Dual<double, 3·#points> over the points'
/// (x, y, angle), LBS by Dual<double, 3> per handle; the chain rule joins them.
/// The dual size stays small however many handles a layer has (TinyAD-style
/// element-wise differentiation), and the element functor is the same one that
/// ElementFunctor (below) hands to a Ceres-style AutoDiffCost unchanged.
///
/// An element is `template <class T> bool operator()(const T* q, T* r) const`
/// with q = (x_0, y_0, a_0, x_1, y_1, a_1, ...) the points' positions and
/// local angles (after the global scale for scaled points).

// ---- begin lpuppet/energy/skinned_point.hpp ----
/// @file skinned_point.hpp
/// A reference point of a layer, followed through LBS (SPEC §1): its blended
/// handle weights, so that P(Θ, x) = Σ_i w_i(x) T_i(x) and the local angle
/// Σ_i w_i(x) θ_i can be evaluated with their derivatives.


namespace lpuppet {

struct SkinnedPoint {
  Vec2d rest = Vec2d::Zero();   ///< reference position x
  int block = 0;                ///< which parameter block (layer) of a cost it moves with
  std::vector<int> handles;     ///< handles with a non-zero weight at x
  std::vector<double> weights;  ///< their weights w_i(x) (barycentric blend of vertex weights)
  bool scaled = true;           ///< apply the global scale (colour, correspondences) or not (ARAP, joints)
};

/// The skinned point of a layer at reference position x (located on its mesh;
/// off the mesh: the affine extension of the nearest face, SPEC §1).
inline SkinnedPoint make_skinned_point(const Layer& layer, const MeshLocator& locator, const Vec2d& x,
                                       int block = 0, bool scaled = true) {
  SkinnedPoint p;
  p.rest = x;
  p.block = block;
  p.scaled = scaled;
  const int k = layer.handle_count();
  if (k == 1) {
    p.handles = {0};
    p.weights = {1.0};
    return p;
  }
  const MeshPoint mp = locator.locate(x);
  Eigen::VectorXd w = Eigen::VectorXd::Zero(k);
  if (mp.face >= 0)
    for (int c = 0; c < 3; ++c) w += mp.bary[c] * layer.weights.row(layer.mesh.F(mp.face, c)).transpose();
  for (int i = 0; i < k; ++i)
    if (w[i] != 0.0) {
      p.handles.push_back(i);
      p.weights.push_back(w[i]);
    }
  return p;
}

/// The skinned point of mesh vertex v (exact vertex weights).
inline SkinnedPoint make_vertex_point(const Layer& layer, int v, int block = 0, bool scaled = false) {
  SkinnedPoint p;
  p.rest = layer.mesh.vertex(v);
  p.block = block;
  p.scaled = scaled;
  for (int i = 0; i < layer.handle_count(); ++i)
    if (layer.weights(v, i) != 0.0) {
      p.handles.push_back(i);
      p.weights.push_back(layer.weights(v, i));
    }
  return p;
}

/// Position (x, y) and local angle of a skinned point, templated on the scalar
/// (params: the block's 3·#handles parameters). Without global scale.
template <class T>
Eigen::Matrix<T, 3, 1> skinned_pose(const SkinnedPoint& p, const std::vector<Vec2d>& handles, const T* params) {
  Eigen::Matrix<T, 3, 1> out(T(0), T(0), T(0));
  const Vec2<T> x = p.rest.cast<T>();
  for (std::size_t k = 0; k < p.handles.size(); ++k) {
    const int i = p.handles[k];
    const T w(p.weights[k]);
    const Vec2<T> t = handle_transform<T>(params + 3 * i, handles[i], x);
    out[0] += w * t.x();
    out[1] += w * t.y();
    out[2] += w * params[3 * i];
  }
  return out;
}

/// The same with its Jacobian: q = (x, y, angle), dq (3 by 3·#handles,
/// non-zero only in the columns of the point's handles), by Dual<double, 3> per handle.
inline Eigen::Vector3d skinned_pose_jacobian(const SkinnedPoint& p, const std::vector<Vec2d>& handles,
                                             const double* params, Eigen::Ref<Eigen::MatrixXd> dq) {
  using D3 = Dual<double, 3>;
  Eigen::Vector3d q = Eigen::Vector3d::Zero();
  dq.setZero();
  const Vec2<D3> x(D3(p.rest.x()), D3(p.rest.y()));
  for (std::size_t k = 0; k < p.handles.size(); ++k) {
    const int i = p.handles[k];
    const double w = p.weights[k];
    const D3 h[3] = {D3::variable(params[3 * i], 0), D3::variable(params[3 * i + 1], 1),
                     D3::variable(params[3 * i + 2], 2)};
    const Vec2<D3> t = handle_transform<D3>(h, handles[i], x);
    q[0] += w * t.x().a;
    q[1] += w * t.y().a;
    q[2] += w * params[3 * i];
    dq.block<1, 3>(0, 3 * i) = w * t.x().v.transpose();
    dq.block<1, 3>(1, 3 * i) = w * t.y().v.transpose();
    dq(2, 3 * i) = w;
  }
  return q;
}

}  // namespace lpuppet
// ---- end lpuppet/energy/skinned_point.hpp ----

namespace lpuppet {

/// What a cost needs of each parameter block: the layer's handles.
struct LayerBlock {
  const std::vector<Vec2d>* handles = nullptr;
  int size() const { return 3 * static_cast<int>(handles->size()); }
};

/// @tparam Element       the element energy functor
/// @tparam NumPoints     skinned points it reads
/// @tparam NumResiduals  residuals it writes
/// Parameter blocks: one per layer (LayerBlock), then the global scale s if
/// `with_scale` (1 value, about `centre`).
template <class Element, int NumPoints, int NumResiduals>
class ChainedCost : public CostFunction {
 public:
  ChainedCost(Element element, std::array<SkinnedPoint, NumPoints> points, std::vector<LayerBlock> layers,
              bool with_scale = false, Vec2d centre = Vec2d::Zero())
      : element_(std::move(element)), points_(std::move(points)), layers_(std::move(layers)),
        with_scale_(with_scale), centre_(centre) {
    num_residuals_ = NumResiduals;
    for (const LayerBlock& l : layers_) block_sizes_.push_back(l.size());
    if (with_scale_) block_sizes_.push_back(1);
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    constexpr int NQ = 3 * NumPoints;
    using Jet = Dual<double, NQ>;
    const double s = with_scale_ ? parameters[layers_.size()][0] : 1.0;
    std::array<double, NQ> q;
    std::array<Eigen::MatrixXd, NumPoints> dq;  // 3 by block size, before scale
    std::array<Eigen::Vector3d, NumPoints> raw;  // unscaled positions
    for (int k = 0; k < NumPoints; ++k) {
      const SkinnedPoint& p = points_[k];
      const LayerBlock& l = layers_[p.block];
      Eigen::Vector3d v;
      if (jacobians) {
        dq[k].resize(3, l.size());
        v = skinned_pose_jacobian(p, *l.handles, parameters[p.block], dq[k]);
      } else {
        v = skinned_pose<double>(p, *l.handles, parameters[p.block]);
      }
      if (p.scaled) {
        q[3 * k] = centre_.x() + s * (v[0] - centre_.x());
        q[3 * k + 1] = centre_.y() + s * (v[1] - centre_.y());
        q[3 * k + 2] = v[2];
        raw[k] = v;
      } else {
        q[3 * k] = v[0];
        q[3 * k + 1] = v[1];
        q[3 * k + 2] = v[2];
      }
    }
    if (!jacobians) return element_(q.data(), residuals);
    std::array<Jet, NQ> qj;
    for (int i = 0; i < NQ; ++i) qj[i] = Jet::variable(q[i], i);
    std::array<Jet, NumResiduals> r;
    if (!element_(qj.data(), r.data())) return false;
    for (int i = 0; i < NumResiduals; ++i) residuals[i] = r[i].a;
    for (std::size_t b = 0; b < block_sizes_.size(); ++b)
      if (jacobians[b]) std::fill(jacobians[b], jacobians[b] + NumResiduals * block_sizes_[b], 0.0);
    for (int k = 0; k < NumPoints; ++k) {
      const SkinnedPoint& p = points_[k];
      double* J = jacobians[p.block];
      const double ps = p.scaled ? s : 1.0;
      if (J) {
        const int n = block_sizes_[p.block];
        for (int i = 0; i < NumResiduals; ++i)
          for (std::size_t h = 0; h < p.handles.size(); ++h)
            for (int c = 3 * p.handles[h]; c < 3 * p.handles[h] + 3; ++c)
              J[i * n + c] += r[i].v[3 * k] * ps * dq[k](0, c) + r[i].v[3 * k + 1] * ps * dq[k](1, c) +
                              r[i].v[3 * k + 2] * dq[k](2, c);
      }
      if (with_scale_ && p.scaled && jacobians[layers_.size()]) {
        double* Js = jacobians[layers_.size()];
        for (int i = 0; i < NumResiduals; ++i)
          Js[i] += r[i].v[3 * k] * (raw[k][0] - centre_.x()) + r[i].v[3 * k + 1] * (raw[k][1] - centre_.y());
      }
    }
    return true;
  }

  const Element& element() const { return element_; }
  const std::array<SkinnedPoint, NumPoints>& points() const { return points_; }

 private:
  Element element_;
  std::array<SkinnedPoint, NumPoints> points_;
  std::vector<LayerBlock> layers_;
  bool with_scale_;
  Vec2d centre_;
};

/// The same residual as one Ceres-style functor over a single layer's
/// parameters (and the scale): `template <class T> bool operator()(const T*
/// params, [const T* scale,] T* r) const`, for AutoDiffCost, Ceres'
/// AutoDiffCostFunction, or a user's own solver.
template <class Element, int NumPoints>
struct ElementFunctor {
  Element element;
  std::array<SkinnedPoint, NumPoints> points;
  const std::vector<Vec2d>* handles;
  Vec2d centre = Vec2d::Zero();

  template <class T>
  bool operator()(const T* params, T* r) const {
    return eval(params, static_cast<const T*>(nullptr), r);
  }
  template <class T>
  bool operator()(const T* params, const T* scale, T* r) const {
    return eval(params, scale, r);
  }

 private:
  template <class T>
  bool eval(const T* params, const T* scale, T* r) const {
    std::array<T, 3 * NumPoints> q;
    for (int k = 0; k < NumPoints; ++k) {
      const Eigen::Matrix<T, 3, 1> v = skinned_pose<T>(points[k], *handles, params);
      if (scale && points[k].scaled) {
        q[3 * k] = T(centre.x()) + scale[0] * (v[0] - T(centre.x()));
        q[3 * k + 1] = T(centre.y()) + scale[0] * (v[1] - T(centre.y()));
      } else {
        q[3 * k] = v[0];
        q[3 * k + 1] = v[1];
      }
      q[3 * k + 2] = v[2];
    }
    return element(q.data(), r);
  }
};

}  // namespace lpuppet
// ---- end lpuppet/energy/chained_cost.hpp ----

namespace lpuppet {

/// E_f of a deformation gradient (+inf when det F ≤ 0).
template <class T>
T arap_face_energy(const Eigen::Matrix<T, 2, 2>& F) {
  const T J = F.determinant();
  if (!(J > T(0))) return T(std::numeric_limits<double>::infinity());
  const T n2 = F.squaredNorm();
  return n2 + n2 / (J * J);
}

/// The deformation gradient of a face: deformed edges times inverse rest edges.
/// @param rest_inverse  inverse of [x1 − x0, x2 − x0] at rest
template <class T>
Eigen::Matrix<T, 2, 2> deformation_gradient(const T* q0, const T* q1, const T* q2, const Eigen::Matrix2d& rest_inverse) {
  Eigen::Matrix<T, 2, 2> D;
  D << q1[0] - q0[0], q2[0] - q0[0], q1[1] - q0[1], q2[1] - q0[1];
  return D * rest_inverse.cast<T>();
}

/// Element: three points (x, y, angle each) → three residuals whose squares sum
/// to weight · (E_f − 4). Returns false for an inverted face (the step is rejected).
struct ArapElement {
  Eigen::Matrix2d rest_inverse = Eigen::Matrix2d::Identity();
  double sqrt_weight = 1.0;

  template <class T>
  bool operator()(const T* q, T* r) const {
    using std::sqrt;
    const Eigen::Matrix<T, 2, 2> F = deformation_gradient<T>(q, q + 3, q + 6, rest_inverse);
    const T J = F(0, 0) * F(1, 1) - F(0, 1) * F(1, 0);
    if (!(J > T(0))) return false;
    const T s = sqrt(T(1) + T(1) / (J * J)) * T(sqrt_weight);
    r[0] = (F(0, 0) - F(1, 1)) * s;
    r[1] = (F(0, 1) + F(1, 0)) * s;
    r[2] = T(std::sqrt(2.0) * sqrt_weight) * (J - T(1)) / sqrt(J);
    return true;
  }

  /// From the rest triangle; weight multiplies the face's energy.
  static ArapElement from_rest(const Vec2d& x0, const Vec2d& x1, const Vec2d& x2, double weight) {
    ArapElement e;
    Eigen::Matrix2d D;
    D << x1.x() - x0.x(), x2.x() - x0.x(), x1.y() - x0.y(), x2.y() - x0.y();
    e.rest_inverse = D.inverse();
    e.sqrt_weight = std::sqrt(weight);
    return e;
  }
};

/// Rest areas of a layer's faces.
inline Eigen::VectorXd face_areas(const Mesh& mesh) {
  Eigen::VectorXd a(mesh.face_count());
  for (int f = 0; f < mesh.face_count(); ++f)
    a[f] = 0.5 * orient2d<double>(mesh.vertex(mesh.F(f, 0)), mesh.vertex(mesh.F(f, 1)), mesh.vertex(mesh.F(f, 2)));
  return a;
}

/// E_arap of one layer at its posed vertices (#V by 2): the area-weighted mean of E_f.
inline double arap_energy(const Layer& layer, const Eigen::MatrixX2d& posed) {
  const Eigen::VectorXd area = face_areas(layer.mesh);
  double sum = 0;
  for (int f = 0; f < layer.mesh.face_count(); ++f) {
    const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
    Eigen::Matrix2d D, R;
    D << posed(j, 0) - posed(i, 0), posed(k, 0) - posed(i, 0), posed(j, 1) - posed(i, 1), posed(k, 1) - posed(i, 1);
    R << layer.mesh.V(j, 0) - layer.mesh.V(i, 0), layer.mesh.V(k, 0) - layer.mesh.V(i, 0),
        layer.mesh.V(j, 1) - layer.mesh.V(i, 1), layer.mesh.V(k, 1) - layer.mesh.V(i, 1);
    sum += area[f] * arap_face_energy<double>(D * R.inverse());
  }
  return sum / area.sum();
}

/// Whether every face of a layer keeps det F > 0 at its posed vertices.
inline bool no_inverted_face(const Layer& layer, const Eigen::MatrixX2d& posed) {
  for (int f = 0; f < layer.mesh.face_count(); ++f)
    if (!(orient2d<double>(posed.row(layer.mesh.F(f, 0)).transpose(), posed.row(layer.mesh.F(f, 1)).transpose(),
                           posed.row(layer.mesh.F(f, 2)).transpose()) > 0))
      return false;
  return true;
}

/// Adds τ_arap E_arap of a layer (one residual block a face, area-weighted mean).
/// @param params  the layer's 3·#handles parameters (a parameter block of the problem)
/// A rigid layer (one handle) has E_arap ≡ 4 and adds nothing.
inline void add_arap_residuals(Problem& problem, const Layer& layer, double* params, double tau = 1.0) {
  if (layer.handle_count() <= 1 || layer.mesh.face_count() == 0) return;
  const Eigen::VectorXd area = face_areas(layer.mesh);
  const double total = area.sum();
  const std::vector<LayerBlock> blocks = {LayerBlock{&layer.handles}};
  for (int f = 0; f < layer.mesh.face_count(); ++f) {
    const int v[3] = {layer.mesh.F(f, 0), layer.mesh.F(f, 1), layer.mesh.F(f, 2)};
    // ½ Σ r² is the solver's cost: weight 2 τ a_f / A so that Σ r² = 2 τ (E − 4).
    const ArapElement e =
        ArapElement::from_rest(layer.mesh.vertex(v[0]), layer.mesh.vertex(v[1]), layer.mesh.vertex(v[2]),
                               2.0 * tau * area[f] / total);
    std::array<SkinnedPoint, 3> pts = {make_vertex_point(layer, v[0]), make_vertex_point(layer, v[1]),
                                       make_vertex_point(layer, v[2])};
    problem.add_residual_block(std::make_shared<ChainedCost<ArapElement, 3, 3>>(e, pts, blocks), nullptr, params);
  }
}

}  // namespace lpuppet
// ---- end lpuppet/energy/arap.hpp ----
// ---- begin lpuppet/energy/color.hpp ----
/// @file color.hpp
/// E_color (paper Eq. 8, SPEC §2.2): over the opaque reference pixels x of a
/// layer visible in the current render,
///   E_pixel = m ‖I_l(x) − f(P(Θ, x))‖² / 3 + (1 − m),
/// m the target mask at P(Θ, x) (bilinear), colours in [0, 1], E_pixel = 0
/// where P leaves the frame; the mean over the pixels. The target is sampled
/// bilinearly with sub-pixel derivatives through the dual numbers.
///
/// Least-squares form [choice]: residuals m (I − f)/√3 and (1 − m), whose
/// squares give m² ‖I − f‖²/3 + (1 − m)²: equal to E_pixel where m is 0 or 1,
/// and smooth where E_pixel's square root is not (at the optimum m = 1, f = I).


namespace lpuppet {

/// The frame a layer is registered to: colours and the character (or soft
/// layer) mask, with blurred copies for coarse-to-fine registration.
struct ColorTarget {
  std::vector<ImageF> rgb;   ///< level 0 the frame (3 channels, [0, 1]); level k blurred by σ = 2^k
  std::vector<ImageF> mask;  ///< the same for the mask (1 channel, [0, 1])
  int width() const { return rgb.empty() ? 0 : rgb[0].width; }
  int height() const { return rgb.empty() ? 0 : rgb[0].height; }
  int levels() const { return static_cast<int>(rgb.size()); }
};

/// @param mask    W by H, 0..255 (the character mask, or a layer's soft mask)
/// @param levels  1 + the number of blurred levels
inline ColorTarget make_color_target(const ImageF& rgb, const Mask& mask, int levels = 1) {
  ColorTarget t;
  ImageF m(mask.width, mask.height, 1);
  for (std::size_t i = 0; i < mask.data.size(); ++i) m.data[i] = mask.data[i] / 255.f;
  for (int k = 0; k < std::max(1, levels); ++k) {
    const double sigma = k == 0 ? 0.0 : std::pow(2.0, k);
    t.rgb.push_back(gaussian_blur(rgb, sigma));
    t.mask.push_back(gaussian_blur(m, sigma));
  }
  return t;
}

/// Element: one scaled point → four residuals (the colour difference, the mask penalty).
struct ColorElement {
  const ImageF* rgb = nullptr;
  const ImageF* mask = nullptr;
  std::array<float, 3> colour{};  ///< I_l(x)
  double sqrt_weight = 1.0;

  template <class T>
  bool operator()(const T* q, T* r) const {
    const double x = value_of(q[0]), y = value_of(q[1]);
    if (!(x >= -0.5 && y >= -0.5 && x <= rgb->width - 0.5 && y <= rgb->height - 0.5)) {
      for (int i = 0; i < 4; ++i) r[i] = T(0);  // off the frame: E_pixel = 0
      return std::isfinite(x) && std::isfinite(y);
    }
    T f[3], m;
    sample_bilinear<T>(*rgb, q[0], q[1], f);
    sample_bilinear<T>(*mask, q[0], q[1], &m);
    const T w(sqrt_weight / std::sqrt(3.0));
    for (int c = 0; c < 3; ++c) r[c] = w * m * (T(double(colour[c])) - f[c]);
    r[3] = T(sqrt_weight) * (T(1) - m);
    return true;
  }
};

/// E_pixel exactly as SPEC §2.2 writes it.
inline double color_pixel_energy(const ColorTarget& t, int level, const std::array<float, 3>& colour, const Vec2d& p) {
  if (!(p.x() >= -0.5 && p.y() >= -0.5 && p.x() <= t.width() - 0.5 && p.y() <= t.height() - 0.5)) return 0.0;
  double f[3], m;
  sample_bilinear<double>(t.rgb[level], p.x(), p.y(), f);
  sample_bilinear<double>(t.mask[level], p.x(), p.y(), &m);
  double d = 0;
  for (int c = 0; c < 3; ++c) d += (colour[c] - f[c]) * (colour[c] - f[c]);
  return m * d / 3.0 + (1.0 - m);
}

/// The opaque reference pixels of layer l that are visible in a rendering of
/// the puppet at `pose` (SPEC §2.2: hidden pixels are skipped).
inline std::vector<Vec2d> visible_reference_pixels(const Puppet& puppet, const Pose& pose, int l,
                                                   const Rendering& rendering, const MeshLocator& locator) {
  std::vector<Vec2d> out;
  const Layer& layer = puppet.layers[l];
  for (int y = 0; y < layer.alpha.height; ++y)
    for (int x = 0; x < layer.alpha.width; ++x) {
      if (!opaque(layer.alpha, x, y)) continue;
      const SkinnedPoint sp = make_skinned_point(layer, locator, Vec2d(x, y));
      const Eigen::Vector3d v = skinned_pose<double>(sp, layer.handles, pose.layers[l].data());
      const Vec2d p = apply_scale<double>(pose.scale, puppet.centroid, Vec2d(v[0], v[1]));
      const int px = static_cast<int>(std::lround(p.x())), py = static_cast<int>(std::lround(p.y()));
      // Off the rendered frame a pixel cannot be hidden: keep it (its E_pixel is 0 off the target).
      if (!rendering.layer.contains(px, py) || rendering.layer(px, py) == l || rendering.layer(px, py) < 0)
        out.push_back(Vec2d(x, y));
    }
  return out;
}

/// E_color of a layer at a pose over the given reference pixels (mean; 0 without pixels).
inline double color_energy(const Puppet& puppet, const Pose& pose, int l, const std::vector<Vec2d>& pixels,
                           const ColorTarget& target, int level = 0) {
  if (pixels.empty()) return 0.0;
  const Layer& layer = puppet.layers[l];
  const MeshLocator locator(layer.mesh);
  double sum = 0;
  for (const Vec2d& x : pixels) {
    const SkinnedPoint sp = make_skinned_point(layer, locator, x);
    const Eigen::Vector3d v = skinned_pose<double>(sp, layer.handles, pose.layers[l].data());
    const int xi = static_cast<int>(std::lround(x.x())), yi = static_cast<int>(std::lround(x.y()));
    const float* c = layer.texture.pixel(xi, yi);
    sum += color_pixel_energy(target, level, {c[0], c[1], c[2]},
                              apply_scale<double>(pose.scale, puppet.centroid, Vec2d(v[0], v[1])));
  }
  return sum / static_cast<double>(pixels.size());
}

/// Adds τ_color E_color of layer l over `pixels` (reference pixel centres).
/// @param scale  the global scale's parameter block (1 value), or null to keep s = 1
/// @param level  which blurred level of the target to sample
inline void add_color_residuals(Problem& problem, const Puppet& puppet, int l, const MeshLocator& locator,
                                double* params, double* scale, const std::vector<Vec2d>& pixels,
                                const ColorTarget& target, double tau, int level = 0) {
  if (pixels.empty()) return;
  const Layer& layer = puppet.layers[l];
  const std::vector<LayerBlock> blocks = {LayerBlock{&layer.handles}};
  const double sw = std::sqrt(2.0 * tau / static_cast<double>(pixels.size()));
  for (const Vec2d& x : pixels) {
    ColorElement e;
    e.rgb = &target.rgb[level];
    e.mask = &target.mask[level];
    const int xi = static_cast<int>(std::lround(x.x())), yi = static_cast<int>(std::lround(x.y()));
    const float* c = layer.texture.pixel(xi, yi);
    e.colour = {c[0], c[1], c[2]};
    e.sqrt_weight = sw;
    std::array<SkinnedPoint, 1> pts = {make_skinned_point(layer, locator, x)};
    auto cost = std::make_shared<ChainedCost<ColorElement, 1, 4>>(e, pts, blocks, scale != nullptr, puppet.centroid);
    if (scale)
      problem.add_residual_block(cost, nullptr, params, scale);
    else
      problem.add_residual_block(cost, nullptr, params);
  }
}

}  // namespace lpuppet
// ---- end lpuppet/energy/color.hpp ----
// ---- begin lpuppet/energy/correspondence.hpp ----
/// @file correspondence.hpp
/// E_corrs (SPEC §2.2): Σ_q ω(q, corr q) ‖P(Θ, q) − corr(q)‖², q reference
/// points of the layer, P including the global scale (SPEC §1); the mean over
/// the correspondences.


namespace lpuppet {

/// A sparse correspondence: a reference point of a layer, where it should land, and its weight ω.
struct Correspondence {
  int layer = 0;
  Vec2d reference = Vec2d::Zero();
  Vec2d target = Vec2d::Zero();
  double weight = 1.0;
};

/// Element: one scaled point → two residuals √w (P − target).
struct CorrespondenceElement {
  Vec2d target = Vec2d::Zero();
  double sqrt_weight = 1.0;
  template <class T>
  bool operator()(const T* q, T* r) const {
    r[0] = T(sqrt_weight) * (q[0] - T(target.x()));
    r[1] = T(sqrt_weight) * (q[1] - T(target.y()));
    return true;
  }
};

/// E_corrs of a layer's correspondences at a pose (mean; 0 without any).
inline double correspondence_energy(const Puppet& puppet, const Pose& pose, const std::vector<Correspondence>& corrs) {
  if (corrs.empty()) return 0.0;
  std::vector<MeshLocator> loc;
  for (const Layer& l : puppet.layers) loc.emplace_back(l.mesh);
  double sum = 0;
  for (const Correspondence& c : corrs) {
    const Layer& l = puppet.layers[c.layer];
    const SkinnedPoint p = make_skinned_point(l, loc[c.layer], c.reference);
    const Eigen::Vector3d v = skinned_pose<double>(p, l.handles, pose.layers[c.layer].data());
    const Vec2d x = apply_scale<double>(pose.scale, puppet.centroid, Vec2d(v[0], v[1]));
    sum += c.weight * (x - c.target).squaredNorm();
  }
  return sum / static_cast<double>(corrs.size());
}

/// Adds τ_corrs E_corrs for the correspondences of one layer.
/// @param scale  the global scale's parameter block (1 value), or null to keep s = 1
inline void add_correspondence_residuals(Problem& problem, const Puppet& puppet, int layer, const MeshLocator& locator,
                                         double* params, double* scale, const std::vector<Correspondence>& corrs,
                                         double tau = 1.0) {
  std::vector<const Correspondence*> mine;
  for (const Correspondence& c : corrs)
    if (c.layer == layer && c.weight > 0) mine.push_back(&c);
  if (mine.empty()) return;
  const Layer& l = puppet.layers[layer];
  const std::vector<LayerBlock> blocks = {LayerBlock{&l.handles}};
  for (const Correspondence* c : mine) {
    CorrespondenceElement e;
    e.target = c->target;
    e.sqrt_weight = std::sqrt(2.0 * tau * c->weight / static_cast<double>(mine.size()));
    std::array<SkinnedPoint, 1> pts = {make_skinned_point(l, locator, c->reference)};
    auto cost = std::make_shared<ChainedCost<CorrespondenceElement, 1, 2>>(e, pts, blocks, scale != nullptr,
                                                                             puppet.centroid);
    if (scale)
      problem.add_residual_block(cost, nullptr, params, scale);
    else
      problem.add_residual_block(cost, nullptr, params);
  }
}

}  // namespace lpuppet
// ---- end lpuppet/energy/correspondence.hpp ----
// ---- begin lpuppet/energy/joint.hpp ----
/// @file joint.hpp
/// E_joint (SPEC §2.2): for each joint j of a layer to its parent,
/// ‖P_parent(Θ, j) − P_child(Θ, j)‖²; for a welded joint the compared vectors
/// are [x, y, r·θ], θ the local rotation of each skinned layer at the joint
/// (Σ_i w_i(j) θ_i) and r = 10 % of the child's bounding-box diagonal [choice].
/// The term is the mean over the joints. It is zero when the joint holds and
/// does not change under a common motion of parent and child.


namespace lpuppet {

/// Element: q = (parent x, y, angle, child x, y, angle) → 3 residuals (the
/// third zero for a hinge).
struct JointElement {
  bool welded = false;
  double radius = 1.0;      ///< r, pixels
  double sqrt_weight = 1.0;

  template <class T>
  bool operator()(const T* q, T* r) const {
    const T w(sqrt_weight);
    r[0] = w * (q[0] - q[3]);
    r[1] = w * (q[1] - q[4]);
    r[2] = welded ? w * T(radius) * (q[2] - q[5]) : T(0);
    return true;
  }
};

/// Bounding-box diagonal of a layer's opaque pixels.
inline double opaque_diagonal(const Layer& layer) {
  int x0 = layer.alpha.width, y0 = layer.alpha.height, x1 = -1, y1 = -1;
  for (int y = 0; y < layer.alpha.height; ++y)
    for (int x = 0; x < layer.alpha.width; ++x)
      if (opaque(layer.alpha, x, y)) {
        x0 = std::min(x0, x), x1 = std::max(x1, x);
        y0 = std::min(y0, y), y1 = std::max(y1, y);
      }
  return x1 < 0 ? 0.0 : std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0);
}

/// The joint element and its two skinned points (parent block 0, child block 1).
struct JointTerm {
  JointElement element;
  std::array<SkinnedPoint, 2> points;
};

inline std::vector<JointTerm> joint_terms(const Puppet& puppet, int child, double weight_each) {
  const Layer& c = puppet.layers[child];
  std::vector<JointTerm> out;
  if (c.parent < 0 || c.joints.empty()) return out;
  const Layer& p = puppet.layers[c.parent];
  const MeshLocator lp(p.mesh), lc(c.mesh);
  const double radius = 0.1 * opaque_diagonal(c);
  for (const Joint& j : c.joints) {
    JointTerm t;
    t.element.welded = j.type == JointType::welded;
    t.element.radius = radius;
    t.element.sqrt_weight = std::sqrt(weight_each);
    t.points = {make_skinned_point(p, lp, j.at, 0, false), make_skinned_point(c, lc, j.at, 1, false)};
    out.push_back(t);
  }
  return out;
}

/// E_joint of a layer to its parent at a pose (mean over its joints; 0 without joints).
inline double joint_energy(const Puppet& puppet, const Pose& pose, int child) {
  const std::vector<JointTerm> terms = joint_terms(puppet, child, 1.0);
  if (terms.empty()) return 0.0;
  const Layer& c = puppet.layers[child];
  double sum = 0;
  for (const JointTerm& t : terms) {
    const Eigen::Vector3d a = skinned_pose<double>(t.points[0], puppet.layers[c.parent].handles, pose.layers[c.parent].data());
    const Eigen::Vector3d b = skinned_pose<double>(t.points[1], c.handles, pose.layers[child].data());
    std::array<double, 6> q = {a[0], a[1], a[2], b[0], b[1], b[2]};
    double r[3];
    t.element(q.data(), r);
    sum += r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
  }
  return sum / static_cast<double>(terms.size());
}

/// Adds τ_joint E_joint of a layer to its parent. Hold the parent's block
/// constant (Problem::set_parameter_block_constant) to solve the child alone.
inline void add_joint_residuals(Problem& problem, const Puppet& puppet, int child, double* parent_params,
                                double* child_params, double tau = 1.0) {
  const Layer& c = puppet.layers[child];
  if (c.parent < 0 || c.joints.empty()) return;
  const std::vector<LayerBlock> blocks = {LayerBlock{&puppet.layers[c.parent].handles}, LayerBlock{&c.handles}};
  for (const JointTerm& t : joint_terms(puppet, child, 2.0 * tau / static_cast<double>(c.joints.size())))
    problem.add_residual_block(std::make_shared<ChainedCost<JointElement, 2, 3>>(t.element, t.points, blocks),
                               nullptr, parent_params, child_params);
}

}  // namespace lpuppet
// ---- end lpuppet/energy/joint.hpp ----

// io: puppet folders, images, poses (SPEC §6, §7)
// ---- begin lpuppet/io/image_io.hpp ----
/// @file image_io.hpp
/// Images to and from files: PNG (or anything OpenCV decodes) as RGB floats in
/// [0, 1] plus 8-bit alpha (opaque where alpha >= 128, SPEC §1), 8-bit masks,
/// and lossless float PFM. Writes are atomic (temporary sibling + rename,
/// SPEC §7). Every failure throws lpuppet::Error(path, problem).
#include <cstdlib>
#include <cstring>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

// ---- begin lpuppet/io/file_util.hpp ----
/// @file file_util.hpp
/// Reading whole files with a size limit, and writing files so that nothing
/// half-written is ever left as if it were complete (SPEC §7): the bytes go to
/// a temporary sibling which is then renamed into place. Every failure throws
/// lpuppet::Error naming the file.
#include <filesystem>
#include <fstream>
#include <system_error>


namespace lpuppet {
namespace io_detail {

/// "16 MiB" for whole mebibytes, else "N bytes".
inline std::string size_text(std::uintmax_t bytes) {
  if (bytes >= (std::uintmax_t(1) << 20) && bytes % (std::uintmax_t(1) << 20) == 0)
    return std::to_string(bytes >> 20) + " MiB";
  return std::to_string(bytes) + " bytes";
}

/// A name part that is unique within this process and very likely across processes.
inline std::string unique_suffix() {
  static std::atomic<unsigned long long> counter{0};
  const auto now = static_cast<unsigned long long>(std::chrono::steady_clock::now().time_since_epoch().count());
  const auto tid = static_cast<unsigned long long>(std::hash<std::thread::id>()(std::this_thread::get_id()));
  const unsigned long long n = ++counter;
  unsigned long long h = now ^ (tid * 0x9E3779B97F4A7C15ull) ^ (n * 0xC2B2AE3D27D4EB4Full);
  std::string s;
  for (int i = 0; i < 12; ++i, h >>= 5) s += "0123456789abcdefghijklmnopqrstuv"[h & 31u];
  return s + std::to_string(n);
}

/// The whole content of a file.
/// @param max_bytes  larger files are refused (Error "file too large")
inline std::string read_file(const std::string& path,
                             std::uintmax_t max_bytes = std::numeric_limits<std::uintmax_t>::max()) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw Error(path, "file not found");
  if (fs::is_directory(st)) throw Error(path, "is a folder, not a file");
  if (fs::is_regular_file(st)) {
    const std::uintmax_t size = fs::file_size(path, ec);
    if (!ec && size > max_bytes)
      throw Error(path, "file too large (" + std::to_string(size) + " bytes; at most " + size_text(max_bytes) + ")");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path, "cannot read (cannot open the file)");
  std::string out;
  char buf[1 << 16];
  // Read in chunks so that a file growing or a non-regular file still obeys the limit.
  while (in) {
    in.read(buf, sizeof buf);
    const std::streamsize got = in.gcount();
    if (got <= 0) break;
    if (out.size() + static_cast<std::uintmax_t>(got) > max_bytes)
      throw Error(path, "file too large (more than " + size_text(max_bytes) + ")");
    out.append(buf, static_cast<std::size_t>(got));
  }
  if (in.bad()) throw Error(path, "cannot read (read error)");
  return out;
}

/// Writes bytes to `target` directly (no temporary). Errors name `shown`.
inline void write_file_direct(const std::filesystem::path& target, const std::string& bytes, const std::string& shown) {
  std::ofstream out(target, std::ios::binary | std::ios::trunc);
  if (!out) throw Error(shown, "cannot write (cannot create the file)");
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) throw Error(shown, "cannot write (write failed; disk full?)");
}

/// Writes bytes to `path` atomically: a temporary file in the same folder,
/// then a rename over the target (SPEC §7: nothing half-written).
inline void write_file_atomic(const std::string& path, const std::string& bytes) {
  namespace fs = std::filesystem;
  const fs::path target(path);
  if (target.filename().empty() || target.filename() == "." || target.filename() == "..")
    throw Error(path, "cannot write (not a file name)");
  std::error_code ec;
  if (fs::is_directory(target, ec)) throw Error(path, "cannot write (a folder of that name exists)");
  const fs::path tmp = target.parent_path() / ("." + target.filename().string() + ".tmp-" + unique_suffix());
  try {
    write_file_direct(tmp, bytes, path);
  } catch (...) {
    fs::remove(tmp, ec);
    throw;
  }
  fs::rename(tmp, target, ec);
  if (ec) {
    std::error_code ignored;
    fs::remove(tmp, ignored);
    throw Error(path, "cannot write (" + ec.message() + ")");
  }
}

}  // namespace io_detail
}  // namespace lpuppet
// ---- end lpuppet/io/file_util.hpp ----

namespace lpuppet {

// ---- conversions to and from OpenCV -----------------------------------------

namespace io_detail {
template <class P>
struct CvDepth;
template <>
struct CvDepth<float> { static constexpr int value = CV_32F; };
template <>
struct CvDepth<double> { static constexpr int value = CV_64F; };
template <>
struct CvDepth<std::uint8_t> { static constexpr int value = CV_8U; };
template <>
struct CvDepth<std::uint16_t> { static constexpr int value = CV_16U; };
template <>
struct CvDepth<int> { static constexpr int value = CV_32S; };

/// 8-bit value of a colour in [0, 1]: rounded, clamped; NaN gives 0.
inline std::uint8_t to_byte(float v) {
  if (!(v > 0.0f)) return 0;
  if (v >= 1.0f) return 255;
  return static_cast<std::uint8_t>(std::lround(static_cast<double>(v) * 255.0));
}
}  // namespace io_detail

/// A copy of `img` as a cv::Mat of the same depth and channel count.
/// The channel order is kept as it is (RGB stays RGB; OpenCV's imgcodecs want BGR).
template <class P>
cv::Mat to_cv(const Image<P>& img) {
  if (img.empty()) return cv::Mat();
  cv::Mat m(img.height, img.width, CV_MAKETYPE(io_detail::CvDepth<P>::value, img.channels));
  for (int y = 0; y < img.height; ++y)
    std::memcpy(m.ptr(y), img.pixel(0, y), sizeof(P) * static_cast<std::size_t>(img.width) * img.channels);
  return m;
}

/// A copy of a cv::Mat as an Image<P>; values are converted without scaling
/// when the depth differs. The channel order is kept as it is.
template <class P>
Image<P> from_cv(const cv::Mat& mat) {
  if (mat.empty()) return Image<P>();
  cv::Mat m = mat;
  if (m.depth() != io_detail::CvDepth<P>::value) mat.convertTo(m, io_detail::CvDepth<P>::value);
  Image<P> img(m.cols, m.rows, m.channels());
  for (int y = 0; y < img.height; ++y)
    std::memcpy(img.pixel(0, y), m.ptr(y), sizeof(P) * static_cast<std::size_t>(img.width) * img.channels);
  return img;
}

// ---- decoding ----------------------------------------------------------------

namespace io_detail {

constexpr std::uintmax_t kMaxImageFileBytes = std::uintmax_t(1) << 30;  ///< 1 GiB
constexpr std::uint64_t kMaxImagePixels = std::uint64_t(1) << 28;      ///< 16384 x 16384

/// For a PNG, refuse absurd sizes from the header before decoding.
inline void check_png_header(const std::string& bytes, const std::string& path) {
  static const unsigned char sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (bytes.size() < 24 || std::memcmp(bytes.data(), sig, 8) != 0) return;
  auto be32 = [&](std::size_t at) {
    return (std::uint32_t(static_cast<unsigned char>(bytes[at])) << 24) |
           (std::uint32_t(static_cast<unsigned char>(bytes[at + 1])) << 16) |
           (std::uint32_t(static_cast<unsigned char>(bytes[at + 2])) << 8) |
           std::uint32_t(static_cast<unsigned char>(bytes[at + 3]));
  };
  const std::uint64_t w = be32(16), h = be32(20);
  if (w * h > kMaxImagePixels)
    throw Error(path, "image too large (" + std::to_string(w) + "x" + std::to_string(h) + " pixels)");
}

/// The decoded image as OpenCV gives it (IMREAD_UNCHANGED: BGR(A) or grey, 8/16-bit or float).
inline cv::Mat decode_image(const std::string& path) {
  const std::string bytes = read_file(path, kMaxImageFileBytes);
  if (bytes.empty()) throw Error(path, "not an image (empty file)");
  check_png_header(bytes, path);
  cv::Mat m;
  try {
    const cv::Mat buf(1, static_cast<int>(bytes.size()), CV_8U, const_cast<char*>(bytes.data()));
    m = cv::imdecode(buf, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception&) {
    m = cv::Mat();
  }
  if (m.empty() || m.dims != 2) throw Error(path, "not an image (cannot be decoded)");
  if (static_cast<std::uint64_t>(m.cols) * static_cast<std::uint64_t>(m.rows) > kMaxImagePixels)
    throw Error(path, "image too large (" + std::to_string(m.cols) + "x" + std::to_string(m.rows) + " pixels)");
  return m;
}

/// What an image file holds, as floats in [0, 1]: RGB, and alpha when the file has one.
struct Decoded {
  ImageF rgb;       ///< 3 channels
  ImageF alpha;     ///< 1 channel, empty when the file has no alpha
};

inline Decoded decode_rgba(const std::string& path) {
  const cv::Mat m = decode_image(path);
  const int nc = m.channels();
  if (nc < 1 || nc > 4) throw Error(path, "not an image (" + std::to_string(nc) + " channels)");
  // Sample k of an 8-bit image is k / 255.0f exactly (and v / 65535.0f for
  // 16-bit), so that writing 8 bits and reading back is lossless.
  float lut[256];
  for (int k = 0; k < 256; ++k) lut[k] = static_cast<float>(k) / 255.0f;
  const int depth = m.depth();
  if (depth != CV_8U && depth != CV_16U && depth != CV_32F && depth != CV_64F)
    throw Error(path, "not an image (unsupported pixel format)");
  auto value = [&](const cv::Mat& mat, int y, int i) -> float {
    switch (depth) {
      case CV_8U: return lut[mat.ptr<std::uint8_t>(y)[i]];
      case CV_16U: return static_cast<float>(mat.ptr<std::uint16_t>(y)[i]) / 65535.0f;
      default: {  // float images: clamped to [0, 1], NaN to 0
        const double v = depth == CV_32F ? static_cast<double>(mat.ptr<float>(y)[i]) : mat.ptr<double>(y)[i];
        return v > 0.0 ? static_cast<float>(std::min(v, 1.0)) : 0.0f;
      }
    }
  };
  Decoded out;
  out.rgb = ImageF(m.cols, m.rows, 3);
  const bool has_alpha = nc == 2 || nc == 4;
  if (has_alpha) out.alpha = ImageF(m.cols, m.rows, 1);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x) {
      const int i = x * nc;
      float* q = out.rgb.pixel(x, y);
      if (nc <= 2) {
        q[0] = q[1] = q[2] = value(m, y, i);  // grey expanded to RGB
      } else {
        q[0] = value(m, y, i + 2);  // OpenCV decodes BGR(A)
        q[1] = value(m, y, i + 1);
        q[2] = value(m, y, i);
      }
      if (has_alpha) out.alpha(x, y) = value(m, y, i + nc - 1);
    }
  return out;
}

inline Mask alpha_to_mask(const ImageF& a) {
  Mask m(a.width, a.height, 1);
  for (std::size_t i = 0; i < a.data.size(); ++i) m.data[i] = to_byte(a.data[i]);
  return m;
}

}  // namespace io_detail

/// Reads an image file as RGB in [0, 1] (3 channels) and 8-bit alpha.
/// An image without alpha gets alpha 255; grey is expanded to RGB; 16-bit is scaled.
inline void read_rgba(const std::string& path, ImageF& rgb, Mask& alpha) {
  io_detail::Decoded d = io_detail::decode_rgba(path);
  alpha = d.alpha.empty() ? Mask(d.rgb.width, d.rgb.height, 1, 255) : io_detail::alpha_to_mask(d.alpha);
  rgb = std::move(d.rgb);
}

/// Reads an image file as RGB in [0, 1] (3 channels); alpha is ignored.
inline ImageF read_rgb(const std::string& path) { return io_detail::decode_rgba(path).rgb; }

/// Reads a mask (1 channel, 0..255): the alpha channel if the file has one,
/// otherwise 255 where the grey value (luma of RGB) is at least 128, else 0.
inline Mask read_mask(const std::string& path) {
  const io_detail::Decoded d = io_detail::decode_rgba(path);
  if (!d.alpha.empty()) return io_detail::alpha_to_mask(d.alpha);
  Mask m(d.rgb.width, d.rgb.height, 1, 0);
  for (int y = 0; y < m.height; ++y)
    for (int x = 0; x < m.width; ++x) {
      const float* p = d.rgb.pixel(x, y);
      const float grey = 0.299f * p[0] + 0.587f * p[1] + 0.114f * p[2];
      m(x, y) = io_detail::to_byte(grey) >= 128 ? 255 : 0;
    }
  return m;
}

// ---- encoding ----------------------------------------------------------------

namespace io_detail {

inline void check_writable_image(const std::string& path, int w, int h, int c, std::initializer_list<int> ok) {
  if (w <= 0 || h <= 0) throw Error(path, "cannot write an empty image");
  if (std::find(ok.begin(), ok.end(), c) == ok.end())
    throw Error(path, "cannot write an image with " + std::to_string(c) + " channels");
}

/// PNG bytes of an 8-bit BGR(A)/grey Mat. Errors name `path`.
inline std::string encode_png(const cv::Mat& m, const std::string& path) {
  std::vector<unsigned char> buf;
  bool ok = false;
  try {
    ok = cv::imencode(".png", m, buf);
  } catch (const cv::Exception&) {
    ok = false;
  }
  if (!ok) throw Error(path, "cannot write (PNG encoding failed)");
  return std::string(buf.begin(), buf.end());
}

/// 8-bit BGR (alpha == nullptr) or BGRA Mat of an RGB (or grey) image.
inline cv::Mat rgb_to_mat8(const ImageF& rgb, const Mask* alpha) {
  const int nc = alpha ? 4 : 3;
  cv::Mat m(rgb.height, rgb.width, CV_MAKETYPE(CV_8U, nc));
  for (int y = 0; y < rgb.height; ++y) {
    std::uint8_t* row = m.ptr<std::uint8_t>(y);
    for (int x = 0; x < rgb.width; ++x) {
      const float* p = rgb.pixel(x, y);
      std::uint8_t* q = row + static_cast<std::size_t>(x) * nc;
      if (rgb.channels == 1) {
        q[0] = q[1] = q[2] = to_byte(p[0]);
      } else {
        q[0] = to_byte(p[2]);
        q[1] = to_byte(p[1]);
        q[2] = to_byte(p[0]);
      }
      if (alpha) q[3] = (*alpha)(x, y);
    }
  }
  return m;
}

/// PNG bytes of RGB + alpha (the layer format of SPEC §6).
inline std::string encode_rgba_png(const std::string& path, const ImageF& rgb, const Mask& alpha) {
  check_writable_image(path, rgb.width, rgb.height, rgb.channels, {1, 3});
  if (alpha.width != rgb.width || alpha.height != rgb.height || alpha.channels != 1)
    throw Error(path, "cannot write: alpha is " + std::to_string(alpha.width) + "x" + std::to_string(alpha.height) +
                          "x" + std::to_string(alpha.channels) + " but the image is " + std::to_string(rgb.width) +
                          "x" + std::to_string(rgb.height) + "x1");
  return encode_png(rgb_to_mat8(rgb, &alpha), path);
}

}  // namespace io_detail

/// Writes an RGBA PNG: colours in [0, 1] rounded to 8 bits, alpha as given.
inline void write_rgba_png(const std::string& path, const ImageF& rgb, const Mask& alpha) {
  io_detail::write_file_atomic(path, io_detail::encode_rgba_png(path, rgb, alpha));
}

/// Writes an RGB PNG (a 1-channel image is written as grey RGB).
inline void write_rgb_png(const std::string& path, const ImageF& rgb) {
  io_detail::check_writable_image(path, rgb.width, rgb.height, rgb.channels, {1, 3});
  io_detail::write_file_atomic(path, io_detail::encode_png(io_detail::rgb_to_mat8(rgb, nullptr), path));
}

/// Writes a 1-channel 8-bit mask as a grey PNG.
inline void write_mask_png(const std::string& path, const Mask& mask) {
  io_detail::check_writable_image(path, mask.width, mask.height, mask.channels, {1});
  io_detail::write_file_atomic(path, io_detail::encode_png(to_cv(mask), path));
}

/// A label image as SPEC §7's STEM.labels.png: 8-bit, 0 background, k = 1 + the layer's index.
inline void write_labels_png(const std::string& path, const LabelImage& labels) {
  Mask m(labels.width, labels.height, 1, 0);
  for (std::size_t i = 0; i < labels.data.size(); ++i) {
    const int v = labels.data[i];
    if (v > 254) throw Error(path, "cannot write a label image with more than 255 layers");
    m.data[i] = static_cast<std::uint8_t>(v < 0 ? 0 : v + 1);
  }
  write_mask_png(path, m);
}

/// Reads a label image of SPEC §7 back: −1 background, else the layer index.
inline LabelImage read_labels_png(const std::string& path) {
  const cv::Mat raw = io_detail::decode_image(path);
  if (raw.channels() != 1 || raw.depth() != CV_8U) throw Error(path, "not an 8-bit single-channel label image");
  LabelImage out(raw.cols, raw.rows, 1, -1);
  for (int y = 0; y < raw.rows; ++y)
    for (int x = 0; x < raw.cols; ++x) out(x, y) = static_cast<int>(raw.at<std::uint8_t>(y, x)) - 1;
  return out;
}

// ---- PFM ---------------------------------------------------------------------

namespace io_detail {
inline bool host_little_endian() {
  const std::uint32_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}
inline bool pfm_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }
}  // namespace io_detail

/// Writes a 1- or 3-channel float image as little-endian PFM ("Pf"/"PF", scale
/// -1, rows bottom to top as the format wants): lossless, NaN and inf included.
inline void write_pfm(const std::string& path, const ImageF& img) {
  io_detail::check_writable_image(path, img.width, img.height, img.channels, {1, 3});
  std::string bytes = std::string(img.channels == 3 ? "PF" : "Pf") + "\n" + std::to_string(img.width) + " " +
                      std::to_string(img.height) + "\n-1\n";
  const std::size_t header = bytes.size();
  const std::size_t row = static_cast<std::size_t>(img.width) * img.channels;
  bytes.resize(header + row * img.height * 4);
  const bool swap = !io_detail::host_little_endian();
  char* out = &bytes[header];
  for (int y = img.height - 1; y >= 0; --y) {
    const float* p = img.pixel(0, y);
    for (std::size_t i = 0; i < row; ++i, out += 4) {
      std::memcpy(out, p + i, 4);
      if (swap) {
        std::swap(out[0], out[3]);
        std::swap(out[1], out[2]);
      }
    }
  }
  io_detail::write_file_atomic(path, bytes);
}

/// Reads a 1- or 3-channel PFM (either byte order; rows bottom to top).
inline ImageF read_pfm(const std::string& path) {
  const std::string bytes = io_detail::read_file(path, io_detail::kMaxImageFileBytes + 4096);
  std::size_t pos = 0;
  auto bad = [&](const std::string& what) { return Error(path, "not a PFM file (" + what + ")"); };
  // Tokens: "PF"/"Pf", width, height, scale, each separated by whitespace;
  // exactly one whitespace byte ends the header.
  auto token = [&](std::size_t max_len) {
    while (pos < bytes.size() && io_detail::pfm_space(bytes[pos])) ++pos;
    if (pos >= bytes.size()) throw Error(path, "truncated PFM (incomplete header)");
    const std::size_t start = pos;
    while (pos < bytes.size() && !io_detail::pfm_space(bytes[pos]) && pos - start <= max_len) ++pos;
    if (pos == start || pos - start > max_len) throw bad("bad header");
    return bytes.substr(start, pos - start);
  };
  if (bytes.size() < 2 || bytes[0] != 'P' || (bytes[1] != 'F' && bytes[1] != 'f')) throw bad("no PF/Pf signature");
  const int channels = bytes[1] == 'F' ? 3 : 1;
  pos = 2;
  if (pos >= bytes.size() || !io_detail::pfm_space(bytes[pos])) throw bad("bad header");
  auto dimension = [&](const char* what) {
    const std::string t = token(9);
    for (char c : t)
      if (c < '0' || c > '9') throw bad(std::string("bad ") + what);
    const long v = std::stol(t);
    if (v <= 0) throw bad(std::string("bad ") + what);
    return static_cast<int>(v);
  };
  const int w = dimension("width");
  const int h = dimension("height");
  const std::string st = token(64);
  char* end = nullptr;
  const double scale = std::strtod(st.c_str(), &end);
  if (end != st.c_str() + st.size() || !std::isfinite(scale) || scale == 0.0) throw bad("bad scale");
  if (pos >= bytes.size()) throw Error(path, "truncated PFM (no pixel data)");
  ++pos;  // the single whitespace byte after the scale
  const std::uint64_t need = static_cast<std::uint64_t>(w) * static_cast<std::uint64_t>(h) * channels * 4;
  if (static_cast<std::uint64_t>(w) * static_cast<std::uint64_t>(h) > io_detail::kMaxImagePixels)
    throw Error(path, "image too large (" + std::to_string(w) + "x" + std::to_string(h) + " pixels)");
  const std::uint64_t have = bytes.size() - pos;
  if (have < need)
    throw Error(path, "truncated PFM (" + std::to_string(w) + "x" + std::to_string(h) + "x" +
                          std::to_string(channels) + " needs " + std::to_string(need) + " bytes of pixel data, found " +
                          std::to_string(have) + ")");
  const bool file_little = scale < 0;
  const bool swap = file_little != io_detail::host_little_endian();
  ImageF img(w, h, channels);
  const std::size_t row = static_cast<std::size_t>(w) * channels;
  const char* in = bytes.data() + pos;
  for (int y = h - 1; y >= 0; --y) {
    float* p = img.pixel(0, y);
    for (std::size_t i = 0; i < row; ++i, in += 4) {
      char b[4] = {in[0], in[1], in[2], in[3]};
      if (swap) {
        std::swap(b[0], b[3]);
        std::swap(b[1], b[2]);
      }
      std::memcpy(p + i, b, 4);
    }
  }
  return img;
}

}  // namespace lpuppet
// ---- end lpuppet/io/image_io.hpp ----
// ---- begin lpuppet/io/pose_io.hpp ----
/// @file pose_io.hpp
/// Poses as JSON (SPEC §7): one pose is {"scale": s, "layers": {"torso":
/// [[θ, tx, ty], ...], ...}}; poses.json is {"frames": [{"image", "parent",
/// "scale", "layers", "energy", "confidence", "seconds"}, ...]}. Also the
/// points of `--track` (POINTS.json, {"points": [{"layer": "head", "at": [x, y]}]})
/// and tracks.json ({"frames": [{"image": ..., "points": [[x, y], ...]}]}).
/// Reading validates and throws lpuppet::Error naming the file and the field;
/// writing is atomic.

// ---- begin lpuppet/io/json_util.hpp ----
/// @file json_util.hpp
/// JSON reading and writing for the file formats of SPEC §6 and §7, with
/// nlohmann/json (SPEC §6: OpenCV's FileStorage rejects null and \u escapes and
/// cannot write keys such as "arm.L"). Parsing refuses duplicate keys and
/// nesting deeper than 64 levels; checks give one-line messages that name the
/// file, the place (e.g. `layer 'head'`) and the field.
#include <cstdio>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <set>


namespace lpuppet {
namespace io_detail {

using json = nlohmann::json;
using ordered_json = nlohmann::ordered_json;

constexpr int kMaxJsonDepth = 64;

/// A string for a message: control characters escaped, at most ~60 bytes.
inline std::string show(const std::string& s) {
  std::string out;
  std::size_t n = 0;
  for (; n < s.size() && out.size() < 60; ++n) {
    const unsigned char c = static_cast<unsigned char>(s[n]);
    if (c < 0x20 || c == 0x7f) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", c);
      out += buf;
    } else {
      out += static_cast<char>(c);
    }
  }
  if (n < s.size()) {
    // Do not cut a UTF-8 sequence in half.
    while (!out.empty() && (static_cast<unsigned char>(out.back()) & 0xC0) == 0x80) out.pop_back();
    if (!out.empty() && (static_cast<unsigned char>(out.back()) & 0xC0) == 0xC0) out.pop_back();
    out += "...";
  }
  return out;
}
inline std::string sq(const std::string& s) { return "'" + show(s) + "'"; }
inline std::string dq(const std::string& s) { return "\"" + show(s) + "\""; }

/// A number for a message ("120", "0.5", "1e+308").
inline std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}
inline std::string point_text(const Vec2d& p) { return "(" + num(p.x()) + ", " + num(p.y()) + ")"; }

/// "null", "a string", "an array", ...
inline std::string type_phrase(const json& j) {
  switch (j.type()) {
    case json::value_t::null: return "null";
    case json::value_t::boolean: return "a boolean";
    case json::value_t::number_integer:
    case json::value_t::number_unsigned:
    case json::value_t::number_float: return "a number";
    case json::value_t::string: return "a string";
    case json::value_t::array: return "an array";
    case json::value_t::object: return "an object";
    default: return "not a JSON value";
  }
}

/// `s` with bytes that are not valid UTF-8 written as \xNN (nlohmann's
/// parse errors quote the raw input they last read).
inline std::string printable(const std::string& s) {
  std::string out;
  for (std::size_t i = 0; i < s.size();) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    std::size_t n = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xE ? 3 : (c >> 3) == 0x1E ? 4 : 0;
    for (std::size_t k = 1; n && k < n; ++k)
      if (i + k >= s.size() || (static_cast<unsigned char>(s[i + k]) & 0xC0) != 0x80) n = 0;
    if (n == 0) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", c);
      out += buf;
      ++i;
    } else {
      out.append(s, i, n);
      i += n;
    }
  }
  return out;
}

/// Parses JSON text; errors name `file`, with nlohmann's position for syntax errors.
inline json parse_json_text(const std::string& text, const std::string& file) {
  if (text.find_first_not_of(" \t\r\n") == std::string::npos) throw Error(file, "empty file (expected JSON)");
  std::vector<std::set<std::string>> keys;  // keys seen in each open object
  const json::parser_callback_t callback = [&](int depth, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        if (depth >= kMaxJsonDepth)
          throw Error(file, "invalid JSON: nested more than " + std::to_string(kMaxJsonDepth) + " levels deep");
        if (event == json::parse_event_t::object_start) keys.emplace_back();
        break;
      case json::parse_event_t::object_end:
        if (!keys.empty()) keys.pop_back();
        break;
      case json::parse_event_t::key:
        if (!keys.empty() && parsed.is_string() && !keys.back().insert(parsed.get<std::string>()).second)
          throw Error(file, "invalid JSON: duplicate field " + dq(parsed.get<std::string>()) + " in one object");
        break;
      default: break;
    }
    return true;
  };
  try {
    return json::parse(text, callback, /*allow_exceptions=*/true, /*ignore_comments=*/false);
  } catch (const json::parse_error& e) {
    std::string what = e.what();
    const std::size_t p = what.find("] ");
    if (what.compare(0, 1, "[") == 0 && p != std::string::npos) what = what.substr(p + 2);
    throw Error(file, "invalid JSON: " + printable(what) + " (byte " + std::to_string(e.byte) + ")");
  } catch (const json::exception& e) {
    std::string what = e.what();
    const std::size_t p = what.find("] ");
    if (what.compare(0, 1, "[") == 0 && p != std::string::npos) what = what.substr(p + 2);
    throw Error(file, "invalid JSON: " + printable(what));
  }
}

/// Reads and parses a JSON file of at most `max_bytes`.
inline json parse_json_file(const std::string& file, std::uintmax_t max_bytes) {
  return parse_json_text(read_file(file, max_bytes), file);
}

/// Where a check happens: the file and a place inside it (`layer 'head'`, may be empty).
struct Where {
  std::string file;
  std::string place;
  Where at(const std::string& sub) const { return Where{file, place.empty() ? sub : place + ": " + sub}; }
  Error fail(const std::string& problem) const { return Error(file, place.empty() ? problem : place + ": " + problem); }
};

/// Requires an object whose keys are all in `allowed`; names the first unknown one.
inline void check_object(const json& j, std::initializer_list<const char*> allowed, const Where& w,
                         const std::string& what) {
  if (!j.is_object()) throw w.fail(what + " must be an object, not " + type_phrase(j));
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool known = false;
    for (const char* a : allowed) known = known || it.key() == a;
    if (!known) {
      std::string list;
      for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + a;
      throw w.fail("unknown field " + dq(it.key()) + " (expected " + list + ")");
    }
  }
}

/// The value of a required field.
inline const json& required(const json& obj, const char* key, const Where& w) {
  const auto it = obj.find(key);
  if (it == obj.end()) throw w.fail(std::string("missing field \"") + key + "\"");
  return *it;
}
/// The value of an optional field, or nullptr.
inline const json* optional(const json& obj, const char* key) {
  const auto it = obj.find(key);
  return it == obj.end() ? nullptr : &*it;
}

inline std::string get_string(const json& j, const char* field, const Where& w) {
  if (!j.is_string()) throw w.fail(std::string("field \"") + field + "\" must be a string, not " + type_phrase(j));
  return j.get<std::string>();
}

/// A finite number with |v| <= limit.
inline double get_number(const json& j, const std::string& field, const Where& w, double limit = 1e9) {
  if (!j.is_number()) throw w.fail(field + " must be a number, not " + type_phrase(j));
  const double v = j.get<double>();
  if (!std::isfinite(v) || std::abs(v) > limit)
    throw w.fail(field + " is " + num(v) + ", out of range (at most " + num(limit) + " in magnitude)");
  return v;
}

/// An integer-valued number within ±limit (3.0 is accepted as 3).
inline int get_int(const json& j, const std::string& field, const Where& w, double limit) {
  if (!j.is_number()) throw w.fail(field + " must be an integer, not " + type_phrase(j));
  const double v = j.get<double>();
  if (!std::isfinite(v) || v != std::floor(v)) throw w.fail(field + " must be an integer, not " + j.dump());
  if (std::abs(v) > limit) throw w.fail(field + " is " + num(v) + ", out of range (at most " + num(limit) + " in magnitude)");
  return static_cast<int>(v);
}

/// An [x, y] point of finite numbers.
inline Vec2d get_point(const json& j, const std::string& field, const Where& w, double limit = 1e9) {
  if (!j.is_array() || j.size() != 2 || !j[0].is_number() || !j[1].is_number())
    throw w.fail(field + " must be [x, y] (two numbers), not " + (j.is_array() ? show(j.dump()) : type_phrase(j)));
  return Vec2d(get_number(j[0], field + " x", w, limit), get_number(j[1], field + " y", w, limit));
}

// ---- writing -------------------------------------------------------------------

/// One JSON value on one line, with a space after ',' and ':'.
inline std::string dump_inline(const ordered_json& j) {
  if (j.is_array()) {
    std::string s = "[";
    for (std::size_t i = 0; i < j.size(); ++i) s += (i ? ", " : "") + dump_inline(j[i]);
    return s + "]";
  }
  if (j.is_object()) {
    std::string s = "{";
    bool first = true;
    for (auto it = j.begin(); it != j.end(); ++it, first = false)
      s += (first ? "" : ", ") + ordered_json(it.key()).dump() + ": " + dump_inline(it.value());
    return s + "}";
  }
  return j.dump();
}

/// Readable JSON: containers that fit in 100 columns on one line, others one item per line.
inline void dump_pretty(const ordered_json& j, std::string& out, int indent) {
  const std::string flat = dump_inline(j);
  if ((!j.is_array() && !j.is_object()) || j.empty() || (indent > 0 && flat.size() + indent <= 100)) {
    out += flat;
    return;
  }
  const std::string pad(static_cast<std::size_t>(indent) + 2, ' ');
  out += j.is_array() ? "[\n" : "{\n";
  bool first = true;
  for (auto it = j.begin(); it != j.end(); ++it, first = false) {
    out += (first ? "" : ",\n") + pad;
    if (j.is_object()) out += ordered_json(it.key()).dump() + ": ";
    dump_pretty(it.value(), out, indent + 2);
  }
  out += "\n" + std::string(static_cast<std::size_t>(indent), ' ') + (j.is_array() ? "]" : "}");
}

/// The text of a JSON document for `file`; errors (e.g. invalid UTF-8 in a name) name it.
inline std::string json_text(const ordered_json& j, const std::string& file) {
  try {
    std::string out;
    dump_pretty(j, out, 0);
    return out + "\n";
  } catch (const json::exception& e) {
    std::string what = e.what();
    const std::size_t p = what.find("] ");
    if (what.compare(0, 1, "[") == 0 && p != std::string::npos) what = what.substr(p + 2);
    throw Error(file, "cannot write: " + what);
  }
}

/// A finite number for writing; NaN or inf would be written as null.
inline double finite_for_writing(double v, const Where& w, const std::string& what) {
  if (!std::isfinite(v)) throw w.fail("cannot write " + what + ": it is " + num(v) + " (not finite)");
  return v;
}

}  // namespace io_detail
}  // namespace lpuppet
// ---- end lpuppet/io/json_util.hpp ----

namespace lpuppet {

/// One fitted frame of poses.json (SPEC §7).
struct PoseFrame {
  std::string image;     ///< the frame's file name
  std::string parent;    ///< the frame it started from; "" for the reference pose
  Pose pose;
  double energy = 0;
  double confidence = 0; ///< in [0, 1]
  double seconds = 0;
};

/// A point to track (SPEC §7 POINTS.json): a layer and a reference point on it.
struct TrackPoint {
  int layer = -1;
  Vec2d at = Vec2d::Zero();
};

/// One frame of tracks.json: where the track points landed, in POINTS.json order.
struct TrackFrame {
  std::string image;
  std::vector<Vec2d> points;
};

namespace io_detail {

constexpr std::uintmax_t kMaxPosesBytes = std::uintmax_t(256) << 20;  ///< poses.json / tracks.json limit
constexpr std::uintmax_t kMaxPointsBytes = std::uintmax_t(16) << 20;  ///< POINTS.json limit
constexpr double kMaxPoseValue = 1e6;    ///< |θ|, |t| bound: beyond it a pose is absurd
constexpr double kMinScale = 1e-3, kMaxScale = 1e3;

template <class J>
J pose_json(const Puppet& puppet, const Pose& pose, const Where& w) {
  if (!pose.fits(puppet)) throw w.fail("cannot write: the pose does not fit the puppet (layer or handle count)");
  J j;
  j["scale"] = finite_for_writing(pose.scale, w, "the scale");
  J layers = J::object();
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Where wl = w.at("layer " + sq(puppet.layers[l].name));
    J handles = J::array();
    const Eigen::VectorXd& p = pose.layers[static_cast<std::size_t>(l)];
    for (Eigen::Index h = 0; 3 * h + 2 < p.size(); ++h)
      handles.push_back({finite_for_writing(p[3 * h], wl, "θ"), finite_for_writing(p[3 * h + 1], wl, "tx"),
                         finite_for_writing(p[3 * h + 2], wl, "ty")});
    layers[puppet.layers[l].name] = handles;
  }
  j["layers"] = layers;
  return j;
}

/// The pose in a JSON object with "scale" and "layers" (other keys are the caller's).
inline Pose parse_pose(const Puppet& puppet, const json& j, const Where& w) {
  Pose pose;
  pose.scale = get_number(required(j, "scale", w), "field \"scale\"", w, kMaxScale);
  if (pose.scale < kMinScale) throw w.fail("field \"scale\" is " + num(pose.scale) + "; it must be at least " + num(kMinScale));
  const json& layers = required(j, "layers", w);
  if (!layers.is_object())
    throw w.fail("field \"layers\" must be an object {\"layer name\": [[θ, tx, ty], ...]}, not " + type_phrase(layers));
  for (auto it = layers.begin(); it != layers.end(); ++it)
    if (puppet.find_layer(it.key()) < 0) throw w.fail("field \"layers\" names an unknown layer " + sq(it.key()));
  for (const Layer& l : puppet.layers) {
    const auto it = layers.find(l.name);
    if (it == layers.end()) throw w.fail("field \"layers\" is missing layer " + sq(l.name));
    const Where wl = w.at("layer " + sq(l.name));
    if (!it->is_array()) throw wl.fail("must be an array of [θ, tx, ty], not " + type_phrase(*it));
    if (it->size() != static_cast<std::size_t>(l.handle_count()))
      throw wl.fail(std::to_string(it->size()) + " handle transforms given, the puppet has " +
                    std::to_string(l.handle_count()) + " handles");
    Eigen::VectorXd p(l.parameter_count());
    for (int h = 0; h < l.handle_count(); ++h) {
      const json& t = (*it)[static_cast<std::size_t>(h)];
      const std::string what = "handle " + std::to_string(h);
      if (!t.is_array() || t.size() != 3)
        throw wl.fail(what + " must be [θ, tx, ty] (three numbers), not " + (t.is_array() ? show(t.dump()) : type_phrase(t)));
      p[3 * h] = get_number(t[0], what + " θ", wl, kMaxPoseValue);
      p[3 * h + 1] = get_number(t[1], what + " tx", wl, kMaxPoseValue);
      p[3 * h + 2] = get_number(t[2], what + " ty", wl, kMaxPoseValue);
    }
    pose.layers.push_back(p);
  }
  return pose;
}

/// Wraps a nlohmann exception a check missed as a one-line Error naming the file.
template <class F>
auto with_json_errors(const std::string& file, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const json::exception& e) {
    throw Error(file, std::string("invalid content: ") + e.what());
  }
}

}  // namespace io_detail

/// {"scale": s, "layers": {"torso": [[θ, tx, ty], ...], ...}} (SPEC §7).
/// Throws lpuppet::Error if the pose does not fit the puppet or is not finite.
inline nlohmann::json pose_to_json(const Puppet& puppet, const Pose& pose) {
  return io_detail::pose_json<nlohmann::json>(puppet, pose, io_detail::Where{"", "pose"});
}

/// The pose in `j` (an object with "scale" and "layers" and no other field),
/// validated against the puppet: every layer present, the right handle count,
/// finite numbers. @param file  named in errors
inline Pose pose_from_json(const Puppet& puppet, const nlohmann::json& j, const std::string& file) {
  const io_detail::Where w{file, ""};
  io_detail::check_object(j, {"scale", "layers"}, w, "a pose");
  return io_detail::with_json_errors(file, [&] { return io_detail::parse_pose(puppet, j, w); });
}

/// Reads poses.json (SPEC §7). "image", "scale" and "layers" are required;
/// "parent" (default ""), "energy", "confidence" (in [0, 1]) and "seconds" are optional.
inline std::vector<PoseFrame> read_poses(const std::string& path, const Puppet& puppet) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxPosesBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"frames"}, where, "the top level");
    const json& frames = required(doc, "frames", where);
    if (!frames.is_array()) throw where.fail("field \"frames\" must be an array, not " + type_phrase(frames));
    std::vector<PoseFrame> out;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const json& f = frames[i];
      Where w = where.at("frames[" + std::to_string(i) + "]");
      if (!f.is_object()) throw w.fail("a frame must be an object, not " + type_phrase(f));
      PoseFrame frame;
      frame.image = get_string(required(f, "image", w), "image", w);
      w = where.at("frames[" + std::to_string(i) + "] (" + show(frame.image) + ")");
      check_object(f, {"image", "parent", "scale", "layers", "energy", "confidence", "seconds"}, w, "a frame");
      if (const json* p = optional(f, "parent")) frame.parent = get_string(*p, "parent", w);
      frame.pose = parse_pose(puppet, f, w);
      if (const json* e = optional(f, "energy")) frame.energy = get_number(*e, "field \"energy\"", w, 1e300);
      if (const json* c = optional(f, "confidence")) {
        frame.confidence = get_number(*c, "field \"confidence\"", w, 1e300);
        if (frame.confidence < 0 || frame.confidence > 1)
          throw w.fail("field \"confidence\" is " + num(frame.confidence) + ", not in [0, 1]");
      }
      if (const json* s = optional(f, "seconds")) {
        frame.seconds = get_number(*s, "field \"seconds\"", w, 1e300);
        if (frame.seconds < 0) throw w.fail("field \"seconds\" is negative");
      }
      out.push_back(std::move(frame));
    }
    return out;
  });
}

/// Writes poses.json exactly as SPEC §7 (keys in its order), atomically.
inline void write_poses(const std::string& path, const Puppet& puppet, const std::vector<PoseFrame>& frames) {
  using namespace io_detail;
  const Where where{path, ""};
  ordered_json doc;
  doc["frames"] = ordered_json::array();
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const PoseFrame& f = frames[i];
    const Where w = where.at("frame " + sq(f.image));
    ordered_json pose = pose_json<ordered_json>(puppet, f.pose, w);
    ordered_json j;
    j["image"] = f.image;
    j["parent"] = f.parent;
    j["scale"] = std::move(pose["scale"]);
    j["layers"] = std::move(pose["layers"]);
    j["energy"] = finite_for_writing(f.energy, w, "the energy");
    j["confidence"] = finite_for_writing(f.confidence, w, "the confidence");
    j["seconds"] = finite_for_writing(f.seconds, w, "the seconds");
    doc["frames"].push_back(j);
  }
  write_file_atomic(path, json_text(doc, path));
}

/// Reads POINTS.json for `--track` (SPEC §7): {"points": [{"layer": "head", "at": [x, y]}, ...]},
/// reference pixels inside the frame; at least one point.
inline std::vector<TrackPoint> read_track_points(const std::string& path, const Puppet& puppet) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxPointsBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"points"}, where, "the top level");
    const json& points = required(doc, "points", where);
    if (!points.is_array()) throw where.fail("field \"points\" must be an array, not " + type_phrase(points));
    if (points.empty()) throw where.fail("no points (field \"points\" is empty)");
    std::vector<TrackPoint> out;
    for (std::size_t i = 0; i < points.size(); ++i) {
      const Where w = where.at("points[" + std::to_string(i) + "]");
      check_object(points[i], {"layer", "at"}, w, "a point");
      TrackPoint t;
      const std::string name = get_string(required(points[i], "layer", w), "layer", w);
      t.layer = puppet.find_layer(name);
      if (t.layer < 0) throw w.fail("unknown layer " + sq(name));
      t.at = get_point(required(points[i], "at", w), "field \"at\"", w, std::numeric_limits<double>::max());
      if (!(t.at.x() >= -0.5 && t.at.y() >= -0.5 && t.at.x() <= puppet.width - 0.5 && t.at.y() <= puppet.height - 0.5))
        throw w.fail("point " + point_text(t.at) + " is outside the " + std::to_string(puppet.width) + "x" +
                     std::to_string(puppet.height) + " reference frame");
      out.push_back(t);
    }
    return out;
  });
}

/// Writes tracks.json (SPEC §7): {"frames": [{"image": ..., "points": [[x, y], ...]}]}, atomically.
inline void write_tracks(const std::string& path, const std::vector<TrackFrame>& frames) {
  using namespace io_detail;
  const Where where{path, ""};
  ordered_json doc;
  doc["frames"] = ordered_json::array();
  for (const TrackFrame& f : frames) {
    const Where w = where.at("frame " + sq(f.image));
    ordered_json j;
    j["image"] = f.image;
    j["points"] = ordered_json::array();
    for (const Vec2d& p : f.points)
      j["points"].push_back({finite_for_writing(p.x(), w, "a point"), finite_for_writing(p.y(), w, "a point")});
    doc["frames"].push_back(j);
  }
  write_file_atomic(path, json_text(doc, path));
}

/// Reads tracks.json as written by write_tracks().
inline std::vector<TrackFrame> read_tracks(const std::string& path) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxPosesBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"frames"}, where, "the top level");
    const json& frames = required(doc, "frames", where);
    if (!frames.is_array()) throw where.fail("field \"frames\" must be an array, not " + type_phrase(frames));
    std::vector<TrackFrame> out;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const Where w = where.at("frames[" + std::to_string(i) + "]");
      check_object(frames[i], {"image", "points"}, w, "a frame");
      TrackFrame t;
      t.image = get_string(required(frames[i], "image", w), "image", w);
      const json& pts = required(frames[i], "points", w);
      if (!pts.is_array()) throw w.fail("field \"points\" must be an array, not " + type_phrase(pts));
      for (std::size_t k = 0; k < pts.size(); ++k)
        t.points.push_back(get_point(pts[k], "points[" + std::to_string(k) + "]", w));
      out.push_back(std::move(t));
    }
    return out;
  });
}

}  // namespace lpuppet
// ---- end lpuppet/io/pose_io.hpp ----
// ---- begin lpuppet/io/puppet_io.hpp ----
/// @file puppet_io.hpp
/// The puppet folder of SPEC §6: `puppet.json` plus one RGBA PNG per layer,
/// all the size of the reference frame.
///
///   {"layers": [{"name": "torso", "image": "torso.png", "depth": 3, "parent": "",
///                "handles": [[120, 200], [130, 260]]},
///               {"name": "head", "image": "head.png", "depth": 1, "parent": "torso",
///                "handles": [[125, 110]], "joints": [{"at": [124, 150], "type": "hinge"}]}]}
///
/// read_puppet() parses and validates it (every problem a one-line
/// lpuppet::Error naming puppet.json or the PNG); load_puppet() also meshes it
/// (model/build.hpp); save_puppet() writes it back atomically (a temporary
/// sibling folder renamed into place).
#include <cctype>


namespace lpuppet {

namespace io_detail {

constexpr std::uintmax_t kMaxPuppetJsonBytes = std::uintmax_t(16) << 20;  ///< puppet.json larger than 16 MiB is refused
constexpr double kMaxDepth = 1e6;                                          ///< |depth| bound
constexpr double kJointReach = 3.0;   ///< SPEC §1/§6: a joint lies within 3 px of opaque pixels of both layers
constexpr int kMaxLayers = 255;       ///< SPEC §7: labels are 8-bit, k = 1 + layer index
constexpr double kMinHandleGap = 1.0; ///< handles of one layer closer than this coincide

/// A relative plain file name inside the puppet folder: no folder part, not
/// absolute, no "..", no control characters, not puppet.json itself.
inline bool plain_file_name(const std::string& s) {
  if (s.empty() || s == "." || s == "..") return false;
  for (char c : s)
    if (c == '/' || c == '\\' || static_cast<unsigned char>(c) < 0x20) return false;
  if (s.size() >= 2 && s[1] == ':') return false;  // "C:head.png"
  std::string lower = s;
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return lower != "puppet.json";
}

/// ASCII lower case, to catch names that collide on case-insensitive file systems.
inline std::string fold_case(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

inline bool has_control_char(const std::string& s) {
  for (char c : s)
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) return true;
  return false;
}

/// A layer as written in puppet.json, before the images are loaded.
struct LayerSpec {
  std::string name, image, parent;
  int depth = 0;
  std::vector<Vec2d> handles;
  std::vector<Joint> joints;
};

inline LayerSpec parse_layer(const json& j, std::size_t index, const Where& file) {
  Where w = file.at("layers[" + std::to_string(index) + "]");
  if (!j.is_object()) throw w.fail("a layer must be an object, not " + type_phrase(j));
  LayerSpec s;
  // The name first, so that every later message can say `layer 'head'`.
  s.name = get_string(required(j, "name", w), "name", w);
  if (s.name.empty()) throw w.fail("field \"name\" is empty");
  if (has_control_char(s.name)) throw w.fail("field \"name\" contains control characters");
  w = file.at("layer " + sq(s.name));
  check_object(j, {"name", "image", "depth", "parent", "handles", "joints"}, w, "a layer");

  s.image = get_string(required(j, "image", w), "image", w);
  if (!plain_file_name(s.image))
    throw w.fail("field \"image\" must be a plain file name inside the puppet folder (no folders, no \"..\"), not " +
                 dq(s.image));
  s.depth = get_int(required(j, "depth", w), "field \"depth\"", w, kMaxDepth);
  s.parent = get_string(required(j, "parent", w), "parent", w);

  const json& handles = required(j, "handles", w);
  if (!handles.is_array())
    throw w.fail("field \"handles\" must be an array of [x, y] points, not " + type_phrase(handles));
  if (handles.empty()) throw w.fail("no handles (field \"handles\" is empty; a layer needs at least one)");
  for (std::size_t i = 0; i < handles.size(); ++i)
    s.handles.push_back(get_point(handles[i], "handles[" + std::to_string(i) + "]", w,
                                  std::numeric_limits<double>::max()));

  if (const json* joints = optional(j, "joints")) {
    if (!joints->is_array())
      throw w.fail("field \"joints\" must be an array of {\"at\": [x, y], \"type\": ...}, not " + type_phrase(*joints));
    for (std::size_t i = 0; i < joints->size(); ++i) {
      const json& jj = (*joints)[i];
      const Where wj = w.at("joints[" + std::to_string(i) + "]");
      check_object(jj, {"at", "type"}, wj, "a joint");
      Joint joint;
      joint.at = get_point(required(jj, "at", wj), "field \"at\"", wj, std::numeric_limits<double>::max());
      const std::string type = get_string(required(jj, "type", wj), "type", wj);
      if (type == "hinge")
        joint.type = JointType::hinge;
      else if (type == "welded")
        joint.type = JointType::welded;
      else
        throw wj.fail("unknown joint type " + dq(type) + " (expected \"hinge\" or \"welded\")");
      s.joints.push_back(joint);
    }
  }
  return s;
}

/// Parent indices from parent names; checks the layers form one tree (SPEC §1).
inline std::vector<int> resolve_tree(const std::vector<LayerSpec>& specs, const Where& file) {
  const int n = static_cast<int>(specs.size());
  std::map<std::string, int> index;
  std::map<std::string, int> images;
  for (int i = 0; i < n; ++i) {
    const auto [it, fresh] = index.emplace(specs[i].name, i);
    if (!fresh)
      throw file.fail("duplicate layer name " + sq(specs[i].name) + " (layers[" + std::to_string(it->second) +
                      "] and layers[" + std::to_string(i) + "])");
    const auto [im, fresh_image] = images.emplace(fold_case(specs[i].image), i);
    if (!fresh_image)
      throw file.fail("layers " + sq(specs[im->second].name) + " and " + sq(specs[i].name) + " use the same image " +
                      dq(specs[i].image) + " (each layer needs its own PNG)");
  }
  std::vector<int> parent(static_cast<std::size_t>(n), -1);
  std::vector<int> roots;
  for (int i = 0; i < n; ++i) {
    const LayerSpec& s = specs[i];
    const Where w = file.at("layer " + sq(s.name));
    if (s.parent.empty()) {
      roots.push_back(i);
      if (!s.joints.empty())
        throw w.fail("is the root (parent \"\") but has joints; only a child has joints to its parent");
      continue;
    }
    const auto it = index.find(s.parent);
    if (it == index.end()) throw w.fail("unknown parent " + sq(s.parent) + " (no layer has that name)");
    if (it->second == i) throw w.fail("is its own parent");
    parent[i] = it->second;
  }
  if (roots.empty()) throw file.fail("no root layer: every layer has a parent (the root has \"parent\": \"\")");
  if (roots.size() > 1)
    throw file.fail("more than one root layer (" + sq(specs[roots[0]].name) + " and " + sq(specs[roots[1]].name) +
                    " have \"parent\": \"\"); a puppet is one tree");
  // With one root, a layer that does not reach it within n steps is on a cycle.
  for (int i = 0; i < n; ++i) {
    int k = i, steps = 0;
    while (k >= 0 && steps <= n) k = parent[k], ++steps;
    if (k < 0) continue;
    // Walk into the cycle, then list it.
    k = i;
    for (int s = 0; s < n; ++s) k = parent[k];
    std::string cycle = sq(specs[k].name);
    for (int m = parent[k]; ; m = parent[m]) {
      cycle += " -> " + sq(specs[m].name);
      if (m == k) break;
    }
    throw file.fail("the parents form a cycle: " + cycle);
  }
  return parent;
}

/// Distance from p to the nearest opaque pixel centre, if within `reach`; else +inf.
inline double distance_to_opaque(const Mask& alpha, const Vec2d& p, double reach) {
  const double inf = std::numeric_limits<double>::infinity();
  if (!(p.x() > -reach - 1 && p.y() > -reach - 1 && p.x() < alpha.width + reach && p.y() < alpha.height + reach))
    return inf;
  const int x0 = std::max(0, static_cast<int>(std::ceil(p.x() - reach)));
  const int x1 = std::min(alpha.width - 1, static_cast<int>(std::floor(p.x() + reach)));
  const int y0 = std::max(0, static_cast<int>(std::ceil(p.y() - reach)));
  const int y1 = std::min(alpha.height - 1, static_cast<int>(std::floor(p.y() + reach)));
  double best = inf;
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x)
      if (opaque(alpha, x, y)) best = std::min(best, (Vec2d(x, y) - p).squaredNorm());
  return std::sqrt(best);
}

inline Puppet read_puppet_checked(const std::string& dir, const std::string& file) {
  namespace fs = std::filesystem;
  const Where where{file, ""};
  const json doc = parse_json_file(file, kMaxPuppetJsonBytes);
  if (!doc.is_object()) throw where.fail("the top level must be a JSON object {\"layers\": [...]}, not " + type_phrase(doc));
  check_object(doc, {"layers"}, where, "the top level");
  const json& layers = required(doc, "layers", where);
  if (!layers.is_array()) throw where.fail("field \"layers\" must be an array, not " + type_phrase(layers));
  if (layers.empty()) throw where.fail("no layers (field \"layers\" is empty)");
  if (layers.size() > static_cast<std::size_t>(kMaxLayers))
    throw where.fail("too many layers (" + std::to_string(layers.size()) + "; at most " + std::to_string(kMaxLayers) +
                     ", as labels are 8-bit)");
  std::vector<LayerSpec> specs;
  for (std::size_t i = 0; i < layers.size(); ++i) specs.push_back(parse_layer(layers[i], i, where));
  const std::vector<int> parent = resolve_tree(specs, where);

  Puppet puppet;
  puppet.layers.resize(specs.size());
  std::string first_png, first_name;
  for (std::size_t i = 0; i < specs.size(); ++i) {
    LayerSpec& s = specs[i];
    Layer& l = puppet.layers[i];
    const std::string png = (fs::path(dir) / s.image).string();
    const std::string who = "layer " + sq(s.name);
    try {
      read_rgba(png, l.texture, l.alpha);
    } catch (const Error& e) {
      throw Error(e.file(), who + ": " + e.problem());
    }
    if (i == 0) {
      puppet.width = l.alpha.width;
      puppet.height = l.alpha.height;
      first_png = s.image;
      first_name = s.name;
    } else if (l.alpha.width != puppet.width || l.alpha.height != puppet.height) {
      throw Error(png, who + ": image is " + std::to_string(l.alpha.width) + "x" + std::to_string(l.alpha.height) +
                           " but " + first_png + " (layer " + sq(first_name) + ") is " +
                           std::to_string(puppet.width) + "x" + std::to_string(puppet.height) +
                           "; all layer images must be the size of the reference frame");
    }
    l.textured = Mask(l.alpha.width, l.alpha.height, 1, 0);
    bool any = false;
    for (std::size_t k = 0; k < l.alpha.data.size(); ++k)
      if (l.alpha.data[k] >= 128) l.textured.data[k] = 255, any = true;
    if (!any) throw Error(png, who + " has no opaque pixel (alpha >= 128)");
    l.name = std::move(s.name);
    l.image = std::move(s.image);
    l.depth = s.depth;
    l.parent = parent[i];
    l.handles = std::move(s.handles);
    l.joints = std::move(s.joints);
  }

  // Handles: on an opaque pixel of their layer (the nearest pixel centre).
  for (const Layer& l : puppet.layers) {
    const Where w = where.at("layer " + sq(l.name));
    for (int h = 0; h < l.handle_count(); ++h) {
      const Vec2d p = l.handles[h];
      const std::string what = "handle " + std::to_string(h) + " at " + point_text(p);
      if (!(p.x() >= -0.5 && p.y() >= -0.5 && p.x() < puppet.width - 0.5 && p.y() < puppet.height - 0.5))
        throw w.fail(what + " is outside the " + std::to_string(puppet.width) + "x" + std::to_string(puppet.height) +
                     " image");
      const int x = static_cast<int>(std::floor(p.x() + 0.5)), y = static_cast<int>(std::floor(p.y() + 0.5));
      if (!opaque(l.alpha, x, y))
        throw w.fail(what + " is not on an opaque pixel of " + l.image + " (alpha " + std::to_string(l.alpha(x, y)) +
                     " < 128 at pixel " + std::to_string(x) + ", " + std::to_string(y) + ")");
      for (int g = 0; g < h; ++g)
        if ((l.handles[g] - p).norm() < kMinHandleGap)
          throw w.fail("handles " + std::to_string(g) + " and " + std::to_string(h) + " coincide (less than " +
                       num(kMinHandleGap) + " px apart)");
    }
  }
  // Joints: within 3 px of opaque pixels of both the layer and its parent (SPEC §6).
  for (const Layer& l : puppet.layers) {
    const Where w = where.at("layer " + sq(l.name));
    for (std::size_t k = 0; k < l.joints.size(); ++k) {
      const Vec2d p = l.joints[k].at;
      const Layer* par = &puppet.layers[static_cast<std::size_t>(l.parent)];
      for (const Layer* on : {&l, par}) {
        if (distance_to_opaque(on->alpha, p, kJointReach) <= kJointReach) continue;
        throw w.fail("joint " + std::to_string(k) + " at " + point_text(p) + " is more than " + num(kJointReach) +
                     " px from every opaque pixel of " + (on == &l ? "its own layer" : "its parent " + sq(on->name)) +
                     " (" + on->image + ")");
      }
    }
  }
  puppet.centroid = opaque_centroid(puppet);
  return puppet;
}

}  // namespace io_detail

/// Reads and validates DIR/puppet.json and its layer PNGs (SPEC §6). Sets
/// texture, alpha, textured (= opaque pixels), width/height, parent indices
/// and the centroid; does not mesh (see load_puppet / build_puppet).
/// Throws lpuppet::Error naming puppet.json or the PNG and the problem.
inline Puppet read_puppet(const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(dir, ec))
    throw Error(dir, fs::exists(dir, ec) ? "not a folder (a puppet is a folder with puppet.json)"
                                         : "puppet folder not found");
  const std::string file = (fs::path(dir) / "puppet.json").string();
  try {
    return io_detail::read_puppet_checked(dir, file);
  } catch (const io_detail::json::exception& e) {  // a check missed above: still one clear line
    throw Error(file, std::string("invalid content: ") + e.what());
  } catch (const fs::filesystem_error& e) {
    throw Error(file, std::string("cannot read: ") + e.what());
  }
}

/// Writes a puppet folder that read_puppet() reads back with the same names,
/// depths, parents, handles, joints and pixels. Where texture completion
/// (SPEC §2.5) marked pixels textured that are not opaque, they are written
/// opaque, so the grown puppet is what is saved. The folder is written as a
/// temporary sibling and renamed into place; an existing DIR is replaced only
/// if it is empty or holds a puppet.json.
inline void save_puppet(const Puppet& puppet, const std::string& dir) {
  namespace fs = std::filesystem;
  using namespace io_detail;
  const Where where{dir, ""};
  // Check what will be written (read_puppet() must read it back).
  if (puppet.layers.empty()) throw where.fail("cannot write a puppet without layers");
  if (puppet.layer_count() > kMaxLayers) throw where.fail("cannot write more than 255 layers");
  std::map<std::string, int> names, images;
  int roots = 0;
  for (int i = 0; i < puppet.layer_count(); ++i) {
    const Layer& l = puppet.layers[i];
    const Where w = where.at("layer " + sq(l.name));
    if (l.name.empty() || has_control_char(l.name)) throw w.fail("cannot write: the layer name is empty or has control characters");
    if (!names.emplace(l.name, i).second) throw w.fail("cannot write: duplicate layer name");
    if (!plain_file_name(l.image)) throw w.fail("cannot write: image " + dq(l.image) + " is not a plain file name");
    if (!images.emplace(fold_case(l.image), i).second) throw w.fail("cannot write: image " + dq(l.image) + " is used twice");
    if (l.parent < -1 || l.parent >= puppet.layer_count() || l.parent == i) throw w.fail("cannot write: bad parent index");
    roots += l.parent < 0;
    if (l.parent < 0 && !l.joints.empty()) throw w.fail("cannot write: the root layer has joints");
    if (l.handles.empty()) throw w.fail("cannot write: the layer has no handle");
    if (l.texture.width != puppet.width || l.texture.height != puppet.height || l.texture.channels != 3 ||
        l.alpha.width != puppet.width || l.alpha.height != puppet.height || l.alpha.channels != 1)
      throw w.fail("cannot write: texture or alpha is not " + std::to_string(puppet.width) + "x" +
                   std::to_string(puppet.height) + " (RGB and 1-channel alpha)");
    if (std::abs(l.depth) > kMaxDepth) throw w.fail("cannot write: depth out of range");
  }
  if (roots != 1) throw where.fail("cannot write: a puppet needs exactly one root layer");

  ordered_json doc;
  doc["layers"] = ordered_json::array();
  for (const Layer& l : puppet.layers) {
    const Where w = where.at("layer " + sq(l.name));
    ordered_json jl;
    jl["name"] = l.name;
    jl["image"] = l.image;
    jl["depth"] = l.depth;
    jl["parent"] = l.parent < 0 ? std::string() : puppet.layers[static_cast<std::size_t>(l.parent)].name;
    jl["handles"] = ordered_json::array();
    for (const Vec2d& h : l.handles)
      jl["handles"].push_back({finite_for_writing(h.x(), w, "a handle"), finite_for_writing(h.y(), w, "a handle")});
    if (!l.joints.empty()) {
      jl["joints"] = ordered_json::array();
      for (const Joint& j : l.joints) {
        ordered_json jj;
        jj["at"] = {finite_for_writing(j.at.x(), w, "a joint"), finite_for_writing(j.at.y(), w, "a joint")};
        jj["type"] = to_string(j.type);
        jl["joints"].push_back(jj);
      }
    }
    doc["layers"].push_back(jl);
  }

  // Where the folder goes: DIR with any trailing separator removed.
  std::error_code ec;
  fs::path target = fs::absolute(fs::path(dir), ec);
  if (ec) throw where.fail("cannot write (" + ec.message() + ")");
  target = target.lexically_normal();
  if (target.filename().empty()) target = target.parent_path();
  if (target.filename().empty() || target.filename() == "." || target.filename() == "..")
    throw where.fail("cannot write a puppet to this path");
  const std::string json_file = (fs::path(dir) / "puppet.json").string();
  const std::string text = json_text(doc, json_file);  // before touching the disk

  const fs::path parent_dir = target.parent_path();
  fs::create_directories(parent_dir, ec);
  if (!fs::is_directory(parent_dir, ec)) throw where.fail("cannot write (cannot create " + parent_dir.string() + ")");
  const bool exists = fs::exists(target, ec);
  if (exists) {
    if (!fs::is_directory(target, ec)) throw where.fail("cannot write: exists and is not a folder");
    const bool empty = fs::is_empty(target, ec);
    if (!empty && !fs::exists(target / "puppet.json", ec))
      throw where.fail("cannot write: the folder exists and is not a puppet (no puppet.json); refusing to replace it");
  }
  const std::string stem = "." + target.filename().string();
  const fs::path tmp = parent_dir / (stem + ".tmp-" + unique_suffix());
  if (!fs::create_directory(tmp, ec) || ec) throw where.fail("cannot write (cannot create a folder in " + parent_dir.string() + ")");
  try {
    for (const Layer& l : puppet.layers) {
      const std::string shown = (fs::path(dir) / l.image).string();
      Mask alpha = l.alpha;
      if (!l.textured.empty() && l.textured.width == l.alpha.width && l.textured.height == l.alpha.height)
        for (std::size_t k = 0; k < alpha.data.size(); ++k)
          if (l.textured.data[k] != 0 && alpha.data[k] < 128) alpha.data[k] = 255;
      write_file_direct(tmp / l.image, encode_rgba_png(shown, l.texture, alpha), shown);
    }
    write_file_direct(tmp / "puppet.json", text, json_file);
  } catch (...) {
    fs::remove_all(tmp, ec);
    throw;
  }
  // Swap into place: the old folder aside, the new one in, the old one removed.
  if (exists) {
    const fs::path old = parent_dir / (stem + ".old-" + unique_suffix());
    fs::rename(target, old, ec);
    if (ec) {
      const std::string why = ec.message();
      fs::remove_all(tmp, ec);
      throw where.fail("cannot write (cannot move the existing folder aside: " + why + ")");
    }
    fs::rename(tmp, target, ec);
    if (ec) {
      const std::string why = ec.message();
      fs::rename(old, target, ec);
      fs::remove_all(tmp, ec);
      throw where.fail("cannot write (" + why + ")");
    }
    fs::remove_all(old, ec);
  } else {
    fs::rename(tmp, target, ec);
    if (ec) {
      const std::string why = ec.message();
      fs::remove_all(tmp, ec);
      throw where.fail("cannot write (" + why + ")");
    }
  }
}

}  // namespace lpuppet

// ---- load_puppet: read + mesh (needs the model stage) ----------------------------

namespace lpuppet {

/// read_puppet() followed by build_puppet(): meshes and skinning weights (SPEC §1).
inline Puppet load_puppet(const std::string& dir, const BuildOptions& options = {}) {
  Puppet puppet = read_puppet(dir);
  build_puppet(puppet, options);
  return puppet;
}

}  // namespace lpuppet
// ---- end lpuppet/io/puppet_io.hpp ----

// synth: the generated characters (demo, tests, benchmarks)
// ---- begin lpuppet/synth/characters.hpp ----
/// @file characters.hpp
/// A seeded procedural generator of cartoon puppets, modelled on the kinds of
/// characters of the paper's Table 1: the demo's character and the pipeline's
/// test bed. Flat colours, dark antialiased outlines, some texture (stripes,
/// dots, patches, buttons, belts, faces with white eyes), hard-edged alphas.
///
/// - **articulated**: a cut-out figure of 6–9 rigid layers, one handle each:
///   torso (root), head, arm_l/arm_r or upper_arm_*/forearm_*, leg_l, leg_r,
///   maybe a hat welded to the head; the other joints are hinges;
/// - **deformable**: a worm (`body` with 6–9 handles along its spine, a rigid
///   `head` on a hinge, maybe a welded `hat`) or a `ghost` (one sheet with
///   6–8 handles, maybe a welded `hat`): 1–3 layers, 6–11 handles in all;
/// - **mixed**: a creature (bear or cat ears) with a rigid head and legs and
///   multi-handle layers: a two-handle torso, long noodle arms (3–4 handles)
///   and a tail (3–5), maybe a hat: 7–8 layers;
/// - **occlusion**: an articulated figure (6–7 layers) whose far arm (arm_r)
///   hangs behind the torso, and for about half the seeds whose near arm
///   crosses in front of it: in the puppet handed over, those layers (arm_r,
///   torso) hold only what the reference composite shows (plus a dot of
///   2.5 px under each joint, so that joints stay where they were drawn);
///   `occluded_layers` names them;
/// - **low-texture**: an articulated figure (6–7 layers) in flat single
///   colours with outlines only and dot eyes.
///
/// make_character returns the puppet a user would hand over (not built) and
/// the generator's own model of the same character (`truth`, built): full
/// textures, a finer mesh (max_edge 0.4× the mesher's automatic choice, at
/// least 2 px; a margin of 6 % instead of 10 %), and for multi-handle layers
/// other weights (BBW on a mesh with a 20 % margin, interpolated onto the fine
/// mesh, times a smooth positive field per handle). Targets rendered from the
/// truth (synth/ground_truth.hpp) at poses from synth/posing.hpp are thus not
/// exactly the fitted puppet's own model (for rigid layers they are).
///
/// Everything is drawn at the reference frame size (default 300×400) with
/// the character centred, about 64–72 % of the frame height.
#include <random>

// ---- begin lpuppet/synth/draw.hpp ----
/// @file draw.hpp
/// Drawing one layer of a generated cartoon character (synth/characters.hpp):
/// a hard-edged shape built from filled primitives, a flat fill colour, some
/// texture (stripes, dots, patches, faces) clipped inside the outline, and a
/// dark antialiased outline along the shape's contour, as cartoons are drawn.
///
/// Canvases are OpenCV images in RGB order (never written by OpenCV's
/// imwrite, so the BGR convention does not matter here): `shape` CV_8UC1
/// 0/255, `color` CV_8UC3. Coordinates are reference pixels (SPEC §1);
/// primitives take sub-pixel positions.


// ---- begin lpuppet/synth/random.hpp ----
/// @file random.hpp
/// Deterministic random draws for the generator (synth/): the same numbers on
/// every platform from a seeded std::mt19937_64 (whose output the standard
/// fixes, unlike std::uniform_real_distribution's).

namespace lpuppet {
namespace detail {
namespace synth {

/// Uniform in [a, b) from the top 53 bits of one draw.
inline double uniform(std::mt19937_64& rng, double a, double b) {
  const double u = static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0);
  return a + (b - a) * u;
}
/// Uniform integer in [a, b] (a ≤ b; the modulo bias is negligible here).
inline int uniform_int(std::mt19937_64& rng, int a, int b) {
  const auto span = static_cast<std::uint64_t>(b - a + 1);
  return a + static_cast<int>(rng() % span);
}
/// True with probability p.
inline bool chance(std::mt19937_64& rng, double p) { return uniform(rng, 0, 1) < p; }

}  // namespace synth
}  // namespace detail
}  // namespace lpuppet
// ---- end lpuppet/synth/random.hpp ----

namespace lpuppet {
namespace detail {
namespace synth {

// ---- colours ----------------------------------------------------------------

/// RGB (0..255) of a hue in degrees, saturation and value in [0, 1].
inline cv::Scalar hsv(double h, double s, double v) {
  h = std::fmod(std::fmod(h, 360.0) + 360.0, 360.0) / 60.0;
  const double c = v * s, x = c * (1 - std::abs(std::fmod(h, 2.0) - 1)), m = v - c;
  double r = 0, g = 0, b = 0;
  switch (static_cast<int>(h)) {
    case 0:
      r = c;
      g = x;
      break;
    case 1:
      r = x;
      g = c;
      break;
    case 2:
      g = c;
      b = x;
      break;
    case 3:
      g = x;
      b = c;
      break;
    case 4:
      r = x;
      b = c;
      break;
    default:
      r = c;
      b = x;
      break;
  }
  return cv::Scalar(std::round(255 * (r + m)), std::round(255 * (g + m)), std::round(255 * (b + m)));
}
/// The colour scaled towards black (f < 1) or towards white (f > 1).
inline cv::Scalar shade(const cv::Scalar& c, double f) {
  cv::Scalar out;
  for (int i = 0; i < 3; ++i) out[i] = std::round(f <= 1 ? c[i] * f : c[i] + (255 - c[i]) * std::min(1.0, f - 1));
  return out;
}
inline cv::Scalar outline_color() { return cv::Scalar(34, 28, 38); }
inline cv::Scalar white() { return cv::Scalar(250, 250, 247); }

// ---- primitives on a mask or a colour image --------------------------------

constexpr int kShift = 4;  ///< sub-pixel bits of OpenCV's drawing functions
inline cv::Point fixed(const Vec2d& p) {
  return cv::Point(static_cast<int>(std::lround(p.x() * (1 << kShift))),
                   static_cast<int>(std::lround(p.y() * (1 << kShift))));
}
inline int fixed_len(double r) { return std::max(1, static_cast<int>(std::lround(r * (1 << kShift)))); }

/// Filled ellipse: centre, semi-axes, rotation in radians (clockwise on screen).
inline void ellipse(cv::Mat& img, const Vec2d& c, double ax, double ay, double angle, const cv::Scalar& color,
                    int line = cv::LINE_8) {
  cv::ellipse(img, fixed(c), cv::Size(fixed_len(ax), fixed_len(ay)), angle * 180.0 / 3.14159265358979323846, 0, 360,
              color, cv::FILLED, line, kShift);
}
inline void circle(cv::Mat& img, const Vec2d& c, double r, const cv::Scalar& color, int line = cv::LINE_8) {
  ellipse(img, c, r, r, 0, color, line);
}
/// Filled polygon.
inline void polygon(cv::Mat& img, const std::vector<Vec2d>& pts, const cv::Scalar& color, int line = cv::LINE_8) {
  std::vector<cv::Point> p;
  p.reserve(pts.size());
  for (const Vec2d& q : pts) p.push_back(fixed(q));
  const cv::Point* data = p.data();
  const int n = static_cast<int>(p.size());
  cv::fillPoly(img, &data, &n, 1, color, line, kShift);
}
/// Filled tapered capsule: discs of radius ra at a and rb at b and their hull.
inline void capsule(cv::Mat& img, const Vec2d& a, const Vec2d& b, double ra, double rb, const cv::Scalar& color,
                    int line = cv::LINE_8) {
  circle(img, a, ra, color, line);
  circle(img, b, rb, color, line);
  const Vec2d d = b - a;
  const double len = d.norm();
  if (len <= std::abs(ra - rb) + 1e-9) return;
  // Outer tangents of the two discs.
  const Vec2d u = d / len, n(-u.y(), u.x());
  const double s = (ra - rb) / len, c = std::sqrt(std::max(0.0, 1 - s * s));
  const Vec2d e1 = s * u + c * n, e2 = s * u - c * n;
  polygon(img, {a + ra * e1, b + rb * e1, b + rb * e2, a + ra * e2}, color, line);
}
/// Centripetal-free uniform Catmull–Rom spline through pts, `per` samples a segment.
inline std::vector<Vec2d> spline(const std::vector<Vec2d>& pts, int per = 12) {
  std::vector<Vec2d> out;
  if (pts.size() < 2) return pts;
  for (std::size_t i = 0; i + 1 < pts.size(); ++i) {
    const Vec2d p0 = i > 0 ? pts[i - 1] : Vec2d(2 * pts[0] - pts[1]);
    const Vec2d p1 = pts[i], p2 = pts[i + 1];
    const Vec2d p3 = i + 2 < pts.size() ? pts[i + 2] : Vec2d(2 * pts[i + 1] - pts[i]);
    for (int k = 0; k < per; ++k) {
      const double t = double(k) / per, t2 = t * t, t3 = t2 * t;
      out.push_back(
          0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t3));
    }
  }
  out.push_back(pts.back());
  return out;
}
/// Filled tube along a smooth curve through `spine`, radius interpolated
/// linearly from r0 at the first point to r1 at the last.
inline void tube(cv::Mat& img, const std::vector<Vec2d>& spine, double r0, double r1, const cv::Scalar& color,
                 int line = cv::LINE_8) {
  const std::vector<Vec2d> s = spline(spine);
  for (std::size_t i = 0; i + 1 < s.size(); ++i) {
    const double t0 = double(i) / double(s.size() - 1), t1 = double(i + 1) / double(s.size() - 1);
    capsule(img, s[i], s[i + 1], r0 + (r1 - r0) * t0, r0 + (r1 - r0) * t1, color, line);
  }
}
/// Antialiased open or closed polyline.
inline void stroke(cv::Mat& img, const std::vector<Vec2d>& pts, bool closed, const cv::Scalar& color, int thickness) {
  std::vector<cv::Point> p;
  for (const Vec2d& q : pts) p.push_back(fixed(q));
  const cv::Point* data = p.data();
  const int n = static_cast<int>(p.size());
  cv::polylines(img, &data, &n, 1, closed, color, thickness, cv::LINE_AA, kShift);
}
/// Antialiased elliptic arc (angles in degrees, OpenCV's: clockwise on screen from +x).
inline void arc(cv::Mat& img, const Vec2d& c, double ax, double ay, double angle, double from, double to,
                const cv::Scalar& color, int thickness) {
  cv::ellipse(img, fixed(c), cv::Size(fixed_len(ax), fixed_len(ay)), angle * 180.0 / 3.14159265358979323846, from, to,
              color, thickness, cv::LINE_AA, kShift);
}

// ---- one layer's drawing -----------------------------------------------------

/// A layer being drawn: its shape (alpha) and its colours.
struct Art {
  cv::Mat shape;  ///< CV_8UC1, 255 inside
  cv::Mat color;  ///< CV_8UC3 RGB
  cv::Mat inner;  ///< the shape shrunk by the outline: where texture may go (set by fill())

  Art() = default;
  Art(int width, int height)
      : shape(height, width, CV_8UC1, cv::Scalar(0)),
        color(height, width, CV_8UC3, outline_color()),
        inner(height, width, CV_8UC1, cv::Scalar(0)) {}
  int width() const { return shape.cols; }
  int height() const { return shape.rows; }
};

/// Erodes a 0/255 mask by a disc of radius r (pixels).
inline cv::Mat eroded(const cv::Mat& mask, int r) {
  if (r <= 0) return mask.clone();
  cv::Mat out;
  cv::erode(mask, out, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)));
  return out;
}

/// Flat-fills the shape (outside it the colour stays the outline colour, so
/// that bilinear sampling at the edge blends towards the outline) and sets
/// the region texture may be drawn in.
inline void fill(Art& art, const cv::Scalar& color, int outline_width = 2) {
  art.color.setTo(outline_color());
  art.color.setTo(color, art.shape);
  art.inner = eroded(art.shape, outline_width + 1);
}

/// Draws `paint` onto a copy of the colours and keeps it only where `clip` is set.
template <class Paint>
void clipped(Art& art, const cv::Mat& clip, Paint&& paint) {
  cv::Mat scratch = art.color.clone();
  paint(scratch);
  scratch.copyTo(art.color, clip);
}

/// Dark antialiased outline along every contour of the shape (outer and holes),
/// drawn over everything else.
inline void outline(Art& art, int width = 2) {
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(art.shape.clone(), contours, cv::RETR_LIST, cv::CHAIN_APPROX_NONE);
  // Centred on the boundary pixels: width + 1 covers about `width` px inside.
  cv::polylines(art.color, contours, true, outline_color(), width + 1, cv::LINE_AA);
  // Keep the colour outside the shape uniform (the AA fringe there is never opaque).
  cv::Mat outside;
  cv::bitwise_not(art.shape, outside);
  art.color.setTo(outline_color(), outside);
}

/// Parallel stripes over the inner region: direction angle (radians), spacing
/// and stroke width in pixels.
inline void stripes(Art& art, double angle, double spacing, double width, const cv::Scalar& color) {
  clipped(art, art.inner, [&](cv::Mat& img) {
    const double diag = std::hypot(img.cols, img.rows);
    const Vec2d c(img.cols / 2.0, img.rows / 2.0), d(std::cos(angle), std::sin(angle)), n(-d.y(), d.x());
    for (double o = -diag; o <= diag; o += spacing)
      stroke(img, {c + o * n - diag * d, c + o * n + diag * d}, false, color,
             std::max(1, static_cast<int>(std::lround(width))));
  });
}

/// The pixels of a mask, for picking random points in it.
inline std::vector<cv::Point> mask_pixels(const cv::Mat& mask) {
  std::vector<cv::Point> out;
  cv::findNonZero(mask, out);
  return out;
}

/// `count` dots of radius r at random points of the inner region.
inline void dots(Art& art, std::mt19937_64& rng, int count, double r, const cv::Scalar& color) {
  const std::vector<cv::Point> px = mask_pixels(eroded(art.inner, static_cast<int>(r * 0.5)));
  if (px.empty()) return;
  clipped(art, art.inner, [&](cv::Mat& img) {
    for (int i = 0; i < count; ++i) {
      const cv::Point p = px[static_cast<std::size_t>(uniform_int(rng, 0, static_cast<int>(px.size()) - 1))];
      circle(img, Vec2d(p.x, p.y), r * uniform(rng, 0.75, 1.2), color, cv::LINE_AA);
    }
  });
}

/// `count` irregular blotches (a few overlapping ellipses each) of size ~r.
inline void patches(Art& art, std::mt19937_64& rng, int count, double r, const cv::Scalar& color) {
  const std::vector<cv::Point> px = mask_pixels(art.inner);
  if (px.empty()) return;
  clipped(art, art.inner, [&](cv::Mat& img) {
    for (int i = 0; i < count; ++i) {
      const cv::Point p = px[static_cast<std::size_t>(uniform_int(rng, 0, static_cast<int>(px.size()) - 1))];
      const int blobs = uniform_int(rng, 2, 3);
      for (int k = 0; k < blobs; ++k) {
        const Vec2d c(p.x + uniform(rng, -0.5, 0.5) * r, p.y + uniform(rng, -0.5, 0.5) * r);
        ellipse(img, c, r * uniform(rng, 0.5, 0.9), r * uniform(rng, 0.35, 0.7), uniform(rng, 0, 3.14159), color,
                cv::LINE_AA);
      }
    }
  });
}

/// A cartoon eye: white (or `sclera`) ellipse with a dark outline, a pupil
/// looking in direction `look` (unit-ish, scaled by the eye size) and a highlight.
inline void eye(Art& art, const Vec2d& c, double rx, double ry, const Vec2d& look, bool sclera = true) {
  clipped(art, art.inner, [&](cv::Mat& img) {
    if (sclera) {
      ellipse(img, c, rx, ry, 0, white(), cv::LINE_AA);
      cv::ellipse(img, fixed(c), cv::Size(fixed_len(rx), fixed_len(ry)), 0, 0, 360, outline_color(), 2, cv::LINE_AA,
                  kShift);
      const double pr = std::min(rx, ry) * 0.55;
      const Vec2d pc = c + Vec2d(look.x() * (rx - pr) * 0.6, look.y() * (ry - pr) * 0.6);
      circle(img, pc, pr, outline_color(), cv::LINE_AA);
      circle(img, pc + Vec2d(-0.35 * pr, -0.35 * pr), std::max(1.0, 0.3 * pr), white(), cv::LINE_AA);
    } else {
      ellipse(img, c, rx, ry, 0, outline_color(), cv::LINE_AA);
    }
  });
}

/// A smiling mouth: the lower arc of an ellipse.
inline void smile(Art& art, const Vec2d& c, double rx, double ry, int thickness = 2) {
  clipped(art, art.inner, [&](cv::Mat& img) { arc(img, c, rx, ry, 0, 15, 165, outline_color(), thickness); });
}

/// A filled detail (cheek, nose, button, hand, shoe...) with its own dark outline.
template <class Shape>
void outlined_detail(Art& art, const cv::Mat& clip, const cv::Scalar& color, Shape&& shape, int width = 2) {
  cv::Mat m(art.shape.size(), CV_8UC1, cv::Scalar(0));
  shape(m);
  cv::bitwise_and(m, clip, m);
  art.color.setTo(color, m);
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(m.clone(), contours, cv::RETR_LIST, cv::CHAIN_APPROX_NONE);
  clipped(art, clip, [&](cv::Mat& img) { cv::polylines(img, contours, true, outline_color(), width, cv::LINE_AA); });
}

// ---- conversion to the library's images ------------------------------------

inline ImageF to_image(const cv::Mat& rgb8) {
  ImageF out(rgb8.cols, rgb8.rows, 3);
  for (int y = 0; y < rgb8.rows; ++y) {
    const cv::Vec3b* row = rgb8.ptr<cv::Vec3b>(y);
    for (int x = 0; x < rgb8.cols; ++x)
      for (int c = 0; c < 3; ++c) out(x, y, c) = static_cast<float>(row[x][c]) / 255.f;
  }
  return out;
}
inline Mask to_mask(const cv::Mat& m8) {
  Mask out(m8.cols, m8.rows, 1);
  for (int y = 0; y < m8.rows; ++y) {
    const std::uint8_t* row = m8.ptr<std::uint8_t>(y);
    for (int x = 0; x < m8.cols; ++x) out(x, y) = row[x];
  }
  return out;
}
inline cv::Mat to_mat(const Mask& m) {
  cv::Mat out(m.height, m.width, CV_8UC1);
  for (int y = 0; y < m.height; ++y)
    for (int x = 0; x < m.width; ++x) out.at<std::uint8_t>(y, x) = m(x, y);
  return out;
}

}  // namespace synth
}  // namespace detail
}  // namespace lpuppet
// ---- end lpuppet/synth/draw.hpp ----

namespace lpuppet {

enum class CharacterKind { articulated, deformable, mixed, occlusion, low_texture };

/// "articulated", "deformable", "mixed", "occlusion", "low-texture".
inline const char* to_string(CharacterKind k) {
  switch (k) {
    case CharacterKind::articulated:
      return "articulated";
    case CharacterKind::deformable:
      return "deformable";
    case CharacterKind::mixed:
      return "mixed";
    case CharacterKind::occlusion:
      return "occlusion";
    case CharacterKind::low_texture:
      return "low-texture";
  }
  return "?";
}

/// Every kind, in declaration order.
inline const std::vector<CharacterKind>& all_character_kinds() {
  static const std::vector<CharacterKind> kinds = {CharacterKind::articulated, CharacterKind::deformable,
                                                   CharacterKind::mixed, CharacterKind::occlusion,
                                                   CharacterKind::low_texture};
  return kinds;
}

/// The kind named `name` (as to_string prints it; "low_texture" is accepted too).
/// Throws lpuppet::Error naming the bad name and the valid ones.
inline CharacterKind parse_character_kind(const std::string& name) {
  for (CharacterKind k : all_character_kinds())
    if (name == to_string(k)) return k;
  if (name == "low_texture") return CharacterKind::low_texture;
  throw Error(
      "", "unknown character kind '" + name + "' (expected articulated, deformable, mixed, occlusion or low-texture)");
}

struct CharacterOptions {
  int width = 300;  ///< reference frame size
  int height = 400;
};

/// A generated character.
struct GeneratedCharacter {
  CharacterKind kind = CharacterKind::articulated;
  std::uint64_t seed = 0;
  /// What a user would hand over (SPEC §6): layers with names, images
  /// ("torso.png"...), depths, parents, handles on opaque pixels, joints within
  /// 3 px of opaque pixels of both layers. Not built: call built_puppet() or
  /// build_puppet(). Its centroid is already set (opaque_centroid).
  Puppet puppet;
  /// The generator's model of the same character: the same layers, handles
  /// and joints, full (unoccluded) textures, a finer mesh and differently
  /// placed weights; built. Its centroid is the puppet's, so that one Pose
  /// means the same on both.
  Puppet truth;
  /// Names of the layers whose puppet alpha lacks what nearer layers hide in
  /// the reference (occlusion kind).
  std::vector<std::string> occluded_layers;

  /// A built copy of `puppet` (build_puppet with the given options).
  Puppet built_puppet(const BuildOptions& options = {}) const {
    Puppet p = puppet;
    build_puppet(p, options);
    return p;
  }
};

namespace detail {
namespace synth {

/// One layer while a character is drawn.
struct Part {
  std::string name;
  int depth = 0;
  std::string parent;  ///< "" for the root
  Art art;
  std::vector<Vec2d> handles;  ///< designed positions; empty: one handle at the interior centre
  std::vector<Joint> joints;   ///< designed positions (checked, nudged if needed, by assemble)
  bool cut = false;            ///< the puppet's layer keeps only what the reference composite shows
};

/// x of the outermost set pixel of a mask row, on the right (side > 0) or left.
inline int row_edge(const cv::Mat& mask, int row, int side) {
  row = std::clamp(row, 0, mask.rows - 1);
  const std::uint8_t* r = mask.ptr<std::uint8_t>(row);
  if (side > 0) {
    for (int x = mask.cols - 1; x >= 0; --x)
      if (r[x]) return x;
  } else {
    for (int x = 0; x < mask.cols; ++x)
      if (r[x]) return x;
  }
  return mask.cols / 2;
}

/// Whether some set pixel of `mask` lies within r px of p.
inline bool near_set(const cv::Mat& mask, const Vec2d& p, double r) {
  const int x0 = std::max(0, static_cast<int>(std::floor(p.x() - r))),
            x1 = std::min(mask.cols - 1, static_cast<int>(std::ceil(p.x() + r)));
  const int y0 = std::max(0, static_cast<int>(std::floor(p.y() - r))),
            y1 = std::min(mask.rows - 1, static_cast<int>(std::ceil(p.y() + r)));
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x)
      if (mask.at<std::uint8_t>(y, x) && (Vec2d(x, y) - p).squaredNorm() <= r * r) return true;
  return false;
}

/// The pixel of `mask` nearest `target` among those at least `depth` px
/// inside (or the deepest, if the mask is thinner).
inline Vec2d interior_point(const cv::Mat& mask, const Vec2d& target, double depth = 3) {
  cv::Mat dist;
  cv::distanceTransform(mask, dist, cv::DIST_L2, 3);
  double maxd = 0;
  cv::minMaxLoc(dist, nullptr, &maxd);
  const float need = static_cast<float>(std::min(depth, maxd));
  double best = std::numeric_limits<double>::infinity();
  Vec2d out = target;
  for (int y = 0; y < mask.rows; ++y) {
    const float* row = dist.ptr<float>(y);
    for (int x = 0; x < mask.cols; ++x)
      if (row[x] > 0 && row[x] >= need) {
        const double d = (Vec2d(x, y) - target).squaredNorm();
        if (d < best) {
          best = d;
          out = Vec2d(x, y);
        }
      }
  }
  if (!(best < std::numeric_limits<double>::infinity())) throw Error("", "generator: a layer has no opaque pixel");
  return out;
}

inline Vec2d mask_centroid(const cv::Mat& mask) {
  const cv::Moments m = cv::moments(mask, true);
  if (m.m00 <= 0) return Vec2d(mask.cols / 2.0, mask.rows / 2.0);
  return Vec2d(m.m10 / m.m00, m.m01 / m.m00);
}

/// Points at parameters ts ∈ [0, 1] (by arc length) along the smooth curve through pts.
inline std::vector<Vec2d> along(const std::vector<Vec2d>& pts, const std::vector<double>& ts) {
  const std::vector<Vec2d> s = spline(pts, 24);
  std::vector<double> len(s.size(), 0.0);
  for (std::size_t i = 1; i < s.size(); ++i) len[i] = len[i - 1] + (s[i] - s[i - 1]).norm();
  std::vector<Vec2d> out;
  for (double t : ts) {
    const double target = t * len.back();
    std::size_t i = 1;
    while (i + 1 < s.size() && len[i] < target) ++i;
    const double seg = len[i] - len[i - 1];
    const double a = seg > 0 ? (target - len[i - 1]) / seg : 0;
    out.push_back(s[i - 1] + std::clamp(a, 0.0, 1.0) * (s[i] - s[i - 1]));
  }
  return out;
}

/// Rings across a tube (worm segments, tail bands): short strokes perpendicular
/// to the curve at parameters ts.
inline void rings(Art& art, const std::vector<Vec2d>& spine, const std::vector<double>& ts, double half_width,
                  const cv::Scalar& color, int thickness) {
  const std::vector<Vec2d> p = along(spine, ts);
  std::vector<double> ts2;
  for (double t : ts) ts2.push_back(std::min(1.0, t + 0.01));
  const std::vector<Vec2d> q = along(spine, ts2);
  clipped(art, art.inner, [&](cv::Mat& img) {
    for (std::size_t i = 0; i < p.size(); ++i) {
      Vec2d d = q[i] - p[i];
      if (d.norm() < 1e-9) continue;
      d.normalize();
      const Vec2d n(-d.y(), d.x());
      // Slightly curved, as a band around a cylinder.
      stroke(img, {p[i] - half_width * n, p[i] + 0.25 * half_width * d, p[i] + half_width * n}, false, color,
             thickness);
    }
  });
}

/// A palette for one character.
struct Palette {
  cv::Scalar skin, shirt, pants, shoes, hat, hair, accent;
};

inline Palette random_palette(std::mt19937_64& rng) {
  Palette p;
  const double h0 = uniform(rng, 0, 360);
  p.skin = hsv(uniform(rng, 18, 38), uniform(rng, 0.22, 0.45), uniform(rng, 0.86, 0.97));
  p.shirt = hsv(h0, uniform(rng, 0.5, 0.8), uniform(rng, 0.7, 0.92));
  p.pants = hsv(h0 + uniform(rng, 120, 240), uniform(rng, 0.35, 0.7), uniform(rng, 0.45, 0.75));
  p.shoes = hsv(uniform(rng, 0, 360), uniform(rng, 0.3, 0.6), uniform(rng, 0.25, 0.45));
  p.hat = hsv(h0 + uniform(rng, 150, 210), uniform(rng, 0.5, 0.8), uniform(rng, 0.5, 0.85));
  p.hair = hsv(uniform(rng, 15, 45), uniform(rng, 0.5, 0.8), uniform(rng, 0.3, 0.6));
  p.accent = hsv(h0 + uniform(rng, 60, 100), uniform(rng, 0.5, 0.8), uniform(rng, 0.8, 0.95));
  return p;
}

/// A random surface pattern on a layer: stripes, dots or patches.
inline void random_pattern(Art& art, std::mt19937_64& rng, const cv::Scalar& base, double size) {
  const int which = uniform_int(rng, 0, 2);
  const cv::Scalar c = chance(rng, 0.5) ? shade(base, uniform(rng, 0.6, 0.78)) : shade(base, uniform(rng, 1.35, 1.6));
  if (which == 0) {
    stripes(art, uniform(rng, -0.6, 0.6) + (chance(rng, 0.7) ? 0 : 1.5708), size * uniform(rng, 0.45, 0.7),
            size * uniform(rng, 0.15, 0.25), c);
  } else if (which == 1) {
    dots(art, rng, uniform_int(rng, 5, 10), size * uniform(rng, 0.08, 0.13), c);
  } else {
    patches(art, rng, uniform_int(rng, 2, 4), size * uniform(rng, 0.25, 0.4), c);
  }
}

/// A face: eyes (white with pupils, or dots), and for textured faces a mouth,
/// nose and cheeks. s: the head's size (its vertical semi-axis), c: its centre.
inline void face(Art& art, std::mt19937_64& rng, const Vec2d& c, double s, bool textured, const Palette& pal,
                 double look_x) {
  const double ex = s * uniform(rng, 0.3, 0.4), ey = -s * uniform(rng, 0.0, 0.15);
  const double rx = s * uniform(rng, 0.17, 0.22), ry = rx * uniform(rng, 1.1, 1.35);
  const Vec2d look(look_x, uniform(rng, -0.3, 0.5));
  if (!textured) {
    eye(art, c + Vec2d(-ex, ey), rx * 0.45, rx * 0.45, look, false);
    eye(art, c + Vec2d(ex, ey), rx * 0.45, rx * 0.45, look, false);
    return;
  }
  if (chance(rng, 0.6)) {
    const cv::Scalar cheek = shade(hsv(uniform(rng, 340, 370), 0.45, 0.95), 1.0);
    clipped(art, art.inner, [&](cv::Mat& img) {
      ellipse(img, c + Vec2d(-ex * 1.35, s * 0.35), rx * 0.8, rx * 0.5, 0, cheek, cv::LINE_AA);
      ellipse(img, c + Vec2d(ex * 1.35, s * 0.35), rx * 0.8, rx * 0.5, 0, cheek, cv::LINE_AA);
    });
  }
  eye(art, c + Vec2d(-ex, ey), rx, ry, look, true);
  eye(art, c + Vec2d(ex, ey), rx, ry, look, true);
  const double mouth_y = s * uniform(rng, 0.42, 0.55);
  smile(art, c + Vec2d(0, mouth_y - s * 0.12), s * uniform(rng, 0.18, 0.3), s * uniform(rng, 0.08, 0.16), 2);
  if (chance(rng, 0.6)) {
    const Vec2d nose = c + Vec2d(look_x * s * 0.05, s * 0.2);
    outlined_detail(art, art.inner, shade(pal.skin, 0.85),
                    [&](cv::Mat& m) { ellipse(m, nose, s * 0.09, s * 0.07, 0, cv::Scalar(255)); });
  }
}

// ---- humanoid figures (articulated, occlusion, low-texture, mixed) ----------

struct FigureStyle {
  bool split_arms = false;  ///< upper arm and forearm layers
  bool hat = false;         ///< a hat welded to the head
  bool textured = true;     ///< false: flat single colours, dot eyes (low-texture)
  bool creature = false;    ///< mixed: ears, two-handle torso, noodle arms, a tail
  bool occlusion = false;   ///< far arm behind the torso (cut)
  bool arm_across = false;  ///< occlusion: near arm across the torso (torso cut)
};

/// A hat drawn on its own layer, its brim centred at `brim` (width w: the head's).
inline Part hat_part(std::mt19937_64& rng, int W, int H, const Vec2d& brim, double w, double unit, bool textured,
                     const Palette& pal, int depth) {
  Part p;
  p.name = "hat";
  p.depth = depth;
  p.parent = "head";
  p.art = Art(W, H);
  const cv::Scalar on(255);
  const int style = uniform_int(rng, 0, 2);
  if (style == 0) {  // top hat
    ellipse(p.art.shape, brim, w * 1.15, unit * 0.022, 0, on);
    polygon(p.art.shape,
            {brim + Vec2d(-w * 0.62, 0), brim + Vec2d(-w * 0.58, -unit * 0.11), brim + Vec2d(w * 0.58, -unit * 0.11),
             brim + Vec2d(w * 0.62, 0)},
            on);
  } else if (style == 1) {  // cone with a pompom
    polygon(p.art.shape,
            {brim + Vec2d(-w * 0.75, unit * 0.01), brim + Vec2d(unit * 0.01, -unit * 0.14),
             brim + Vec2d(w * 0.75, unit * 0.01)},
            on);
    circle(p.art.shape, brim + Vec2d(unit * 0.01, -unit * 0.14), unit * 0.022, on);
  } else {  // cap with a visor
    ellipse(p.art.shape, brim + Vec2d(0, -unit * 0.005), w * 0.92, unit * 0.075, 0, on);
    cv::Mat lower(p.art.shape.size(), CV_8UC1, cv::Scalar(0));
    // Keep the upper half of the dome, then add the visor.
    cv::rectangle(lower, cv::Point(0, static_cast<int>(std::lround(brim.y() + unit * 0.012))), cv::Point(W - 1, H - 1),
                  on, cv::FILLED);
    p.art.shape.setTo(cv::Scalar(0), lower);
    ellipse(p.art.shape, brim + Vec2d(w * 0.55, 0), w * 0.6, unit * 0.02, 0, on);
  }
  fill(p.art, pal.hat);
  if (textured) {
    // A band just above the brim.
    clipped(p.art, p.art.inner, [&](cv::Mat& img) {
      cv::rectangle(img, fixed(brim + Vec2d(-w * 2, -unit * 0.045)), fixed(brim + Vec2d(w * 2, -unit * 0.018)),
                    pal.accent, cv::FILLED, cv::LINE_AA, kShift);
    });
  }
  p.joints.push_back(Joint{brim + Vec2d(0, unit * 0.012), JointType::welded});
  return p;
}

inline std::vector<Part> figure(std::mt19937_64& rng, int W, int H, const FigureStyle& st) {
  const Palette pal = random_palette(rng);
  const double hat_off = st.hat ? 0.12 : 0.0;
  const double total = 0.97 + hat_off;
  double k = H * uniform(rng, 0.64, 0.72) / total;
  k = std::min(k, 0.85 * W / (st.creature ? 0.75 : 0.55));
  const double cx = W * (0.5 + uniform(rng, -0.03, 0.03));
  const double top = (H - total * k) / 2 + H * uniform(rng, -0.015, 0.015);
  auto P = [&](double x, double y) { return Vec2d(cx + x * k, top + (y + hat_off) * k); };
  const cv::Scalar on(255);
  const bool tx = st.textured;

  // Low-texture: one body colour everywhere (the head maybe another).
  const cv::Scalar body = hsv(uniform(rng, 0, 360), uniform(rng, 0.45, 0.7), uniform(rng, 0.72, 0.9));
  const cv::Scalar head_c = tx ? (st.creature ? pal.shirt : pal.skin) : (chance(rng, 0.5) ? body : pal.skin);
  const cv::Scalar shirt = tx ? pal.shirt : body;
  const cv::Scalar sleeve = tx ? (chance(rng, 0.5) ? pal.shirt : shade(pal.shirt, 0.85)) : body;
  const cv::Scalar pants = tx ? (st.creature ? shade(pal.shirt, 0.9) : pal.pants) : body;
  const cv::Scalar hand = tx ? (st.creature ? shade(pal.shirt, 1.4) : pal.skin) : body;

  std::vector<Part> parts;
  // Depths (smaller nearer): hat 0, head 1, near arm 2-3, torso 4, legs 5-6,
  // far arm 7-8, tail 9.
  // ---- torso
  Part torso;
  torso.name = "torso";
  torso.depth = 4;
  torso.art = Art(W, H);
  const double sw = uniform(rng, 0.12, 0.15), hw = uniform(rng, 0.105, 0.135);
  if (chance(rng, 0.5)) {
    polygon(torso.art.shape, {P(-sw, 0.27), P(sw, 0.27), P(hw, 0.62), P(-hw, 0.62)}, on);
    const int r = static_cast<int>(std::lround(0.045 * k));
    cv::morphologyEx(torso.art.shape, torso.art.shape, cv::MORPH_OPEN,
                     cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)));
  } else {
    ellipse(torso.art.shape, P(0, 0.445), (sw + 0.012) * k, 0.178 * k, 0, on);
  }
  fill(torso.art, shirt);
  if (tx) {
    random_pattern(torso.art, rng, shirt, 0.12 * k);
    if (chance(rng, 0.5)) {  // belt
      clipped(torso.art, torso.art.inner, [&](cv::Mat& img) {
        cv::rectangle(img, fixed(P(-0.4, 0.55)), fixed(P(0.4, 0.585)), shade(pal.pants, 0.6), cv::FILLED, cv::LINE_AA,
                      kShift);
      });
      outlined_detail(torso.art, torso.art.inner, pal.accent, [&](cv::Mat& m) {
        cv::rectangle(m, fixed(P(-0.03, 0.547)), fixed(P(0.03, 0.588)), on, cv::FILLED, cv::LINE_8, kShift);
      });
    } else {  // buttons
      for (int b = 0; b < 3; ++b)
        outlined_detail(
            torso.art, torso.art.inner, pal.accent,
            [&](cv::Mat& m) { circle(m, P(0, 0.36 + 0.075 * b), 0.014 * k, on); }, 1);
    }
    if (st.creature)  // a lighter belly
      outlined_detail(torso.art, torso.art.inner, shade(shirt, 1.45),
                      [&](cv::Mat& m) { ellipse(m, P(0, 0.47), 0.08 * k, 0.11 * k, 0, on); });
  }
  if (st.creature) torso.handles = {P(0, 0.35), P(0, 0.54)};
  const cv::Mat torso_shape = torso.art.shape.clone();

  // ---- head
  Part head;
  head.name = "head";
  head.depth = 1;
  head.parent = "torso";
  head.art = Art(W, H);
  const double hrx = 0.12 * uniform(rng, 0.9, 1.15), hry = 0.135 * uniform(rng, 0.95, 1.05);
  const Vec2d hc = P(0, 0.155);
  ellipse(head.art.shape, hc, hrx * k, hry * k, 0, on);
  if (st.creature) {
    const bool cat = chance(rng, 0.5);
    for (int s = -1; s <= 1; s += 2) {
      if (cat)
        polygon(head.art.shape, {P(s * hrx * 0.35, 0.07), P(s * hrx * 0.95, -0.02), P(s * hrx * 0.95, 0.12)}, on);
      else
        circle(head.art.shape, P(s * hrx * 0.8, 0.055), 0.045 * k, on);
    }
  } else if (chance(rng, 0.6)) {
    for (int s = -1; s <= 1; s += 2) ellipse(head.art.shape, P(s * hrx, 0.165), 0.025 * k, 0.035 * k, 0, on);
  }
  fill(head.art, head_c);
  const double look_x = uniform(rng, -0.6, 0.6);
  if (tx && !st.creature && !st.hat && chance(rng, 0.8)) {  // hair
    clipped(head.art, head.art.inner, [&](cv::Mat& img) {
      ellipse(img, P(0, 0.06), hrx * k * 1.05, 0.085 * k, 0, pal.hair, cv::LINE_AA);
      for (int i = -2; i <= 2; ++i) circle(img, P(i * hrx * 0.35, 0.11), 0.035 * k, pal.hair, cv::LINE_AA);
    });
  }
  if (tx && st.creature) {  // inner ears, a muzzle
    for (int s = -1; s <= 1; s += 2)
      clipped(head.art, head.art.inner,
              [&](cv::Mat& img) { circle(img, P(s * hrx * 0.78, 0.06), 0.022 * k, shade(head_c, 1.45), cv::LINE_AA); });
    outlined_detail(head.art, head.art.inner, shade(head_c, 1.5),
                    [&](cv::Mat& m) { ellipse(m, P(0, 0.215), 0.065 * k, 0.045 * k, 0, on); });
  }
  face(head.art, rng, hc + Vec2d(0, 0.01 * k), hry * k, tx, pal, look_x);
  head.joints.push_back(Joint{P(0, 0.278), JointType::hinge});

  parts.push_back(std::move(torso));
  parts.push_back(std::move(head));
  if (st.hat) {
    Part hat = hat_part(rng, W, H, P(0, 0.155 - hry + 0.018), hrx * k, k, tx, pal, 0);
    parts.push_back(std::move(hat));
  }

  // ---- arms: side −1 is arm_l (near, in front of the torso), +1 arm_r (far, behind).
  const double row_s = P(0, 0.325).y();
  const double la = uniform(rng, 0.27, 0.31) * (st.creature ? 1.2 : 1.0);
  const double ra = uniform(rng, 0.036, 0.044), rh = ra * uniform(rng, 1.15, 1.35);
  for (int s = -1; s <= 1; s += 2) {
    const bool near_arm = s < 0;
    const std::string side = near_arm ? "_l" : "_r";
    const int edge = row_edge(torso_shape, static_cast<int>(std::lround(row_s)), s);
    double in = 0.03;
    double angle = uniform(rng, 0.12, 0.35) * s;  // outward from vertical
    bool behind = false, across = false;
    if (st.occlusion && !near_arm) {  // hangs inward behind the torso
      in = 0.0;
      angle = -s * uniform(rng, 0.12, 0.3);
      behind = true;
    }
    if (st.occlusion && near_arm && st.arm_across) {  // crosses the belly in front
      angle = -s * uniform(rng, 0.3, 0.42);
      across = true;
    }
    const Vec2d S(edge - s * in * k, row_s);
    const Vec2d dir(std::sin(angle), std::cos(angle));
    const Vec2d Hd = S + la * k * dir;
    const int d_upper = near_arm ? 3 : 7, d_fore = near_arm ? 2 : 8;
    if (st.creature) {
      // A noodle arm: a curved tube with several handles.
      Part arm;
      arm.name = "arm" + side;
      arm.depth = near_arm ? 2 : 7;
      arm.parent = "torso";
      arm.art = Art(W, H);
      const double bow = uniform(rng, 0.03, 0.07) * k * s;
      const std::vector<Vec2d> spine = {S, S + 0.5 * la * k * dir + Vec2d(bow, 0), Hd};
      tube(arm.art.shape, spine, ra * k, ra * 0.8 * k, on);
      circle(arm.art.shape, Hd + 0.02 * k * dir, rh * k, on);
      fill(arm.art, sleeve);
      if (tx) {
        std::vector<double> ts;
        for (int i = 1; i <= 5; ++i) ts.push_back(i / 6.0);
        if (chance(rng, 0.5)) rings(arm.art, spine, ts, ra * k * 1.2, shade(sleeve, 0.7), 3);
        outlined_detail(arm.art, arm.art.inner, hand, [&](cv::Mat& m) { circle(m, Hd + 0.02 * k * dir, rh * k, on); });
      }
      const int nh = uniform_int(rng, 3, 4);
      std::vector<double> ts;
      for (int i = 0; i < nh; ++i) ts.push_back(0.1 + 0.85 * i / (nh - 1));
      arm.handles = along(spine, ts);
      arm.joints.push_back(Joint{S, JointType::hinge});
      parts.push_back(std::move(arm));
    } else if (st.split_arms && !behind && !across) {
      const Vec2d E = S + 0.5 * la * k * dir;
      Part upper, fore;
      upper.name = "upper_arm" + side;
      upper.depth = d_upper;
      upper.parent = "torso";
      upper.art = Art(W, H);
      capsule(upper.art.shape, S, E, ra * k, ra * 0.95 * k, on);
      fill(upper.art, sleeve);
      if (tx && chance(rng, 0.5)) random_pattern(upper.art, rng, sleeve, 0.08 * k);
      upper.joints.push_back(Joint{S, JointType::hinge});
      fore.name = "forearm" + side;
      fore.depth = d_fore;
      fore.parent = upper.name;
      fore.art = Art(W, H);
      capsule(fore.art.shape, E, Hd, ra * 0.92 * k, ra * 0.8 * k, on);
      circle(fore.art.shape, Hd + 0.02 * k * dir, rh * k, on);
      const bool bare = tx && chance(rng, 0.5);
      fill(fore.art, bare ? hand : sleeve);
      if (tx)
        outlined_detail(fore.art, fore.art.inner, hand,
                        [&](cv::Mat& m) { circle(m, Hd + 0.02 * k * dir, rh * k, on); });
      fore.joints.push_back(Joint{E, JointType::hinge});
      parts.push_back(std::move(upper));
      parts.push_back(std::move(fore));
    } else {
      Part arm;
      arm.name = "arm" + side;
      arm.depth = near_arm ? 2 : 7;
      arm.parent = "torso";
      arm.art = Art(W, H);
      arm.cut = behind;
      capsule(arm.art.shape, S, Hd, ra * k, ra * 0.85 * k, on);
      circle(arm.art.shape, Hd + 0.02 * k * dir, rh * k, on);
      fill(arm.art, sleeve);
      if (tx) {
        if (chance(rng, 0.5)) random_pattern(arm.art, rng, sleeve, 0.08 * k);
        // A cuff and the hand.
        clipped(arm.art, arm.art.inner, [&](cv::Mat& img) {
          const Vec2d c = S + 0.78 * la * k * dir, n(dir.y(), -dir.x());
          stroke(img, {c - 2 * ra * k * n, c + 2 * ra * k * n}, false, shade(sleeve, 0.6), 3);
        });
        outlined_detail(arm.art, arm.art.inner, hand, [&](cv::Mat& m) { circle(m, Hd + 0.02 * k * dir, rh * k, on); });
      }
      arm.joints.push_back(Joint{S, JointType::hinge});
      parts.push_back(std::move(arm));
    }
  }

  // ---- legs
  const double hx = std::min(hw - 0.045, 0.068), rl = uniform(rng, 0.045, 0.055), ll = 0.31;
  const int shoe_style = uniform_int(rng, 0, 1);
  for (int s = -1; s <= 1; s += 2) {
    Part leg;
    leg.name = s < 0 ? "leg_l" : "leg_r";
    leg.depth = s < 0 ? 5 : 6;
    leg.parent = "torso";
    leg.art = Art(W, H);
    const double beta = s * uniform(rng, 0.0, 0.12);
    const Vec2d Hp = P(s * hx, 0.585), dir(std::sin(beta), std::cos(beta));
    const Vec2d A = Hp + ll * k * dir;
    const Vec2d shoe = A + Vec2d(s * 0.03 * k, 0.03 * k);
    capsule(leg.art.shape, Hp, A, rl * k, rl * 0.9 * k, on);
    ellipse(leg.art.shape, shoe, 0.07 * k, 0.038 * k, 0, on);
    fill(leg.art, pants);
    if (tx) {
      if (chance(rng, 0.5)) random_pattern(leg.art, rng, pants, 0.08 * k);
      const cv::Scalar sc = st.creature ? hand : pal.shoes;
      outlined_detail(leg.art, leg.art.shape, sc, [&](cv::Mat& m) {
        ellipse(m, shoe, 0.07 * k, 0.038 * k, 0, on);
        if (shoe_style == 1)
          cv::rectangle(m, fixed(A + Vec2d(-rl * k, -0.01 * k)), fixed(A + Vec2d(rl * k, 0.03 * k)), on, cv::FILLED,
                        cv::LINE_8, kShift);
      });
    }
    leg.joints.push_back(Joint{Hp, JointType::hinge});
    parts.push_back(std::move(leg));
  }

  // ---- tail (creature)
  if (st.creature) {
    Part tail;
    tail.name = "tail";
    tail.depth = 9;
    tail.parent = "torso";
    tail.art = Art(W, H);
    const double s = chance(rng, 0.5) ? 1 : -1;
    const double curl = uniform(rng, 0.8, 1.2);
    const std::vector<Vec2d> spine = {P(s * 0.07, 0.55), P(s * 0.19, 0.60), P(s * 0.29 * curl, 0.53),
                                      P(s * 0.32 * curl, 0.41), P(s * 0.27 * curl, 0.31)};
    const double r0 = 0.034 * k, r1 = 0.022 * k;
    tube(tail.art.shape, spine, r0, r1, on);
    const cv::Scalar tc = shade(shirt, 0.85);
    fill(tail.art, tc);
    if (tx) {
      std::vector<double> ts;
      for (int i = 1; i <= 7; ++i) ts.push_back(0.2 + 0.1 * i);
      rings(tail.art, spine, ts, r0 * 1.3, shade(tc, 0.65), 4);
      outlined_detail(tail.art, tail.art.inner, shade(tc, 1.6),
                      [&](cv::Mat& m) { circle(m, spine.back(), r1 * 1.6, on); });
    }
    const int nh = uniform_int(rng, 3, 5);
    std::vector<double> ts;
    for (int i = 0; i < nh; ++i) ts.push_back(0.25 + 0.72 * i / (nh - 1));
    tail.handles = along(spine, ts);
    tail.joints.push_back(Joint{spine.front(), JointType::hinge});
    parts.push_back(std::move(tail));
  }

  // The near arm across the torso hides part of it: cut the torso too.
  if (st.occlusion && st.arm_across) parts[0].cut = true;
  for (Part& p : parts) outline(p.art);
  return parts;
}

// ---- deformable characters ---------------------------------------------------

inline std::vector<Part> worm(std::mt19937_64& rng, int W, int H) {
  const Palette pal = random_palette(rng);
  const bool hat = chance(rng, 0.5);
  const double hat_off = hat ? 0.1 : 0.0, total = 0.98 + hat_off;
  double k = H * uniform(rng, 0.64, 0.72) / total;
  k = std::min(k, 0.85 * W / 0.45);
  const double cx = W * (0.5 + uniform(rng, -0.03, 0.03));
  const double top = (H - total * k) / 2 + H * uniform(rng, -0.015, 0.015);
  auto P = [&](double x, double y) { return Vec2d(cx + x * k, top + (y + hat_off) * k); };
  const cv::Scalar on(255);
  const cv::Scalar skin = hsv(uniform(rng, 60, 160), uniform(rng, 0.45, 0.7), uniform(rng, 0.7, 0.88));

  Part body;
  body.name = "body";
  body.depth = 2;
  body.art = Art(W, H);
  const double a = uniform(rng, 0.04, 0.08) * (chance(rng, 0.5) ? 1 : -1);
  const std::vector<Vec2d> spine = {P(0, 0.25), P(a, 0.42), P(-a * 0.6, 0.6), P(a * 0.8, 0.78), P(-a * 0.3, 0.93)};
  const double r0 = uniform(rng, 0.07, 0.085) * k, r1 = r0 * uniform(rng, 0.6, 0.75);
  tube(body.art.shape, spine, r0, r1, on);
  fill(body.art, skin);
  {
    std::vector<double> ts;
    const int nr = uniform_int(rng, 9, 13);
    for (int i = 1; i <= nr; ++i) ts.push_back(0.05 + 0.9 * i / (nr + 1));
    rings(body.art, spine, ts, r0 * 1.2, shade(skin, 0.7), 3);
    dots(body.art, rng, uniform_int(rng, 6, 12), 0.012 * k, shade(skin, 1.5));
  }
  const int nh = uniform_int(rng, 6, 9);
  std::vector<double> ts;
  for (int i = 0; i < nh; ++i) ts.push_back(0.08 + 0.88 * i / (nh - 1));
  body.handles = along(spine, ts);
  outline(body.art);

  Part head;
  head.name = "head";
  head.depth = 1;
  head.parent = "body";
  head.art = Art(W, H);
  const double hr = uniform(rng, 0.12, 0.14) * k;
  const Vec2d hc = P(0, 0.15);
  circle(head.art.shape, hc, hr, on);
  for (int s = -1; s <= 1; s += 2)  // little horns
    ellipse(head.art.shape, hc + Vec2d(s * hr * 0.55, -hr * 0.9), hr * 0.16, hr * 0.3, s * 0.4, on);
  fill(head.art, shade(skin, 1.15));
  face(head.art, rng, hc, hr, true, pal, uniform(rng, -0.6, 0.6));
  outline(head.art);
  head.joints.push_back(Joint{P(0, 0.265), JointType::hinge});

  std::vector<Part> parts;
  parts.push_back(std::move(body));
  parts.push_back(std::move(head));
  if (hat) {
    parts.push_back(hat_part(rng, W, H, hc + Vec2d(0, -hr + 0.015 * k), hr, k, true, pal, 0));
    outline(parts.back().art);
  }
  return parts;
}

inline std::vector<Part> ghost(std::mt19937_64& rng, int W, int H) {
  const Palette pal = random_palette(rng);
  const bool hat = chance(rng, 0.5);
  const double hat_off = hat ? 0.1 : 0.0, total = 0.9 + hat_off;
  double k = H * uniform(rng, 0.62, 0.7) / total;
  k = std::min(k, 0.85 * W / 0.8);
  const double cx = W * (0.5 + uniform(rng, -0.03, 0.03));
  const double top = (H - total * k) / 2 + H * uniform(rng, -0.015, 0.015);
  auto P = [&](double x, double y) { return Vec2d(cx + x * k, top + (y + hat_off) * k); };
  const cv::Scalar on(255);
  const cv::Scalar sheet = hsv(uniform(rng, 0, 360), uniform(rng, 0.08, 0.22), uniform(rng, 0.9, 0.98));

  Part body;
  body.name = "ghost";
  body.depth = 1;
  body.art = Art(W, H);
  ellipse(body.art.shape, P(0, 0.31), 0.24 * k, 0.28 * k, 0, on);
  std::vector<Vec2d> poly = {P(-0.24, 0.31)};
  const int scallops = uniform_int(rng, 3, 4);
  const double hem = 0.78;
  for (int i = 0; i <= 60; ++i) {
    const double t = i / 60.0, x = -0.27 + 0.54 * t;
    poly.push_back(P(x, hem + 0.07 * std::abs(std::sin(3.14159265358979 * scallops * t))));
  }
  poly.push_back(P(0.24, 0.31));
  polygon(body.art.shape, poly, on);
  const double arm_up = uniform(rng, 0.2, 0.6);
  for (int s = -1; s <= 1; s += 2) ellipse(body.art.shape, P(s * 0.28, 0.5), 0.09 * k, 0.042 * k, -s * arm_up, on);
  fill(body.art, sheet);
  patches(body.art, rng, uniform_int(rng, 3, 5), 0.07 * k, shade(sheet, 0.9));
  const Vec2d fc = P(0, 0.3);
  face(body.art, rng, fc, 0.2 * k, true, pal, uniform(rng, -0.6, 0.6));
  // An open mouth instead of (over) the smile.
  outlined_detail(body.art, body.art.inner, hsv(350, 0.6, 0.45),
                  [&](cv::Mat& m) { ellipse(m, P(0, 0.43), 0.045 * k, 0.035 * k, 0, on); });
  outline(body.art);
  std::vector<Vec2d> h = {
      P(0, 0.1), P(0, 0.36),  P(-0.31, 0.5 - 0.06 * arm_up), P(0.31, 0.5 - 0.06 * arm_up), P(0, 0.6), P(-0.18, 0.8),
      P(0, 0.8), P(0.18, 0.8)};
  // Drop up to two of the lower handles: 6–8 in all.
  const int drop = uniform_int(rng, 0, 2);
  if (drop >= 1) h.erase(h.begin() + 6);
  if (drop >= 2) h.erase(h.begin() + 4);
  body.handles = h;

  std::vector<Part> parts;
  parts.push_back(std::move(body));
  if (hat) {
    Part ht = hat_part(rng, W, H, P(0, 0.05), 0.16 * k, k, true, pal, 0);
    ht.parent = "ghost";
    outline(ht.art);
    parts.push_back(std::move(ht));
  }
  return parts;
}

// ---- from drawn parts to puppets --------------------------------------------

/// Multiplies the weights of a multi-handle layer by a smooth positive field
/// per handle and renormalises: w_i(h_j) = δ_ij and 0 ≤ w ≤ 1 still hold, the
/// weights are placed differently from BBW's.
inline void perturb_weights(Layer& layer, std::mt19937_64& rng, double amount = 0.4) {
  if (layer.handle_count() <= 1 || layer.mesh.vertex_count() == 0) return;
  const Vec2d lo = layer.mesh.V.colwise().minCoeff().transpose(), hi = layer.mesh.V.colwise().maxCoeff().transpose();
  const double size = std::max(1.0, (hi - lo).norm());
  for (int i = 0; i < layer.handle_count(); ++i) {
    const double a = uniform(rng, 0, 6.283185307179586), f = uniform(rng, 1.0, 2.0),
                 ph = uniform(rng, 0, 6.283185307179586);
    const Vec2d d(std::cos(a), std::sin(a));
    for (int v = 0; v < layer.mesh.vertex_count(); ++v)
      layer.weights(v, i) *=
          std::exp(amount * std::sin(6.283185307179586 * f * d.dot(layer.mesh.vertex(v) - lo) / size + ph));
  }
  for (int v = 0; v < layer.mesh.vertex_count(); ++v) {
    const double s = layer.weights.row(v).sum();
    if (s > 0) layer.weights.row(v) /= s;
  }
}

/// The options a truth layer is built with: a finer mesh (max_edge
/// `edge_factor` times the mesher's automatic choice for the layer, at least
/// 2 px) and a narrower margin than the defaults.
inline BuildOptions truth_build_options(const Mask& alpha, double edge_factor = 0.4) {
  int x0 = alpha.width, y0 = alpha.height, x1 = -1, y1 = -1;
  for (int y = 0; y < alpha.height; ++y)
    for (int x = 0; x < alpha.width; ++x)
      if (opaque(alpha, x, y)) {
        x0 = std::min(x0, x);
        x1 = std::max(x1, x);
        y0 = std::min(y0, y);
        y1 = std::max(y1, y);
      }
  BuildOptions o;
  const double diag = x1 >= x0 ? std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0) : 100.0;
  const double automatic = o.mesh.max_edge > 0 ? o.mesh.max_edge : std::clamp(diag / 25, 4.0, 30.0);
  o.mesh.max_edge = std::max(2.0, edge_factor * automatic);
  o.mesh.margin = 0.6 * o.mesh.margin;
  return o;
}

/// Builds a truth layer: a mesh finer than the default (truth_build_options);
/// for several handles, bounded biharmonic weights computed on a default-size
/// mesh with a wider margin (0.2: BBW depends on the domain), interpolated
/// onto the fine mesh (exactly δ at the handles), then perturb_weights.
inline void build_truth_layer(Layer& l, std::mt19937_64& rng) {
  const BuildOptions fine = truth_build_options(l.alpha);
  triangulate_layer(l.alpha, l.handles, fine.mesh, l.mesh, l.handle_vertex);
  const int nh = l.handle_count();
  if (nh <= 1) {
    l.weights = Eigen::MatrixXd::Ones(l.mesh.vertex_count(), nh);
  } else {
    TriangulateOptions wide;
    wide.margin = 0.2;
    Mesh coarse;
    std::vector<int> hv;
    triangulate_layer(l.alpha, l.handles, wide, coarse, hv);
    Eigen::MatrixXd Wc;
    if (!bounded_biharmonic_weights(coarse.V, coarse.F, hv, Wc, fine.weights))
      throw Error(l.image, "generator: could not compute the truth's weights for layer '" + l.name + "'");
    const MeshLocator locator(coarse);
    l.weights.resize(l.mesh.vertex_count(), nh);
    for (int v = 0; v < l.mesh.vertex_count(); ++v) {
      const MeshPoint mp = locator.locate(l.mesh.vertex(v));
      Eigen::RowVectorXd w = Eigen::RowVectorXd::Zero(nh);
      for (int k = 0; k < 3; ++k) w += mp.bary[k] * Wc.row(coarse.F(mp.face, k));
      w = w.cwiseMax(0.0);
      const double sum = w.sum();
      l.weights.row(v) = sum > 0 ? Eigen::RowVectorXd(w / sum) : Eigen::RowVectorXd::Constant(nh, 1.0 / nh);
    }
    for (int i = 0; i < nh; ++i) {
      l.weights.row(l.handle_vertex[i]).setZero();
      l.weights(l.handle_vertex[i], i) = 1.0;
    }
    perturb_weights(l, rng);
  }
  l.textured = Mask(l.alpha.width, l.alpha.height, 1, 0);
  for (std::size_t i = 0; i < l.alpha.data.size(); ++i) l.textured.data[i] = l.alpha.data[i] >= 128 ? 255 : 0;
}

inline GeneratedCharacter assemble(CharacterKind kind, std::uint64_t seed, int W, int H, std::vector<Part>& parts,
                                   std::mt19937_64& rng) {
  const int n = static_cast<int>(parts.size());
  auto index_of = [&](const std::string& name) {
    for (int i = 0; i < n; ++i)
      if (parts[i].name == name) return i;
    return -1;
  };
  // What the user has: cut layers lose what nearer layers hide in the reference.
  std::vector<cv::Mat> alpha(parts.size());
  GeneratedCharacter out;
  out.kind = kind;
  out.seed = seed;
  for (int i = 0; i < n; ++i) {
    alpha[i] = parts[i].art.shape.clone();
    if (!parts[i].cut) continue;
    // Kept under the joints (its own and its children's), so that they stay
    // within 3 px of both layers where they were drawn: a dot of a few pixels.
    cv::Mat keep(alpha[i].size(), CV_8UC1, cv::Scalar(0));
    for (int j = 0; j < n; ++j)
      if (j == i || parts[j].parent == parts[i].name)
        for (const Joint& jt : parts[j].joints) circle(keep, jt.at, 2.5, cv::Scalar(255));
    for (int j = 0; j < n; ++j)
      if (parts[j].depth < parts[i].depth) {
        cv::Mat hidden;
        cv::bitwise_and(alpha[i], parts[j].art.shape, hidden);
        hidden.setTo(cv::Scalar(0), keep);
        alpha[i].setTo(cv::Scalar(0), hidden);
      }
    out.occluded_layers.push_back(parts[i].name);
  }
  Puppet& p = out.puppet;
  p.width = W;
  p.height = H;
  for (int i = 0; i < n; ++i) {
    Part& part = parts[i];
    Layer l;
    l.name = part.name;
    l.image = part.name + ".png";
    l.depth = part.depth;
    l.parent = part.parent.empty() ? -1 : index_of(part.parent);
    if (!part.parent.empty() && l.parent < 0) throw Error("", "generator: unknown parent '" + part.parent + "'");
    // Handles on opaque pixels of the puppet's layer, at least 2 px inside.
    if (part.handles.empty()) part.handles.push_back(mask_centroid(alpha[i]));
    for (const Vec2d& h : part.handles) {
      const Vec2d q = interior_point(alpha[i], h, 3);
      bool dup = false;
      for (const Vec2d& o : l.handles) dup = dup || (o - q).norm() < 4;
      if (!dup) l.handles.push_back(q);
    }
    // Joints within 3 px of opaque pixels of both layers (nudged if the cut moved them).
    for (Joint j : part.joints) {
      const cv::Mat& pa = alpha[l.parent];
      if (!near_set(alpha[i], j.at, 2.5) || !near_set(pa, j.at, 2.5)) {
        double best = std::numeric_limits<double>::infinity();
        Vec2d found = j.at;
        const int R = 40;
        for (int dy = -R; dy <= R; ++dy)
          for (int dx = -R; dx <= R; ++dx) {
            const Vec2d q(std::round(j.at.x()) + dx, std::round(j.at.y()) + dy);
            const double d = (q - j.at).squaredNorm();
            if (d < best && near_set(alpha[i], q, 2.5) && near_set(pa, q, 2.5)) {
              best = d;
              found = q;
            }
          }
        if (!(best < std::numeric_limits<double>::infinity()))
          throw Error("", "generator: no joint place between '" + part.name + "' and its parent");
        j.at = found;
      }
      l.joints.push_back(j);
    }
    // The puppet's texture: the drawing where its alpha is opaque, the outline colour elsewhere.
    cv::Mat color = part.art.color.clone();
    cv::Mat outside;
    cv::bitwise_not(alpha[i], outside);
    color.setTo(outline_color(), outside);
    l.texture = to_image(color);
    l.alpha = to_mask(alpha[i]);
    p.layers.push_back(std::move(l));
  }
  p.centroid = opaque_centroid(p);

  // The truth: full drawings, finer mesh, other weights, the puppet's centroid.
  out.truth = p;
  for (int i = 0; i < n; ++i) {
    out.truth.layers[i].texture = to_image(parts[i].art.color);
    out.truth.layers[i].alpha = to_mask(parts[i].art.shape);
  }
  for (Layer& l : out.truth.layers) build_truth_layer(l, rng);
  out.truth.centroid = p.centroid;
  return out;
}

}  // namespace synth
}  // namespace detail

/// Generates a character of the given kind; the same (kind, seed, options)
/// always give the same character.
inline GeneratedCharacter make_character(CharacterKind kind, std::uint64_t seed, const CharacterOptions& options = {}) {
  using namespace detail::synth;
  if (options.width < 64 || options.height < 64) throw Error("", "generator: the frame must be at least 64×64");
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + 0xD1B54A32D192ED03ULL * (1 + static_cast<std::uint64_t>(kind)));
  const int W = options.width, H = options.height;
  std::vector<Part> parts;
  FigureStyle st;
  switch (kind) {
    case CharacterKind::articulated:
      st.split_arms = chance(rng, 0.5);
      st.hat = chance(rng, 0.5);
      parts = figure(rng, W, H, st);
      break;
    case CharacterKind::deformable:
      parts = chance(rng, 0.5) ? worm(rng, W, H) : ghost(rng, W, H);
      break;
    case CharacterKind::mixed:
      st.creature = true;
      st.hat = chance(rng, 0.3);
      parts = figure(rng, W, H, st);
      break;
    case CharacterKind::occlusion:
      st.occlusion = true;
      st.arm_across = chance(rng, 0.5);
      st.hat = chance(rng, 0.3);
      parts = figure(rng, W, H, st);
      break;
    case CharacterKind::low_texture:
      st.textured = false;
      st.hat = chance(rng, 0.3);
      parts = figure(rng, W, H, st);
      break;
  }
  return assemble(kind, seed, W, H, parts, rng);
}

}  // namespace lpuppet
// ---- end lpuppet/synth/characters.hpp ----
// ---- begin lpuppet/synth/ground_truth.hpp ----
/// @file ground_truth.hpp
/// Target frames with ground truth, rendered from a puppet's true model
/// (GeneratedCharacter::truth) at a known pose: the colour image and its
/// alpha, the visible layer per pixel, the inverse map P⁻¹, and per layer the
/// true location in the target of every reference pixel, with whether it is
/// visible there. Stored losslessly as PFM (io/image_io.hpp: write_pfm / read_pfm).


namespace lpuppet {

/// Third channel of TruthFrame::location.
enum class TruthValidity : int {
  absent = 0,   ///< not an opaque pixel of the layer in the (fitted) puppet
  hidden = 1,   ///< opaque, but hidden in the target (by a nearer layer, by its own layer, or off the frame)
  visible = 2,  ///< opaque and visible in the target
};

struct TruthFrame {
  ImageF rgb;         ///< W×H×3 RGB in [0, 1], straight, over transparent black
  Mask alpha;         ///< W×H character coverage
  LabelImage labels;  ///< W×H visible layer (alpha ≥ 128), −1 for background
  ImageF reference;   ///< W×H×2 reference point of the visible layer (P⁻¹), NaN where none
  /// Per layer, over the REFERENCE frame: (x, y) = P_truth(Θ, pixel) in the
  /// target (global scale included), finite wherever the pixel is opaque in
  /// the truth's or the fitted puppet's layer and NaN elsewhere; third channel
  /// a TruthValidity code.
  std::vector<ImageF> location;
  Pose pose;  ///< the truth model's parameters (also the puppet's known parameters)

  TruthValidity validity(int layer, int x, int y) const {
    return static_cast<TruthValidity>(static_cast<int>(location[layer](x, y, 2)));
  }
};

/// Renders the truth at a pose and computes the ground truth.
/// @param truth   a built puppet (the generator's model)
/// @param pose    must fit `truth`
/// @param fitted  the puppet that will be fitted (same layers and frame size;
///                built or not): validity is about ITS opaque pixels. Null:
///                those of `truth`.
/// A reference pixel counts as visible when the target pixel it lands on
/// (rounded) shows its layer and that pixel's reference point is within
/// `self_tolerance` px of it (else another part of the same layer covers it).
inline TruthFrame render_truth(const Puppet& truth, const Pose& pose, const Puppet* fitted = nullptr,
                               double self_tolerance = 2.0) {
  if (!pose.fits(truth)) throw Error("", "render_truth: the pose does not fit the puppet");
  if (fitted && fitted->layer_count() != truth.layer_count())
    throw Error("", "render_truth: the fitted puppet has a different number of layers");
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(truth, pose);
  Rendering r = render_vertices(truth, posed);
  TruthFrame out;
  out.rgb = std::move(r.color);
  out.alpha = std::move(r.alpha);
  out.labels = std::move(r.layer);
  out.reference = std::move(r.reference);
  out.pose = pose;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int l = 0; l < truth.layer_count(); ++l) {
    const Layer& L = truth.layers[l];
    const Mask& A = fitted ? fitted->layers[l].alpha : L.alpha;
    if (A.width != L.alpha.width || A.height != L.alpha.height)
      throw Error(fitted->layers[l].image, "render_truth: the fitted layer has a different size");
    ImageF loc(L.alpha.width, L.alpha.height, 3, nan);
    for (int y = 0; y < loc.height; ++y)
      for (int x = 0; x < loc.width; ++x) loc(x, y, 2) = 0.f;
    if (L.mesh.face_count() > 0) {
      const MeshLocator locator(L.mesh);
      const Eigen::MatrixX2d& P = posed[l];
      for (int y = 0; y < loc.height; ++y)
        for (int x = 0; x < loc.width; ++x) {
          const bool mine = opaque(A, x, y);
          if (!mine && !opaque(L.alpha, x, y)) continue;
          const MeshPoint mp = locator.locate(Vec2d(x, y));
          if (mp.face < 0) continue;
          Vec2d p = Vec2d::Zero();
          for (int k = 0; k < 3; ++k) p += mp.bary[k] * P.row(L.mesh.F(mp.face, k)).transpose();
          loc(x, y, 0) = static_cast<float>(p.x());
          loc(x, y, 1) = static_cast<float>(p.y());
          if (!mine) continue;
          const int ix = static_cast<int>(std::lround(p.x())), iy = static_cast<int>(std::lround(p.y()));
          bool seen = out.labels.contains(ix, iy) && out.labels(ix, iy) == l;
          if (seen) {
            const double dx = out.reference(ix, iy, 0) - x, dy = out.reference(ix, iy, 1) - y;
            seen = dx * dx + dy * dy <= self_tolerance * self_tolerance;
          }
          loc(x, y, 2) = static_cast<float>(seen ? TruthValidity::visible : TruthValidity::hidden);
        }
    }
    out.location.push_back(std::move(loc));
  }
  return out;
}

/// The frame's colour composited over a background colour (what a frame
/// "RGB on a known background" looks like).
inline ImageF over_background(const TruthFrame& f, float r, float g, float b) {
  ImageF out(f.rgb.width, f.rgb.height, 3);
  const float bg[3] = {r, g, b};
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      const float a = f.alpha(x, y) / 255.f;
      for (int c = 0; c < 3; ++c) out(x, y, c) = a * f.rgb(x, y, c) + (1.f - a) * bg[c];
    }
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/synth/ground_truth.hpp ----
// ---- begin lpuppet/synth/posing.hpp ----
/// @file posing.hpp
/// Known poses for a puppet (typically GeneratedCharacter::truth): random
/// poses that respect the layer tree, so that the joints of rigid layers hold
/// exactly, and sequences of them.
///
/// Kinematics. Every handle gets a rigid world transform G_k (a rotation
/// angle and where it takes one point); its parameters are θ_k = angle(G_k),
/// t_k = G_k(h_k) − h_k, so that T_k = G_k (SPEC §1).
/// - The root layer turns by the body rotation about its opaque centroid and
///   moves by the translation.
/// - A child layer starts from its parent's local transform at its (first)
///   joint j: the point P_parent(Θ, j) and the rotation of the parent's
///   deformation gradient there (exactly the parent's θ for a rigid parent),
///   composed with a rotation about j (none for a welded joint). For a rigid
///   child this is `G_child = G_parent ∘ R_j(φ)`: the joint holds exactly.
/// - Inside a multi-handle layer, the handles form a tree (the minimum
///   spanning tree of their rest positions, rooted at the handle nearest the
///   joint, or the root layer's centroid); each non-root handle turns by its
///   `bend` about its tree parent, composed along the tree (progressive
///   rotations: a smooth bend). A multi-handle child is then shifted as a
///   whole so that P_child(Θ, j) = P_parent(Θ, j) under the truth's weights.
/// - The global scale s about Puppet::centroid is applied last; then the
///   whole character is shifted, if needed, to stay inside the frame.


namespace lpuppet {

/// Ranges of random poses (uniform draws).
struct PoseRanges {
  double limb = 1.5707963267948966;            ///< rotation about a hinge joint: ±limb
  double body_rotation = 0.26179938779914941;  ///< rotation of the root layer: ±15°
  double scale_min = 0.9;                      ///< global scale s in [scale_min, scale_max]
  double scale_max = 1.1;
  double translation = 20;  ///< root translation per axis: ±px
  /// Total bend of one branch of a multi-handle layer's handle tree, as a
  /// fraction of `limb` (capped at 0.3 per bone, so a two-handle layer bends by
  /// at most 0.3 limb).
  double bend = 0.6;
  int frame_margin = 4;  ///< keep the character this many px inside the frame
};

/// The parameters a pose is made from (interpolable).
struct PoseControls {
  double scale = 1.0;
  double body_rotation = 0.0;
  Vec2d translation = Vec2d::Zero();
  /// Per layer: rotation about its first joint (ignored for the root and welded joints).
  std::vector<double> joint_rotation;
  /// Per layer, per handle: rotation of the handle about its parent in the
  /// layer's handle tree (ignored for the tree's root handle).
  std::vector<std::vector<double>> bend;
  /// Shift the character, if needed, so that its opaque part stays inside the frame.
  bool keep_in_frame = true;
  int frame_margin = 4;
};

namespace detail {
namespace synth {

/// A rigid map x ↦ R(angle)(x − from) + to.
struct Rigid {
  double angle = 0;
  Vec2d from = Vec2d::Zero(), to = Vec2d::Zero();
  Vec2d operator()(const Vec2d& x) const { return rotate<double>(angle, x - from) + to; }
};

/// The structure random poses are built on, derived from a built puppet.
struct Rig {
  struct LayerRig {
    int root_handle = 0;
    std::vector<int> handle_parent;  ///< −1 for the root handle
    std::vector<int> order;          ///< handles, parents first
    std::vector<int> branch;         ///< the root's child whose subtree holds the handle (−1: the root)
    std::vector<int> depth;          ///< tree depth of each handle
    Vec2d anchor = Vec2d::Zero();    ///< joint point (children) or opaque centroid (root layer)
    bool welded = false;
    bool has_joint = false;
    MeshPoint on_parent, on_self;  ///< the anchor on the parent's mesh and on the layer's own
    std::vector<int> opaque_vertices;
  };
  std::vector<LayerRig> layers;
};

inline Rig make_rig(const Puppet& p) {
  Rig rig;
  rig.layers.resize(p.layers.size());
  for (int l = 0; l < p.layer_count(); ++l) {
    const Layer& L = p.layers[l];
    Rig::LayerRig& r = rig.layers[l];
    // Anchor: the joint, or the centroid of the opaque pixels.
    Vec2d c = Vec2d::Zero();
    double cnt = 0;
    for (int y = 0; y < L.alpha.height; ++y)
      for (int x = 0; x < L.alpha.width; ++x)
        if (opaque(L.alpha, x, y)) {
          c += Vec2d(x, y);
          cnt += 1;
        }
    if (cnt > 0) c /= cnt;
    r.has_joint = L.parent >= 0 && !L.joints.empty();
    r.anchor = r.has_joint ? L.joints[0].at : c;
    r.welded = r.has_joint && L.joints[0].type == JointType::welded;
    const int nh = L.handle_count();
    r.handle_parent.assign(nh, -1);
    r.branch.assign(nh, -1);
    r.depth.assign(nh, 0);
    if (nh == 0) continue;
    double best = std::numeric_limits<double>::infinity();
    for (int i = 0; i < nh; ++i) {
      const double d = (L.handles[i] - r.anchor).squaredNorm();
      if (d < best) {
        best = d;
        r.root_handle = i;
      }
    }
    // Prim's minimum spanning tree from the root handle.
    std::vector<bool> in(nh, false);
    in[r.root_handle] = true;
    r.order.push_back(r.root_handle);
    for (int added = 1; added < nh; ++added) {
      double bd = std::numeric_limits<double>::infinity();
      int bi = -1, bp = -1;
      for (int a : r.order)
        for (int b = 0; b < nh; ++b)
          if (!in[b]) {
            const double d = (L.handles[a] - L.handles[b]).squaredNorm();
            if (d < bd) {
              bd = d;
              bi = b;
              bp = a;
            }
          }
      in[bi] = true;
      r.handle_parent[bi] = bp;
      r.depth[bi] = r.depth[bp] + 1;
      r.branch[bi] = bp == r.root_handle ? bi : r.branch[bp];
      r.order.push_back(bi);
    }
    if (L.mesh.face_count() > 0) {
      r.on_self = MeshLocator(L.mesh).locate(r.anchor);
      if (L.parent >= 0 && p.layers[L.parent].mesh.face_count() > 0)
        r.on_parent = MeshLocator(p.layers[L.parent].mesh).locate(r.anchor);
    }
    for (int v = 0; v < L.mesh.vertex_count(); ++v) {
      const int x = static_cast<int>(std::lround(L.mesh.V(v, 0))), y = static_cast<int>(std::lround(L.mesh.V(v, 1)));
      if (L.alpha.contains(x, y) && opaque(L.alpha, x, y)) r.opaque_vertices.push_back(v);
    }
  }
  return rig;
}

/// The rotation of the deformation of the face holding a mesh point (the
/// angle of the nearest rotation to its 2×2 deformation gradient).
inline double local_rotation(const Layer& L, const double* params, const MeshPoint& mp) {
  if (mp.face < 0) return params[0];
  Vec2d rest[3], posed[3];
  for (int k = 0; k < 3; ++k) {
    const int v = L.mesh.F(mp.face, k);
    rest[k] = L.mesh.vertex(v);
    posed[k] = blend<double>(params, L.handles, L.weights.row(v).transpose(), rest[k]);
  }
  Eigen::Matrix2d A, B, Ai;
  A << rest[1] - rest[0], rest[2] - rest[0];
  B << posed[1] - posed[0], posed[2] - posed[0];
  const double det = A(0, 0) * A(1, 1) - A(0, 1) * A(1, 0);
  if (std::abs(det) < 1e-12) return params[0];
  Ai << A(1, 1) / det, -A(0, 1) / det, -A(1, 0) / det, A(0, 0) / det;
  const Eigen::Matrix2d F = B * Ai;
  return std::atan2(F(1, 0) - F(0, 1), F(0, 0) + F(1, 1));
}

inline double at_or(const std::vector<double>& v, std::size_t i, double d = 0) { return i < v.size() ? v[i] : d; }

}  // namespace synth
}  // namespace detail

/// pose_from_controls with the puppet's rig (detail::synth::make_rig(truth))
/// made once for many poses.
inline Pose pose_from_controls(const Puppet& truth, const PoseControls& c, const detail::synth::Rig& rig) {
  using namespace detail::synth;
  Pose pose = Pose::reference(truth);
  pose.scale = c.scale;
  for (int l : truth.tree_order()) {
    const Layer& L = truth.layers[l];
    const Rig::LayerRig& r = rig.layers[l];
    const int nh = L.handle_count();
    if (nh == 0) continue;
    Rigid base;
    Vec2d joint_target = Vec2d::Zero();
    const bool follows = L.parent >= 0;
    if (!follows) {
      base = Rigid{c.body_rotation, r.anchor, r.anchor + c.translation};
    } else {
      const Layer& Pl = truth.layers[L.parent];
      const double* pp = pose.layers[L.parent].data();
      double rho = 0;
      if (r.on_parent.face >= 0) {
        joint_target = skin_point<double>(Pl, pp, r.on_parent);
        rho = local_rotation(Pl, pp, r.on_parent);
      } else {  // the parent has no mesh: follow its first handle
        joint_target = handle_transform<double>(pp, Pl.handles[0], r.anchor);
        rho = pp[0];
      }
      const double phi = r.welded ? 0.0 : at_or(c.joint_rotation, static_cast<std::size_t>(l));
      base = Rigid{rho + phi, r.anchor, joint_target};
    }
    std::vector<Rigid> G(nh);
    for (int k : r.order) {
      if (k == r.root_handle) {
        G[k] = base;
      } else {
        const int p = r.handle_parent[k];
        const double b = l < static_cast<int>(c.bend.size()) ? at_or(c.bend[l], static_cast<std::size_t>(k)) : 0.0;
        G[k] = Rigid{G[p].angle + b, L.handles[p], G[p](L.handles[p])};
      }
    }
    Eigen::VectorXd& q = pose.layers[l];
    for (int k = 0; k < nh; ++k) {
      const Vec2d t = G[k](L.handles[k]) - L.handles[k];
      q[3 * k] = G[k].angle;
      q[3 * k + 1] = t.x();
      q[3 * k + 2] = t.y();
    }
    if (follows && nh > 1 && r.on_self.face >= 0) {
      // Weights sum to one: a common translation moves every point by it.
      const Vec2d d = joint_target - skin_point<double>(L, q.data(), r.on_self);
      for (int k = 0; k < nh; ++k) {
        q[3 * k + 1] += d.x();
        q[3 * k + 2] += d.y();
      }
    }
  }
  if (c.keep_in_frame) {
    Vec2d lo = Vec2d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (int l = 0; l < truth.layer_count(); ++l) {
      const Layer& L = truth.layers[l];
      for (int v : rig.layers[l].opaque_vertices) {
        const Vec2d x = blend<double>(pose.layers[l].data(), L.handles, L.weights.row(v).transpose(), L.mesh.vertex(v));
        const Vec2d s = apply_scale<double>(pose.scale, truth.centroid, x);
        lo = lo.cwiseMin(s);
        hi = hi.cwiseMax(s);
      }
    }
    if (lo.x() <= hi.x()) {
      const double m = c.frame_margin;
      const double size[2] = {static_cast<double>(truth.width), static_cast<double>(truth.height)};
      Vec2d shift = Vec2d::Zero();
      for (int a = 0; a < 2; ++a) {
        if (hi[a] - lo[a] > size[a] - 1 - 2 * m)
          shift[a] = 0.5 * (size[a] - 1) - 0.5 * (lo[a] + hi[a]);
        else if (lo[a] < m)
          shift[a] = m - lo[a];
        else if (hi[a] > size[a] - 1 - m)
          shift[a] = size[a] - 1 - m - hi[a];
      }
      if (shift.squaredNorm() > 0) {
        const Vec2d d = shift / pose.scale;
        for (Eigen::VectorXd& q : pose.layers)
          for (Eigen::Index k = 0; k + 2 < q.size(); k += 3) {
            q[k + 1] += d.x();
            q[k + 2] += d.y();
          }
      }
    }
  }
  return pose;
}

/// The pose the controls describe (see the file comment).
/// @param truth  a built puppet (meshes and weights are used for the joints of
///               multi-handle layers and for keeping inside the frame)
inline Pose pose_from_controls(const Puppet& truth, const PoseControls& c) {
  return pose_from_controls(truth, c, detail::synth::make_rig(truth));
}

/// Random controls within the ranges: hinge rotations uniform in ±limb, per
/// branch of each multi-handle layer a total bend spread evenly over its bones
/// (with a little noise per bone), body rotation, translation and scale.
inline PoseControls random_controls(const Puppet& truth, std::mt19937_64& rng, const PoseRanges& ranges,
                                    const detail::synth::Rig& rig) {
  using namespace detail::synth;
  auto u = [&](double a, double b) { return uniform(rng, a, b); };
  PoseControls c;
  c.frame_margin = ranges.frame_margin;
  c.scale = u(ranges.scale_min, ranges.scale_max);
  c.body_rotation = u(-ranges.body_rotation, ranges.body_rotation);
  c.translation = Vec2d(u(-ranges.translation, ranges.translation), u(-ranges.translation, ranges.translation));
  c.joint_rotation.assign(truth.layers.size(), 0.0);
  c.bend.resize(truth.layers.size());
  for (int l = 0; l < truth.layer_count(); ++l) {
    const Rig::LayerRig& r = rig.layers[l];
    c.joint_rotation[l] = u(-ranges.limb, ranges.limb);
    const int nh = truth.layers[l].handle_count();
    c.bend[l].assign(nh, 0.0);
    if (nh <= 1) continue;
    std::vector<int> branch_depth(nh, 1);
    for (int k = 0; k < nh; ++k)
      if (r.branch[k] >= 0) branch_depth[r.branch[k]] = std::max(branch_depth[r.branch[k]], r.depth[k]);
    std::vector<double> total(nh, 0.0);
    for (int k = 0; k < nh; ++k)
      if (r.branch[k] == k) total[k] = u(-1, 1) * ranges.limb * std::min(ranges.bend, 0.3 * branch_depth[k]);
    for (int k = 0; k < nh; ++k) {
      if (r.branch[k] < 0) continue;
      const double D = branch_depth[r.branch[k]];
      c.bend[l][k] = total[r.branch[k]] / D + u(-1, 1) * 0.1 * ranges.limb / D;
    }
  }
  return c;
}

inline PoseControls random_controls(const Puppet& truth, std::mt19937_64& rng, const PoseRanges& ranges = {}) {
  return random_controls(truth, rng, ranges, detail::synth::make_rig(truth));
}

/// A random pose of a built puppet (see the file comment for the kinematics).
inline Pose random_pose(const Puppet& truth, std::mt19937_64& rng, const PoseRanges& ranges = {}) {
  const detail::synth::Rig rig = detail::synth::make_rig(truth);
  return pose_from_controls(truth, random_controls(truth, rng, ranges, rig), rig);
}

/// Linear interpolation of controls (same puppet).
inline PoseControls lerp_controls(const PoseControls& a, const PoseControls& b, double t) {
  PoseControls c = a;
  c.scale = a.scale + t * (b.scale - a.scale);
  c.body_rotation = a.body_rotation + t * (b.body_rotation - a.body_rotation);
  c.translation = a.translation + t * (b.translation - a.translation);
  for (std::size_t i = 0; i < c.joint_rotation.size() && i < b.joint_rotation.size(); ++i)
    c.joint_rotation[i] = a.joint_rotation[i] + t * (b.joint_rotation[i] - a.joint_rotation[i]);
  for (std::size_t l = 0; l < c.bend.size() && l < b.bend.size(); ++l)
    for (std::size_t k = 0; k < c.bend[l].size() && k < b.bend[l].size(); ++k)
      c.bend[l][k] = a.bend[l][k] + t * (b.bend[l][k] - a.bend[l][k]);
  return c;
}

/// `frames` poses from one seed. key_spacing = 1: independent random poses;
/// key_spacing = n > 1: random key poses every n frames with the frames in
/// between interpolated linearly in the controls (a smooth walk, as
/// in-betweens are drawn). Deterministic in (truth, seed, frames, ranges, key_spacing).
inline std::vector<Pose> random_sequence(const Puppet& truth, std::uint64_t seed, int frames,
                                         const PoseRanges& ranges = {}, int key_spacing = 1) {
  std::mt19937_64 rng(seed);
  std::vector<Pose> out;
  if (frames <= 0) return out;
  out.reserve(static_cast<std::size_t>(frames));
  const detail::synth::Rig rig = detail::synth::make_rig(truth);
  if (key_spacing <= 1) {
    for (int f = 0; f < frames; ++f)
      out.push_back(pose_from_controls(truth, random_controls(truth, rng, ranges, rig), rig));
    return out;
  }
  std::vector<PoseControls> keys;
  for (int i = 0; i <= (frames - 1) / key_spacing + 1; ++i) keys.push_back(random_controls(truth, rng, ranges, rig));
  for (int f = 0; f < frames; ++f) {
    const std::size_t i = static_cast<std::size_t>(f / key_spacing);
    out.push_back(
        pose_from_controls(truth, lerp_controls(keys[i], keys[i + 1], double(f % key_spacing) / key_spacing), rig));
  }
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/synth/posing.hpp ----
// ---- end lpuppet/lpuppet.hpp ----
