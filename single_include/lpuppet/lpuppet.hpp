// lpuppet: pose capture of hand-drawn cartoon characters with layered puppets.
// GENERATED FILE, DO NOT EDIT. It is made by tools/amalgamate from
// include/lpuppet/lpuppet.hpp; edit the headers under include/ and run
// tools/amalgamate again.
#pragma once
// ---- begin lpuppet/lpuppet.hpp ----
/// @file lpuppet.hpp
/// Umbrella header: the whole toolkit, stage by stage. It is also the root of
/// the generated single header (tools/amalgamate). The generator of test
/// characters has its own: synth.hpp.

// ---- begin lpuppet/version.hpp ----
/// @file version.hpp
/// The library's version (CMakeLists.txt reads it from here).
#define LPUPPET_VERSION_MAJOR 0
#define LPUPPET_VERSION_MINOR 2
#define LPUPPET_VERSION_PATCH 0
#define LPUPPET_VERSION "0.2.0"
// ---- end lpuppet/version.hpp ----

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
// ---- begin lpuppet/core/geometry.hpp ----
/// @file geometry.hpp
/// 2-D rotations and points, templated on the scalar. R(θ) = [cos −sin; sin cos]
/// applied to (x, y) with y down: a positive θ turns clockwise on screen (docs/method.md §2).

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
// ---- begin lpuppet/core/image.hpp ----
/// @file image.hpp
/// A plain row-major image with interleaved channels, and bilinear sampling
/// templated on the scalar so that dual numbers carry sub-pixel derivatives.
/// Coordinates: integer (x, y) at pixel centres, x right, y down (docs/method.md §2).
#include <cstdint>
#include <vector>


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
using Mask = Image<std::uint8_t>;    ///< 0..255; opaque where >= 128 (docs/method.md §2)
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

/// Whether a mask pixel is opaque (alpha >= 128, docs/method.md §2).
inline bool opaque(const Mask& alpha, int x, int y) { return alpha(x, y) >= 128; }

/// The mean position of the opaque pixels of a mask (>= 128), looking at every
/// `step`-th row and column; `none` where it has none.
/// @param count  optional: how many opaque pixels were looked at
inline Vec2d mask_centroid(const Mask& m, const Vec2d& none = Vec2d::Zero(), int step = 1, double* count = nullptr) {
  Vec2d sum = Vec2d::Zero();
  double n = 0;
  step = step < 1 ? 1 : step;
  for (int y = 0; y < m.height; y += step)
    for (int x = 0; x < m.width; x += step)
      if (opaque(m, x, y)) sum += Vec2d(x, y), n += 1;
  if (count) *count = n;
  return n > 0 ? Vec2d(sum / n) : none;
}

}  // namespace lpuppet
// ---- end lpuppet/core/image.hpp ----
// ---- begin lpuppet/core/nearest_pixel.hpp ----
/// @file nearest_pixel.hpp
/// The nearest marked pixel of every pixel of an image: a vector distance
/// transform by two raster passes over the 8 neighbours (Danielsson's
/// propagation), which keeps the source pixel and not only the distance.
#include <cstddef>


namespace lpuppet {

/// Per pixel, the index (y·width + x) of a nearest marked pixel, −1 where no
/// pixel is marked. The propagation is exact but for rare configurations
/// where it settles on a pixel a few hundredths of a pixel farther than the
/// nearest (tests/core/nearest_pixel.cpp: none in 140,000 random pixels;
/// elsewhere 1 in 1.5 million, 0.04 px farther).
/// @param marked  width·height flags, row by row (non-zero: marked)
/// @return        width·height indices
inline std::vector<int> nearest_marked_pixel(const std::vector<std::uint8_t>& marked, int width, int height) {
  if (width < 0 || height < 0 || static_cast<std::size_t>(width) * static_cast<std::size_t>(height) != marked.size())
    throw Error("", "nearest_marked_pixel: the flags are not width by height");
  if (static_cast<long long>(width) * height > std::numeric_limits<int>::max())
    throw Error("", "nearest_marked_pixel: the image has too many pixels for int indices");
  const std::size_t n = marked.size();
  std::vector<int> source(n, -1);
  std::vector<long long> d2(n, std::numeric_limits<long long>::max());
  for (std::size_t i = 0; i < n; ++i)
    if (marked[i]) source[i] = static_cast<int>(i), d2[i] = 0;
  // Takes the neighbour j's source for pixel (x, y) where it is nearer.
  auto relax = [&](int x, int y, int j) {
    const int s = source[static_cast<std::size_t>(j)];
    if (s < 0) return;
    const long long dx = s % width - x, dy = s / width - y, d = dx * dx + dy * dy;
    const std::size_t i = static_cast<std::size_t>(y) * width + x;
    if (d < d2[i]) d2[i] = d, source[i] = s;
  };
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const int i = y * width + x;
      if (y > 0) {
        if (x > 0) relax(x, y, i - width - 1);
        relax(x, y, i - width);
        if (x + 1 < width) relax(x, y, i - width + 1);
      }
      if (x > 0) relax(x, y, i - 1);
    }
    for (int x = width - 2; x >= 0; --x) relax(x, y, y * width + x + 1);
  }
  for (int y = height - 1; y >= 0; --y) {
    for (int x = width - 1; x >= 0; --x) {
      const int i = y * width + x;
      if (y + 1 < height) {
        if (x + 1 < width) relax(x, y, i + width + 1);
        relax(x, y, i + width);
        if (x > 0) relax(x, y, i + width - 1);
      }
      if (x + 1 < width) relax(x, y, i + 1);
    }
    for (int x = 1; x < width; ++x) relax(x, y, y * width + x - 1);
  }
  return source;
}

}  // namespace lpuppet
// ---- end lpuppet/core/nearest_pixel.hpp ----
// ---- begin lpuppet/core/parallel.hpp ----
/// @file parallel.hpp
/// parallel_for over a fixed number of chunks: the split of work does not
/// depend on the thread count, so results that are combined chunk by chunk in
/// order are the same on any number of threads.
#include <algorithm>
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

// model: the puppet, its meshes, weights and skinning (docs/method.md §2)
// ---- begin lpuppet/model/build.hpp ----
/// @file build.hpp
/// Builds what a puppet derives from its layers: per layer a mesh over the
/// opaque pixels plus margin (handles as vertices), skinning weights (one
/// handle: rigid; several: bounded biharmonic weights), and the centroid of
/// the global scale (docs/method.md §2).
// ---- begin lpuppet/model/puppet.hpp ----
/// @file puppet.hpp
/// The puppet (docs/method.md §2): a tree of layers, each with texture and alpha in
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
  bool inside = false;  ///< false: the affine extension of the nearest face (docs/method.md §2)
};

/// Point location by a uniform grid over face bounding boxes. For a point off
/// the mesh, the nearest face (docs/method.md §2: its affine extension).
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
  Eigen::MatrixXd weights;        ///< #V by #handles, rows sum to one (BBW, docs/method.md §2)

  int handle_count() const { return static_cast<int>(handles.size()); }
  int parameter_count() const { return 3 * handle_count(); }
};

struct Puppet {
  int width = 0;                  ///< reference frame size
  int height = 0;
  std::vector<Layer> layers;
  Vec2d centroid = Vec2d::Zero(); ///< centre of the global scale (docs/method.md §2)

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
/// Self-written layer mesher (docs/method.md §2 "Meshing"): the opaque pixels dilated by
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
// ---- end lpuppet/model/triangulate.hpp ----
// ---- begin lpuppet/model/weights.hpp ----
/// @file weights.hpp
/// Skinning weights of a layer (docs/method.md §2): bounded biharmonic weights
/// (Jacobson, Baran, Popović, Sorkine: "Bounded Biharmonic Weights for
/// Real-Time Deformation", SIGGRAPH 2011) on a 2-D triangle mesh, with the
/// cotangent Laplacian and lumped mass they are built from. libigl layout:
/// V #V by 2 positions, F #F by 3 vertex indices.
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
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

/// Bounded biharmonic weights (Jacobson et al. 2011; docs/method.md §2): for each handle i,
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

  // Partition of unity (docs/method.md §2: normalised after the QP). A row clamped to all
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
/// Linear blend skinning P(Θ, x) (docs/method.md §2), templated on the scalar so that
/// dual numbers flow through it:
///   T_i(x) = R(θ_i)(x − h_i) + h_i + t_i,   x' = Σ_i w_i(x) T_i(x),
/// then the global scale x'' = c + s (x' − c).

// ---- begin lpuppet/model/pose.hpp ----
/// @file pose.hpp
/// Θ: per layer, [θ, tx, ty] for each handle (docs/method.md §2), and the global scale s.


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

// render: P(Θ) with the inverse map (docs/method.md §2), contact sheets
// ---- begin lpuppet/render/contact_sheet.hpp ----
/// @file contact_sheet.hpp
/// A contact sheet: frames side by side in rows, as an animator lays out the
/// drawings of a scene, every frame at the same scale over a background
/// colour, each with a caption under it; chosen frames (the keys) are framed
/// in a colour.
#include <opencv2/core.hpp>


namespace lpuppet {

/// One frame of a contact sheet.
struct SheetFrame {
  const ImageF* rgb = nullptr;   ///< W by H by 3, RGB in [0, 1]
  const Mask* alpha = nullptr;   ///< W by H, or null for an opaque frame
  std::string caption;           ///< written under the frame (may be empty)
  bool highlight = false;        ///< framed in ContactSheetOptions::highlight
};

struct ContactSheetOptions {
  int columns = 0;          ///< frames per row; 0: about as many rows as columns
  int thumbnail = 160;      ///< the longer side of the largest frame on the sheet, in pixels (frames are not enlarged)
  int gap = 8;              ///< pixels between frames
  std::array<float, 3> background = {1.f, 1.f, 1.f};  ///< RGB in [0, 1]
  std::array<float, 3> highlight = {0.95f, 0.45f, 0.1f};

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (columns < 0 || columns > 1000) throw Error("columns", "must be from 0 (automatic) to 1000");
    if (thumbnail < 8 || thumbnail > 4096) throw Error("thumbnail", "must be from 8 to 4096 pixels");
    if (gap < 0 || gap > 256) throw Error("gap", "must be from 0 to 256 pixels");
    for (float c : background)
      if (!(c >= 0.f && c <= 1.f)) throw Error("background", "each channel must be in [0, 1]");
    for (float c : highlight)
      if (!(c >= 0.f && c <= 1.f)) throw Error("highlight", "each channel must be in [0, 1]");
  }
};

/// The contact sheet of `frames`, in order, row by row.
/// @param frames  ≥ 1 frames (any sizes; they share one scale)
/// @return        RGB in [0, 1]
inline ImageF contact_sheet(const std::vector<SheetFrame>& frames, const ContactSheetOptions& options = {}) {
  options.validate();
  if (frames.empty()) throw Error("", "a contact sheet needs at least one frame");
  int max_w = 0, max_h = 0;
  for (const SheetFrame& f : frames) {
    if (!f.rgb || f.rgb->empty() || f.rgb->channels != 3) throw Error("", "a contact sheet frame is empty or not RGB");
    if (f.alpha && (f.alpha->width != f.rgb->width || f.alpha->height != f.rgb->height))
      throw Error("", "a contact sheet frame's alpha is not its size");
    max_w = std::max(max_w, f.rgb->width);
    max_h = std::max(max_h, f.rgb->height);
  }
  const double scale = std::min(1.0, options.thumbnail / static_cast<double>(std::max(max_w, max_h)));
  const int cell_w = std::max(1, static_cast<int>(std::lround(max_w * scale)));
  const int cell_h = std::max(1, static_cast<int>(std::lround(max_h * scale)));
  const int n = static_cast<int>(frames.size());
  const int cols = options.columns > 0 ? std::min(options.columns, n)
                                       : std::max(1, static_cast<int>(std::ceil(std::sqrt(n * static_cast<double>(cell_h) / cell_w))));
  const int rows = (n + cols - 1) / cols;
  bool captions = false;
  for (const SheetFrame& f : frames) captions = captions || !f.caption.empty();
  const double font = std::clamp(cell_w / 320.0, 0.3, 0.6);
  int baseline = 0;
  const int text_h = captions ? cv::getTextSize("Ag", cv::FONT_HERSHEY_SIMPLEX, font, 1, &baseline).height + baseline + 4 : 0;
  const int g = options.gap, border = 3;
  const int W = g + cols * (cell_w + 2 * border + g), H = g + rows * (cell_h + 2 * border + text_h + g);
  const auto& bg = options.background;
  auto to8 = [](float v) { return cv::saturate_cast<uchar>(255.f * v); };
  cv::Mat sheet(H, W, CV_8UC3, cv::Scalar(to8(bg[0]), to8(bg[1]), to8(bg[2])));  // RGB order throughout
  for (int i = 0; i < n; ++i) {
    const SheetFrame& f = frames[static_cast<std::size_t>(i)];
    const ImageF& rgb = *f.rgb;
    cv::Mat full(rgb.height, rgb.width, CV_8UC3);
    for (int y = 0; y < rgb.height; ++y)
      for (int x = 0; x < rgb.width; ++x) {
        const float a = f.alpha ? (*f.alpha)(x, y) / 255.f : 1.f;
        cv::Vec3b& o = full.at<cv::Vec3b>(y, x);
        for (int c = 0; c < 3; ++c) o[c] = to8(a * std::clamp(rgb(x, y, c), 0.f, 1.f) + (1 - a) * bg[static_cast<std::size_t>(c)]);
      }
    const int w = std::max(1, static_cast<int>(std::lround(rgb.width * scale)));
    const int h = std::max(1, static_cast<int>(std::lround(rgb.height * scale)));
    cv::Mat thumb;
    cv::resize(full, thumb, cv::Size(w, h), 0, 0, scale < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    const int col = i % cols, row = i / cols;
    const int x0 = g + col * (cell_w + 2 * border + g), y0 = g + row * (cell_h + 2 * border + text_h + g);
    if (f.highlight) {
      const auto& hl = options.highlight;
      cv::rectangle(sheet, cv::Rect(x0, y0, cell_w + 2 * border, cell_h + 2 * border),
                    cv::Scalar(to8(hl[0]), to8(hl[1]), to8(hl[2])), cv::FILLED);
      cv::rectangle(sheet, cv::Rect(x0 + border, y0 + border, cell_w, cell_h),
                    cv::Scalar(to8(bg[0]), to8(bg[1]), to8(bg[2])), cv::FILLED);
    }
    const int tx = x0 + border + (cell_w - w) / 2, ty = y0 + border + (cell_h - h) / 2;
    thumb.copyTo(sheet(cv::Rect(tx, ty, w, h)));
    if (!f.caption.empty()) {
      std::string text = f.caption;
      while (text.size() > 1 && cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, font, 1, &baseline).width > cell_w + 2 * border)
        text.pop_back();
      cv::putText(sheet, text, cv::Point(x0, y0 + cell_h + 2 * border + text_h - baseline - 2), cv::FONT_HERSHEY_SIMPLEX,
                  font, cv::Scalar(60, 60, 60), 1, cv::LINE_AA);
    }
  }
  ImageF out(W, H, 3);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < 3; ++c) out(x, y, c) = sheet.at<cv::Vec3b>(y, x)[c] / 255.f;
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/render/contact_sheet.hpp ----
// ---- begin lpuppet/render/rasterize.hpp ----
/// @file rasterize.hpp
/// Rendering P(Θ) (docs/method.md §2): layers rasterised from back (largest depth) to
/// front, texture-mapped through the rest/deformed vertex pairs and
/// alpha-composited. Alongside the colour a rendering holds, per output pixel,
/// the visible layer and its reference point (the inverse map P⁻¹).


namespace lpuppet {

struct Rendering {
  ImageF color;        ///< W by H by 3, RGB in [0, 1] (straight, over transparent black)
  Mask alpha;          ///< W by H, composite coverage 0..255
  LabelImage layer;    ///< W by H, front-most layer opaque (alpha >= 128) at the pixel, -1 for none
  ImageF reference;    ///< W by H by 2, reference point of `layer` at the pixel (NaN where none)

  // Scratch reused by render_into (fresh pages cost more than the rendering itself).
  std::vector<float> coverage_scratch;
  std::vector<int> stamp_scratch;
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

namespace detail {
template <class P>
void reset_image(Image<P>& img, int w, int h, int c, P v) {
  if (img.width != w || img.height != h || img.channels != c) {
    img = Image<P>(w, h, c, v);
  } else {
    std::fill(img.data.begin(), img.data.end(), v);
  }
}
}  // namespace detail

/// Renders posed vertices (one #V by 2 matrix per layer, output pixels) into
/// `out`, reusing its buffers when the size is unchanged.
inline void render_vertices_into(const Puppet& puppet, const std::vector<Eigen::MatrixX2d>& posed, Rendering& out,
                                 const RenderOptions& options = {}) {
  const int W = options.width > 0 ? options.width : puppet.width;
  const int H = options.height > 0 ? options.height : puppet.height;
  detail::reset_image(out.color, W, H, 3, 0.f);
  detail::reset_image<std::uint8_t>(out.alpha, W, H, 1, 0);
  detail::reset_image(out.layer, W, H, 1, -1);
  detail::reset_image(out.reference, W, H, 2, std::numeric_limits<float>::quiet_NaN());
  std::vector<float>& coverage = out.coverage_scratch;
  std::vector<int>& stamp = out.stamp_scratch;  // first triangle per pixel per layer
  coverage.assign(static_cast<std::size_t>(W) * H, 0.f);
  stamp.assign(static_cast<std::size_t>(W) * H, -1);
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
}

/// Renders posed vertices (one #V by 2 matrix per layer, output pixels).
inline Rendering render_vertices(const Puppet& puppet, const std::vector<Eigen::MatrixX2d>& posed,
                                 const RenderOptions& options = {}) {
  Rendering out;
  render_vertices_into(puppet, posed, out, options);
  return out;
}

/// Renders the puppet at a pose (global scale included).
/// @param pose  must fit the puppet (Pose::fits)
inline Rendering render(const Puppet& puppet, const Pose& pose, const RenderOptions& options = {}) {
  return render_vertices(puppet, posed_vertices(puppet, pose), options);
}

/// The same into an existing rendering, reusing its buffers.
inline void render_into(const Puppet& puppet, const Pose& pose, Rendering& out, const RenderOptions& options = {}) {
  render_vertices_into(puppet, posed_vertices(puppet, pose), out, options);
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
    std::vector<double>& chunk_cost = chunk_cost_;
    std::vector<char>& chunk_ok = chunk_ok_;
    chunk_cost.assign(static_cast<std::size_t>(chunks), 0.0);
    chunk_ok.assign(static_cast<std::size_t>(chunks), 1);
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
  // Scratch of evaluate() (one evaluation of a problem at a time).
  mutable std::vector<double> chunk_cost_;
  mutable std::vector<char> chunk_ok_;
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
      // Per residual block, the products of its free blocks' Jacobians
      // (row-major m × size, mapped in place), added at the blocks' offsets.
      parallel_for_chunks(chunks, threads, [&](int c) {
        using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
        const int begin = static_cast<int>(static_cast<long long>(nblocks) * c / chunks);
        const int end = static_cast<int>(static_cast<long long>(nblocks) * (c + 1) / chunks);
        Ac[c].setZero(n_, n_);
        gc[c].setZero(n_);
        std::vector<const double*> jk;
        std::vector<int> bk;
        for (int i = begin; i < end; ++i) {
          const auto& rb = rbs[i];
          const int m = rb.cost->num_residuals();
          const double* jb = J.data() + rb.jacobian_offset;
          jk.clear();
          bk.clear();
          for (int b : rb.blocks) {
            if (!pb[b].constant) jk.push_back(jb), bk.push_back(b);
            jb += static_cast<std::size_t>(m) * pb[b].size;
          }
          const Eigen::Map<const Eigen::VectorXd> rv(r.data() + rb.residual_offset, m);
          for (std::size_t a = 0; a < jk.size(); ++a) {
            const Eigen::Map<const RowMajor> Ja(jk[a], m, pb[bk[a]].size);
            const int oa = pb[bk[a]].offset;
            gc[c].segment(oa, Ja.cols()).noalias() += Ja.transpose() * rv;
            Ac[c].block(oa, oa, Ja.cols(), Ja.cols()).selfadjointView<Eigen::Lower>().rankUpdate(Ja.transpose());
            for (std::size_t b = 0; b < jk.size(); ++b) {
              const int ob = pb[bk[b]].offset;
              if (ob >= oa) continue;  // the lower triangle: rows of the later block
              const Eigen::Map<const RowMajor> Jb(jk[b], m, pb[bk[b]].size);
              Ac[c].block(oa, ob, Ja.cols(), Jb.cols()).noalias() += Ja.transpose() * Jb;
            }
          }
        }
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
      Eigen::MatrixXd& M = dense_M_;
      M = A_dense_.selfadjointView<Eigen::Lower>();
      M = scale.asDiagonal() * M * scale.asDiagonal();
      M.diagonal() += lm;
      dense_ldlt_.compute(M);
      if (dense_ldlt_.info() != Eigen::Success) return false;
      delta = scale.cwiseProduct(dense_ldlt_.solve(rhs));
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
  Eigen::MatrixXd dense_M_;
  Eigen::LDLT<Eigen::MatrixXd> dense_ldlt_;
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

// energy: the terms of the dense registration (docs/method.md §3)
// ---- begin lpuppet/energy/arap.hpp ----
/// @file arap.hpp
/// E_arap (paper Eq. 10, docs/method.md §3): per face f of a layer, with λ, γ the
/// singular values of its 2×2 deformation gradient F,
///   E_f = λ² + λ⁻² + γ² + γ⁻² = ‖F‖² (1 + 1/det(F)²),
/// minimal (= 4) exactly for rotations, infinite for an inverted face.
/// Without an SVD it splits into three squares (F = [a b; c d], J = det F > 0):
///   E_f − 4 = ((a − d)² + (b + c)²)(1 + 1/J²) + 2 (√J − 1/√J)²,
/// the residuals a least-squares solver needs. The term is the rest-area
/// weighted mean over the faces [choice, docs/method.md §3].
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
/// A reference point of a layer, followed through LBS (docs/method.md §2): its blended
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
/// off the mesh: the affine extension of the nearest face, docs/method.md §2).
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

/// How many of a point's (x, y, angle) an element reads: `Element::kPointValues`
/// (2: position only) or, by default, 3.
template <class Element, class = void>
struct PointValues { static constexpr int value = 3; };
template <class Element>
struct PointValues<Element, std::void_t<decltype(Element::kPointValues)>> {
  static constexpr int value = Element::kPointValues;
};
template <class Element>
constexpr int point_values() { return PointValues<Element>::value; }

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

/// Many single-point elements of one layer in one residual block (the colour
/// term has one a pixel): the per-block overhead of the solver is paid once a
/// batch. Parameter blocks: the layer, then the scale if `with_scale`.
template <class Element, int NumResiduals>
class BatchedPointCost : public CostFunction {
 public:
  BatchedPointCost(std::vector<Element> elements, std::vector<SkinnedPoint> points, const std::vector<Vec2d>* handles,
                   bool with_scale = false, Vec2d centre = Vec2d::Zero())
      : elements_(std::move(elements)), points_(std::move(points)), handles_(handles), with_scale_(with_scale),
        centre_(centre) {
    num_residuals_ = NumResiduals * static_cast<int>(points_.size());
    block_sizes_ = {3 * static_cast<int>(handles_->size())};
    if (with_scale_) block_sizes_.push_back(1);
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    // Elements that ignore the angle are differentiated in (x, y) only.
    constexpr int NV = point_values<Element>();
    using Jet = Dual<double, NV>;
    const double s = with_scale_ ? parameters[1][0] : 1.0;
    const int n = block_sizes_[0];
    const int nh = static_cast<int>(handles_->size());
    const double* params = parameters[0];
    double* J = jacobians ? jacobians[0] : nullptr;
    double* Js = jacobians && with_scale_ ? jacobians[1] : nullptr;
    if (J) std::fill(J, J + num_residuals_ * n, 0.0);
    // Per handle, once a batch: R(θ_i) and dR/dθ_i by a one-variable dual.
    std::vector<Rot> rot(static_cast<std::size_t>(nh));
    for (int i = 0; i < nh; ++i) {
      using std::cos;
      using std::sin;
      const Dual<double, 1> th = Dual<double, 1>::variable(params[3 * i], 0);
      const Dual<double, 1> c = cos(th), sn = sin(th);
      rot[i] = {c.a, sn.a, c.v[0], sn.v[0]};
    }
    for (std::size_t k = 0; k < points_.size(); ++k) {
      const SkinnedPoint& p = points_[k];
      double* r = residuals + NumResiduals * k;
      // P = Σ w_i (R_i (x − h_i) + h_i + t_i), a = Σ w_i θ_i, and their derivatives.
      double v[3] = {0, 0, 0};
      for (std::size_t m = 0; m < p.handles.size(); ++m) {
        const int i = p.handles[m];
        const double w = p.weights[m];
        const Vec2d d = p.rest - (*handles_)[i];
        const Rot& R = rot[i];
        v[0] += w * (R.c * d.x() - R.s * d.y() + (*handles_)[i].x() + params[3 * i + 1]);
        v[1] += w * (R.s * d.x() + R.c * d.y() + (*handles_)[i].y() + params[3 * i + 2]);
        v[2] += w * params[3 * i];
      }
      const double ps = p.scaled ? s : 1.0;
      const double q[3] = {p.scaled ? centre_.x() + s * (v[0] - centre_.x()) : v[0],
                           p.scaled ? centre_.y() + s * (v[1] - centre_.y()) : v[1], v[2]};
      if (!J && !Js) {
        if (!elements_[k](q, r)) return false;
        continue;
      }
      Jet qj[3];
      for (int c = 0; c < 3; ++c) qj[c] = c < NV ? Jet::variable(q[c], c) : Jet(q[c]);
      Jet rj[NumResiduals];
      if (!elements_[k](qj, rj)) return false;
      for (int i = 0; i < NumResiduals; ++i) {
        r[i] = rj[i].a;
        const double gx = rj[i].v[0] * ps, gy = rj[i].v[1] * ps;
        double ga = 0.0;
        if constexpr (NV > 2) ga = rj[i].v[2];
        if (J) {
          double* row = J + (NumResiduals * k + i) * n;
          for (std::size_t m = 0; m < p.handles.size(); ++m) {
            const int h = p.handles[m];
            const double w = p.weights[m];
            const Vec2d d = p.rest - (*handles_)[h];
            const Rot& R = rot[h];
            // ∂P/∂θ_h = w (dR/dθ) (x − h), ∂P/∂t_h = w I, ∂a/∂θ_h = w
            row[3 * h] += w * (gx * (R.dc * d.x() - R.ds * d.y()) + gy * (R.ds * d.x() + R.dc * d.y()) + ga);
            row[3 * h + 1] += w * gx;
            row[3 * h + 2] += w * gy;
          }
        }
        if (Js)
          Js[NumResiduals * k + i] =
              p.scaled ? rj[i].v[0] * (v[0] - centre_.x()) + rj[i].v[1] * (v[1] - centre_.y()) : 0.0;
      }
    }
    return true;
  }

 private:
  struct Rot {
    double c, s, dc, ds;  ///< cos θ, sin θ and their derivatives
  };
  std::vector<Element> elements_;
  std::vector<SkinnedPoint> points_;
  const std::vector<Vec2d>* handles_;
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

/// τ_arap E_arap of a whole layer as one residual block (3 residuals a face):
/// the posed vertices and their derivatives by the handle parameters are
/// computed once per evaluation (LBS is linear in the vertex weights), then
/// each face's ArapElement runs on Dual<double, 6> over its three vertices
/// and is chained, J_f = ∂r/∂q · ∂q/∂Θ. Same residuals as one ChainedCost a
/// face, without the per-face skinning.
class BatchedArapCost : public CostFunction {
 public:
  BatchedArapCost(const Layer& layer, double tau) : layer_(layer) {
    const Eigen::VectorXd area = face_areas(layer.mesh);
    const double total = area.sum();
    for (int f = 0; f < layer.mesh.face_count(); ++f)
      elements_.push_back(ArapElement::from_rest(layer.mesh.vertex(layer.mesh.F(f, 0)),
                                                 layer.mesh.vertex(layer.mesh.F(f, 1)),
                                                 layer.mesh.vertex(layer.mesh.F(f, 2)), 2.0 * tau * area[f] / total));
    num_residuals_ = 3 * layer.mesh.face_count();
    block_sizes_ = {layer.parameter_count()};
  }

  bool evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const double* p = parameters[0];
    const int V = layer_.mesh.vertex_count(), K = layer_.handle_count(), P = 3 * K;
    const bool want_j = jacobians && jacobians[0];
    // Posed vertices q_v = Σ_i w_vi (R(θ_i)(x_v − h_i) + h_i + t_i) and ∂q_v/∂Θ (2 by P each).
    Eigen::MatrixX2d q(V, 2);
    Eigen::MatrixXd dq;
    if (want_j) dq.setZero(2 * V, P);
    for (int v = 0; v < V; ++v) {
      const Vec2d x = layer_.mesh.vertex(v);
      Vec2d sum = Vec2d::Zero();
      for (int i = 0; i < K; ++i) {
        const double w = layer_.weights(v, i);
        if (w == 0) continue;
        const double c = std::cos(p[3 * i]), s = std::sin(p[3 * i]);
        const Vec2d d = x - layer_.handles[i];
        const Vec2d r(c * d.x() - s * d.y(), s * d.x() + c * d.y());
        sum += w * (r + layer_.handles[i] + Vec2d(p[3 * i + 1], p[3 * i + 2]));
        if (want_j) {
          dq(2 * v, 3 * i) = -w * r.y();  // ∂R(θ)d/∂θ = (−(R d)_y, (R d)_x)
          dq(2 * v + 1, 3 * i) = w * r.x();
          dq(2 * v, 3 * i + 1) = w;
          dq(2 * v + 1, 3 * i + 2) = w;
        }
      }
      q.row(v) = sum.transpose();
    }
    using D6 = Dual<double, 6>;
    for (int f = 0; f < layer_.mesh.face_count(); ++f) {
      const int vi[3] = {layer_.mesh.F(f, 0), layer_.mesh.F(f, 1), layer_.mesh.F(f, 2)};
      double* r = residuals + 3 * f;
      if (!want_j) {
        const double pts[9] = {q(vi[0], 0), q(vi[0], 1), 0, q(vi[1], 0), q(vi[1], 1), 0, q(vi[2], 0), q(vi[2], 1), 0};
        if (!elements_[static_cast<std::size_t>(f)](pts, r)) return false;
        continue;
      }
      D6 pts[9];
      for (int k = 0; k < 3; ++k) {
        pts[3 * k] = D6::variable(q(vi[k], 0), 2 * k);
        pts[3 * k + 1] = D6::variable(q(vi[k], 1), 2 * k + 1);
        pts[3 * k + 2] = D6(0.0);
      }
      D6 out[3];
      if (!elements_[static_cast<std::size_t>(f)](pts, out)) return false;
      for (int j = 0; j < 3; ++j) {
        r[j] = out[j].a;
        double* row = jacobians[0] + static_cast<std::size_t>(3 * f + j) * P;
        for (int c = 0; c < P; ++c) {
          double acc = 0;
          for (int k = 0; k < 3; ++k) acc += out[j].v[2 * k] * dq(2 * vi[k], c) + out[j].v[2 * k + 1] * dq(2 * vi[k] + 1, c);
          row[c] = acc;
        }
      }
    }
    return true;
  }

 private:
  const Layer& layer_;
  std::vector<ArapElement> elements_;
};

/// Adds τ_arap E_arap of a layer (one residual block a face, area-weighted mean).
/// @param params  the layer's 3·#handles parameters (a parameter block of the problem)
/// A rigid layer (one handle) has E_arap ≡ 4 and adds nothing.
/// @param batched  one BatchedArapCost for the layer (default) instead of one block a face
inline void add_arap_residuals(Problem& problem, const Layer& layer, double* params, double tau = 1.0,
                               bool batched = true) {
  if (layer.handle_count() <= 1 || layer.mesh.face_count() == 0) return;
  if (batched) {
    problem.add_residual_block(std::make_shared<BatchedArapCost>(layer, tau), nullptr, params);
    return;
  }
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
// ---- begin lpuppet/energy/blur.hpp ----
/// @file blur.hpp
/// Gaussian blur of an image (all channels), border clamped: the levels of
/// the colour term's coarse-to-fine pyramid (color.hpp, docs/method.md §3.2).
/// The only OpenCV image processing the energies use.



namespace lpuppet {

/// @param sigma  standard deviation in pixels (≤ 0: a copy)
inline ImageF gaussian_blur(const ImageF& in, double sigma) {
  if (sigma <= 0 || in.empty()) return in;
  ImageF out(in.width, in.height, in.channels);
  // OpenCV's separable filter on headers over our buffers (no copies); border replicated.
  const cv::Mat src(in.height, in.width, CV_32FC(in.channels), const_cast<float*>(in.data.data()));
  cv::Mat dst(out.height, out.width, CV_32FC(out.channels), out.data.data());
  const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
  cv::GaussianBlur(src, dst, cv::Size(2 * r + 1, 2 * r + 1), sigma, sigma, cv::BORDER_REPLICATE);
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/energy/blur.hpp ----
// ---- begin lpuppet/energy/color.hpp ----
/// @file color.hpp
/// E_color (paper Eq. 8, docs/method.md §3): over the opaque reference pixels x of a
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
  static constexpr int kPointValues = 2;  ///< reads (x, y), not the angle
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

/// E_pixel exactly as docs/method.md §3 writes it.
inline double color_pixel_energy(const ColorTarget& t, int level, const std::array<float, 3>& colour, const Vec2d& p) {
  if (!(p.x() >= -0.5 && p.y() >= -0.5 && p.x() <= t.width() - 0.5 && p.y() <= t.height() - 0.5)) return 0.0;
  double f[3], m;
  sample_bilinear<double>(t.rgb[level], p.x(), p.y(), f);
  sample_bilinear<double>(t.mask[level], p.x(), p.y(), &m);
  double d = 0;
  for (int c = 0; c < 3; ++c) d += (colour[c] - f[c]) * (colour[c] - f[c]);
  return m * d / 3.0 + (1.0 - m);
}

/// The opaque reference pixels of layer l (alpha >= 128), row by row.
inline std::vector<Vec2d> opaque_pixels(const Layer& layer) {
  std::vector<Vec2d> out;
  for (int y = 0; y < layer.alpha.height; ++y)
    for (int x = 0; x < layer.alpha.width; ++x)
      if (opaque(layer.alpha, x, y)) out.push_back(Vec2d(x, y));
  return out;
}

/// The opaque reference pixels of layer l that are visible in a rendering of
/// the puppet at `pose` (docs/method.md §3: hidden pixels are skipped).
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

/// The colour term's points of one layer: its skinned reference pixels and
/// their colours I_l(x), computed once and reused across levels and trials.
struct LayerColorPoints {
  int layer = 0;
  std::vector<SkinnedPoint> points;
  std::vector<std::array<float, 3>> colours;
};

/// Every step-th point (raster order), for a blurred level where neighbouring
/// pixels say the same [choice]: the term stays a mean over its elements.
inline LayerColorPoints every_nth_point(const LayerColorPoints& cp, int step) {
  if (step <= 1) return cp;
  LayerColorPoints out;
  out.layer = cp.layer;
  for (std::size_t k = 0; k < cp.points.size(); k += static_cast<std::size_t>(step)) {
    out.points.push_back(cp.points[k]);
    out.colours.push_back(cp.colours[k]);
  }
  return out;
}

inline LayerColorPoints color_points(const Puppet& puppet, int l, const MeshLocator& locator,
                                     const std::vector<Vec2d>& pixels) {
  LayerColorPoints out;
  out.layer = l;
  const Layer& layer = puppet.layers[l];
  out.points.reserve(pixels.size());
  out.colours.reserve(pixels.size());
  for (const Vec2d& x : pixels) {
    out.points.push_back(make_skinned_point(layer, locator, x));
    const int xi = static_cast<int>(std::lround(x.x())), yi = static_cast<int>(std::lround(x.y()));
    const float* c = layer.texture.pixel(xi, yi);
    out.colours.push_back({c[0], c[1], c[2]});
  }
  return out;
}

/// The solver's cost of τ_color E_color (½ Σ r², the least-squares form) at a
/// layer's parameters and scale, without building a problem.
inline double color_cost(const Puppet& puppet, const LayerColorPoints& cp, const double* params, double scale,
                         const ColorTarget& target, double tau, int level = 0) {
  if (cp.points.empty()) return 0.0;
  const Layer& layer = puppet.layers[cp.layer];
  ColorElement e;
  e.rgb = &target.rgb[level];
  e.mask = &target.mask[level];
  e.sqrt_weight = std::sqrt(2.0 * tau / static_cast<double>(cp.points.size()));
  double sum = 0;
  for (std::size_t k = 0; k < cp.points.size(); ++k) {
    const Eigen::Vector3d v = skinned_pose<double>(cp.points[k], layer.handles, params);
    const double q[3] = {puppet.centroid.x() + scale * (v[0] - puppet.centroid.x()),
                         puppet.centroid.y() + scale * (v[1] - puppet.centroid.y()), v[2]};
    e.colour = cp.colours[k];
    double r[4];
    e(q, r);
    sum += r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3];
  }
  return 0.5 * sum;
}

/// Adds τ_color E_color of a layer over its colour points, in batches of
/// `batch` pixels a residual block.
/// @param scale  the global scale's parameter block (1 value), or null to keep s = 1
/// @param level  which blurred level of the target to sample
inline void add_color_residuals(Problem& problem, const Puppet& puppet, const LayerColorPoints& cp, double* params,
                                double* scale, const ColorTarget& target, double tau, int level = 0,
                                int batch = 64) {
  if (cp.points.empty()) return;
  const Layer& layer = puppet.layers[cp.layer];
  const double sw = std::sqrt(2.0 * tau / static_cast<double>(cp.points.size()));
  using Cost = BatchedPointCost<ColorElement, 4>;
  for (std::size_t begin = 0; begin < cp.points.size(); begin += static_cast<std::size_t>(batch)) {
    const std::size_t end = std::min(cp.points.size(), begin + static_cast<std::size_t>(batch));
    std::vector<ColorElement> elements;
    elements.reserve(end - begin);
    for (std::size_t k = begin; k < end; ++k) {
      ColorElement e;
      e.rgb = &target.rgb[level];
      e.mask = &target.mask[level];
      e.colour = cp.colours[k];
      e.sqrt_weight = sw;
      elements.push_back(e);
    }
    std::vector<SkinnedPoint> pts(cp.points.begin() + static_cast<std::ptrdiff_t>(begin),
                                  cp.points.begin() + static_cast<std::ptrdiff_t>(end));
    auto cost = std::make_shared<Cost>(std::move(elements), std::move(pts), &layer.handles, scale != nullptr,
                                       puppet.centroid);
    if (scale)
      problem.add_residual_block(cost, nullptr, params, scale);
    else
      problem.add_residual_block(cost, nullptr, params);
  }
}

/// Adds τ_color E_color of layer l over `pixels` (reference pixel centres).
inline void add_color_residuals(Problem& problem, const Puppet& puppet, int l, const MeshLocator& locator,
                                double* params, double* scale, const std::vector<Vec2d>& pixels,
                                const ColorTarget& target, double tau, int level = 0) {
  add_color_residuals(problem, puppet, color_points(puppet, l, locator, pixels), params, scale, target, tau, level);
}

}  // namespace lpuppet
// ---- end lpuppet/energy/color.hpp ----
// ---- begin lpuppet/energy/correspondence.hpp ----
/// @file correspondence.hpp
/// E_corrs (docs/method.md §3): Σ_q ω(q, corr q) ‖P(Θ, q) − corr(q)‖², q reference
/// points of the layer, P including the global scale (docs/method.md §2); the mean over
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
  static constexpr int kPointValues = 2;  ///< reads (x, y), not the angle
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

/// Adds the share of τ_corrs E_corrs (the mean over all `corrs`, docs/method.md §3) that the correspondences of one layer carry.
/// @param scale  the global scale's parameter block (1 value), or null to keep s = 1
inline void add_correspondence_residuals(Problem& problem, const Puppet& puppet, int layer, const MeshLocator& locator,
                                         double* params, double* scale, const std::vector<Correspondence>& corrs,
                                         double tau = 1.0, double loss_scale_px = 0) {
  std::vector<const Correspondence*> mine;
  for (const Correspondence& c : corrs)
    if (c.layer == layer && c.weight > 0) mine.push_back(&c);
  if (mine.empty()) return;
  const Layer& l = puppet.layers[layer];
  const std::vector<LayerBlock> blocks = {LayerBlock{&l.handles}};
  // The residual is √(2τω/n)(P − corr): a Cauchy scale of s px on it is s·√(2τω/n).
  auto loss_for = [&](double sqrt_weight) -> std::shared_ptr<const LossFunction> {
    if (loss_scale_px <= 0) return nullptr;
    return std::make_shared<CauchyLoss>(loss_scale_px * sqrt_weight);
  };
  for (const Correspondence* c : mine) {
    CorrespondenceElement e;
    e.target = c->target;
    e.sqrt_weight = std::sqrt(2.0 * tau * c->weight / static_cast<double>(corrs.size()));
    std::array<SkinnedPoint, 1> pts = {make_skinned_point(l, locator, c->reference)};
    auto cost = std::make_shared<ChainedCost<CorrespondenceElement, 1, 2>>(e, pts, blocks, scale != nullptr,
                                                                             puppet.centroid);
    if (scale)
      problem.add_residual_block(cost, loss_for(e.sqrt_weight), params, scale);
    else
      problem.add_residual_block(cost, loss_for(e.sqrt_weight), params);
  }
}

}  // namespace lpuppet
// ---- end lpuppet/energy/correspondence.hpp ----
// ---- begin lpuppet/energy/joint.hpp ----
/// @file joint.hpp
/// E_joint (docs/method.md §3): for each joint j of a layer to its parent,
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

// match: keypoints, descriptors, KD-tree matching and voting (docs/method.md §5)
// ---- begin lpuppet/match/descriptors.hpp ----
/// @file descriptors.hpp
/// Keypoint descriptors of the sparse correspondence stage (docs/method.md §5, paper
/// §4.1), one row per keypoint, concatenated in this order:
///
/// | columns   | part | size |
/// |---|---|---|
/// | 0–95      | colour histogram in a disc of radius 0.04 D, 32 bins × R, G, B (rotation invariant) | 96 |
/// | 96–223    | SIFT (OpenCV `cv::SIFT`), oriented by the keypoint's angle (rotation invariant) | 128 |
/// | 224–295   | shape context of edge points, 6 log-spaced rings from 0.01 D to 0.12 D × 12 angles; per ring the magnitudes of the 12-point DFT over the angles (rotation invariant) | 72 |
/// | 296–297   | offset from the character's centre of mass, in units of D | 2 |
///
/// then normalised per column to zero mean and unit variance over all images
/// of an analysis (normalize_jointly).
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).

#include <opencv2/features2d.hpp>

// ---- begin lpuppet/match/keypoints.hpp ----
/// @file keypoints.hpp
/// Keypoints of the sparse correspondence stage (docs/method.md §5, paper §4.1):
/// Harris corners, DoG blobs and uniform samples along Canny edges, on the
/// character only, at most about 500 per image spread evenly, each with an
/// orientation from the dominant gradient direction around it (as SIFT does).
///
/// Every length is a fraction of the character's size `D`, the diagonal of
/// the bounding box of its opaque pixels [choice, docs/method.md §5], so that the
/// detector behaves the same on a character drawn at any size.
///
/// Images are composited over a background grey level (white by default, as
/// cartoons are drawn on paper) before any gradient is taken, so the
/// character's silhouette is an edge whatever its colours; the alpha outline
/// is added to the Canny edges too.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).



namespace lpuppet {

/// Keypoint::kind
enum KeypointKind : int {
  keypoint_corner = 0,  ///< Harris corner
  keypoint_blob = 1,    ///< difference-of-Gaussians extremum
  keypoint_edge = 2,    ///< uniform sample along a Canny edge
};

struct Keypoint {
  Vec2d pos = Vec2d::Zero();  ///< pixel coordinates (x right, y down, integers at pixel centres)
  double angle = 0;           ///< dominant gradient direction, radians in (−π, π], atan2(gy, gx) with y down
  double scale = 0;           ///< characteristic radius in pixels (blob σ; the detector's window otherwise)
  int kind = keypoint_corner; ///< KeypointKind
};

struct KeypointOptions {
  /// The character's size D in pixels; 0: the diagonal of the opaque pixels' bounding box.
  double diagonal = 0;
  /// Grey level [0, 1] of the background the image is composited over.
  double background = 1.0;
  /// Margin kept around the character's bounding box when the images are
  /// cropped for speed, fraction of D (at least 8 px).
  double crop_margin = 0.05;

  // --- selection (docs/method.md §5: "at most about 500 per image spread evenly")
  int max_keypoints = 500;             ///< at most this many keypoints
  double min_spacing = 0.012;          ///< smallest distance between two keypoints, fraction of D
  bool corners = true;                 ///< detect Harris corners
  bool blobs = true;                   ///< detect DoG blobs
  bool edges = true;                   ///< sample Canny edges

  // --- Harris (Harris & Stephens 1988)
  double harris_sigma = 0.003;         ///< pre-smoothing σ, fraction of D (at least 0.7 px)
  double harris_window = 0.012;        ///< structure-tensor window, fraction of D (odd, at least 3 px)
  double harris_k = 0.04;              ///< det − k tr²
  double harris_threshold = 0.01;      ///< response at least this fraction of the image's maximum

  // --- DoG blobs (Lowe 2004)
  double blob_sigma_min = 0.006;       ///< smallest blob σ, fraction of D
  double blob_sigma_max = 0.04;        ///< largest blob σ, fraction of D
  int blob_levels = 3;                 ///< scales per octave
  double blob_threshold = 0.012;       ///< |DoG| at least this (grey levels in [0, 1])
  double blob_edge_ratio = 10;         ///< principal curvature ratio limit (Lowe's r)

  // --- Canny edges (Canny 1986), also used by the shape context
  double canny_sigma = 0.0025;         ///< pre-smoothing σ, fraction of D (at least 0.6 px)
  double canny_low = 40;               ///< hysteresis thresholds on the L2 Sobel gradient of 8-bit grey
  double canny_high = 100;
  double edge_spacing = 0.02;          ///< spacing of the edge samples, fraction of D

  // --- orientation (SIFT's orientation histogram)
  double orientation_sigma = 0.015;    ///< Gaussian weight σ, fraction of D (window radius 3σ)
  int orientation_bins = 36;
};

/// A character image prepared once for detection and description. The
/// images are cropped to the character's bounding box plus a margin
/// (`origin` is the crop's top-left pixel in the full frame); every position
/// in the API is in full-frame pixels.
struct CharacterImage {
  int frame_width = 0, frame_height = 0; ///< size of the full frame
  cv::Point origin{0, 0};              ///< full-frame pixel of crop pixel (0, 0)
  cv::Mat rgb;                         ///< h by w CV_32FC3, straight RGB in [0, 1]
  cv::Mat gray;                        ///< h by w CV_32F, luminance composited over the background
  cv::Mat gray8;                       ///< the same in CV_8U
  cv::Mat opaque;                      ///< h by w CV_8U, 255 where alpha >= 128 (docs/method.md §2)
  cv::Mat edges;                       ///< h by w CV_8U, 255 on Canny edges and the alpha outline
  std::vector<cv::Point> edge_points;  ///< the edge pixels (crop coordinates), in raster order
  double diagonal = 0;                 ///< D in pixels
  Vec2d centroid = Vec2d::Zero();      ///< centre of mass of the opaque pixels (full frame)
  int opaque_count = 0;                ///< number of opaque pixels
  int width() const { return rgb.cols; }   ///< crop size
  int height() const { return rgb.rows; }
  /// Whether the crop pixel (x, y) is opaque (false outside the crop).
  bool is_opaque(int x, int y) const {
    return x >= 0 && y >= 0 && x < opaque.cols && y < opaque.rows && opaque.at<std::uint8_t>(y, x) != 0;
  }
  /// Full-frame position of crop pixel (x, y), and back.
  Vec2d to_frame(double x, double y) const { return Vec2d(x + origin.x, y + origin.y); }
  Vec2d to_crop(const Vec2d& p) const { return Vec2d(p.x() - origin.x, p.y() - origin.y); }
};

/// Diagonal of the bounding box of the opaque pixels (0 when there are none).
template <class Deferred = void>
inline double bounding_box_diagonal(const Mask& mask) {
  int x0 = std::numeric_limits<int>::max(), y0 = x0, x1 = -1, y1 = -1;
  for (int y = 0; y < mask.height; ++y)
    for (int x = 0; x < mask.width; ++x)
      if (opaque(mask, x, y)) {
        x0 = std::min(x0, x); x1 = std::max(x1, x);
        y0 = std::min(y0, y); y1 = std::max(y1, y);
      }
  if (x1 < 0) return 0;
  return std::hypot(double(x1 - x0 + 1), double(y1 - y0 + 1));
}

namespace detail {
namespace match {

template <class Deferred = void>
inline int odd_at_least(double v, int lo) {
  int k = std::max(lo, static_cast<int>(std::lround(v)));
  return k % 2 ? k : k + 1;
}

/// Greedy selection in priority order with a minimum distance r (grid hashed):
/// returns the accepted indices, stopping once more than `limit` are accepted.
template <class Deferred = void>
inline std::vector<int> spread_select(const std::vector<Vec2d>& pts, const std::vector<int>& order, double r, int W,
                                      int H, int limit) {
  std::vector<int> chosen;
  const double cell = std::max(r, 2.0);
  const int gw = static_cast<int>(W / cell) + 1, gh = static_cast<int>(H / cell) + 1;
  std::vector<int> head(static_cast<std::size_t>(gw) * gh, -1), next(pts.size(), -1);
  const double r2 = r * r;
  for (int i : order) {
    const Vec2d& p = pts[i];
    const int cx = std::clamp(static_cast<int>(p.x() / cell), 0, gw - 1);
    const int cy = std::clamp(static_cast<int>(p.y() / cell), 0, gh - 1);
    bool ok = true;
    for (int y = std::max(0, cy - 1); ok && y <= std::min(gh - 1, cy + 1); ++y)
      for (int x = std::max(0, cx - 1); ok && x <= std::min(gw - 1, cx + 1); ++x)
        for (int j = head[static_cast<std::size_t>(y) * gw + x]; j >= 0; j = next[j])
          if ((pts[j] - p).squaredNorm() < r2) { ok = false; break; }
    if (!ok) continue;
    chosen.push_back(i);
    if (static_cast<int>(chosen.size()) > limit) return chosen;  // too many: the caller widens r
    int& h = head[static_cast<std::size_t>(cy) * gw + cx];
    next[i] = h;
    h = i;
  }
  return chosen;
}

struct Candidate {
  Vec2d pos;
  double scale;
  double response;  // larger first, within a kind
  int kind;
};

template <class Deferred = void>
inline void harris_candidates(const CharacterImage& img, const KeypointOptions& o, std::vector<Candidate>& out) {
  const double D = img.diagonal;
  cv::Mat smooth, resp;
  cv::GaussianBlur(img.gray, smooth, cv::Size(0, 0), std::max(0.7, o.harris_sigma * D));
  const int block = odd_at_least(o.harris_window * D, 3);
  cv::cornerHarris(smooth, resp, block, 3, o.harris_k, cv::BORDER_REPLICATE);
  double maxv = 0;
  for (int y = 0; y < resp.rows; ++y)
    for (int x = 0; x < resp.cols; ++x)
      if (img.is_opaque(x, y)) maxv = std::max(maxv, double(resp.at<float>(y, x)));
  if (!(maxv > 0)) return;
  cv::Mat dil;
  cv::dilate(resp, dil, cv::Mat());  // 3×3 local maxima
  const float thr = static_cast<float>(o.harris_threshold * maxv);
  for (int y = 0; y < resp.rows; ++y)
    for (int x = 0; x < resp.cols; ++x) {
      const float v = resp.at<float>(y, x);
      if (v > thr && v >= dil.at<float>(y, x) && img.is_opaque(x, y))
        out.push_back({img.to_frame(x, y), 0.5 * block, v / maxv, keypoint_corner});
    }
}

/// SIFT-style DoG pyramid: octaves of `levels` + 3 Gaussians, each octave
/// half the resolution of the one before; extrema over 26 neighbours, with
/// Lowe's edge test. Three DoG levels are kept at a time.
template <class Deferred = void>
inline void blob_candidates(const CharacterImage& img, const KeypointOptions& o, std::vector<Candidate>& out) {
  const double D = img.diagonal;
  const int s = std::max(1, o.blob_levels);
  const double sigma_min = std::max(0.8, o.blob_sigma_min * D), sigma_max = std::max(sigma_min, o.blob_sigma_max * D);
  const double k = std::pow(2.0, 1.0 / s);
  cv::Mat base;
  cv::GaussianBlur(img.gray, base, cv::Size(0, 0), std::sqrt(std::max(0.01, sigma_min * sigma_min - 0.25)));
  double octave_sigma = sigma_min;  // σ of level 0 in full-resolution pixels
  int step = 1;                     // full-resolution pixels per octave pixel
  const double r = o.blob_edge_ratio, edge_limit = (r + 1) * (r + 1) / r;
  while (octave_sigma * k <= sigma_max * 1.0001 && base.cols >= 8 && base.rows >= 8) {
    cv::Mat g0 = base, g1, next_base;
    cv::Mat dog[3];  // ring of DoG levels i−1, i, i+1
    for (int i = 1; i < s + 3; ++i) {
      // Level i has σ_0 k^i (octave pixels): blur incrementally.
      const double prev = octave_sigma / step * std::pow(k, i - 1), cur = prev * k;
      cv::GaussianBlur(g0, g1, cv::Size(0, 0), std::sqrt(cur * cur - prev * prev));
      cv::Mat& d = dog[(i - 1) % 3];
      cv::subtract(g1, g0, d);
      if (i == s) next_base = g1.clone();
      std::swap(g0, g1);
      const int level = i - 2;  // the DoG level whose both neighbours now exist
      if (level < 1) continue;
      const double sigma = octave_sigma * std::pow(k, level);
      if (sigma > sigma_max * 1.0001) continue;
      const cv::Mat &a = dog[(level - 1) % 3], &b = dog[level % 3], &c = dog[(level + 1) % 3];
      for (int y = 1; y < b.rows - 1; ++y) {
        const float* rb = b.ptr<float>(y);
        for (int x = 1; x < b.cols - 1; ++x) {
          const float v = rb[x];
          if (std::abs(v) < o.blob_threshold) continue;
          if (!img.is_opaque(x * step, y * step)) continue;
          bool ext = true;
          for (int dy = -1; ext && dy <= 1; ++dy) {
            const float *ra = a.ptr<float>(y + dy), *rbb = b.ptr<float>(y + dy), *rc = c.ptr<float>(y + dy);
            for (int dx = -1; ext && dx <= 1; ++dx) {
              const float va = ra[x + dx], vb = rbb[x + dx], vc = rc[x + dx];
              if (v > 0) ext = v >= va && v >= vc && (v > vb || (dx == 0 && dy == 0));
              else ext = v <= va && v <= vc && (v < vb || (dx == 0 && dy == 0));
            }
          }
          if (!ext) continue;
          // Reject edge-like responses (Lowe 2004 §4.1): tr²/det of the 2×2 Hessian.
          const double dxx = rb[x + 1] + rb[x - 1] - 2.0 * v;
          const double dyy = b.ptr<float>(y + 1)[x] + b.ptr<float>(y - 1)[x] - 2.0 * v;
          const double dxy = 0.25 * (b.ptr<float>(y + 1)[x + 1] - b.ptr<float>(y + 1)[x - 1] -
                                     b.ptr<float>(y - 1)[x + 1] + b.ptr<float>(y - 1)[x - 1]);
          const double tr = dxx + dyy, det = dxx * dyy - dxy * dxy;
          if (det <= 0 || tr * tr / det >= edge_limit) continue;
          out.push_back({img.to_frame(x * step, y * step), sigma, std::abs(v), keypoint_blob});
        }
      }
    }
    // Next octave: level s (σ = 2 σ_0) taken every second pixel.
    cv::resize(next_base, base, cv::Size(next_base.cols / 2, next_base.rows / 2), 0, 0, cv::INTER_NEAREST);
    octave_sigma *= 2;
    step *= 2;
  }
}

template <class Deferred = void>
inline void edge_candidates(const CharacterImage& img, const KeypointOptions& o, std::vector<Candidate>& out) {
  const double spacing = std::max(1.0, o.edge_spacing * img.diagonal);
  std::vector<Vec2d> pts;
  std::vector<int> order;
  for (const cv::Point& p : img.edge_points)
    if (img.is_opaque(p.x, p.y)) {
      order.push_back(static_cast<int>(pts.size()));
      pts.emplace_back(p.x, p.y);
    }
  const std::vector<int> chosen =
      spread_select(pts, order, spacing, img.width(), img.height(), std::numeric_limits<int>::max() - 1);
  for (int i : chosen) out.push_back({img.to_frame(pts[i].x(), pts[i].y()), 0.5 * spacing, 0.0, keypoint_edge});
}

}  // namespace match
}  // namespace detail

/// Prepares an image for detection and description: the crop around the
/// character, grey composite, opaque pixels, Canny edges (with the alpha
/// outline), D and the centre of mass.
/// @param rgb   W by H by 3, RGB in [0, 1]
/// @param mask  W by H, the character where >= 128
/// Throws lpuppet::Error if the sizes differ or the mask is empty.
template <class Deferred = void>
inline CharacterImage prepare_character(const ImageF& rgb, const Mask& mask, const KeypointOptions& o = {}) {
  if (rgb.channels != 3) throw Error("", "keypoints: the image must have 3 channels");
  if (rgb.width != mask.width || rgb.height != mask.height || mask.channels != 1)
    throw Error("", "keypoints: the image and its mask differ in size");
  CharacterImage img;
  img.frame_width = rgb.width;
  img.frame_height = rgb.height;
  int x0 = std::numeric_limits<int>::max(), y0 = x0, x1 = -1, y1 = -1;
  double cx = 0, cy = 0;
  int n = 0;
  for (int y = 0; y < mask.height; ++y)
    for (int x = 0; x < mask.width; ++x)
      if (opaque(mask, x, y)) {
        x0 = std::min(x0, x); x1 = std::max(x1, x);
        y0 = std::min(y0, y); y1 = std::max(y1, y);
        cx += x; cy += y; ++n;
      }
  if (n == 0) throw Error("", "keypoints: the mask has no opaque pixel");
  img.opaque_count = n;
  img.centroid = Vec2d(cx / n, cy / n);
  img.diagonal = o.diagonal > 0 ? o.diagonal : std::hypot(double(x1 - x0 + 1), double(y1 - y0 + 1));
  const double D = img.diagonal;
  const int margin = std::max(8, static_cast<int>(std::ceil(o.crop_margin * D)));
  x0 = std::max(0, x0 - margin); y0 = std::max(0, y0 - margin);
  x1 = std::min(rgb.width - 1, x1 + margin); y1 = std::min(rgb.height - 1, y1 + margin);
  img.origin = cv::Point(x0, y0);
  const int W = x1 - x0 + 1, H = y1 - y0 + 1;
  img.rgb = cv::Mat(H, W, CV_32FC3);
  img.gray = cv::Mat(H, W, CV_32F);
  img.opaque = cv::Mat(H, W, CV_8U);
  const float bg = static_cast<float>(o.background);
  for (int y = 0; y < H; ++y) {
    cv::Vec3f* crgb = img.rgb.ptr<cv::Vec3f>(y);
    float* cg = img.gray.ptr<float>(y);
    std::uint8_t* co = img.opaque.ptr<std::uint8_t>(y);
    for (int x = 0; x < W; ++x) {
      const float* p = rgb.pixel(x + x0, y + y0);
      const std::uint8_t m = mask(x + x0, y + y0);
      crgb[x] = cv::Vec3f(p[0], p[1], p[2]);
      const float a = m / 255.f;
      cg[x] = a * (0.299f * p[0] + 0.587f * p[1] + 0.114f * p[2]) + (1.f - a) * bg;
      co[x] = m >= 128 ? 255 : 0;
    }
  }
  img.gray.convertTo(img.gray8, CV_8U, 255.0);
  cv::Mat smooth;
  cv::GaussianBlur(img.gray8, smooth, cv::Size(0, 0), std::max(0.6, o.canny_sigma * D));
  cv::Canny(smooth, img.edges, o.canny_low, o.canny_high, 3, true);
  // The alpha outline: opaque pixels with a transparent 4-neighbour.
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (!img.is_opaque(x, y)) continue;
      if (!img.is_opaque(x - 1, y) || !img.is_opaque(x + 1, y) || !img.is_opaque(x, y - 1) || !img.is_opaque(x, y + 1))
        img.edges.at<std::uint8_t>(y, x) = 255;
    }
  for (int y = 0; y < H; ++y) {
    const std::uint8_t* e = img.edges.ptr<std::uint8_t>(y);
    for (int x = 0; x < W; ++x)
      if (e[x]) img.edge_points.emplace_back(x, y);
  }
  return img;
}

/// Gradients for SIFT's orientation histogram: per crop pixel the gradient
/// magnitude and direction, from a lightly smoothed grey image.
struct OrientationField {
  cv::Mat magnitude;  ///< CV_32F
  cv::Mat angle;      ///< CV_32F, radians in [0, 2π), atan2(gy, gx) with y down
  std::vector<float> weight;  ///< (2R+1)² Gaussian weights of the window, 0 outside the disc
  int radius = 0;
  double sigma = 1;
};

template <class Deferred = void>
inline OrientationField orientation_field(const CharacterImage& img, const KeypointOptions& o = {}) {
  OrientationField f;
  cv::Mat smooth, gx, gy;
  cv::GaussianBlur(img.gray, smooth, cv::Size(0, 0), std::max(0.7, 0.003 * img.diagonal));
  cv::Sobel(smooth, gx, CV_32F, 1, 0, 3, 0.125);
  cv::Sobel(smooth, gy, CV_32F, 0, 1, 3, 0.125);
  cv::cartToPolar(gx, gy, f.magnitude, f.angle);
  f.sigma = std::max(1.0, o.orientation_sigma * img.diagonal);
  f.radius = std::max(1, static_cast<int>(std::lround(3 * f.sigma)));
  const int R = f.radius, n = 2 * R + 1;
  f.weight.assign(static_cast<std::size_t>(n) * n, 0.f);
  for (int dy = -R; dy <= R; ++dy)
    for (int dx = -R; dx <= R; ++dx)
      if (dx * dx + dy * dy <= R * R)
        f.weight[static_cast<std::size_t>(dy + R) * n + (dx + R)] =
            static_cast<float>(std::exp(-(dx * dx + dy * dy) / (2 * f.sigma * f.sigma)));
  return f;
}

/// SIFT's dominant orientation (Lowe 2004 §5): a histogram of gradient
/// directions weighted by magnitude and a Gaussian of σ = orientation_sigma·D
/// (window radius 3σ), smoothed twice by [1 1 1]/3, its peak refined by a parabola.
/// @param pos  crop coordinates
/// @return radians, atan2(gy, gx) in the image frame (y down), in (−π, π]
template <class Deferred = void>
inline double dominant_orientation(const OrientationField& f, const Vec2d& pos, int bins = 36) {
  const double two_pi = 6.283185307179586476925286766559;
  const int R = f.radius, n = 2 * R + 1;
  const int px = static_cast<int>(std::lround(pos.x())), py = static_cast<int>(std::lround(pos.y()));
  std::vector<double> hist(static_cast<std::size_t>(bins), 0.0);
  const float to_bin = static_cast<float>(bins / two_pi);
  for (int dy = -R; dy <= R; ++dy) {
    const int y = py + dy;
    if (y < 0 || y >= f.magnitude.rows) continue;
    const float* m = f.magnitude.ptr<float>(y);
    const float* a = f.angle.ptr<float>(y);
    const float* w = &f.weight[static_cast<std::size_t>(dy + R) * n + R];
    for (int dx = std::max(-R, -px); dx <= std::min(R, f.magnitude.cols - 1 - px); ++dx) {
      const float v = w[dx] * m[px + dx];
      if (!(v > 0)) continue;
      // Linear interpolation between the two nearest bins.
      const float b = a[px + dx] * to_bin;
      const int b0 = static_cast<int>(b);
      const float t = b - static_cast<float>(b0);
      hist[static_cast<std::size_t>(b0 % bins)] += v * (1 - t);
      hist[static_cast<std::size_t>((b0 + 1) % bins)] += v * t;
    }
  }
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<double> h2(hist.size());
    for (int i = 0; i < bins; ++i) h2[i] = (hist[(i + bins - 1) % bins] + hist[i] + hist[(i + 1) % bins]) / 3;
    hist.swap(h2);
  }
  const int best = static_cast<int>(std::max_element(hist.begin(), hist.end()) - hist.begin());
  if (!(hist[best] > 0)) return 0;
  const double l = hist[(best + bins - 1) % bins], c = hist[best], r = hist[(best + 1) % bins];
  const double den = l - 2 * c + r;
  const double off = den < 0 ? 0.5 * (l - r) / den : 0.0;
  return wrap_angle((best + off) * two_pi / bins);
}

/// Harris corners, DoG blobs and Canny edge samples on the character, at most
/// `max_keypoints` spread evenly: candidates are taken in the order corners
/// (strongest first), blobs (strongest first), edge samples, each accepted if
/// no accepted keypoint lies within a radius r; r is the smallest (at least
/// min_spacing·D) that keeps the count within max_keypoints (bisection).
/// Each gets SIFT's dominant orientation. Deterministic.
template <class Deferred = void>
inline std::vector<Keypoint> detect_keypoints(const CharacterImage& img, const KeypointOptions& o = {}) {
  using namespace detail::match;
  std::vector<Candidate> cand;
  if (o.corners) harris_candidates(img, o, cand);
  if (o.blobs) blob_candidates(img, o, cand);
  if (o.edges) edge_candidates(img, o, cand);
  std::vector<int> order(cand.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    if (cand[a].kind != cand[b].kind) return cand[a].kind < cand[b].kind;
    return cand[a].response > cand[b].response;
  });
  std::vector<Vec2d> pts(cand.size());
  for (std::size_t i = 0; i < cand.size(); ++i) pts[i] = img.to_crop(cand[i].pos);
  const int W = img.width(), H = img.height(), limit = std::max(0, o.max_keypoints);
  double lo = std::max(0.5, o.min_spacing * img.diagonal);
  std::vector<int> chosen = spread_select(pts, order, lo, W, H, limit);
  if (static_cast<int>(chosen.size()) > limit) {
    // Bisection on r: hi keeps the count within the limit.
    double hi = lo;
    std::vector<int> at_hi;
    do {
      hi *= 2;
      at_hi = spread_select(pts, order, hi, W, H, limit);
    } while (static_cast<int>(at_hi.size()) > limit && hi < W + H);
    for (int it = 0; it < 14; ++it) {
      const double mid = 0.5 * (lo + hi);
      std::vector<int> c = spread_select(pts, order, mid, W, H, limit);
      if (static_cast<int>(c.size()) > limit) lo = mid;
      else { hi = mid; at_hi.swap(c); }
    }
    chosen.swap(at_hi);
    if (static_cast<int>(chosen.size()) > limit) chosen.resize(static_cast<std::size_t>(limit));
  }
  const OrientationField field = orientation_field(img, o);
  std::vector<Keypoint> out;
  out.reserve(chosen.size());
  for (int i : chosen) {
    Keypoint k;
    k.pos = cand[i].pos;
    k.scale = cand[i].scale;
    k.kind = cand[i].kind;
    k.angle = dominant_orientation(field, img.to_crop(k.pos), std::max(4, o.orientation_bins));
    out.push_back(k);
  }
  return out;
}

/// detect_keypoints on an RGB image and its mask (see prepare_character).
/// @param rgb   W by H by 3, RGB in [0, 1]
/// @param mask  W by H, the character where >= 128
/// @return at most options.max_keypoints keypoints on opaque pixels
template <class Deferred = void>
inline std::vector<Keypoint> detect_keypoints(const ImageF& rgb, const Mask& mask, const KeypointOptions& o = {}) {
  return detect_keypoints(prepare_character(rgb, mask, o), o);
}

}  // namespace lpuppet
// ---- end lpuppet/match/keypoints.hpp ----

namespace lpuppet {

struct DescriptorOptions {
  // --- colour histogram (docs/method.md §5: 32 bins × 3 channels in a disc of 0.04 D)
  double color_radius = 0.04;   ///< disc radius, fraction of D
  int color_bins = 32;          ///< bins per channel
  // --- SIFT (docs/method.md §5: "SIFT window about the same" as the colour disc)
  double sift_radius = 0.04;    ///< radius of SIFT's sampling window, fraction of D
  // --- shape context (docs/method.md §5: 6 radius × 12 angle bins, 0.01 D to 0.12 D, log-spaced)
  double shape_inner = 0.01;    ///< inner radius, fraction of D
  double shape_outer = 0.12;    ///< outer radius, fraction of D
  int shape_rings = 6;
  int shape_angles = 12;
};

/// Column counts of the parts and of the whole descriptor.
constexpr int color_histogram_size = 96;
constexpr int sift_size = 128;
constexpr int shape_context_size = 72;
constexpr int offset_size = 2;
constexpr int descriptor_size = color_histogram_size + sift_size + shape_context_size + offset_size;  // 298
/// First column of each part in the concatenation.
constexpr int color_histogram_column = 0;
constexpr int sift_column = color_histogram_size;
constexpr int shape_context_column = sift_column + sift_size;
constexpr int offset_column = shape_context_column + shape_context_size;

/// Colour histogram in a disc around each keypoint (rotation invariant: a
/// disc has no orientation). Per channel, `color_bins` bins over [0, 1]; each
/// opaque pixel votes into the two nearest bin centres (linear
/// interpolation) with weight 1 − (r/R)², r its distance to the keypoint, R the
/// disc radius, so pixels entering or leaving the disc change it little. The
/// weights are divided by their sum over the whole disc: per channel the
/// histogram sums to the (weighted) fraction of the disc on the character.
/// @param img        a prepared character image (prepare_character)
/// @param keypoints  #K keypoints (full-frame positions)
/// @return #K by 3·color_bins (96), R bins then G then B
template <class Deferred = void>
inline Eigen::MatrixXf color_histogram_descriptors(const CharacterImage& img, const std::vector<Keypoint>& keypoints,
                                                   const DescriptorOptions& o = {}) {
  const int nb = std::max(1, o.color_bins), K = static_cast<int>(keypoints.size());
  Eigen::MatrixXf out = Eigen::MatrixXf::Zero(K, 3 * nb);
  const double R = std::max(1.0, o.color_radius * img.diagonal);
  const int Ri = static_cast<int>(std::floor(R)), n = 2 * Ri + 1;
  std::vector<float> weight(static_cast<std::size_t>(n) * n, 0.f);
  double total = 0;
  for (int dy = -Ri; dy <= Ri; ++dy)
    for (int dx = -Ri; dx <= Ri; ++dx) {
      const double w = 1 - (dx * dx + dy * dy) / (R * R);
      if (w > 0) total += weight[static_cast<std::size_t>(dy + Ri) * n + dx + Ri] = static_cast<float>(w);
    }
  // Per pixel and channel: the lower bin and the weight of the upper one.
  const int W = img.width(), H = img.height();
  std::vector<std::int16_t> bin(static_cast<std::size_t>(W) * H * 3);
  std::vector<float> frac(bin.size());
  for (int y = 0; y < H; ++y) {
    const cv::Vec3f* p = img.rgb.ptr<cv::Vec3f>(y);
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < 3; ++c) {
        const float b = std::clamp(p[x][c], 0.f, 1.f) * static_cast<float>(nb) - 0.5f;  // bin centres at (i + ½)/nb
        int b0 = static_cast<int>(std::floor(b));
        float t = b - static_cast<float>(b0);
        if (b0 < 0) { b0 = 0; t = 0; }
        if (b0 >= nb - 1) { b0 = nb - 1; t = 0; }
        const std::size_t i = (static_cast<std::size_t>(y) * W + x) * 3 + c;
        bin[i] = static_cast<std::int16_t>(b0);
        frac[i] = t;
      }
  }
  const float inv = static_cast<float>(1.0 / total);
  for (int k = 0; k < K; ++k) {
    const Vec2d q = img.to_crop(keypoints[k].pos);
    const int px = static_cast<int>(std::lround(q.x())), py = static_cast<int>(std::lround(q.y()));
    std::vector<float> h(static_cast<std::size_t>(3 * nb), 0.f);
    for (int dy = -Ri; dy <= Ri; ++dy) {
      const int y = py + dy;
      if (y < 0 || y >= H) continue;
      const std::uint8_t* op = img.opaque.ptr<std::uint8_t>(y);
      for (int dx = std::max(-Ri, -px); dx <= std::min(Ri, W - 1 - px); ++dx) {
        const int x = px + dx;
        const float w = weight[static_cast<std::size_t>(dy + Ri) * n + dx + Ri];
        if (w <= 0 || !op[x]) continue;
        const std::size_t i = (static_cast<std::size_t>(y) * W + x) * 3;
        for (int c = 0; c < 3; ++c) {
          const int b0 = bin[i + c];
          const float t = frac[i + c];
          h[static_cast<std::size_t>(c * nb + b0)] += w * (1 - t);
          if (t > 0) h[static_cast<std::size_t>(c * nb + b0 + 1)] += w * t;
        }
      }
    }
    for (int j = 0; j < 3 * nb; ++j) out(k, j) = h[static_cast<std::size_t>(j)] * inv;
  }
  return out;
}

/// SIFT descriptors (Lowe 2004) by OpenCV's `cv::SIFT::compute` on the grey
/// composite, each oriented by the keypoint's angle (cv::KeyPoint::angle is
/// that angle in degrees, clockwise on screen as ours) so that they are
/// rotation invariant for every kind of keypoint, with a sampling window of
/// radius sift_radius·D (OpenCV's window radius is about 5.3 × KeyPoint::size).
/// @return #K by 128 (OpenCV's scaling: entries 0..255)
template <class Deferred = void>
inline Eigen::MatrixXf sift_descriptors(const CharacterImage& img, const std::vector<Keypoint>& keypoints,
                                        const DescriptorOptions& o = {}) {
  const int K = static_cast<int>(keypoints.size());
  Eigen::MatrixXf out = Eigen::MatrixXf::Zero(K, sift_size);
  if (K == 0) return out;
  const double rad_to_deg = 57.295779513082320876798154814105;
  // OpenCV: radius = 3 · (size / 2) · √2 · (4 + 1) / 2 ≈ 5.303 size.
  // [choice] At least 1.5: cv::SIFT (OpenCV 4.6) corrupts the heap on windows
  // of about a pixel (measured: size 0.85, a puppet fitted far off shrunk to
  // 87×103 px); at most the crop's size.
  // It also corrupts the heap on images of a few pixels (3x3): a crop smaller
  // than 32 px on a side is padded (edge pixels repeated) before it is given.
  const int pad = std::min(img.gray8.cols, img.gray8.rows) < 32 ? 16 : 0;
  cv::Mat gray = img.gray8;
  if (pad > 0) cv::copyMakeBorder(img.gray8, gray, pad, pad, pad, pad, cv::BORDER_REPLICATE);
  const double largest = std::max(1.5, double(std::max(img.gray8.cols, img.gray8.rows)));
  const float size = static_cast<float>(std::clamp(o.sift_radius * img.diagonal / 5.3033, 1.5, largest));
  std::vector<cv::KeyPoint> kp;
  kp.reserve(keypoints.size());
  for (const Keypoint& k : keypoints) {
    const Vec2d q = img.to_crop(k.pos) + Vec2d(pad, pad);
    double deg = k.angle * rad_to_deg;
    deg = std::fmod(deg, 360.0);
    if (deg < 0) deg += 360.0;
    if (deg >= 360.0) deg = 0;
    kp.emplace_back(cv::Point2f(static_cast<float>(q.x()), static_cast<float>(q.y())), size, static_cast<float>(deg));
  }
  cv::Mat desc;
  cv::Ptr<cv::SIFT> sift = cv::SIFT::create(0, 1);  // one layer per octave: octave 0 only is built
  sift->compute(gray, kp, desc);
  if (desc.rows != K || desc.cols != sift_size || desc.type() != CV_32F)
    throw Error("", "descriptors: cv::SIFT returned an unexpected descriptor matrix");
  for (int k = 0; k < K; ++k) {
    const float* d = desc.ptr<float>(k);
    for (int j = 0; j < sift_size; ++j) out(k, j) = d[j];
  }
  return out;
}

/// Rotation-invariant shape context (Belongie et al. 2002; Fourier
/// magnitudes as Zahn & Roskies 1972) of the edge pixels (Canny and alpha
/// outline) around each keypoint (CharacterImage::edge_points, which must be
/// in raster order).
///
/// Bins: ring i ∈ [0, rings) covers r ∈ [r_in gⁱ, r_in gⁱ⁺¹), g = (r_out/r_in)^(1/rings)
/// (ring 0 also holds 0 < r < r_in; the keypoint's own pixel is not counted); angle bin j covers φ = atan2(dy, dx) ∈
/// [2πj/A, 2π(j+1)/A). Each edge pixel within r_out votes bilinearly into the
/// two nearest rings (in log r) and the two nearest angle bins (circularly).
/// The histogram is divided by its sum (when not zero).
///
/// Rotation invariance: per ring, the magnitudes |X_k| of the A-point DFT
/// X_k = Σ_j h_j e^{−2πi jk/A} over the angle bins, **all A of them,
/// k = 0..A−1** (k = 0 is the ring's total; as h is real, |X_k| = |X_{A−k}|, so
/// for A = 12 the magnitudes k = 7..11 repeat k = 5..1: they are kept so that
/// the descriptor has the paper's size and, by Parseval, Σ_k |X_k|² = A Σ_j h_j²).
/// A rotation shifts h circularly (by a fraction of a bin in general, which
/// the bilinear votes turn into a smooth change) and leaves |X_k| unchanged.
/// @return #K by rings·A (72), ring-major: column i·A + k is |X_k| of ring i
template <class Deferred = void>
inline Eigen::MatrixXf shape_context_descriptors(const CharacterImage& img, const std::vector<Keypoint>& keypoints,
                                                 const DescriptorOptions& o = {}) {
  const double two_pi = 6.283185307179586476925286766559;
  const int rings = std::max(1, o.shape_rings), A = std::max(1, o.shape_angles), K = static_cast<int>(keypoints.size());
  Eigen::MatrixXf out = Eigen::MatrixXf::Zero(K, rings * A);
  const double r_in = std::max(0.5, o.shape_inner * img.diagonal);
  const double r_out = std::max(r_in * 1.01, o.shape_outer * img.diagonal);
  const int R = static_cast<int>(std::ceil(r_out)), n = 2 * R + 1;
  // Per offset: up to 4 (bin, weight) votes.
  struct Vote { int bin[4]; float w[4]; };
  std::vector<Vote> lut(static_cast<std::size_t>(n) * n);
  std::vector<std::uint8_t> inside(lut.size(), 0);
  const double log_ratio = std::log(r_out / r_in);
  for (int dy = -R; dy <= R; ++dy)
    for (int dx = -R; dx <= R; ++dx) {
      const double r = std::hypot(double(dx), double(dy));
      if (r >= r_out || r == 0) continue;  // the keypoint's own pixel has no direction
      const std::size_t idx = static_cast<std::size_t>(dy + R) * n + dx + R;
      inside[idx] = 1;
      // Ring coordinate with centres at i + ½.
      const double rho = (r > r_in ? rings * std::log(r / r_in) / log_ratio : 0.0) - 0.5;
      int i0 = static_cast<int>(std::floor(rho));
      double ti = rho - i0;
      if (i0 < 0) { i0 = 0; ti = 0; }
      if (i0 >= rings - 1) { i0 = rings - 1; ti = 0; }
      const int i1 = std::min(rings - 1, i0 + 1);
      double phi = std::atan2(double(dy), double(dx));
      if (phi < 0) phi += two_pi;
      const double a = phi / two_pi * A - 0.5;
      const int a0f = static_cast<int>(std::floor(a));
      const double ta = a - a0f;
      const int a0 = ((a0f % A) + A) % A, a1 = (a0 + 1) % A;
      Vote& v = lut[idx];
      v.bin[0] = i0 * A + a0; v.w[0] = static_cast<float>((1 - ti) * (1 - ta));
      v.bin[1] = i0 * A + a1; v.w[1] = static_cast<float>((1 - ti) * ta);
      v.bin[2] = i1 * A + a0; v.w[2] = static_cast<float>(ti * (1 - ta));
      v.bin[3] = i1 * A + a1; v.w[3] = static_cast<float>(ti * ta);
    }
  // DFT table.
  std::vector<double> cs(static_cast<std::size_t>(A) * A), sn(cs.size());
  for (int k = 0; k < A; ++k)
    for (int j = 0; j < A; ++j) {
      cs[static_cast<std::size_t>(k) * A + j] = std::cos(two_pi * k * j / A);
      sn[static_cast<std::size_t>(k) * A + j] = std::sin(two_pi * k * j / A);
    }
  const int H = img.height();
  // The edge pixels are in raster order: per crop row, where its run starts.
  std::vector<std::size_t> row_start(static_cast<std::size_t>(H) + 1, 0);
  for (const cv::Point& e : img.edge_points) ++row_start[static_cast<std::size_t>(e.y) + 1];
  for (int y = 0; y < H; ++y) row_start[static_cast<std::size_t>(y) + 1] += row_start[static_cast<std::size_t>(y)];
  std::vector<double> h(static_cast<std::size_t>(rings) * A);
  for (int q = 0; q < K; ++q) {
    std::fill(h.begin(), h.end(), 0.0);
    const Vec2d c = img.to_crop(keypoints[q].pos);
    const int px = static_cast<int>(std::lround(c.x())), py = static_cast<int>(std::lround(c.y()));
    for (int dy = -R; dy <= R; ++dy) {
      const int y = py + dy;
      if (y < 0 || y >= H) continue;
      const std::size_t row = static_cast<std::size_t>(dy + R) * n + R;
      auto first = img.edge_points.begin() + static_cast<std::ptrdiff_t>(row_start[static_cast<std::size_t>(y)]);
      auto last = img.edge_points.begin() + static_cast<std::ptrdiff_t>(row_start[static_cast<std::size_t>(y) + 1]);
      first = std::lower_bound(first, last, px - R, [](const cv::Point& e, int x) { return e.x < x; });
      for (auto it = first; it != last && it->x <= px + R; ++it) {
        const std::size_t idx = static_cast<std::size_t>(static_cast<std::ptrdiff_t>(row) + (it->x - px));
        if (!inside[idx]) continue;
        const Vote& v = lut[idx];
        for (int t = 0; t < 4; ++t) h[static_cast<std::size_t>(v.bin[t])] += v.w[t];
      }
    }
    double sum = 0;
    for (double v : h) sum += v;
    if (sum > 0)
      for (double& v : h) v /= sum;
    for (int i = 0; i < rings; ++i)
      for (int k = 0; k < A; ++k) {
        double re = 0, im = 0;
        for (int j = 0; j < A; ++j) {
          const double v = h[static_cast<std::size_t>(i) * A + j];
          re += v * cs[static_cast<std::size_t>(k) * A + j];
          im -= v * sn[static_cast<std::size_t>(k) * A + j];
        }
        out(q, i * A + k) = static_cast<float>(std::sqrt(re * re + im * im));
      }
  }
  return out;
}

/// Offset of each keypoint from the character's centre of mass, in units of D.
/// @return #K by 2: ((x − c_x)/D, (y − c_y)/D)
template <class Deferred = void>
inline Eigen::MatrixXf offset_descriptors(const CharacterImage& img, const std::vector<Keypoint>& keypoints) {
  Eigen::MatrixXf out(static_cast<Eigen::Index>(keypoints.size()), offset_size);
  for (std::size_t k = 0; k < keypoints.size(); ++k) {
    const Vec2d d = (keypoints[k].pos - img.centroid) / img.diagonal;
    out(static_cast<Eigen::Index>(k), 0) = static_cast<float>(d.x());
    out(static_cast<Eigen::Index>(k), 1) = static_cast<float>(d.y());
  }
  return out;
}

/// The concatenated descriptor (not normalised; see normalize_jointly).
/// With other than the default bin counts the parts have other sizes; the
/// order stays colour, SIFT, shape context, offset.
/// @return #K by 298 (with the default options)
template <class Deferred = void>
inline Eigen::MatrixXf describe_keypoints(const CharacterImage& img, const std::vector<Keypoint>& keypoints,
                                          const DescriptorOptions& o = {}) {
  const Eigen::MatrixXf c = color_histogram_descriptors(img, keypoints, o);
  const Eigen::MatrixXf s = sift_descriptors(img, keypoints, o);
  const Eigen::MatrixXf h = shape_context_descriptors(img, keypoints, o);
  const Eigen::MatrixXf f = offset_descriptors(img, keypoints);
  Eigen::MatrixXf out(c.rows(), c.cols() + s.cols() + h.cols() + f.cols());
  out << c, s, h, f;
  return out;
}

/// describe_keypoints on an RGB image and its mask.
/// @param rgb   W by H by 3, RGB in [0, 1]
/// @param mask  W by H, the character where >= 128
/// @param kopt  image preparation (D, background, Canny) as for detection
template <class Deferred = void>
inline Eigen::MatrixXf describe_keypoints(const ImageF& rgb, const Mask& mask, const std::vector<Keypoint>& keypoints,
                                          const DescriptorOptions& o = {}, const KeypointOptions& kopt = {}) {
  return describe_keypoints(prepare_character(rgb, mask, kopt), keypoints, o);
}

/// Per-column statistics of descriptors: F ↦ (F − mean) / stddev.
struct DescriptorNormalization {
  Eigen::RowVectorXf mean;    ///< 1 by #columns
  Eigen::RowVectorXf stddev;  ///< 1 by #columns; a constant column has 1 (it becomes 0)
  /// Normalises the rows of F in place. @param F  #K by #columns
  void apply(Eigen::MatrixXf& F) const {
    if (F.cols() != mean.cols()) throw Error("", "descriptors: normalisation of a matrix with another column count");
    F.rowwise() -= mean;
    F.array().rowwise() /= stddev.array();
  }
};

/// Mean and standard deviation of every column over the rows of all the sets.
/// @param sets  descriptor matrices with the same column count (#K_i by #columns)
template <class Deferred = void>
inline DescriptorNormalization descriptor_statistics(const std::vector<const Eigen::MatrixXf*>& sets) {
  DescriptorNormalization s;
  Eigen::Index cols = -1, rows = 0;
  for (const Eigen::MatrixXf* F : sets) {
    if (cols >= 0 && F->cols() != cols) throw Error("", "descriptors: the sets have different column counts");
    cols = F->cols();
    rows += F->rows();
  }
  if (cols < 0) cols = 0;
  Eigen::RowVectorXd sum = Eigen::RowVectorXd::Zero(cols), sum2 = Eigen::RowVectorXd::Zero(cols);
  for (const Eigen::MatrixXf* F : sets) sum += F->cast<double>().colwise().sum();
  const Eigen::RowVectorXd mean = rows > 0 ? Eigen::RowVectorXd(sum / double(rows)) : sum;
  for (const Eigen::MatrixXf* F : sets)
    sum2 += (F->cast<double>().rowwise() - mean).array().square().matrix().colwise().sum();
  s.mean = mean.cast<float>();
  s.stddev.resize(cols);
  for (Eigen::Index j = 0; j < cols; ++j) {
    const double sd = rows > 0 ? std::sqrt(sum2(j) / double(rows)) : 0.0;
    s.stddev(j) = sd > 1e-8 ? static_cast<float>(sd) : 1.f;
  }
  return s;
}

/// Normalises every column to zero mean and unit variance over all the sets
/// jointly (docs/method.md §5: "over all images in the analysis"), in place.
/// @param sets  #K_i by #columns descriptor matrices
/// @return the statistics used (to normalise further sets the same way)
template <class Deferred = void>
inline DescriptorNormalization normalize_jointly(const std::vector<Eigen::MatrixXf*>& sets) {
  std::vector<const Eigen::MatrixXf*> c(sets.begin(), sets.end());
  const DescriptorNormalization s = descriptor_statistics(c);
  for (Eigen::MatrixXf* F : sets) s.apply(*F);
  return s;
}

}  // namespace lpuppet
// ---- end lpuppet/match/descriptors.hpp ----
// ---- begin lpuppet/match/nearest.hpp ----
/// @file nearest.hpp
/// Nearest neighbours in descriptor space (docs/method.md §5): the K nearest target
/// keypoints N(q) of every reference keypoint and the mutual nearest
/// neighbours, with nanoflann KD-trees.
///
/// An exact KD-tree in 298 dimensions degrades to brute force, so the tree is
/// built over a low-dimensional embedding whose distances are LOWER BOUNDS of
/// the true ones, and true distances are computed only for the points the
/// embedding cannot rule out:
///
///     e(x) = ( Bᵀ(x − μ),  ‖(I − BBᵀ)(x − μ)‖ )      (d + 1 values)
///
/// with B a D by d orthonormal basis of the descriptors' leading principal
/// directions (fitted on a sample). As (x − y) splits into orthogonal parts in
/// and out of span(B), and ‖r_x − r_y‖ ≥ |‖r_x‖ − ‖r_y‖| for the residuals,
/// ‖e(x) − e(y)‖ ≤ ‖x − y‖ for every pair.
///
/// Two search modes (NearestOptions::exact):
/// - near-exact (default): the `candidates` nearest points in the embedding
///   (a nanoflann kNN search, with nanoflann's eps) are re-ranked by their
///   true distance. Recall against brute force is measured in
///   tests/match/nearest.cpp and bench/bench_match.cpp: on 2,000 × 2,000 real
///   descriptors about 0.97 for the nearest neighbour, 0.7 for the 5th, 0.995
///   for the mutual nearest neighbours, at a quarter of brute force's time.
/// - exact: a branch-and-bound search in the embedding that prunes with the
///   k-th best TRUE distance found so far and computes true distances for
///   every point it cannot prune: the result is the exact k nearest (up to
///   float rounding and the order of ties), at a higher cost.
///
/// Distances are squared Euclidean distances. Ties are broken arbitrarily
/// (nanoflann's order): compare distances, not indices.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Eigenvalues>
#include <Eigen/QR>

#include <nanoflann.hpp>


namespace lpuppet {

struct NearestOptions {
  int projection_dims = 24;  ///< d, dimension of the embedding's principal part (≤ the descriptor size)
  int candidates = 24;       ///< near-exact mode: points retrieved in the embedding and re-ranked (≥ k)
  bool exact = false;        ///< exact branch-and-bound search instead
  float tree_eps = 4;        ///< near-exact mode: nanoflann's eps (prunes nodes with (1 + eps)·bound² > worst²)
  /// Mutual nearest neighbours: also check with a KD-tree search over the
  /// reference keypoints (with tree_eps unless `exact`) that no other
  /// reference keypoint is closer to the target. Otherwise only those whose
  /// `candidates` re-ranked targets include it are compared: about 40 % faster
  /// in all; on real descriptors (bench_match) under 1 % of the reported pairs
  /// are then not mutual. Always done in `exact` mode.
  bool verify_mutual = false;
  int leaf_size = 32;        ///< nanoflann leaf_max_size
  int pca_sample = 192;      ///< rows (evenly spaced) the principal directions are fitted on
  int pca_iterations = 3;    ///< subspace iterations of the fit
};

/// Row-major float matrix (one point a row, contiguous).
using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// The lower-bound embedding e(x) (see the file comment).
struct Projection {
  Eigen::RowVectorXf mean;  ///< 1 by D
  Eigen::MatrixXf basis;    ///< D by d, orthonormal columns
  int dims() const { return static_cast<int>(basis.cols()); }
  /// @param X  #N by D
  /// @return   #N by d+1: Bᵀ(x − μ) then the residual norm
  RowMatrixXf embed(const Eigen::MatrixXf& X) const {
    if (X.cols() != mean.cols()) throw Error("", "nearest: embedding of points of another dimension");
    const Eigen::Index d = basis.cols();
    RowMatrixXf E(X.rows(), d + 1);
    // Bᵀ(x − μ) = Bᵀx − Bᵀμ, without a centred copy of X.
    E.leftCols(d).noalias() = X * basis;
    E.leftCols(d).rowwise() -= mean * basis;
    // ‖x − μ‖², one column at a time (vectorised over the rows).
    Eigen::VectorXf total = Eigen::VectorXf::Zero(X.rows());
    for (Eigen::Index j = 0; j < X.cols(); ++j) total.array() += (X.col(j).array() - mean(j)).square();
    for (Eigen::Index i = 0; i < X.rows(); ++i) {
      const float in = E.row(i).head(d).squaredNorm();
      E(i, d) = std::sqrt(std::max(0.f, total(i) - in));
    }
    return E;
  }
};

/// Fits the embedding's basis: the d leading principal directions of the
/// rows of all sets (an evenly spaced sample of `sample` rows), by subspace
/// iteration from a fixed start (deterministic).
/// @param sets  #N_i by D matrices
template <class Deferred = void>
inline Projection fit_projection(const std::vector<const Eigen::MatrixXf*>& sets, int dims, int sample = 256,
                                 int iterations = 3) {
  Eigen::Index D = -1, N = 0;
  for (const Eigen::MatrixXf* s : sets) {
    if (D >= 0 && s->cols() != D) throw Error("", "nearest: the sets have different dimensions");
    D = s->cols();
    N += s->rows();
  }
  if (D <= 0) throw Error("", "nearest: no descriptor dimension");
  Projection p;
  const int d = std::clamp(dims, 1, static_cast<int>(D));
  const Eigen::Index m = std::max<Eigen::Index>(1, std::min<Eigen::Index>(N, std::max(sample, d)));
  Eigen::MatrixXf S(m, D);
  for (Eigen::Index r = 0; r < m; ++r) {
    Eigen::Index g = N > 0 ? (r * N) / m : 0, k = 0;  // global row → set
    while (k + 1 < static_cast<Eigen::Index>(sets.size()) && g >= sets[static_cast<std::size_t>(k)]->rows())
      g -= sets[static_cast<std::size_t>(k++)]->rows();
    S.row(r) = N > 0 ? Eigen::RowVectorXf(sets[static_cast<std::size_t>(k)]->row(g)) : Eigen::RowVectorXf::Zero(D);
  }
  p.mean = S.colwise().mean();
  S.rowwise() -= p.mean;
  // Subspace iteration on SᵀS with a few extra columns, then Rayleigh–Ritz.
  const int w = std::min(static_cast<int>(D), d + 8);
  Eigen::MatrixXf Q(D, w);
  for (Eigen::Index i = 0; i < D; ++i)
    for (int j = 0; j < w; ++j) {
      // A fixed pseudo-random start (splitmix64 of the entry's index), the same on every platform.
      std::uint64_t z = 0x9E3779B97F4A7C15ULL * static_cast<std::uint64_t>(i * w + j + 1);
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
      z ^= z >> 31;
      Q(i, j) = static_cast<float>(static_cast<double>(z >> 11) * (2.0 / 9007199254740992.0) - 1.0);
    }
  for (int it = 0; it < std::max(1, iterations); ++it) {
    const Eigen::MatrixXf Y = S.transpose() * (S * Q);
    Eigen::HouseholderQR<Eigen::MatrixXf> qr(Y);
    Q = qr.householderQ() * Eigen::MatrixXf::Identity(D, w);
  }
  const Eigen::MatrixXf SQ = S * Q;
  const Eigen::MatrixXf small = SQ.transpose() * SQ;  // w by w
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXf> es(small);
  // Eigenvalues ascending: the last d columns, largest first.
  p.basis = Q * es.eigenvectors().rightCols(d).rowwise().reverse();
  // Re-orthonormalise (float rounding) so that the bound holds tightly.
  Eigen::HouseholderQR<Eigen::MatrixXf> qr(p.basis);
  p.basis = qr.householderQ() * Eigen::MatrixXf::Identity(D, d);
  return p;
}

/// The k nearest neighbours of each query: index (−1 when fewer than k
/// points) and squared distance (ascending; +∞ for missing ones).
struct Neighbors {
  Eigen::MatrixXi index;     ///< #Q by k
  Eigen::MatrixXf distance;  ///< #Q by k, squared Euclidean
  Eigen::Index rows() const { return index.rows(); }
};

/// Work done by a search: queries answered and true (full-dimension)
/// distances computed (brute force computes #queries × #data).
struct NearestStatistics {
  std::size_t queries = 0;
  std::size_t evaluations = 0;
};

namespace detail {
namespace match {

/// nanoflann dataset over the rows of a row-major matrix.
struct RowsAdaptor {
  const RowMatrixXf* m = nullptr;
  std::size_t kdtree_get_point_count() const { return static_cast<std::size_t>(m->rows()); }
  float kdtree_get_pt(std::size_t i, std::size_t d) const {
    return (*m)(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(d));
  }
  template <class BBOX>
  bool kdtree_get_bbox(BBOX&) const { return false; }
};

template <class Deferred = void>
inline float squared_distance(const float* a, const float* b, Eigen::Index D) {
  return (Eigen::Map<const Eigen::VectorXf>(a, D) - Eigen::Map<const Eigen::VectorXf>(b, D)).squaredNorm();
}

/// nanoflann's L2_Simple_Adaptor, reading the rows through a raw pointer so
/// that the leaf distances vectorise.
struct RowsL2 {
  using ElementType = float;
  using DistanceType = float;
  const float* base;
  std::size_t stride;
  explicit RowsL2(const RowsAdaptor& a) : base(a.m->data()), stride(static_cast<std::size_t>(a.m->cols())) {}
  float evalMetric(const float* a, std::uint32_t b, std::size_t size) const {
    return squared_distance(a, base + b * stride, static_cast<Eigen::Index>(size));
  }
  template <typename U, typename V>
  float accum_dist(const U a, const V b, const std::size_t) const {
    return (a - b) * (a - b);
  }
};

using EmbeddingTree = nanoflann::KDTreeSingleIndexAdaptor<RowsL2, RowsAdaptor, -1, std::uint32_t>;

/// Result set of the exact search: offered points (embedded distance, a lower
/// bound) get their true distance computed; the worst distance used for
/// pruning is the k-th best TRUE distance.
struct RefiningResultSet {
  using DistanceType = float;
  const RowMatrixXf* data = nullptr;
  const float* query = nullptr;
  int k = 1;
  std::vector<std::pair<float, std::uint32_t>> best;  // sorted ascending, size ≤ k
  std::size_t evaluations = 0;
  std::size_t size() const { return best.size(); }
  bool full_set() const { return static_cast<int>(best.size()) == k; }
  bool full() const { return full_set(); }
  float worstDist() const {
    return full_set() ? best.back().first : std::numeric_limits<float>::max();
  }
  bool addPoint(float lower_bound, std::uint32_t index) {
    if (full_set() && lower_bound >= best.back().first) return true;  // stale worst distance in a leaf
    ++evaluations;
    const float d = squared_distance(query, data->row(index).data(), data->cols());
    if (full_set() && d >= best.back().first) return true;
    auto it = std::upper_bound(best.begin(), best.end(), std::make_pair(d, index),
                               [](const std::pair<float, std::uint32_t>& a, const std::pair<float, std::uint32_t>& b) {
                                 return a.first < b.first;
                               });
    best.insert(it, std::make_pair(d, index));
    if (static_cast<int>(best.size()) > k) best.pop_back();
    return true;
  }
};

/// Result set of the exact "is any point closer than r?" query: true
/// distances for the points whose lower bound is below r, stopping at the
/// first one closer than r (other than `exclude`).
struct CloserResultSet {
  using DistanceType = float;
  const RowMatrixXf* data = nullptr;
  const float* query = nullptr;
  float radius = 0;  // squared
  std::uint32_t exclude = std::numeric_limits<std::uint32_t>::max();
  bool found = false;
  std::size_t evaluations = 0;
  std::size_t size() const { return found ? 1 : 0; }
  bool full() const { return true; }
  float worstDist() const { return radius; }
  bool addPoint(float lower_bound, std::uint32_t index) {
    if (index == exclude || lower_bound >= radius) return true;
    ++evaluations;
    if (squared_distance(query, data->row(index).data(), data->cols()) < radius) {
      found = true;
      return false;  // answered: stop the search
    }
    return true;
  }
};

}  // namespace match
}  // namespace detail

/// Descriptors ready for searching: the rows (row-major, contiguous) and
/// their embeddings.
struct EmbeddedPoints {
  RowMatrixXf full;      ///< #N by D
  RowMatrixXf embedded;  ///< #N by d+1 (Projection::embed)
  Eigen::Index size() const { return full.rows(); }
};

template <class Deferred = void>
inline EmbeddedPoints embed_points(const Eigen::MatrixXf& X, const Projection& projection) {
  EmbeddedPoints e;
  e.full = X;
  e.embedded = projection.embed(X);
  return e;
}

/// A searchable set of descriptors (the data rows), with its KD-tree over the
/// lower-bound embedding.
class NearestIndex {
 public:
  /// @param points  the data rows and their embeddings; must outlive the index
  NearestIndex(const EmbeddedPoints& points, const NearestOptions& options = {}) : options_(options), points_(points) {
    adaptor_.m = &points_.embedded;
    if (points_.size() > 0) {
      tree_ = std::make_unique<detail::match::EmbeddingTree>(
          static_cast<int>(points_.embedded.cols()), adaptor_,
          nanoflann::KDTreeSingleIndexAdaptorParams(static_cast<std::size_t>(std::max(1, options.leaf_size))));
      tree_->buildIndex();
    }
  }
  NearestIndex(const NearestIndex&) = delete;
  NearestIndex& operator=(const NearestIndex&) = delete;

  Eigen::Index size() const { return points_.size(); }

  /// The k nearest data rows of every query row (see the file comment for the
  /// two modes).
  /// @param queries  #Q query rows, embedded with the same Projection
  /// @param k        neighbours per query
  /// @return #Q by k neighbours (indices into the data rows), nearest first
  Neighbors search(const EmbeddedPoints& queries, int k) const {
    const RowMatrixXf& full = points_.full;
    if (queries.full.cols() != full.cols() || queries.embedded.cols() != points_.embedded.cols())
      throw Error("", "nearest: queries of another dimension");
    k = std::max(0, k);
    const Eigen::Index Q = queries.size();
    Neighbors out;
    out.index = Eigen::MatrixXi::Constant(Q, k, -1);
    out.distance = Eigen::MatrixXf::Constant(Q, k, std::numeric_limits<float>::infinity());
    evaluations_ = 0;
    if (k == 0 || full.rows() == 0) return out;
    const int kk = std::min<int>(k, static_cast<int>(full.rows()));
    const int m = std::min<int>(std::max(kk, options_.candidates), static_cast<int>(full.rows()));
    std::vector<std::uint32_t> idx(static_cast<std::size_t>(m));
    std::vector<float> dist(static_cast<std::size_t>(m));
    std::vector<std::pair<float, std::uint32_t>> cand(static_cast<std::size_t>(m));
    detail::match::RefiningResultSet rs;
    rs.data = &full;
    rs.k = kk;
    for (Eigen::Index q = 0; q < Q; ++q) {
      const float* qf = queries.full.row(q).data();
      const float* qe = queries.embedded.row(q).data();
      if (options_.exact) {
        rs.query = qf;
        rs.best.clear();
        tree_->findNeighbors(rs, qe, nanoflann::SearchParams());
        evaluations_ += rs.evaluations;
        rs.evaluations = 0;
        for (int j = 0; j < static_cast<int>(rs.best.size()); ++j) {
          out.index(q, j) = static_cast<int>(rs.best[static_cast<std::size_t>(j)].second);
          out.distance(q, j) = rs.best[static_cast<std::size_t>(j)].first;
        }
      } else {
        // The m nearest in the embedding, re-ranked by their true distance.
        nanoflann::KNNResultSet<float, std::uint32_t> knn(static_cast<std::size_t>(m));
        knn.init(idx.data(), dist.data());
        tree_->findNeighbors(knn, qe, nanoflann::SearchParams(32, options_.tree_eps));
        const std::size_t got = knn.size();
        for (std::size_t j = 0; j < got; ++j)
          cand[j] = {detail::match::squared_distance(qf, full.row(idx[j]).data(), full.cols()), idx[j]};
        evaluations_ += got;
        const std::size_t take = std::min<std::size_t>(got, static_cast<std::size_t>(kk));
        std::partial_sort(cand.begin(), cand.begin() + static_cast<std::ptrdiff_t>(take),
                          cand.begin() + static_cast<std::ptrdiff_t>(got));
        for (std::size_t j = 0; j < take; ++j) {
          out.index(q, static_cast<Eigen::Index>(j)) = static_cast<int>(cand[j].second);
          out.distance(q, static_cast<Eigen::Index>(j)) = cand[j].first;
        }
      }
    }
    return out;
  }

  /// Whether some data row other than `exclude` is strictly closer to query
  /// row `q` than `radius2` (a squared distance). Exact: true distances are
  /// computed for every row the embedding cannot rule out, up to the first
  /// closer one.
  bool any_closer(const EmbeddedPoints& queries, Eigen::Index q, float radius2, int exclude = -1) const {
    if (points_.size() == 0) return false;
    detail::match::CloserResultSet rs;
    rs.data = &points_.full;
    rs.query = queries.full.row(q).data();
    rs.radius = radius2;
    if (exclude >= 0) rs.exclude = static_cast<std::uint32_t>(exclude);
    tree_->findNeighbors(rs, queries.embedded.row(q).data(), nanoflann::SearchParams(32, options_.exact ? 0.f : options_.tree_eps));
    evaluations_ += rs.evaluations;
    return rs.found;
  }

  /// Number of true (full-dimension) distances computed since the last search started.
  std::size_t evaluations() const { return evaluations_; }

 private:
  NearestOptions options_;
  const EmbeddedPoints& points_;
  detail::match::RowsAdaptor adaptor_;
  std::unique_ptr<detail::match::EmbeddingTree> tree_;
  mutable std::size_t evaluations_ = 0;
};

/// The k nearest rows of `data` for every row of `queries` (a projection
/// fitted on both, a KD-tree over the data).
/// @param data     #N by D
/// @param queries  #Q by D
/// @return #Q by k
template <class Deferred = void>
inline Neighbors knn_search(const Eigen::MatrixXf& data, const Eigen::MatrixXf& queries, int k,
                            const NearestOptions& options = {}) {
  if (queries.cols() != data.cols()) throw Error("", "nearest: queries of another dimension");
  if (data.rows() == 0 || queries.rows() == 0) {
    Neighbors out;
    out.index = Eigen::MatrixXi::Constant(queries.rows(), std::max(0, k), -1);
    out.distance = Eigen::MatrixXf::Constant(queries.rows(), std::max(0, k), std::numeric_limits<float>::infinity());
    return out;
  }
  const Projection p = fit_projection({&data, &queries}, options.projection_dims, options.pca_sample, options.pca_iterations);
  const EmbeddedPoints d = embed_points(data, p), q = embed_points(queries, p);
  return NearestIndex(d, options).search(q, k);
}

namespace detail {
namespace match {

/// Both sets minus their common mean: the same distances, smaller norms (less
/// cancellation in ‖a‖² + ‖b‖² − 2 aᵀb).
template <class Deferred = void>
inline std::pair<Eigen::MatrixXf, Eigen::MatrixXf> centred(const Eigen::MatrixXf& a, const Eigen::MatrixXf& b) {
  const Eigen::Index n = a.rows() + b.rows();
  Eigen::RowVectorXd mean = Eigen::RowVectorXd::Zero(a.cols());
  if (n > 0) mean = (a.cast<double>().colwise().sum() + b.cast<double>().colwise().sum()) / double(n);
  const Eigen::RowVectorXf m = mean.cast<float>();
  return {a.rowwise() - m, b.rowwise() - m};
}

}  // namespace match
}  // namespace detail

/// Exact k nearest neighbours by brute force: all squared distances from one
/// matrix product, ‖a‖² + ‖b‖² − 2 aᵀb (after subtracting the common mean),
/// then the distances of the k chosen recomputed directly (the reference the
/// KD-tree is tested against; near-ties may be ordered by the product's
/// rounding).
/// @param data     #N by D
/// @param queries  #Q by D
/// @return #Q by k
template <class Deferred = void>
inline Neighbors knn_brute_force(const Eigen::MatrixXf& data, const Eigen::MatrixXf& queries, int k) {
  if (queries.cols() != data.cols()) throw Error("", "nearest: queries of another dimension");
  k = std::max(0, k);
  Neighbors out;
  out.index = Eigen::MatrixXi::Constant(queries.rows(), k, -1);
  out.distance = Eigen::MatrixXf::Constant(queries.rows(), k, std::numeric_limits<float>::infinity());
  if (k == 0 || data.rows() == 0) return out;
  const auto [X, Q] = detail::match::centred(data, queries);
  Eigen::MatrixXf G = -2.f * (X * Q.transpose());  // #N by #Q: one column per query
  G.colwise() += X.rowwise().squaredNorm();
  const Eigen::VectorXf qn = Q.rowwise().squaredNorm();
  const int kk = std::min<int>(k, static_cast<int>(data.rows()));
  std::vector<std::pair<float, int>> col(static_cast<std::size_t>(data.rows()));
  for (Eigen::Index q = 0; q < queries.rows(); ++q) {
    for (Eigen::Index i = 0; i < data.rows(); ++i)
      col[static_cast<std::size_t>(i)] = {G(i, q) + qn(q), static_cast<int>(i)};
    std::partial_sort(col.begin(), col.begin() + kk, col.end());
    for (int j = 0; j < kk; ++j) col[static_cast<std::size_t>(j)].first = (X.row(col[static_cast<std::size_t>(j)].second) - Q.row(q)).squaredNorm();
    std::sort(col.begin(), col.begin() + kk);
    for (int j = 0; j < kk; ++j) {
      out.index(q, j) = col[static_cast<std::size_t>(j)].second;
      out.distance(q, j) = col[static_cast<std::size_t>(j)].first;
    }
  }
  return out;
}

/// What the voting needs from descriptor space (docs/method.md §5).
struct NearestSets {
  Neighbors forward;                       ///< #ref by K: N(q), the K nearest targets of each reference keypoint
  std::vector<std::pair<int, int>> mutual; ///< (reference, target) mutual nearest neighbours, by reference index
};

/// N(q) for every reference keypoint (NearestIndex::search over the targets)
/// and the mutual nearest neighbours: q and its nearest target t = N(q)₀ are
/// mutual when no other reference keypoint is closer to t than q. That is
/// checked among the reference keypoints whose re-ranked candidates include t
/// (a closer one missing there would need `candidates` targets nearer to it
/// than t, in the embedding), and with `exact` or `verify_mutual` also by
/// NearestIndex::any_closer.
/// @param ref  #R by D reference descriptors
/// @param tgt  #T by D target descriptors
/// @param K    size of the compatible sets N(q)
/// @param stats  optional: work done (forward searches and mutual checks)
template <class Deferred = void>
inline NearestSets nearest_sets(const Eigen::MatrixXf& ref, const Eigen::MatrixXf& tgt, int K,
                                const NearestOptions& options = {}, NearestStatistics* stats = nullptr) {
  if (ref.cols() != tgt.cols()) throw Error("", "nearest: the sets have different dimensions");
  NearestSets s;
  K = std::max(1, K);
  if (ref.rows() == 0 || tgt.rows() == 0) {
    s.forward.index = Eigen::MatrixXi::Constant(ref.rows(), K, -1);
    s.forward.distance = Eigen::MatrixXf::Constant(ref.rows(), K, std::numeric_limits<float>::infinity());
    return s;
  }
  const Projection p =
      fit_projection({&ref, &tgt}, options.projection_dims, options.pca_sample, options.pca_iterations);
  const EmbeddedPoints R = embed_points(ref, p), T = embed_points(tgt, p);
  Neighbors wide;
  {
    const NearestIndex targets(T, options);
    // All re-ranked candidates: N(q) is the first K; the rest serve the mutual check.
    const Neighbors all = targets.search(R, options.exact ? K : std::max(K, options.candidates));
    wide = all;
    s.forward.index = all.index.leftCols(K);
    s.forward.distance = all.distance.leftCols(K);
    if (stats) {
      stats->queries += static_cast<std::size_t>(R.size());
      stats->evaluations += targets.evaluations();
    }
  }
  // Per target t, the closest reference keypoint q among those that list t in
  // their N(·): a mutual pair when t is q's nearest and (checked exactly, or
  // within the lists) no other reference keypoint is closer to t.
  std::vector<int> owner(static_cast<std::size_t>(tgt.rows()), -1);
  std::vector<float> owner_distance(static_cast<std::size_t>(tgt.rows()), std::numeric_limits<float>::infinity());
  for (Eigen::Index q = 0; q < ref.rows(); ++q)
    for (Eigen::Index j = 0; j < wide.index.cols(); ++j) {
      const int t = wide.index(q, j);
      if (t < 0) continue;
      if (wide.distance(q, j) < owner_distance[static_cast<std::size_t>(t)]) {
        owner_distance[static_cast<std::size_t>(t)] = wide.distance(q, j);
        owner[static_cast<std::size_t>(t)] = static_cast<int>(q);
      }
    }
  std::unique_ptr<NearestIndex> refs;
  if (options.exact || options.verify_mutual) refs = std::make_unique<NearestIndex>(R, options);
  for (Eigen::Index t = 0; t < tgt.rows(); ++t) {
    const int q = owner[static_cast<std::size_t>(t)];
    if (q < 0 || s.forward.index(q, 0) != static_cast<int>(t)) continue;
    if (refs && refs->any_closer(T, t, s.forward.distance(q, 0), q)) continue;
    s.mutual.emplace_back(q, static_cast<int>(t));
  }
  if (stats && refs) {
    stats->queries += static_cast<std::size_t>(T.size());
    stats->evaluations += refs->evaluations();
  }
  std::sort(s.mutual.begin(), s.mutual.end());
  return s;
}

/// nearest_sets by brute force (the reference of the tests and benchmark):
/// all squared distances from ONE matrix product, ‖q‖² + ‖p‖² − 2 qᵀp (after
/// subtracting the common mean), N(q) per reference and the nearest reference
/// per target; the distances of N(q) are then recomputed directly.
template <class Deferred = void>
inline NearestSets nearest_sets_brute_force(const Eigen::MatrixXf& ref, const Eigen::MatrixXf& tgt, int K) {
  if (ref.cols() != tgt.cols()) throw Error("", "nearest: the sets have different dimensions");
  NearestSets s;
  K = std::max(1, K);
  const Eigen::Index R = ref.rows(), T = tgt.rows();
  s.forward.index = Eigen::MatrixXi::Constant(R, K, -1);
  s.forward.distance = Eigen::MatrixXf::Constant(R, K, std::numeric_limits<float>::infinity());
  Eigen::VectorXi back_index = Eigen::VectorXi::Constant(T, -1);
  Eigen::VectorXf back_distance = Eigen::VectorXf::Constant(T, std::numeric_limits<float>::infinity());
  if (R == 0 || T == 0) return s;
  const auto [A, B] = detail::match::centred(ref, tgt);
  Eigen::MatrixXf G = -2.f * (B * A.transpose());  // #T by #R: one column per reference keypoint
  G.colwise() += B.rowwise().squaredNorm();
  G.rowwise() += A.rowwise().squaredNorm().transpose();
  const int kk = std::min<int>(K, static_cast<int>(T));
  std::vector<std::pair<float, int>> col(static_cast<std::size_t>(T));
  for (Eigen::Index q = 0; q < R; ++q) {
    const float* g = G.col(q).data();
    for (Eigen::Index t = 0; t < T; ++t) {
      col[static_cast<std::size_t>(t)] = {g[t], static_cast<int>(t)};
      if (g[t] < back_distance(t)) {
        back_distance(t) = g[t];
        back_index(t) = static_cast<int>(q);
      }
    }
    std::partial_sort(col.begin(), col.begin() + kk, col.end());
    for (int j = 0; j < kk; ++j) {
      s.forward.index(q, j) = col[static_cast<std::size_t>(j)].second;
      s.forward.distance(q, j) = (A.row(q) - B.row(col[static_cast<std::size_t>(j)].second)).squaredNorm();
    }
  }
  for (Eigen::Index q = 0; q < R; ++q) {
    const int t = s.forward.index(q, 0);
    if (t >= 0 && back_index(t) == static_cast<int>(q)) s.mutual.emplace_back(static_cast<int>(q), t);
  }
  return s;
}

}  // namespace lpuppet
// ---- end lpuppet/match/nearest.hpp ----
// ---- begin lpuppet/match/voting.hpp ----
/// @file voting.hpp
/// Correspondence voting (docs/method.md §5, paper §4.1 and Algorithm 1, after
/// Lipman & Funkhouser 2009): similarity transforms proposed by random pairs
/// of mutual nearest neighbours vote for every compatible pair they align.
///
/// For `rounds` rounds:
/// 1. draw q1, q2 ∈ Q_0 whose mutual-nearest partners are p1, p2 ∈ Q_i, with
///    δl < ‖q1 − q2‖ < δu (uniformly among all such ordered pairs);
/// 2. T = the similarity (rotation, uniform scale, translation) with p_k = T q_k;
/// 3. for every compatible pair q ∈ Q_0, p ∈ N(q) (the K nearest targets in
///    descriptor space): w_I(q,p) = clamp((δu − ‖Tq − p‖)/(δu − δl), 0, 1)   (paper eq. 1);
/// 4. D_I = (1/Z) Σ w_I ‖p − Tq‖, D_F = (1/Z) Σ w_I ‖F(p) − F(q)‖, Z = Σ w_I   (eqs. 2, 3),
///    w_T = exp(−D_I²/σ_I²) · exp(−D_F²/σ_F²)                                  (eq. 4);
/// 5. ω(q,p) += w_T · w_I(q,p) for every compatible pair.
///
/// Steps 4 and 5 as written are MatchOptions::paper(). The defaults differ in
/// two marked [choice]s (VoteScore::aligned_fraction, VoteKernel::sharpened)
/// that tests/match/voting.cpp and bench/bench_match.cpp measure against it:
/// the paper's words ("votes proportional to the fraction of the puppet that
/// aligned well") rather than its eq. 4, and votes that prefer the nearest of
/// several compatible targets within δl.
///
/// corr(q) = argmax_{p ∈ N(q)} ω(q,p) and its confidence ω(q, corr q) / max ω.
/// ω is sparse: only the #Q_0 × K compatible pairs are stored.
///
/// Determinism: the rounds are cut into `blocks` fixed blocks, block b drawing
/// from its own std::mt19937_64 seeded from (seed, b) and accumulating its own
/// ω; the blocks are summed in order. The output depends on the inputs and
/// the seed only, not on the thread count.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <random>


namespace lpuppet {

/// The score w_T of a round (MatchOptions::score).
enum class VoteScore {
  /// docs/method.md §5 / paper eq. 4 literally: w_T = exp(−D_I²/σ_I²) · exp(−D_F²/σ_F²).
  /// As D_I averages over every pair within δu, a transform that aligns
  /// nothing but its own quadruplet (D_I = 0) outscores one that aligns a
  /// whole body part (D_I ≈ 3–4 σ_I with dense keypoints) by orders of
  /// magnitude; see tests/match/voting.cpp for what that costs.
  paper,
  /// [choice] "votes proportional to the fraction of the puppet that aligned
  /// well" (paper §4.1, in words): w_T = A · exp(−D_F²/σ_F²) with
  /// A = (1/#Q_0) Σ_q max_{p ∈ N(q)} exp(−‖Tq − p‖²/σ_I²), the soft fraction of
  /// reference keypoints that T brings within about σ_I of a compatible target.
  aligned_fraction,
};

/// What a round adds to ω(q,p) (MatchOptions::kernel), times w_T.
enum class VoteKernel {
  /// docs/method.md §5 step 5 literally: w_I(q,p), flat (= 1) up to δl = 2 % D.
  paper,
  /// [choice] w_I(q,p) · exp(−‖Tq − p‖²/σ_I²): among compatible targets within
  /// δl of Tq the nearest gets the vote, so that corr(q) is precise to about
  /// σ_I rather than δl.
  sharpened,
};

struct MatchOptions {
  int K = 5;                      ///< |N(q)|, compatible targets per reference keypoint (docs/method.md §5 [choice])
  int rounds = 8000;              ///< votes cast (docs/method.md §5, paper §4.1)
  double delta_lower = 0.02;      ///< δl, fraction of D
  double delta_upper = 0.10;      ///< δu, fraction of D
  double sigma_I = 0.01;          ///< σ_I, fraction of D
  double sigma_F2_per_dim = 0.1;  ///< σ_F² = sigma_F2_per_dim · dim F (29.8 for 298 dimensions)
  VoteScore score = VoteScore::aligned_fraction;  ///< w_T [choice; VoteScore::paper is the paper's Eq. 4]
  VoteKernel kernel = VoteKernel::sharpened;      ///< per-pair vote [choice; VoteKernel::paper is the paper's]
  std::uint64_t seed = 0;         ///< seed of the random draws
  int blocks = 16;                ///< fixed blocks of rounds, each with its own generator
  int threads = 1;                ///< threads the blocks run on (does not change the result)
  /// [choice] With a layer restriction, each layer votes alone: its own
  /// quadruplets, the aligned fraction over its own keypoints, confidences
  /// relative to its own best. false: one vote over all keypoints.
  bool vote_per_layer = true;
  NearestOptions nearest;         ///< descriptor-space search

  /// docs/method.md §5 word for word (eq. 4 and step 5 as written).
  static MatchOptions paper() {
    MatchOptions o;
    o.score = VoteScore::paper;
    o.kernel = VoteKernel::paper;
    return o;
  }
};

/// Restriction of matching to layers (docs/method.md §5, from the second iteration
/// on): reference keypoints of layer l are matched only to target keypoints
/// inside the soft mask of layer l.
struct LayerRestriction {
  std::vector<int> ref_layer;        ///< per reference keypoint its layer; −1: unrestricted
  std::vector<Mask> target_masks;    ///< per layer, W by H over the target frame: inside where >= 128
};

struct MatchResult {
  /// Per reference keypoint: corr(q), a target keypoint index (−1 when N(q) is empty).
  std::vector<int> corr;
  /// Per reference keypoint: ω(q, corr q) / max ω, in [0, 1].
  std::vector<double> confidence;
  /// #ref by K: N(q), target keypoint indices, nearest first (−1 where fewer).
  Eigen::MatrixXi compatible;
  /// #ref by K: ω(q, N(q)_j), the sparse correspondence matrix.
  Eigen::MatrixXd omega;
  /// #ref by K: ‖F(p) − F(q)‖ of the compatible pairs (+∞ where none).
  Eigen::MatrixXf feature_distance;
  /// (reference, target) mutual nearest neighbours (within their layer).
  std::vector<std::pair<int, int>> mutual;
  /// Rounds that found a quadruplet (0 when no two mutual pairs satisfy δl < ‖q1 − q2‖ < δu).
  int rounds_cast = 0;
  /// Raw nearest neighbour of each reference keypoint, N(q)_0 (before voting).
  std::vector<int> nearest() const {
    std::vector<int> n(static_cast<std::size_t>(compatible.rows()), -1);
    for (Eigen::Index q = 0; q < compatible.rows(); ++q)
      if (compatible.cols() > 0) n[static_cast<std::size_t>(q)] = compatible(q, 0);
    return n;
  }
};

namespace detail {
namespace match {

/// splitmix64: decorrelated seeds for the blocks.
template <class Deferred = void>
inline std::uint64_t mix_seed(std::uint64_t seed, std::uint64_t block) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ULL * (block + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

/// Uniform integer in [0, n) from one draw (the same on every platform, unlike
/// std::uniform_int_distribution; the modulo bias is below 2⁻⁴⁰ for n < 2²⁴).
template <class Deferred = void>
inline std::uint64_t draw_below(std::mt19937_64& rng, std::uint64_t n) { return rng() % n; }

}  // namespace match
}  // namespace detail

/// Algorithm 1 on given compatible sets and mutual nearest neighbours.
/// @param ref_pos     #ref reference keypoint positions
/// @param tgt_pos     #tgt target keypoint positions
/// @param compatible  #ref by K, N(q) as target indices (−1 where none)
/// @param feature_distance  #ref by K, ‖F(p) − F(q)‖ of those pairs
/// @param mutual      (reference, target) mutual nearest neighbours
/// @param D           the character's size (bounding-box diagonal), pixels
/// @param dims        dim F, for σ_F²
/// @return ω, #ref by K; `rounds_cast` receives the rounds that found a quadruplet
template <class Deferred = void>
inline Eigen::MatrixXd vote(const std::vector<Vec2d>& ref_pos, const std::vector<Vec2d>& tgt_pos,
                            const Eigen::MatrixXi& compatible, const Eigen::MatrixXf& feature_distance,
                            const std::vector<std::pair<int, int>>& mutual, double D, int dims,
                            const MatchOptions& o, int* rounds_cast = nullptr) {
  const Eigen::Index R = compatible.rows(), K = compatible.cols();
  if (static_cast<Eigen::Index>(ref_pos.size()) != R || feature_distance.rows() != R || feature_distance.cols() != K)
    throw Error("", "voting: inconsistent sizes");
  Eigen::MatrixXd omega = Eigen::MatrixXd::Zero(R, K);
  if (rounds_cast) *rounds_cast = 0;
  const double dl = o.delta_lower * D, du = o.delta_upper * D;
  const double sigma_I2 = (o.sigma_I * D) * (o.sigma_I * D);
  const double sigma_F2 = o.sigma_F2_per_dim * dims;
  if (!(du > dl) || !(sigma_I2 > 0) || !(sigma_F2 > 0)) throw Error("", "voting: bad δl, δu, σ_I or σ_F");

  // Compatible pairs as R by K arrays (column j holds the j-th compatible
  // target of every q, contiguous), so that a round is a few vectorised
  // passes. Empty slots get a target position no transform reaches.
  const Eigen::Index P = R * K;
  Eigen::ArrayXf QX(R), QY(R);
  Eigen::ArrayXXf PX(R, K), PY(R, K), FD(R, K);
  for (Eigen::Index q = 0; q < R; ++q) {
    QX(q) = static_cast<float>(ref_pos[static_cast<std::size_t>(q)].x());
    QY(q) = static_cast<float>(ref_pos[static_cast<std::size_t>(q)].y());
    for (Eigen::Index j = 0; j < K; ++j) {
      const int t = compatible(q, j);
      if (t < 0 || t >= static_cast<int>(tgt_pos.size())) {
        PX(q, j) = PY(q, j) = 1e15f;
        FD(q, j) = 0;
      } else {
        PX(q, j) = static_cast<float>(tgt_pos[static_cast<std::size_t>(t)].x());
        PY(q, j) = static_cast<float>(tgt_pos[static_cast<std::size_t>(t)].y());
        FD(q, j) = feature_distance(q, j);
      }
    }
  }

  // Valid quadruplets: ordered pairs (a, b) of mutual pairs with δl < ‖q_a − q_b‖ < δu,
  // drawn uniformly through prefix sums over a.
  const std::size_t M = mutual.size();
  std::vector<std::vector<int>> partners(M);
  std::vector<std::uint64_t> prefix(M + 1, 0);
  for (std::size_t a = 0; a < M; ++a) {
    const Vec2d& qa = ref_pos[static_cast<std::size_t>(mutual[a].first)];
    for (std::size_t b = 0; b < M; ++b) {
      if (a == b) continue;
      const double d = (ref_pos[static_cast<std::size_t>(mutual[b].first)] - qa).norm();
      if (d > dl && d < du) partners[a].push_back(static_cast<int>(b));
    }
    prefix[a + 1] = prefix[a] + partners[a].size();
  }
  const std::uint64_t total = prefix[M];
  if (total == 0 || o.rounds <= 0) return omega;

  const int blocks = std::max(1, std::min(o.blocks, o.rounds));
  std::vector<Eigen::MatrixXd> block_omega(static_cast<std::size_t>(blocks));
  std::vector<int> block_cast(static_cast<std::size_t>(blocks), 0);
  std::vector<std::size_t> pair_q(static_cast<std::size_t>(P));  // q of pair index j·R + q
  for (Eigen::Index i = 0; i < P; ++i) pair_q[static_cast<std::size_t>(i)] = static_cast<std::size_t>(i % R);
  const float du2 = static_cast<float>(du * du), g_cut2 = static_cast<float>(16 * sigma_I2);
  const bool sharpened = o.kernel == VoteKernel::sharpened;
  const float du_f = static_cast<float>(du), inv_band = static_cast<float>(1.0 / (du - dl));
  const float inv_sigma_I2 = static_cast<float>(1.0 / sigma_I2);
  parallel_for_chunks(blocks, o.threads, [&](int b) {
    std::mt19937_64 rng(detail::match::mix_seed(o.seed, static_cast<std::uint64_t>(b)));
    Eigen::ArrayXXd w = Eigen::ArrayXXd::Zero(R, K);  // this block's ω
    Eigen::ArrayXf TX(R), TY(R);
    Eigen::ArrayXXf E2(R, K);
    std::vector<int> hit(static_cast<std::size_t>(P) + 1);  // pairs with ‖Tq − p‖ < δu
    std::vector<int> near_index(static_cast<std::size_t>(P) + 1);  // pairs within 4 σ_I
    Eigen::ArrayXf HE2(P), HFD(P), HE(P), HW(P), NE2(P), NG(P);
    std::vector<float> best(static_cast<std::size_t>(R), 0.f);  // per q: max of exp(−‖Tq − p‖²/σ_I²)
    const long r0 = static_cast<long>(o.rounds) * b / blocks, r1 = static_cast<long>(o.rounds) * (b + 1) / blocks;
    int cast = 0;
    for (long r = r0; r < r1; ++r) {
      // 1. The quadruplet.
      const std::uint64_t u = detail::match::draw_below(rng, total);
      const std::size_t a = static_cast<std::size_t>(std::upper_bound(prefix.begin(), prefix.end(), u) - prefix.begin() - 1);
      const std::size_t bb = static_cast<std::size_t>(partners[a][static_cast<std::size_t>(u - prefix[a])]);
      const Vec2d q1 = ref_pos[static_cast<std::size_t>(mutual[a].first)], q2 = ref_pos[static_cast<std::size_t>(mutual[bb].first)];
      const Vec2d p1 = tgt_pos[static_cast<std::size_t>(mutual[a].second)], p2 = tgt_pos[static_cast<std::size_t>(mutual[bb].second)];
      // 2. T(q) = p1 + c (q − q1) with c = (p2 − p1)/(q2 − q1) as complex numbers:
      //    a rotation by arg c and a scale |c| (no reflection).
      const double ex = q2.x() - q1.x(), ey = q2.y() - q1.y(), n2 = ex * ex + ey * ey;
      const double fx = p2.x() - p1.x(), fy = p2.y() - p1.y();
      const double cr = (fx * ex + fy * ey) / n2, ci = (fy * ex - fx * ey) / n2;
      const float ca = static_cast<float>(cr), cb = static_cast<float>(ci);
      const float X0 = static_cast<float>(p1.x() - (cr * q1.x() - ci * q1.y()));
      const float Y0 = static_cast<float>(p1.y() - (ci * q1.x() + cr * q1.y()));
      ++cast;
      // 3. ‖Tq − p‖² of every compatible pair (vectorised), then the pairs
      //    within δu (w_I > 0, eq. 1), collected without branches.
      TX = ca * QX - cb * QY + X0;
      TY = cb * QX + ca * QY + Y0;
      for (Eigen::Index j = 0; j < K; ++j) E2.col(j) = (TX - PX.col(j)).square() + (TY - PY.col(j)).square();
      const float* e2 = E2.data();
      Eigen::Index n = 0, nn = 0;
      for (Eigen::Index i = 0; i < P; ++i) {  // branch-free: the slot is written, n advances on a hit
        hit[static_cast<std::size_t>(n)] = static_cast<int>(i);
        n += e2[i] < du2 ? 1 : 0;
      }
      // 4. Z, D_I, D_F (eqs. 2, 3) over those pairs (gathered, then vectorised).
      for (Eigen::Index h = 0; h < n; ++h) {
        const int i = hit[static_cast<std::size_t>(h)];
        HE2(h) = e2[i];
        HFD(h) = FD.data()[i];
        near_index[static_cast<std::size_t>(nn)] = static_cast<int>(h);
        nn += e2[i] < g_cut2 ? 1 : 0;
      }
      HE.head(n) = HE2.head(n).sqrt();
      HW.head(n) = ((du_f - HE.head(n)) * inv_band).min(1.f);
      const double Z = HW.head(n).sum();
      if (!(Z > 0)) continue;
      const double DF = (HW.head(n) * HFD.head(n)).sum() / Z;
      // exp(−‖Tq − p‖²/σ_I²) of the pairs within 4 σ_I (beyond, it is below 1.2e-7 and taken as 0).
      for (Eigen::Index h = 0; h < nn; ++h) NE2(h) = HE2(near_index[static_cast<std::size_t>(h)]);
      NG.head(nn) = (NE2.head(nn) * -inv_sigma_I2).exp();
      double score;
      if (o.score == VoteScore::paper) {
        const double DI = (HW.head(n) * HE.head(n)).sum() / Z;
        score = std::exp(-DI * DI / sigma_I2);
      } else {
        // A = (1/#Q_0) Σ_q max_{p ∈ N(q)} exp(−‖Tq − p‖²/σ_I²).
        double A = 0;
        for (Eigen::Index h = 0; h < nn; ++h) {
          float& m = best[pair_q[static_cast<std::size_t>(hit[static_cast<std::size_t>(near_index[static_cast<std::size_t>(h)])])]];
          if (NG(h) > m) {
            A += NG(h) - m;
            m = NG(h);
          }
        }
        for (Eigen::Index h = 0; h < nn; ++h)
          best[pair_q[static_cast<std::size_t>(hit[static_cast<std::size_t>(near_index[static_cast<std::size_t>(h)])])]] = 0.f;
        score = A / double(R);
      }
      const double wT = score * std::exp(-DF * DF / sigma_F2);  // eq. 4 (or its [choice])
      // 5. Votes: ω(q,p) += w_T · w_I(q,p) (· exp(−‖Tq − p‖²/σ_I²) with the sharpened kernel).
      if (sharpened) {
        for (Eigen::Index h = 0; h < nn; ++h) {
          const int k = near_index[static_cast<std::size_t>(h)];
          w.data()[hit[static_cast<std::size_t>(k)]] += wT * (HW(k) * NG(h));
        }
      } else {
        for (Eigen::Index h = 0; h < n; ++h) w.data()[hit[static_cast<std::size_t>(h)]] += wT * HW(h);
      }
    }
    block_omega[static_cast<std::size_t>(b)] = w.matrix();
    block_cast[static_cast<std::size_t>(b)] = cast;
  });
  int cast = 0;
  for (int b = 0; b < blocks; ++b) {
    omega += block_omega[static_cast<std::size_t>(b)];
    cast += block_cast[static_cast<std::size_t>(b)];
  }
  if (rounds_cast) *rounds_cast = cast;
  return omega;
}

namespace detail {
namespace match {

/// corr(q) and confidence from ω (ties: the nearer in descriptor space).
template <class Deferred = void>
inline void finish_result(MatchResult& m) {
  const Eigen::Index R = m.compatible.rows(), K = m.compatible.cols();
  m.corr.assign(static_cast<std::size_t>(R), -1);
  m.confidence.assign(static_cast<std::size_t>(R), 0.0);
  const double max_omega = m.omega.size() > 0 ? m.omega.maxCoeff() : 0.0;
  for (Eigen::Index q = 0; q < R; ++q) {
    int best = -1;
    for (Eigen::Index j = 0; j < K; ++j) {
      if (m.compatible(q, j) < 0) continue;
      if (best < 0 || m.omega(q, j) > m.omega(q, best)) best = static_cast<int>(j);
    }
    if (best < 0) continue;
    m.corr[static_cast<std::size_t>(q)] = m.compatible(q, best);
    m.confidence[static_cast<std::size_t>(q)] = max_omega > 0 ? m.omega(q, best) / max_omega : 0.0;
  }
}

}  // namespace match
}  // namespace detail

/// Sparse correspondence between two keypoint sets (docs/method.md §5): compatible
/// sets N(q) and mutual nearest neighbours in descriptor space (nearest.hpp),
/// then voting.
/// @param ref       #R reference keypoints
/// @param ref_desc  #R by dim F, normalised jointly with tgt_desc (normalize_jointly)
/// @param tgt       #T target keypoints
/// @param tgt_desc  #T by dim F
/// @param D         the character's size in pixels (the reference's bounding-box diagonal)
/// @param layers    optional restriction to layers (null: none)
template <class Deferred = void>
inline MatchResult match_keypoints(const std::vector<Keypoint>& ref, const Eigen::MatrixXf& ref_desc,
                                   const std::vector<Keypoint>& tgt, const Eigen::MatrixXf& tgt_desc, double D,
                                   const MatchOptions& o = {}, const LayerRestriction* layers = nullptr) {
  const Eigen::Index R = static_cast<Eigen::Index>(ref.size()), T = static_cast<Eigen::Index>(tgt.size());
  if (ref_desc.rows() != R || tgt_desc.rows() != T) throw Error("", "match: one descriptor row per keypoint expected");
  if (ref_desc.cols() != tgt_desc.cols()) throw Error("", "match: descriptors of different dimensions");
  if (!(D > 0)) throw Error("", "match: the character size D must be positive");
  const int K = std::max(1, o.K);
  MatchResult m;
  m.compatible = Eigen::MatrixXi::Constant(R, K, -1);
  m.feature_distance = Eigen::MatrixXf::Constant(R, K, std::numeric_limits<float>::infinity());

  // Groups of reference keypoints with their candidate targets.
  std::vector<std::vector<int>> group_ref, group_tgt;
  if (!layers) {
    group_ref.emplace_back(static_cast<std::size_t>(R));
    for (Eigen::Index i = 0; i < R; ++i) group_ref[0][static_cast<std::size_t>(i)] = static_cast<int>(i);
    group_tgt.emplace_back(static_cast<std::size_t>(T));
    for (Eigen::Index i = 0; i < T; ++i) group_tgt[0][static_cast<std::size_t>(i)] = static_cast<int>(i);
  } else {
    if (static_cast<Eigen::Index>(layers->ref_layer.size()) != R)
      throw Error("", "match: one layer per reference keypoint expected");
    const int L = static_cast<int>(layers->target_masks.size());
    group_ref.resize(static_cast<std::size_t>(L) + 1);
    group_tgt.resize(static_cast<std::size_t>(L) + 1);
    for (Eigen::Index i = 0; i < R; ++i) {
      const int l = layers->ref_layer[static_cast<std::size_t>(i)];
      if (l >= L) throw Error("", "match: a reference keypoint's layer has no target mask");
      group_ref[static_cast<std::size_t>(l + 1)].push_back(static_cast<int>(i));
    }
    for (Eigen::Index t = 0; t < T; ++t) group_tgt[0].push_back(static_cast<int>(t));
    for (int l = 0; l < L; ++l) {
      const Mask& mk = layers->target_masks[static_cast<std::size_t>(l)];
      for (Eigen::Index t = 0; t < T; ++t) {
        const int x = static_cast<int>(std::lround(tgt[static_cast<std::size_t>(t)].pos.x()));
        const int y = static_cast<int>(std::lround(tgt[static_cast<std::size_t>(t)].pos.y()));
        if (mk.contains(x, y) && opaque(mk, x, y)) group_tgt[static_cast<std::size_t>(l + 1)].push_back(static_cast<int>(t));
      }
    }
  }
  for (std::size_t g = 0; g < group_ref.size(); ++g) {
    const std::vector<int>& gr = group_ref[g];
    const std::vector<int>& gt = group_tgt[g];
    if (gr.empty() || gt.empty()) continue;
    Eigen::MatrixXf Fr(static_cast<Eigen::Index>(gr.size()), ref_desc.cols());
    Eigen::MatrixXf Ft(static_cast<Eigen::Index>(gt.size()), tgt_desc.cols());
    for (std::size_t i = 0; i < gr.size(); ++i) Fr.row(static_cast<Eigen::Index>(i)) = ref_desc.row(gr[i]);
    for (std::size_t i = 0; i < gt.size(); ++i) Ft.row(static_cast<Eigen::Index>(i)) = tgt_desc.row(gt[i]);
    const NearestSets s = nearest_sets(Fr, Ft, K, o.nearest);
    for (std::size_t i = 0; i < gr.size(); ++i)
      for (int j = 0; j < K && j < s.forward.index.cols(); ++j) {
        const int t = s.forward.index(static_cast<Eigen::Index>(i), j);
        if (t < 0) continue;
        m.compatible(gr[i], j) = gt[static_cast<std::size_t>(t)];
        m.feature_distance(gr[i], j) = std::sqrt(s.forward.distance(static_cast<Eigen::Index>(i), j));
      }
    for (const auto& mu : s.mutual) m.mutual.emplace_back(gr[static_cast<std::size_t>(mu.first)], gt[static_cast<std::size_t>(mu.second)]);
  }
  std::sort(m.mutual.begin(), m.mutual.end());

  std::vector<Vec2d> rp(static_cast<std::size_t>(R)), tp(static_cast<std::size_t>(T));
  for (Eigen::Index i = 0; i < R; ++i) rp[static_cast<std::size_t>(i)] = ref[static_cast<std::size_t>(i)].pos;
  for (Eigen::Index i = 0; i < T; ++i) tp[static_cast<std::size_t>(i)] = tgt[static_cast<std::size_t>(i)].pos;
  if (!layers || !o.vote_per_layer) {
    m.omega = vote(rp, tp, m.compatible, m.feature_distance, m.mutual, D, static_cast<int>(ref_desc.cols()), o,
                   &m.rounds_cast);
    detail::match::finish_result(m);
    return m;
  }
  // Per layer: the layer's keypoints vote among themselves (the aligned
  // fraction is over the layer), and confidences are relative to the layer's
  // best, so that a small limb is not outvoted by the body.
  m.omega = Eigen::MatrixXd::Zero(R, K);
  m.corr.assign(static_cast<std::size_t>(R), -1);
  m.confidence.assign(static_cast<std::size_t>(R), 0.0);
  for (std::size_t g = 0; g < group_ref.size(); ++g) {
    const std::vector<int>& gr = group_ref[g];
    if (gr.empty()) continue;
    std::vector<int> local(static_cast<std::size_t>(R), -1);
    std::vector<Vec2d> rpg;
    Eigen::MatrixXi cg(static_cast<Eigen::Index>(gr.size()), K);
    Eigen::MatrixXf fg(static_cast<Eigen::Index>(gr.size()), K);
    for (std::size_t i = 0; i < gr.size(); ++i) {
      local[static_cast<std::size_t>(gr[i])] = static_cast<int>(i);
      rpg.push_back(rp[static_cast<std::size_t>(gr[i])]);
      cg.row(static_cast<Eigen::Index>(i)) = m.compatible.row(gr[i]);
      fg.row(static_cast<Eigen::Index>(i)) = m.feature_distance.row(gr[i]);
    }
    std::vector<std::pair<int, int>> mg;
    for (const auto& mu : m.mutual)
      if (local[static_cast<std::size_t>(mu.first)] >= 0) mg.emplace_back(local[static_cast<std::size_t>(mu.first)], mu.second);
    MatchOptions og = o;
    og.seed = detail::match::mix_seed(o.seed, 1000 + g);
    // [choice] The rounds are shared by the layers in proportion to their keypoints (at least 1000 each).
    og.rounds = std::min(o.rounds, std::max(1000, static_cast<int>(static_cast<long long>(o.rounds) *
                                                                   static_cast<long long>(gr.size()) / std::max<Eigen::Index>(1, R))));
    int cast = 0;
    const Eigen::MatrixXd wg = vote(rpg, tp, cg, fg, mg, D, static_cast<int>(ref_desc.cols()), og, &cast);
    m.rounds_cast += cast;
    MatchResult part;
    part.compatible = cg;
    part.omega = wg;
    detail::match::finish_result(part);
    for (std::size_t i = 0; i < gr.size(); ++i) {
      m.omega.row(gr[i]) = wg.row(static_cast<Eigen::Index>(i));
      m.corr[static_cast<std::size_t>(gr[i])] = part.corr[i];
      m.confidence[static_cast<std::size_t>(gr[i])] = part.confidence[i];
    }
  }
  return m;

}

struct ImageMatchOptions {
  KeypointOptions keypoints;
  DescriptorOptions descriptors;
  MatchOptions match;
};

/// Everything of the sparse step on two images.
struct ImageMatch {
  std::vector<Keypoint> ref, tgt;      ///< keypoints
  Eigen::MatrixXf ref_desc, tgt_desc;  ///< descriptors, normalised jointly (#ref by 298, #tgt by 298)
  double diagonal = 0;                 ///< D of the reference (δl, δu, σ_I)
  double target_diagonal = 0;          ///< D used for the target's radii
  MatchResult result;
};

/// Detect → describe → normalise jointly → match, on a reference and a target image.
/// Radii: D of the reference is its bounding-box diagonal (unless
/// options.keypoints.diagonal is set); the target's radii use
/// D·√(area_target / area_reference) [choice: a pose changes the bounding box
/// of an articulated character but hardly its area], so that both images are
/// described at the same scale.
/// @param ref_rgb, ref_mask  the reference f_0 (W by H by 3, W by H)
/// @param tgt_rgb, tgt_mask  the target frame
/// @param ref_layers   optional: per reference pixel its layer (−1 none); with target_masks, restricts matching
/// @param target_masks optional: per layer the target's soft mask
template <class Deferred = void>
inline ImageMatch match_images(const ImageF& ref_rgb, const Mask& ref_mask, const ImageF& tgt_rgb, const Mask& tgt_mask,
                               const ImageMatchOptions& o = {}, const LabelImage* ref_layers = nullptr,
                               const std::vector<Mask>* target_masks = nullptr) {
  ImageMatch out;
  const CharacterImage ri = prepare_character(ref_rgb, ref_mask, o.keypoints);
  KeypointOptions tk = o.keypoints;
  int tgt_area = 0;
  for (int y = 0; y < tgt_mask.height; ++y)
    for (int x = 0; x < tgt_mask.width; ++x) tgt_area += opaque(tgt_mask, x, y);
  if (tgt_area == 0) throw Error("", "match: the target mask has no opaque pixel");
  if (ri.opaque_count == 0) throw Error("", "match: the reference mask has no opaque pixel");
  // At most the target image's diagonal: a reference that shows a few pixels
  // only would otherwise give radii (and SIFT windows) far beyond the image.
  tk.diagonal = std::min(ri.diagonal * std::sqrt(double(tgt_area) / double(ri.opaque_count)),
                         std::hypot(double(tgt_mask.width), double(tgt_mask.height)));
  const CharacterImage ti = prepare_character(tgt_rgb, tgt_mask, tk);
  out.diagonal = ri.diagonal;
  out.target_diagonal = ti.diagonal;
  out.ref = detect_keypoints(ri, o.keypoints);
  out.tgt = detect_keypoints(ti, tk);
  out.ref_desc = describe_keypoints(ri, out.ref, o.descriptors);
  out.tgt_desc = describe_keypoints(ti, out.tgt, o.descriptors);
  normalize_jointly({&out.ref_desc, &out.tgt_desc});
  LayerRestriction lr;
  const bool restrict_layers = ref_layers && target_masks;
  if (restrict_layers) {
    lr.target_masks = *target_masks;
    for (const Keypoint& k : out.ref) {
      const int x = static_cast<int>(std::lround(k.pos.x())), y = static_cast<int>(std::lround(k.pos.y()));
      lr.ref_layer.push_back(ref_layers->contains(x, y) ? (*ref_layers)(x, y) : -1);
    }
  }
  out.result = match_keypoints(out.ref, out.ref_desc, out.tgt, out.tgt_desc, out.diagonal, o.match,
                               restrict_layers ? &lr : nullptr);
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/match/voting.hpp ----

// segment: max-flow, α-expansion, layer segmentation, soft masks (docs/method.md §6)
// ---- begin lpuppet/segment/alpha_expansion.hpp ----
/// @file alpha_expansion.hpp
/// Multi-label energy minimisation by α-expansion (Boykov, Veksler & Zabih,
/// "Fast approximate energy minimization via graph cuts", PAMI 23(11), 2001):
///
///     E(f) = Σ_p D_p(f_p) + Σ_(p,q) w_pq V(f_p, f_q)
///
/// with a metric V (Potts by default). An α-expansion move lets every node
/// either keep its label or take α; the best such move is a minimum cut
/// (MaxFlow), the binary energy being submodular when V is a metric
/// (Kolmogorov & Zabih, PAMI 2004, whose construction is used here: no
/// auxiliary nodes). Moves are cycled over the labels until none improves;
/// the result is within a factor 2 max V / min V of the global minimum
/// (2 for Potts).
///
/// For images: the graph of one move holds only the nodes that may change in
/// it (in the band, not labelled α, α allowed), every other node's pairwise
/// terms become unary terms of its free neighbours, and the graph's memory
/// is reused from move to move and from call to call.

// ---- begin lpuppet/segment/maxflow.hpp ----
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
#include <cstdlib>

namespace lpuppet {

namespace detail {

/// The Boykov–Kolmogorov search of MaxFlow and GridMaxFlow over nodes
/// 0 .. node_count() - 1, the arcs kept by `Arcs` (ListArcs or GridArcs):
/// Arcs::View gives first(i) / next(a) (the arcs out of node i, next -1 at
/// the end), head(a), sister(a) (the reverse arc) and r(a) (the residual,
/// by reference), with raw pointers so that the loops below compile as if
/// written for one layout.
template <class Cap, class Arcs>
class BkMaxFlow {
  static_assert(std::is_arithmetic_v<Cap> && std::is_signed_v<Cap>, "MaxFlow, GridMaxFlow: Cap must be a signed arithmetic type");

 public:
  enum Segment { SOURCE = 0, SINK = 1 };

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

  /// The flow so far (the value of the last maxflow(), plus later add_tedge constants).
  Cap flow() const { return flow_; }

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

 protected:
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

  int nodes() const { return static_cast<int>(nodes_.size()); }

  void resize_nodes(std::size_t n) {
    nodes_.resize(n, Node());
    tr_.resize(n, Cap(0));
  }

  // Terminal capacities of (internal) node i; see MaxFlow::add_tedge.
  void add_terminal(int i, Cap cap_source, Cap cap_sink) {
    Cap& tr = tr_[static_cast<std::size_t>(i)];
    if (tr > 0)
      cap_source += tr;
    else
      cap_sink -= tr;
    flow_ += std::min(cap_source, cap_sink);
    tr = cap_source - cap_sink;
    note_scale(tr);
    if (solved_) mark(i);
  }

  Segment segment_of(int i, Segment default_segment) const {
    const Node& v = nodes_[static_cast<std::size_t>(i)];
    if (v.parent == kFree) return default_segment;
    return v.sink ? SINK : SOURCE;
  }

  void mark(int i) {
    Node& v = nodes_[static_cast<std::size_t>(i)];
    if (!v.marked) {
      v.marked = 1;
      marked_.push_back(i);
    }
  }

  void clear_core() {
    nodes_.clear();
    tr_.clear();
    marked_.clear();
    orphans_.clear();
    solved_ = false;
    flow_ = 0;
    scale_ = 0;
  }

  void note_scale(Cap c) {
    if constexpr (std::is_floating_point_v<Cap>) {
      const Cap a = c < 0 ? -c : c;
      if (a > scale_) scale_ = a;
    } else {
      (void)c;
    }
  }

  // Before nodes or arcs are added to a solved graph: the residuals are the
  // capacities of the rest of the problem; the trees are regrown.
  void structure_changes() {
    solved_ = false;
    for (const int i : marked_) nodes_[static_cast<std::size_t>(i)].marked = 0;
    marked_.clear();
  }

  Arcs arcs_;
  std::vector<Node> nodes_;
  std::vector<Cap> tr_;  // residual terminal capacity: > 0 to the source, < 0 to the sink

 private:
  Cap saturation_epsilon() const {
    if constexpr (std::is_floating_point_v<Cap>) {
      if (user_eps_ >= 0) return user_eps_;
      return scale_ * Cap(64) * std::numeric_limits<Cap>::epsilon();
    } else {
      return Cap(0);
    }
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
    const Cap U = arcs_.max_residual();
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
    const auto G = arcs_.view();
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
        for (int a = G.first(i); a >= 0; a = G.next(a)) {
          const int j = G.head(a), s = G.sister(a);
          Node& u = nodes_[static_cast<std::size_t>(j)];
          if (u.marked) continue;
          if (u.parent == s) set_orphan(j);
          const Cap toward = to_sink ? G.r(s) : G.r(a);  // residual towards i's new terminal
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
    const auto G = arcs_.view();
    Node* const N = nodes_.data();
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
        resume = G.first(i);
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
        for (; a >= 0; a = G.next(a)) {
          if (!(G.r(a) > eps)) continue;
          const int j = G.head(a);
          Node& vj = N[j];
          if (vj.parent == kFree) {
            vj.sink = 0;
            vj.parent = G.sister(a);
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
            set_active(j);
          } else if (vj.sink) {
            middle = a;
            break;
          } else if (vj.ts <= vi.ts && vj.dist > vi.dist + 1) {
            vj.parent = G.sister(a);  // a strictly shorter way to the source
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
          }
        }
      } else {
        for (; a >= 0; a = G.next(a)) {
          const int s = G.sister(a);
          if (!(G.r(s) > eps)) continue;
          const int j = G.head(a);
          Node& vj = N[j];
          if (vj.parent == kFree) {
            vj.sink = 1;
            vj.parent = s;
            vj.ts = vi.ts;
            vj.dist = vi.dist + 1;
            set_active(j);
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
    const auto G = arcs_.view();
    Node* const N = nodes_.data();
    const int ms = G.sister(middle);
    const int s0 = G.head(ms), t0 = G.head(middle);
    Cap b = G.r(middle);
    int i = s0;
    for (int p; (p = N[i].parent) != kTerminal; i = G.head(p)) b = std::min(b, G.r(G.sister(p)));
    Cap* const T = tr_.data();
    b = std::min(b, T[i]);
    i = t0;
    for (int p; (p = N[i].parent) != kTerminal; i = G.head(p)) b = std::min(b, G.r(p));
    b = std::min(b, -T[i]);

    G.r(ms) += b;
    G.r(middle) -= b;
    i = s0;
    for (;;) {
      const int p = N[i].parent;
      if (p == kTerminal) break;
      Cap& down = G.r(G.sister(p));
      G.r(p) += b;
      down -= b;
      const int next = G.head(p);
      if (!(down > eps_)) set_orphan(i);
      i = next;
    }
    T[i] -= b;
    if (!(T[i] > eps_)) set_orphan(i);
    i = t0;
    for (;;) {
      const int p = N[i].parent;
      if (p == kTerminal) break;
      G.r(p) -= b;
      G.r(G.sister(p)) += b;
      const int next = G.head(p);
      if (!(G.r(p) > eps_)) set_orphan(i);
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
    const auto G = arcs_.view();
    Node* const N = nodes_.data();
    const std::uint8_t sink = N[i].sink;
    int best = -1, best_d = kInfiniteDistance;
    for (int a = G.first(i); a >= 0; a = G.next(a)) {
      const Cap r = sink ? G.r(a) : G.r(G.sister(a));
      if (!(r > eps_)) continue;
      int j = G.head(a);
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
        j = G.head(p);
      }
      if (d == kInfiniteDistance) continue;
      if (d < best_d) {
        best = a;
        best_d = d;
      }
      for (j = G.head(a); N[j].ts != time_; j = G.head(N[j].parent)) {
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
    for (int a = G.first(i); a >= 0; a = G.next(a)) {
      const int j = G.head(a);
      Node& vj = N[j];
      if (vj.sink != sink || vj.parent == kFree) continue;
      const Cap r = sink ? G.r(a) : G.r(G.sister(a));
      if (r > eps_) set_active(j);
      if (vj.parent >= 0 && G.head(vj.parent) == i) set_orphan(j);
    }
  }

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

// Arcs of a general graph, kept in pairs as they are added (the sister of
// arc a is a ^ 1, in the same cache line), each in a singly linked list of
// its tail: 16 bytes an arc for double, as the authors' Graph.
template <class Cap>
struct ListArcs {
  struct Arc {
    int head;  // the node it points to (its tail is the head of its sister a ^ 1)
    int next;  // next arc of the tail's list, -1 at the end
    Cap r;     // residual capacity
  };
  struct View {
    Arc* A;
    const int* F;
    int first(int i) const { return F[i]; }
    int next(int a) const { return A[a].next; }
    int head(int a) const { return A[a].head; }
    static int sister(int a) { return a ^ 1; }
    Cap& r(int a) const { return A[a].r; }
  };
  View view() { return View{arcs.data(), first.data()}; }
  Cap max_residual() const {
    Cap U = 0;
    for (const Arc& a : arcs) U = std::max(U, a.r);
    return U;
  }
  std::vector<int> first;  // first arc of each node's list, -1: none
  std::vector<Arc> arcs;   // 2k: i->j, 2k+1: j->i of the k-th edge
};

// Arcs of an image grid with one neighbourhood for every pixel: node i has
// one slot per neighbour offset k (in both directions), slot a = i·2^shift + k
// holding the residual of i -> i + delta[k]; heads and sisters follow from
// the offsets, so only the residuals are stored (8 bytes an arc for double,
// the arcs of a node contiguous). The grid is padded by the neighbourhood's
// radius so that every head is a node; the padding has no capacity and never
// joins a tree.
template <class Cap>
struct GridArcs {
  struct View {
    Cap* R;
    const int* delta;   // by slot: head - tail
    const int* opposite;  // by slot: the sister's slot in the head's row
    int shift, K;
    int first(int i) const { return i << shift; }
    int next(int a) const { return (a & ((1 << shift) - 1)) + 1 < K ? a + 1 : -1; }
    int head(int a) const { return (a >> shift) + delta[a & ((1 << shift) - 1)]; }
    int sister(int a) const { return (head(a) << shift) | opposite[a & ((1 << shift) - 1)]; }
    Cap& r(int a) const { return R[a]; }
  };
  View view() { return View{r.data(), delta.data(), opposite.data(), shift, K}; }
  Cap max_residual() const {
    Cap U = 0;
    for (const Cap c : r) U = std::max(U, c);
    return U;
  }
  std::vector<Cap> r;  // nodes << shift slots
  std::vector<int> delta, opposite;
  int shift = 0, K = 0;
};

}  // namespace detail

/// Max-flow / min-cut with capacities of type Cap (a signed integer or a
/// floating-point type), on any sparse graph.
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
/// memory). On an image grid with one neighbourhood for every pixel,
/// GridMaxFlow is faster and smaller.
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
class MaxFlow : public detail::BkMaxFlow<Cap, detail::ListArcs<Cap>> {
  using Base = detail::BkMaxFlow<Cap, detail::ListArcs<Cap>>;
  using Arc = typename detail::ListArcs<Cap>::Arc;

 public:
  using Segment = typename Base::Segment;
  using Base::SINK;
  using Base::SOURCE;

  MaxFlow() = default;
  /// @param nodes, edges  expected numbers (see reserve)
  MaxFlow(int nodes, int edges) { reserve(nodes, edges); }

  /// Reserves memory for `nodes` nodes and `edges` edges (each edge is two arcs).
  void reserve(int nodes, int edges) {
    this->nodes_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    this->tr_.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    this->arcs_.first.reserve(static_cast<std::size_t>(std::max(nodes, 0)));
    this->arcs_.arcs.reserve(2 * static_cast<std::size_t>(std::max(edges, 0)));
  }

  /// Adds n nodes with no terminal capacity.
  /// @return the index of the first new node (nodes are numbered 0, 1, ... in order)
  int add_nodes(int n) {
    if (n < 0) throw std::invalid_argument("MaxFlow::add_nodes: negative count");
    this->structure_changes();
    const int first = node_count();
    this->resize_nodes(this->nodes_.size() + static_cast<std::size_t>(n));
    this->arcs_.first.resize(this->nodes_.size(), -1);
    return first;
  }
  int add_node() { return add_nodes(1); }

  /// Adds terminal capacities of node i: cap_source on source->i (paid when i
  /// ends on the sink side) and cap_sink on i->sink (paid on the source side).
  /// Additive, may be called many times per node, values may be negative (see
  /// the class comment). After maxflow() the node is marked for maxflow(true).
  void add_tedge(int i, Cap cap_source, Cap cap_sink) {
    check_node(i, "add_tedge");
    this->add_terminal(i, cap_source, cap_sink);
  }

  /// Adds the edge i->j with capacity cap and j->i with rev_cap (both >= 0).
  /// Edges may be parallel; i == j is ignored (never cut). Added after a
  /// maxflow(), the flow so far is kept and the search trees are rebuilt.
  void add_edge(int i, int j, Cap cap, Cap rev_cap) {
    check_node(i, "add_edge");
    check_node(j, "add_edge");
    if (!(cap >= 0) || !(rev_cap >= 0)) throw std::invalid_argument("MaxFlow::add_edge: negative or NaN capacity");
    if (i == j) return;
    this->structure_changes();
    std::vector<Arc>& arcs = this->arcs_.arcs;
    const int a = static_cast<int>(arcs.size());
    int& fi = this->arcs_.first[static_cast<std::size_t>(i)];
    int& fj = this->arcs_.first[static_cast<std::size_t>(j)];
    arcs.push_back(Arc{j, fi, cap});
    fi = a;
    arcs.push_back(Arc{i, fj, rev_cap});
    fj = a + 1;
    this->note_scale(cap > rev_cap ? cap : rev_cap);
  }

  /// The side of node i in the minimum cut of the last maxflow(): SOURCE for
  /// the nodes of the source tree, SINK for those of the sink tree, and
  /// default_segment for nodes in neither (both choices give a minimum cut).
  Segment what_segment(int i, Segment default_segment = SOURCE) const {
    check_node(i, "what_segment");
    return this->segment_of(i, default_segment);
  }

  /// Marks node i as changed for the next maxflow(true) (add_tedge does so itself).
  void mark_node(int i) {
    check_node(i, "mark_node");
    this->mark(i);
  }

  /// Removes all nodes and edges; the memory is kept for the next graph.
  void clear() {
    this->clear_core();
    this->arcs_.first.clear();
    this->arcs_.arcs.clear();
  }
  /// The same as clear() (the name in Boykov & Kolmogorov's Graph).
  void reset() { clear(); }

  int node_count() const { return this->nodes(); }
  int edge_count() const { return static_cast<int>(this->arcs_.arcs.size() / 2); }
  /// Residual terminal capacity of node i: > 0 towards the source, < 0 towards the sink.
  Cap terminal_residual(int i) const {
    check_node(i, "terminal_residual");
    return this->tr_[static_cast<std::size_t>(i)];
  }

 private:
  void check_node(int i, const char* what) const {
    if (i < 0 || i >= node_count()) throw std::out_of_range(std::string("MaxFlow::") + what + ": node index");
  }
};

/// Max-flow / min-cut on a width × height image grid where every pixel has
/// the same neighbourhood (4- or 8-connected, all pixels within r px, ...):
/// the algorithm of MaxFlow, with the graph's structure implied by the
/// offsets instead of stored. Each pixel keeps one residual per neighbour
/// (both directions), in a row of its own, so a tree grows from a pixel by
/// reading one run of memory, and no lists are built: 8 bytes per slot for
/// double, 2 · #offsets slots a pixel rounded up to a power of two (28 of 32
/// for all pixels within 3 px), the grid padded by the largest offset
/// (MaxFlow: 16 bytes per arc in lists spread over the graph).
///
/// Pixels are numbered p = y · width + x. `offsets` lists each neighbour
/// pair once: (dx, dy) and (-dx, -dy) must not both appear; edge k of pixel p
/// joins p and the pixel at offset k, with a capacity each way. Terminal
/// capacities, reuse of the trees (maxflow(true)), epsilon and capacity
/// scaling are as in MaxFlow.
///
/// Example (4-connected):
///
///     GridMaxFlow<double> g(400, 300, {{1, 0}, {0, 1}});
///     g.add_tedge(p, cost_if_sink, cost_if_source);
///     if (x + 1 < 400) g.add_edge(p, 0, w, w);   // p and p + 1
///     g.maxflow();
template <class Cap>
class GridMaxFlow : public detail::BkMaxFlow<Cap, detail::GridArcs<Cap>> {
  using Base = detail::BkMaxFlow<Cap, detail::GridArcs<Cap>>;

 public:
  using Segment = typename Base::Segment;
  using Base::SINK;
  using Base::SOURCE;

  /// @param width, height  the grid (each >= 1)
  /// @param offsets  #K neighbour offsets (dx, dy), each pair of pixels once, none (0, 0)
  GridMaxFlow(int width, int height, const std::vector<std::pair<int, int>>& offsets)
      : width_(width), height_(height), offsets_(offsets) {
    if (width < 1 || height < 1) throw std::invalid_argument("GridMaxFlow: empty grid");
    if (offsets.empty()) throw std::invalid_argument("GridMaxFlow: no neighbour offsets");
    if (offsets.size() > (std::size_t{1} << 20)) throw std::length_error("GridMaxFlow: too many neighbour offsets");
    long long pad = 0;
    for (std::size_t k = 0; k < offsets.size(); ++k) {
      const auto [dx, dy] = offsets[k];
      if (dx == 0 && dy == 0) throw std::invalid_argument("GridMaxFlow: offset (0, 0)");
      for (std::size_t l = 0; l < offsets.size(); ++l)
        if (l != k && ((offsets[l].first == dx && offsets[l].second == dy) ||
                       (offsets[l].first == -dx && offsets[l].second == -dy)))
          throw std::invalid_argument("GridMaxFlow: an offset is listed twice (or with its negative)");
      pad = std::max({pad, std::llabs(static_cast<long long>(dx)), std::llabs(static_cast<long long>(dy))});
    }
    const int K = 2 * static_cast<int>(offsets.size());  // slot k: +offset k/2 (even), -offset (odd)
    int shift = 0;
    while ((1 << shift) < K) ++shift;
    // Every slot index (nodes << shift) must fit an int, and so every head.
    const long long most = std::numeric_limits<int>::max(), stride = width + 2 * pad, rows = height + 2 * pad;
    if (stride > most || rows > most || stride * rows > (most >> shift))
      throw std::length_error("GridMaxFlow: the grid has too many arcs for int indices");
    pad_ = static_cast<int>(pad);
    stride_ = static_cast<int>(stride);
    detail::GridArcs<Cap>& G = this->arcs_;
    G.shift = shift;
    G.K = K;
    G.delta.assign(std::size_t{1} << shift, 0);
    G.opposite.assign(std::size_t{1} << shift, 0);
    for (int k = 0; k < K; ++k) {
      const auto [dx, dy] = offsets[static_cast<std::size_t>(k / 2)];
      const int d = dy * stride_ + dx;
      G.delta[static_cast<std::size_t>(k)] = k % 2 ? -d : d;
      G.opposite[static_cast<std::size_t>(k)] = k ^ 1;
    }
    const std::size_t nodes = static_cast<std::size_t>(stride * rows);
    this->resize_nodes(nodes);
    G.r.assign(nodes << shift, Cap(0));
  }

  int width() const { return width_; }
  int height() const { return height_; }
  int pixel_count() const { return width_ * height_; }
  /// The neighbour offsets, as given.
  const std::vector<std::pair<int, int>>& offsets() const { return offsets_; }

  /// Terminal capacities of pixel p, as MaxFlow::add_tedge.
  void add_tedge(int p, Cap cap_source, Cap cap_sink) { this->add_terminal(node(p, "add_tedge"), cap_source, cap_sink); }

  /// Adds capacity between pixel p and its neighbour at offset k: cap from p
  /// to it, rev_cap back (both >= 0; additive). The neighbour must be on the
  /// grid. Added after a maxflow(), the flow is kept and the trees rebuilt.
  void add_edge(int p, int k, Cap cap, Cap rev_cap) {
    check_pixel(p, "add_edge");
    if (k < 0 || k >= static_cast<int>(offsets_.size())) throw std::out_of_range("GridMaxFlow::add_edge: offset index");
    const int x = p % width_, y = p / width_;
    const int qx = x + offsets_[static_cast<std::size_t>(k)].first, qy = y + offsets_[static_cast<std::size_t>(k)].second;
    if (qx < 0 || qy < 0 || qx >= width_ || qy >= height_) throw std::out_of_range("GridMaxFlow::add_edge: the neighbour is off the grid");
    const int i = node_at(x, y);
    if (!(cap >= 0) || !(rev_cap >= 0)) throw std::invalid_argument("GridMaxFlow::add_edge: negative or NaN capacity");
    this->structure_changes();
    detail::GridArcs<Cap>& G = this->arcs_;
    const int a = (i << G.shift) | (2 * k);
    Cap& forward = G.r[static_cast<std::size_t>(a)];
    Cap& backward = G.r[static_cast<std::size_t>(G.view().sister(a))];
    forward += cap;
    backward += rev_cap;
    this->note_scale(std::max(forward, backward));  // additive: the epsilon follows the sum
  }

  /// The side of pixel p in the minimum cut, as MaxFlow::what_segment.
  Segment what_segment(int p, Segment default_segment = SOURCE) const {
    return this->segment_of(node(p, "what_segment"), default_segment);
  }
  /// Marks pixel p as changed for the next maxflow(true) (add_tedge does so itself).
  void mark_node(int p) { this->mark(node(p, "mark_node")); }
  /// Residual terminal capacity of pixel p: > 0 towards the source, < 0 towards the sink.
  Cap terminal_residual(int p) const { return this->tr_[static_cast<std::size_t>(node(p, "terminal_residual"))]; }

  /// Sets every capacity to zero, for a new problem on the same grid (no memory is freed or taken).
  void clear() {
    const std::size_t nodes = this->nodes_.size();
    this->clear_core();
    this->resize_nodes(nodes);
    std::fill(this->arcs_.r.begin(), this->arcs_.r.end(), Cap(0));
  }

 private:
  void check_pixel(int p, const char* what) const {
    if (p < 0 || p >= pixel_count()) throw std::out_of_range(std::string("GridMaxFlow::") + what + ": pixel index");
  }
  int node_at(int x, int y) const { return (y + pad_) * stride_ + x + pad_; }
  int node(int p, const char* what) const {
    check_pixel(p, what);
    return node_at(p % width_, p / width_);
  }

  int width_, height_;
  std::vector<std::pair<int, int>> offsets_;
  int pad_ = 0, stride_ = 0;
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
// ---- end lpuppet/segment/maxflow.hpp ----

namespace lpuppet {

/// A pairwise term w · V(f_i, f_j) of the energy.
struct PairwiseTerm {
  int i = 0, j = 0;
  double weight = 0;  ///< >= 0
};

/// The Potts distance: 0 for equal labels, 1 otherwise.
struct Potts {
  double operator()(int a, int b) const { return a == b ? 0.0 : 1.0; }
};

/// Unary costs from a dense row-major array (not copied; it must outlive the use).
struct DenseUnary {
  const double* costs = nullptr;  ///< nodes by labels, row-major; +inf: label not allowed
  int labels = 0;
  double operator()(int node, int label) const {
    return costs[static_cast<std::size_t>(node) * static_cast<std::size_t>(labels) + static_cast<std::size_t>(label)];
  }
};

struct AlphaExpansionOptions {
  /// Starting labels, one per node; empty: each node's cheapest allowed label.
  /// A free node starting on a label it may not take starts on its cheapest one.
  std::vector<int> initial_labels;
  /// Empty, or one flag per node: only nodes with band[p] != 0 may change; the
  /// others keep their starting labels (their pairwise terms act as unary
  /// terms of the free nodes).
  std::vector<std::uint8_t> band;
  int max_cycles = 100;      ///< cycles over all labels, at most
  bool record_moves = false; ///< keep the label and energy after each move
  /// A move is taken when it lowers the energy by more than
  /// tolerance · (1 + |E|).
  double tolerance = 1e-12;
  /// Capacity scaling of the moves' max-flow (MaxFlow::set_capacity_scaling):
  /// < 0 automatic: factor 16 for a move when the nodes have 12 or more
  /// neighbours on average and at least a tenth of the move's nodes prefer α
  /// on their own (dense neighbourhoods with many weak terms, much flow to
  /// route: measured 1.5-2 times faster there, slower elsewhere); 0 off; > 1
  /// the factor.
  double capacity_scaling = -1;
};

struct AlphaExpansionResult {
  std::vector<int> labels;  ///< one per node
  double energy = 0;        ///< E(labels)
  int cycles = 0;           ///< cycles over the labels with at least one move solved
  int moves = 0;            ///< expansion moves solved (min cuts)
  int improving_moves = 0;  ///< moves that lowered the energy
  bool converged = false;   ///< no expansion move can lower the energy (within tolerance)
  std::vector<int> move_label;       ///< with record_moves: α of each solved move
  std::vector<double> move_energy;   ///< with record_moves: E after each solved move
};

/// α-expansion over `nodes` nodes and `labels` labels.
///
/// Unary: a functor double(int node, int label) (DenseUnary, a lambda, ...);
/// +inf marks a label the node may not take. Distance: a functor
/// double(int a, int b), a metric (V(a,a) = 0, symmetric, non-negative,
/// triangle inequality); for a non-metric the non-submodular part of a move
/// is dropped and only moves that lower the true energy are taken.
///
/// Example (a grid with Potts weights w):
///
///     std::vector<PairwiseTerm> edges = ...;          // (p, q, w)
///     AlphaExpansion ae(n, L, DenseUnary{costs.data(), L}, edges);
///     AlphaExpansionResult r = ae.minimize();
///
/// The object keeps the adjacency and the graph memory: call minimize()
/// again (after changing the costs behind the unary, or with set_unary) to
/// reuse them.
template <class Unary, class Distance = Potts>
class AlphaExpansion {
 public:
  /// @param nodes    number of nodes n
  /// @param labels   number of labels L
  /// @param unary    D_p(l), see the class comment
  /// @param edges    #E pairwise terms (i, j, w), 0 <= i, j < n, w >= 0; i == j ignored
  /// @param distance V(a, b)
  AlphaExpansion(int nodes, int labels, Unary unary, const std::vector<PairwiseTerm>& edges,
                 Distance distance = Distance())
      : n_(nodes), L_(labels), unary_(std::move(unary)), V_(std::move(distance)) {
    if (nodes < 0 || labels < 1) throw std::invalid_argument("AlphaExpansion: need nodes >= 0 and labels >= 1");
    // Adjacency (both directions), edges in input order per node.
    first_.assign(static_cast<std::size_t>(n_) + 1, 0);
    for (const PairwiseTerm& e : edges) {
      if (e.i < 0 || e.i >= n_ || e.j < 0 || e.j >= n_)
        throw std::out_of_range("AlphaExpansion: edge node index out of range");
      if (!(e.weight >= 0) || !std::isfinite(e.weight))
        throw std::invalid_argument("AlphaExpansion: edge weight must be finite and >= 0");
      if (e.i == e.j) continue;
      ++first_[static_cast<std::size_t>(e.i) + 1];
      ++first_[static_cast<std::size_t>(e.j) + 1];
    }
    for (std::size_t p = 0; p < static_cast<std::size_t>(n_); ++p) first_[p + 1] += first_[p];
    adj_.resize(static_cast<std::size_t>(first_.back()));
    std::vector<int> pos(first_.begin(), first_.end() - 1);
    for (const PairwiseTerm& e : edges) {
      if (e.i == e.j) continue;
      adj_[static_cast<std::size_t>(pos[static_cast<std::size_t>(e.i)]++)] = Neighbour{e.j, e.weight};
      adj_[static_cast<std::size_t>(pos[static_cast<std::size_t>(e.j)]++)] = Neighbour{e.i, e.weight};
    }
    local_.assign(static_cast<std::size_t>(n_), -1);
  }

  int nodes() const { return n_; }
  int labels() const { return L_; }
  const Unary& unary() const { return unary_; }
  void set_unary(Unary unary) { unary_ = std::move(unary); }
  const Distance& distance() const { return V_; }

  /// E(labels) = Σ_p D_p(l_p) + Σ_edges w V(l_i, l_j).
  /// @param labels  n labels in [0, L)
  double energy(const std::vector<int>& labels) const {
    check_labels(labels);
    double e = 0;
    for (int p = 0; p < n_; ++p) {
      const int a = labels[static_cast<std::size_t>(p)];
      e += unary_(p, a);
      for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k) {
        const Neighbour& nb = adj_[static_cast<std::size_t>(k)];
        if (nb.node > p) e += nb.weight * V_(a, labels[static_cast<std::size_t>(nb.node)]);
      }
    }
    return e;
  }

  /// Each node's cheapest allowed label (the lowest one among ties).
  std::vector<int> cheapest_labels() const {
    std::vector<int> f(static_cast<std::size_t>(n_), 0);
    for (int p = 0; p < n_; ++p) f[static_cast<std::size_t>(p)] = cheapest(p);
    return f;
  }

  /// Cycles α-expansion moves over the labels 0..L-1 until no move improves
  /// (or max_cycles). The move for α is skipped while it
  /// cannot improve: after it was tried, until another move changes a label
  /// at or next to a node that may take α (its binary problem is the same).
  AlphaExpansionResult minimize(const AlphaExpansionOptions& options = AlphaExpansionOptions()) {
    set_scaling(options.capacity_scaling);
    AlphaExpansionResult res;
    res.labels = start_labels(options);
    std::vector<int>& f = res.labels;
    if (!options.band.empty() && options.band.size() != static_cast<std::size_t>(n_))
      throw std::invalid_argument("AlphaExpansion::minimize: band needs one flag per node");
    free_.clear();
    for (int p = 0; p < n_; ++p)
      if (options.band.empty() || options.band[static_cast<std::size_t>(p)]) free_.push_back(p);
    // Labels each node may take in a move (free, finite cost), as bits.
    const bool track = L_ <= 64;
    if (track) {
      may_take_.assign(static_cast<std::size_t>(n_), 0);
      for (const int p : free_)
        for (int l = 0; l < L_; ++l)
          if (unary_(p, l) < std::numeric_limits<double>::infinity()) may_take_[static_cast<std::size_t>(p)] |= std::uint64_t(1) << l;
    }
    std::vector<std::uint8_t> dirty(static_cast<std::size_t>(L_), 1);
    double E = energy(f);
    auto any_dirty = [&] { return std::find(dirty.begin(), dirty.end(), std::uint8_t(1)) != dirty.end(); };
    for (int cycle = 0; cycle < options.max_cycles && any_dirty(); ++cycle) {
      for (int alpha = 0; alpha < L_; ++alpha) {
        if (!dirty[static_cast<std::size_t>(alpha)]) continue;
        const double tol = options.tolerance * (1 + (std::isfinite(E) ? std::abs(E) : 0.0));
        const double delta = expand_nodes(alpha, f, free_, tol);
        ++res.moves;
        if (delta < 0) {
          E += delta;
          ++res.improving_moves;
          // Moves whose problem the change touches may improve again.
          if (track) {
            std::uint64_t touched = 0;
            for (const int p : changed_) {
              touched |= may_take_[static_cast<std::size_t>(p)];
              for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k)
                touched |= may_take_[static_cast<std::size_t>(adj_[static_cast<std::size_t>(k)].node)];
            }
            for (int l = 0; l < L_; ++l)
              if (touched >> l & 1u) dirty[static_cast<std::size_t>(l)] = 1;
          } else {
            std::fill(dirty.begin(), dirty.end(), std::uint8_t(1));
          }
        }
        // After its own move α cannot improve (the new α-expansion
        // neighbourhood is part of the old one).
        dirty[static_cast<std::size_t>(alpha)] = 0;
        if (options.record_moves) {
          res.move_label.push_back(alpha);
          res.move_energy.push_back(E);
        }
      }
      res.cycles = cycle + 1;
    }
    res.converged = !any_dirty();
    res.energy = energy(f);
    return res;
  }

  /// One α-expansion move from `labels` over the nodes with band[p] != 0
  /// (all nodes when band is empty): labels is updated when the move lowers
  /// the energy by more than tolerance (capacity_scaling: as in the options).
  /// @return the change of energy (< 0 when taken, else 0)
  double expand(int alpha, std::vector<int>& labels, const std::vector<std::uint8_t>& band = {},
                double tolerance = 0, double capacity_scaling = -1) {
    if (alpha < 0 || alpha >= L_) throw std::out_of_range("AlphaExpansion::expand: label");
    check_labels(labels);
    set_scaling(capacity_scaling);
    std::vector<int> nodes;
    for (int p = 0; p < n_; ++p)
      if (band.empty() || band.at(static_cast<std::size_t>(p))) nodes.push_back(p);
    return expand_nodes(alpha, labels, nodes, tolerance);
  }

 private:
  struct Neighbour {
    int node;
    double weight;
  };

  void set_scaling(double factor) { scaling_ = factor; }

  void check_labels(const std::vector<int>& labels) const {
    if (labels.size() != static_cast<std::size_t>(n_))
      throw std::invalid_argument("AlphaExpansion: need one label per node");
    for (int l : labels)
      if (l < 0 || l >= L_) throw std::out_of_range("AlphaExpansion: label out of range");
  }

  int cheapest(int p) const {
    int best = -1;
    double best_cost = std::numeric_limits<double>::infinity();
    for (int l = 0; l < L_; ++l) {
      const double c = unary_(p, l);
      if (c < best_cost) {
        best_cost = c;
        best = l;
      }
    }
    if (best < 0) throw std::invalid_argument("AlphaExpansion: a node has no allowed label (all unary costs infinite)");
    return best;
  }

  std::vector<int> start_labels(const AlphaExpansionOptions& options) const {
    if (options.initial_labels.empty()) return cheapest_labels();
    std::vector<int> f = options.initial_labels;
    check_labels(f);
    const bool all_free = options.band.empty();
    for (int p = 0; p < n_; ++p) {
      const bool free = all_free || (static_cast<std::size_t>(p) < options.band.size() && options.band[static_cast<std::size_t>(p)]);
      if (free && !(unary_(p, f[static_cast<std::size_t>(p)]) < std::numeric_limits<double>::infinity()))
        f[static_cast<std::size_t>(p)] = cheapest(p);
    }
    return f;
  }

  // The α-expansion move over the candidate nodes: x_p = 0 keeps f_p
  // (source side), x_p = 1 takes α (sink side). Nodes that cannot change
  // (f_p = α, α not allowed, not a candidate) are constants; a pairwise term
  // with one of them is a unary term of the other node. A term between two
  // changing nodes, A = wV(a,b), B = wV(a,α), C = wV(α,b), D = 0, is
  // submodular for a metric (B + C >= A); it becomes an edge of capacity
  // (B + C - A) / 2 each way plus unary terms (Kolmogorov & Zabih 2004).
  double expand_nodes(int alpha, std::vector<int>& f, const std::vector<int>& candidates, double tol) {
    active_.clear();
    for (const int p : candidates) {
      if (f[static_cast<std::size_t>(p)] == alpha) continue;
      if (!(unary_(p, alpha) < std::numeric_limits<double>::infinity())) continue;
      local_[static_cast<std::size_t>(p)] = static_cast<int>(active_.size());
      active_.push_back(p);
    }
    const int m = static_cast<int>(active_.size());
    if (m == 0) return 0;
    graph_.clear();
    graph_.add_nodes(m);
    e0_.assign(static_cast<std::size_t>(m), 0.0);  // cost of keeping
    e1_.assign(static_cast<std::size_t>(m), 0.0);  // cost of taking α
    for (int u = 0; u < m; ++u) {
      const int p = active_[static_cast<std::size_t>(u)];
      const int a = f[static_cast<std::size_t>(p)];
      double k0 = unary_(p, a), k1 = unary_(p, alpha);
      for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k) {
        const Neighbour& nb = adj_[static_cast<std::size_t>(k)];
        const int q = nb.node, b = f[static_cast<std::size_t>(q)], v = local_[static_cast<std::size_t>(q)];
        if (v < 0) {
          k0 += nb.weight * V_(a, b);
          k1 += nb.weight * V_(alpha, b);
        } else if (v > u) {
          const double A = nb.weight * V_(a, b), B = nb.weight * V_(a, alpha), C = nb.weight * V_(alpha, b);
          double c = 0.5 * (B + C - A);
          if (!(c > 0)) c = 0;  // non-metric V: the non-submodular part is dropped
          k1 += C - A - c;
          e1_[static_cast<std::size_t>(v)] += B - A - c;
          if (c > 0) graph_.add_edge(u, v, c, c);
        }
      }
      e0_[static_cast<std::size_t>(u)] += k0;
      e1_[static_cast<std::size_t>(u)] += k1;
    }
    int prefer_alpha = 0;
    for (int u = 0; u < m; ++u) {
      const double k0 = e0_[static_cast<std::size_t>(u)], k1 = e1_[static_cast<std::size_t>(u)];
      const double lo = k0 < k1 ? k0 : k1;
      graph_.add_tedge(u, k1 - lo, k0 - lo);
      prefer_alpha += k1 < k0;
    }
    double factor = scaling_;
    if (factor < 0)
      factor = adj_.size() >= 12 * static_cast<std::size_t>(n_) && 10 * prefer_alpha >= m ? 16.0 : 0.0;
    graph_.set_capacity_scaling(factor, 1);
    graph_.maxflow();

    // The exact change of energy of the cut's move, from the nodes it switches.
    switched_.assign(static_cast<std::size_t>(m), 0);
    for (int u = 0; u < m; ++u)
      switched_[static_cast<std::size_t>(u)] = graph_.what_segment(u) == MaxFlow<double>::SINK ? 1 : 0;
    double delta = 0;
    for (int u = 0; u < m; ++u) {
      if (!switched_[static_cast<std::size_t>(u)]) continue;
      const int p = active_[static_cast<std::size_t>(u)];
      const int a = f[static_cast<std::size_t>(p)];
      delta += unary_(p, alpha) - unary_(p, a);
      for (int k = first_[static_cast<std::size_t>(p)]; k < first_[static_cast<std::size_t>(p) + 1]; ++k) {
        const Neighbour& nb = adj_[static_cast<std::size_t>(k)];
        const int q = nb.node, b = f[static_cast<std::size_t>(q)], v = local_[static_cast<std::size_t>(q)];
        if (v >= 0 && switched_[static_cast<std::size_t>(v)]) {
          if (v > u) delta += nb.weight * (V_(alpha, alpha) - V_(a, b));
        } else {
          delta += nb.weight * (V_(alpha, b) - V_(a, b));
        }
      }
    }
    const bool take = delta < -tol;
    changed_.clear();
    for (int u = 0; u < m; ++u) {
      const int p = active_[static_cast<std::size_t>(u)];
      local_[static_cast<std::size_t>(p)] = -1;
      if (take && switched_[static_cast<std::size_t>(u)]) {
        f[static_cast<std::size_t>(p)] = alpha;
        changed_.push_back(p);
      }
    }
    return take ? delta : 0.0;
  }

  int n_, L_;
  Unary unary_;
  Distance V_;
  std::vector<int> first_;      // node -> first neighbour; n + 1 entries
  std::vector<Neighbour> adj_;  // each pairwise term twice
  MaxFlow<double> graph_;
  double scaling_ = -1;         // capacity scaling option of the current call
  std::vector<int> local_;      // node -> graph node of the current move, or -1
  std::vector<int> active_;     // graph node -> node
  std::vector<int> free_;
  std::vector<double> e0_, e1_;
  std::vector<std::uint8_t> switched_;
  std::vector<int> changed_;              // nodes the last taken move switched
  std::vector<std::uint64_t> may_take_;   // per node: labels it may take, as bits
};

/// Minimises E by α-expansion; see AlphaExpansion.
/// @param nodes, labels  n and L
/// @param unary   D_p(l) functor, +inf where not allowed
/// @param edges   #E pairwise terms (i, j, w)
template <class Unary, class Distance = Potts>
AlphaExpansionResult alpha_expansion(int nodes, int labels, Unary unary, const std::vector<PairwiseTerm>& edges,
                                     const AlphaExpansionOptions& options = AlphaExpansionOptions(),
                                     Distance distance = Distance()) {
  AlphaExpansion<Unary, Distance> ae(nodes, labels, std::move(unary), edges, std::move(distance));
  return ae.minimize(options);
}

/// Nodes within `hops` edges of a label boundary (an edge whose ends have
/// different labels), as a band for AlphaExpansionOptions::band: the nodes
/// far from every boundary keep their labels.
/// @param nodes   n
/// @param labels  n labels
/// @param edges   #E pairwise terms (the weights are not used)
/// @param hops    >= 0; 0: only the ends of boundary edges
/// @return n flags
inline std::vector<std::uint8_t> boundary_band(int nodes, const std::vector<int>& labels,
                                               const std::vector<PairwiseTerm>& edges, int hops) {
  if (labels.size() != static_cast<std::size_t>(nodes)) throw std::invalid_argument("boundary_band: need one label per node");
  std::vector<std::uint8_t> band(static_cast<std::size_t>(nodes), 0);
  for (const PairwiseTerm& e : edges)
    if (labels[static_cast<std::size_t>(e.i)] != labels[static_cast<std::size_t>(e.j)])
      band[static_cast<std::size_t>(e.i)] = band[static_cast<std::size_t>(e.j)] = 1;
  for (int h = 0; h < hops; ++h) {
    std::vector<std::uint8_t> grown = band;
    for (const PairwiseTerm& e : edges) {
      if (band[static_cast<std::size_t>(e.i)]) grown[static_cast<std::size_t>(e.j)] = 1;
      if (band[static_cast<std::size_t>(e.j)]) grown[static_cast<std::size_t>(e.i)] = 1;
    }
    band.swap(grown);
  }
  return band;
}

}  // namespace lpuppet
// ---- end lpuppet/segment/alpha_expansion.hpp ----
// ---- begin lpuppet/segment/layers.hpp ----
/// @file layers.hpp
/// Hard segmentation of a target frame into the layers of a registered
/// puppet (paper §4.3, Eq. 11–14; docs/method.md §6): per layer a colour difference
/// and confidence (Eq. 12), a front-to-back unary cost (Eq. 11), a pairwise
/// term over all pixel pairs within 3 px that makes cuts cheap across colour
/// edges and contours (Eq. 13), and the energy of Eq. 14 minimised by
/// α-expansion (alpha_expansion.hpp) from the best unary label, over a narrow
/// band around the label boundaries.
///
/// Only character pixels (target mask ≥ 128) are labelled; background stays
/// −1. A character pixel that no layer reaches (every confidence 0) still gets
/// a label: it starts with the label of the nearest reached character pixel
/// and is always free in the graph cut.
///
/// Measured on generated characters registered at their true pose
/// (tests/segment/layers.cpp): 98.3–99.8 % of the character pixels right,
/// IoU ≥ 0.97 for most layers; what is lost is within a few px of the layer
/// boundaries, mostly outline pixels of a layer behind given to the one in
/// front (the windows of Eq. 12 blur the confidences over n px and Eq. 11
/// favours the nearer layer), and thin slivers of layers behind, which show
/// little but their outline, of the same colour as the front layer's (the
/// smallest back layers: IoU 0.77–0.82). Those slivers are lost to the
/// pairwise term at docs/method.md §6's w_pair = 7 (no colour edge separates two
/// outlines of one colour; see LayerSegmentationOptions::w_pair): with
/// w_pair = 1 they reach 0.93. The pairwise term helps when the
/// registration is off (outline pixels 0.74 right instead of 0.65 at
/// 3 px / 2° off); its contour factor does not help on these characters.
/// About 30 ms on one core for 300×400 px and 8 layers.
///
/// Conventions (docs/method.md §2): pixel centres at integer coordinates, colours in
/// [0, 1], a layer's reference points are its opaque pixels (alpha ≥ 128),
/// P(Θ, q) is the barycentric interpolation of the skinned mesh vertices
/// (global scale included), smaller depth is nearer the viewer.



namespace lpuppet {

/// Every constant of docs/method.md §6, with its default and the equation it is from.
struct LayerSegmentationOptions {
  // --- Eq. 12: difference and confidence --------------------------------
  /// n: a reference point of layer l counts for target pixel p when it lands
  /// within n px of p. [choice] The window is the (2n+1)² square around p
  /// (summed by integral images), not the disc ‖P(Θ,q) − p‖ ≤ n.
  int window = 5;
  /// [choice] σ (px) of a Gaussian weight g(dx) g(dy), g(d) = exp(−d²/(2σ²)),
  /// on the offset (dx, dy) from p of each point and empty of the window: the
  /// points that land at p count most ("p and its immediate surroundings",
  /// paper §4.3). 0 (or less): every point of the window alike, the mean of
  /// docs/method.md §6. With the plain mean a front layer (Eq. 11) takes the pixels
  /// of a layer behind it within about a pixel of its edge, and the thin
  /// slivers a back layer shows beside it. Measured at the true pose
  /// (tests/segment): pixel accuracy 0.985 → 0.989, the IoU of the smallest
  /// back layers 0.68 → 0.82 and 0.74 → 0.77, soft masks adding 3.5x → 2.6x
  /// the mislabelled area; at a pose off by ±3 px and ±2°, accuracy 0.968 →
  /// 0.965 (the reach is the same n, the weight nearer p). In the fit
  /// (bench_accuracy): label IoU +0.01 to +0.016 on every kind.
  double window_sigma = 1.5;
  /// [choice, from the paper's "correlating empty and non-empty pixels
  /// receive a maximum difference penalty"] A character pixel of the target
  /// that the posed opaque part of layer l does not cover counts, in the
  /// windows around it, as one point of l with the maximum difference 1.
  /// Without it (the plain mean of docs/method.md §6) a layer is fully confident up
  /// to n px outside its region, and the front-to-back unary (Eq. 11) lets a
  /// front layer bleed n px into the layers behind it (measured: pixel
  /// accuracy 0.88 instead of 0.985 at the true pose, tests/segment/layers.cpp).
  bool empty_penalty = true;

  // --- Eq. 11: unary ------------------------------------------------------
  double w_unary = 1.0;  ///< w_unary
  /// The front layers' confidence discounting the layers behind them (Eq. 11);
  /// false: E_u(p, l) = w_unary (1 − c_l(p)) (an ablation).
  bool front_priority = true;

  // --- Eq. 13: pairwise ---------------------------------------------------
  /// w_pair (docs/method.md §6: 7). It decides the thin slivers a layer behind shows
  /// beside the one in front, mostly its outline, of the front layer's
  /// outline colour: a cut through flat colour costs about 5 a pixel of its
  /// length at 7, while the unary gains at most w_unary a pixel, so the front
  /// layer takes them. Measured at the true pose (tests/segment/layers.cpp):
  /// the smallest back layers' IoU 0.77 at 7, 0.93 at 1, outline pixels 0.91
  /// → 0.96 right; at a pose 3 px / 2° off the outlines lose (0.73 → 0.68).
  /// In the fit (bench_accuracy, method w-pair-1): label IoU +0.008 to +0.044
  /// on every kind and low-texture 2.25 → 1.42 px, articulated 0.59 → 0.63.
  double w_pair = 7.0;
  double sigma_c = 0.5;      ///< σ_c, on colour differences in [0, 1]
  double sigma_e = 1.0;      ///< σ_e, px
  double sigma_d = 1.0;      ///< σ_d, on the contour probability C in [0, 1]
  double pair_radius = 3.0;  ///< pixels within this distance (px, Euclidean) are neighbours (Eq. 13–14)
  /// The contour factor exp(−max(C(p), C(q))²/σ_d²) of Eq. 13; false: 1 (an ablation).
  bool contour_aware = true;
  /// Pairs whose weight is below min_pair_weight · w_pair are left out of the
  /// graph (0: none; the pairs at 3 px weigh w_pair e⁻⁹, about 1e-4 w_pair).
  double min_pair_weight = 0.0;

  // --- C, the contour probability of Eq. 13 (docs/method.md §6) -------------------
  /// Canny (Canny 1986) hysteresis thresholds: these percentiles of the L2
  /// Sobel gradient magnitude of the 8-bit colour target (strongest channel)
  /// over its character pixels where the gradient is non-zero [choice].
  double canny_low_percentile = 0.5;
  double canny_high_percentile = 0.8;
  double contour_blur = 1.0;  ///< σ of the Gaussian blur of the edge map, px (the paper: 1 px)

  // --- narrow band (docs/method.md §6) ---------------------------------------------
  /// Only pixels within band_radius px of a boundary of the starting labels
  /// (the best unary label per pixel; a boundary pixel has a neighbour of
  /// Eq. 13 with another label), or whose label is uncertain, or that no
  /// layer reaches, may change in the graph cut; the others keep their
  /// starting label. false: every character pixel is free.
  bool narrow_band = true;
  /// [choice] n, the reach of the window of Eq. 12 (on the test characters
  /// the labels are the same as with every pixel free).
  double band_radius = 5.0;
  /// A pixel is uncertain when the second-best unary cost is less than this
  /// far (in units of w_unary) above the best one.
  double certain_gap = 0.5;

  /// [choice, for speed] A pixel reached by some layer may only take the
  /// layers that reach it (c_l(p) > 0: the others cost the maximum unary
  /// w_unary) and the starting labels within band_radius px (a square), so
  /// that a part of a layer its puppet layer does not cover (disoccluded,
  /// still to be textured, docs/method.md §7.7) can still be labelled with it.
  /// Unreached pixels may take any layer. Each expansion move then holds only
  /// the pixels near its layer. Needs at most 64 layers (else ignored).
  bool restrict_labels = true;

  int max_cycles = 20;  ///< α-expansion cycles over the labels, at most
};

/// What segment_layers computes. Images are the target's size W×H.
struct LayerSegmentation {
  LabelImage labels;                ///< the layer index per character pixel, −1 for background
  LabelImage initial;               ///< the starting labels (best unary, unreached pixels filled), −1 background
  /// Per layer: c_l(p) = 1 − the difference of Eq. 12, 0 where no point of
  /// the layer lands within n px, and 0 on the background.
  std::vector<ImageF> confidence;
  ImageF contour;                   ///< C(p) in [0, 1]
  std::vector<int> front_to_back;   ///< layer indices, nearest first (the order of Eq. 11)
  Mask free;                        ///< 255 where the graph cut could change the label
  double energy = 0;                ///< E(labels) of Eq. 14
  double initial_energy = 0;        ///< E(initial)
  int character_pixels = 0;
  int free_pixels = 0;
  int graph_nodes = 0;              ///< nodes of the α-expansion (free pixels and their fixed neighbours)
  int graph_edges = 0;
  int moves = 0;                    ///< expansion moves solved
  bool converged = false;
  double seconds = 0;               ///< wall time of segment_layers
  double seconds_terms = 0;         ///< of which: confidences and contour probability
  double seconds_graph = 0;         ///< starting labels, band, pairwise weights
  double seconds_cut = 0;           ///< α-expansion
};

namespace detail {
namespace segment {

/// Layers nearest first: depth ascending; among equal depths the later index
/// first (the renderer draws it last, on top).
inline std::vector<int> front_to_back(const Puppet& puppet) {
  std::vector<int> order = puppet.back_to_front();
  std::reverse(order.begin(), order.end());
  return order;
}

inline void check_target(const ImageF& rgb, const Mask& mask, const char* who) {
  if (rgb.empty() || rgb.channels != 3) throw std::invalid_argument(std::string(who) + ": the target must be RGB");
  if (mask.width != rgb.width || mask.height != rgb.height || mask.channels != 1)
    throw std::invalid_argument(std::string(who) + ": the target mask must be W×H×1 like the frame");
}

/// Calls visit(x, y, px, py) for every opaque reference pixel (x, y) of the
/// layer covered by its mesh, with (px, py) = P(Θ, (x, y)) from the posed
/// vertices (the affine map of the face holding the pixel).
template <class Visit>
void for_each_posed_pixel(const Layer& layer, const Eigen::MatrixX2d& posed, Visit&& visit) {
  const int W = layer.alpha.width, H = layer.alpha.height;
  if (W <= 0 || H <= 0) return;
  Mask seen(W, H, 1, 0);
  const Eigen::MatrixX2d& R = layer.mesh.V;
  for (int f = 0; f < layer.mesh.face_count(); ++f) {
    const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
    const Vec2d a = R.row(i).transpose(), b = R.row(j).transpose(), c = R.row(k).transpose();
    const Vec2d pa = posed.row(i).transpose(), pb = posed.row(j).transpose(), pc = posed.row(k).transpose();
    lpuppet::detail::rasterize_triangle(a, b, c, W, H, [&](int x, int y, double l0, double l1, double l2) {
      std::uint8_t& s = seen(x, y);
      if (s) return;
      s = 1;
      if (layer.alpha(x, y) < 128) return;
      const Vec2d p = l0 * pa + l1 * pb + l2 * pc;
      visit(x, y, p.x(), p.y());
    });
  }
}

/// Calls visit(x, y, rx, ry) for every target pixel (x, y) of a W×H frame
/// covered by the layer's posed mesh (the first face that covers it), with
/// (rx, ry) = P⁻¹(Θ, (x, y)), the reference point on the layer.
template <class Visit>
void for_each_covered_pixel(const Layer& layer, const Eigen::MatrixX2d& posed, int W, int H, Visit&& visit) {
  if (W <= 0 || H <= 0) return;
  Mask seen(W, H, 1, 0);
  const Eigen::MatrixX2d& R = layer.mesh.V;
  for (int f = 0; f < layer.mesh.face_count(); ++f) {
    const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
    const Vec2d a = posed.row(i).transpose(), b = posed.row(j).transpose(), c = posed.row(k).transpose();
    const Vec2d ra = R.row(i).transpose(), rb = R.row(j).transpose(), rc = R.row(k).transpose();
    lpuppet::detail::rasterize_triangle(a, b, c, W, H, [&](int x, int y, double l0, double l1, double l2) {
      std::uint8_t& s = seen(x, y);
      if (s) return;
      s = 1;
      const Vec2d r = l0 * ra + l1 * rb + l2 * rc;
      visit(x, y, r.x(), r.y());
    });
  }
}

/// Whether a reference point lies on the opaque part of the layer (bilinear alpha ≥ 128).
inline bool opaque_at(const Layer& layer, double rx, double ry) {
  if (rx < -0.5 || ry < -0.5 || rx > layer.alpha.width - 0.5 || ry > layer.alpha.height - 0.5) return false;
  double a;
  sample_bilinear<double>(layer.alpha, rx, ry, &a);
  return a >= 127.5;
}

/// Window sums by an integral image: out(x, y) = Σ of in over the (2n+1)²
/// square around (x, y) clipped to [x0, x1] × [y0, y1] (the region where `in`
/// may be non-zero), for (x, y) in that region grown by n.
struct BoxSum {
  std::vector<double> integral;
  int x0 = 0, y0 = 0, w = 0, h = 0;  // region of `in`

  /// @param get  double(x, y) for x in [x0, x1], y in [y0, y1]
  template <class Get>
  void build(int rx0, int ry0, int rx1, int ry1, Get&& get) {
    x0 = rx0;
    y0 = ry0;
    w = rx1 - rx0 + 1;
    h = ry1 - ry0 + 1;
    integral.assign(static_cast<std::size_t>(w + 1) * static_cast<std::size_t>(h + 1), 0.0);
    for (int y = 0; y < h; ++y) {
      double row = 0;
      double* dst = integral.data() + static_cast<std::size_t>(y + 1) * (w + 1);
      const double* up = dst - (w + 1);
      for (int x = 0; x < w; ++x) {
        row += get(x0 + x, y0 + y);
        dst[x + 1] = up[x + 1] + row;
      }
    }
  }
  /// Σ over [xa, xb] × [ya, yb] (clipped to the region).
  double sum(int xa, int ya, int xb, int yb) const {
    xa = std::max(xa - x0, 0);
    ya = std::max(ya - y0, 0);
    xb = std::min(xb - x0, w - 1);
    yb = std::min(yb - y0, h - 1);
    if (xa > xb || ya > yb) return 0.0;
    const std::size_t W1 = static_cast<std::size_t>(w + 1);
    return integral[(yb + 1) * W1 + (xb + 1)] - integral[ya * W1 + (xb + 1)] - integral[(yb + 1) * W1 + xa] +
           integral[ya * W1 + xa];
  }
};

/// Window sums weighted by a Gaussian of the offset: out(x, y) = Σ over the
/// (2n+1)² square around (x, y) of g(dx) g(dy) in(x + dx, y + dy),
/// g(d) = exp(−d²/(2σ²)), `in` zero outside [x0, x1] × [y0, y1]; separable,
/// for (x, y) in that region.
struct GaussianWindowSum {
  std::vector<double> kernel, in, rows, cols;
  int x0 = 0, y0 = 0, w = 0, h = 0, n = 0;

  template <class Get>
  void build(int rx0, int ry0, int rx1, int ry1, int radius, double sigma, Get&& get) {
    x0 = rx0;
    y0 = ry0;
    w = rx1 - rx0 + 1;
    h = ry1 - ry0 + 1;
    n = radius;
    kernel.resize(static_cast<std::size_t>(2 * n + 1));
    for (int d = -n; d <= n; ++d) kernel[static_cast<std::size_t>(d + n)] = std::exp(-0.5 * d * d / (sigma * sigma));
    const std::size_t size = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
    in.resize(size);
    rows.assign(size, 0.0);
    cols.assign(size, 0.0);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) in[static_cast<std::size_t>(y) * w + x] = get(x0 + x, y0 + y);
    for (int y = 0; y < h; ++y) {
      const double* src = in.data() + static_cast<std::size_t>(y) * w;
      double* dst = rows.data() + static_cast<std::size_t>(y) * w;
      for (int x = 0; x < w; ++x) {
        double acc = 0;
        for (int d = std::max(-n, -x); d <= std::min(n, w - 1 - x); ++d)
          acc += kernel[static_cast<std::size_t>(d + n)] * src[x + d];
        dst[x] = acc;
      }
    }
    for (int y = 0; y < h; ++y) {
      double* dst = cols.data() + static_cast<std::size_t>(y) * w;
      for (int d = std::max(-n, -y); d <= std::min(n, h - 1 - y); ++d) {
        const double k = kernel[static_cast<std::size_t>(d + n)];
        const double* src = rows.data() + static_cast<std::size_t>(y + d) * w;
        for (int x = 0; x < w; ++x) dst[x] += k * src[x];
      }
    }
  }
  /// The weighted sum around (x, y), a pixel of the region.
  double at(int x, int y) const { return cols[static_cast<std::size_t>(y - y0) * w + (x - x0)]; }
};

/// One character pixel's neighbours: the offsets (dx, dy) with 0 < dx² + dy² ≤ r²,
/// the half (dy > 0, or dy = 0 and dx > 0) that lists each pair once.
inline std::vector<std::array<int, 2>> half_disc(double radius) {
  std::vector<std::array<int, 2>> out;
  const int r = static_cast<int>(std::floor(radius + 1e-9));
  for (int dy = 0; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx) {
      if (dy == 0 && dx <= 0) continue;
      if (dx * dx + dy * dy <= radius * radius + 1e-9) out.push_back({dx, dy});
    }
  return out;
}

/// E_u(p, l) of Eq. 11 for every layer at pixel index i (see unary_costs).
/// @param out  #layers values
inline void unary_at(const std::vector<ImageF>& confidence, const std::vector<int>& front_to_back, std::size_t i,
                     double w_unary, bool front_priority, float* out) {
  double acc = 0;
  for (int l : front_to_back) {
    const double c = confidence[static_cast<std::size_t>(l)].data[i];
    out[l] = static_cast<float>(w_unary * (1.0 - (1.0 - std::clamp(acc, 0.0, 1.0)) * c));
    if (front_priority) acc += c;
  }
}

}  // namespace segment
}  // namespace detail

/// Per layer, the confidence c_l(p) = 1 − difference of Eq. 12 over the
/// target: the mean, over the opaque reference points q of layer l whose
/// P(Θ, q) lands (rounded) within the (2n+1)² window of p, of
///   d(q) = m ‖I_l(q) − f(P(Θ,q))‖/√3 + (1 − m),
/// m the target mask at P(Θ, q) (bilinear, in [0, 1]: a point landing off the
/// character has the maximum difference 1), f sampled bilinearly; points
/// landing off the frame are skipped. With options.empty_penalty, a
/// character pixel that the posed opaque part of l does not cover (and no
/// point of l lands on) counts as one point with d = 1.
/// c_l = 0 where no point of l lands within the window and on the
/// background (mask < 128). Each point's d is
/// splatted into per-layer sum and count images, then box-filtered (or, with
/// options.window_sigma > 0, filtered by the truncated Gaussian: a weighted
/// mean).
/// @param rgb   W×H×3 target, [0, 1]
/// @param mask  W×H target character mask (≥ 128: character)
/// @return one W×H×1 image per layer
inline std::vector<ImageF> layer_confidences(const Puppet& puppet, const Pose& pose, const ImageF& rgb,
                                             const Mask& mask, const LayerSegmentationOptions& options = {}) {
  detail::segment::check_target(rgb, mask, "layer_confidences");
  if (!pose.fits(puppet)) throw std::invalid_argument("layer_confidences: the pose does not fit the puppet");
  if (options.window < 0) throw std::invalid_argument("layer_confidences: negative window");
  const int W = rgb.width, H = rgb.height, n = options.window;
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
  std::vector<ImageF> out;
  out.reserve(puppet.layers.size());
  std::vector<float> sum(static_cast<std::size_t>(W) * H), cnt(static_cast<std::size_t>(W) * H);
  detail::segment::BoxSum box_sum, box_cnt;
  detail::segment::GaussianWindowSum gauss_sum, gauss_cnt;
  const double inv_sqrt3 = 1.0 / std::sqrt(3.0);
  // Coverage of the target by each layer's posed opaque part (for the empties).
  std::vector<std::uint8_t> covered;
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    ImageF conf(W, H, 1, 0.f);
    std::fill(sum.begin(), sum.end(), 0.f);
    std::fill(cnt.begin(), cnt.end(), 0.f);
    int bx0 = W, by0 = H, bx1 = -1, by1 = -1;
    detail::segment::for_each_posed_pixel(layer, posed[static_cast<std::size_t>(l)],
                                          [&](int x, int y, double px, double py) {
      const int ix = static_cast<int>(std::lround(px)), iy = static_cast<int>(std::lround(py));
      if (ix < 0 || iy < 0 || ix >= W || iy >= H) return;
      double m;
      sample_bilinear<double>(mask, px, py, &m);
      m = std::clamp(m / 255.0, 0.0, 1.0);
      double d = 1.0;
      if (m > 0) {
        double f[3];
        sample_bilinear<double>(rgb, px, py, f);
        const float* I = layer.texture.pixel(x, y);
        const double e0 = I[0] - f[0], e1 = I[1] - f[1], e2 = I[2] - f[2];
        d = m * std::min(1.0, std::sqrt(e0 * e0 + e1 * e1 + e2 * e2) * inv_sqrt3) + (1.0 - m);
      }
      const std::size_t i = static_cast<std::size_t>(iy) * W + ix;
      sum[i] += static_cast<float>(d);
      cnt[i] += 1.f;
      bx0 = std::min(bx0, ix);
      by0 = std::min(by0, iy);
      bx1 = std::max(bx1, ix);
      by1 = std::max(by1, iy);
    });
    if (bx1 >= 0) {
      // Windows that see a point of l are centred within n of the landing
      // box; they reach 2n beyond it, where the empties are counted.
      const int ex0 = std::max(0, bx0 - n), ey0 = std::max(0, by0 - n);
      const int ex1 = std::min(W - 1, bx1 + n), ey1 = std::min(H - 1, by1 + n);
      const int rx0 = std::max(0, bx0 - 2 * n), ry0 = std::max(0, by0 - 2 * n);
      const int rx1 = std::min(W - 1, bx1 + 2 * n), ry1 = std::min(H - 1, by1 + 2 * n);
      if (options.empty_penalty) {
        // By the posed mesh, so that the holes of the splatting are not empties.
        covered.assign(static_cast<std::size_t>(W) * H, 0);
        detail::segment::for_each_covered_pixel(layer, posed[static_cast<std::size_t>(l)], W, H,
                                                [&](int x, int y, double rx, double ry) {
          if (detail::segment::opaque_at(layer, rx, ry)) covered[static_cast<std::size_t>(y) * W + x] = 1;
        });
        for (int y = ry0; y <= ry1; ++y)
          for (int x = rx0; x <= rx1; ++x) {
            const std::size_t i = static_cast<std::size_t>(y) * W + x;
            if (cnt[i] == 0.f && !covered[i] && mask.data[i] >= 128) {
              sum[i] = 1.f;
              cnt[i] = 1.f;
            }
          }
      }
      auto sum_at = [&](int x, int y) { return double(sum[static_cast<std::size_t>(y) * W + x]); };
      auto cnt_at = [&](int x, int y) { return double(cnt[static_cast<std::size_t>(y) * W + x]); };
      const bool weighted = options.window_sigma > 0;
      if (weighted) {
        gauss_sum.build(rx0, ry0, rx1, ry1, n, options.window_sigma, sum_at);
        gauss_cnt.build(rx0, ry0, rx1, ry1, n, options.window_sigma, cnt_at);
      } else {
        box_sum.build(rx0, ry0, rx1, ry1, sum_at);
        box_cnt.build(rx0, ry0, rx1, ry1, cnt_at);
      }
      // A window with empties but no point of l has the mean 1: c = 0 as required.
      for (int y = ey0; y <= ey1; ++y)
        for (int x = ex0; x <= ex1; ++x) {
          if (mask(x, y) < 128) continue;
          const double c = weighted ? gauss_cnt.at(x, y) : box_cnt.sum(x - n, y - n, x + n, y + n);
          if (c <= 0) continue;
          const double s = weighted ? gauss_sum.at(x, y) : box_sum.sum(x - n, y - n, x + n, y + n);
          conf(x, y) = static_cast<float>(std::clamp(1.0 - s / c, 0.0, 1.0));
        }
    }
    out.push_back(std::move(conf));
  }
  return out;
}

/// The contour probability C of Eq. 13: Canny edges (OpenCV, L2 gradient,
/// 3×3 Sobel; on the colour image, the gradient of the strongest channel) of
/// the target composited over black by the mask, with the hysteresis
/// thresholds at the given percentiles of the non-zero gradient magnitudes
/// over the character pixels, blurred by a Gaussian of
/// σ = contour_blur px and scaled to [0, 1] by its maximum. 0 everywhere when
/// there is no edge.
inline ImageF contour_probability(const ImageF& rgb, const Mask& mask, const LayerSegmentationOptions& options = {}) {
  detail::segment::check_target(rgb, mask, "contour_probability");
  const int W = rgb.width, H = rgb.height;
  ImageF out(W, H, 1, 0.f);
  // Work on the character's box grown past the reach of the Sobel, Canny and
  // blur kernels (the composite is black, so constant, outside it).
  int x0 = W, y0 = H, x1 = -1, y1 = -1;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (mask(x, y) > 0) {
        x0 = std::min(x0, x);
        x1 = std::max(x1, x);
        y0 = std::min(y0, y);
        y1 = std::max(y1, y);
      }
  if (x1 < 0) return out;
  const int margin = 4 + static_cast<int>(std::ceil(3 * std::max(0.0, options.contour_blur)));
  x0 = std::max(0, x0 - margin);
  y0 = std::max(0, y0 - margin);
  x1 = std::min(W - 1, x1 + margin);
  y1 = std::min(H - 1, y1 + margin);
  const int w = x1 - x0 + 1, h = y1 - y0 + 1;
  cv::Mat img(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y) {
    std::uint8_t* row = img.ptr<std::uint8_t>(y);
    for (int x = 0; x < w; ++x) {
      const float* c = rgb.pixel(x0 + x, y0 + y);
      const double m = mask(x0 + x, y0 + y) / 255.0;
      for (int ch = 0; ch < 3; ++ch)
        row[3 * x + ch] = static_cast<std::uint8_t>(std::lround(std::clamp(c[ch] * m, 0.0, 1.0) * 255.0));
    }
  }
  // The gradient Canny uses on a colour image: per pixel the channel with the
  // largest L2 Sobel magnitude.
  cv::Mat gx, gy;
  cv::Sobel(img, gx, CV_16S, 1, 0, 3);
  cv::Sobel(img, gy, CV_16S, 0, 1, 3);
  std::vector<float> mags;
  for (int y = 0; y < h; ++y) {
    const std::int16_t* ax = gx.ptr<std::int16_t>(y);
    const std::int16_t* ay = gy.ptr<std::int16_t>(y);
    for (int x = 0; x < w; ++x) {
      if (mask(x0 + x, y0 + y) < 128) continue;
      int m = 0;
      for (int ch = 0; ch < 3; ++ch)
        m = std::max(m, int(ax[3 * x + ch]) * ax[3 * x + ch] + int(ay[3 * x + ch]) * ay[3 * x + ch]);
      if (m > 0) mags.push_back(std::sqrt(static_cast<float>(m)));
    }
  }
  if (mags.empty()) return out;
  auto percentile = [&](double q) {
    const std::size_t k = std::min(mags.size() - 1, static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * (mags.size() - 1)));
    std::nth_element(mags.begin(), mags.begin() + static_cast<std::ptrdiff_t>(k), mags.end());
    return static_cast<double>(mags[k]);
  };
  const double lo = percentile(options.canny_low_percentile);
  const double hi = std::max(lo, percentile(options.canny_high_percentile));
  cv::Mat edges, blurred;
  cv::Canny(img, edges, lo, hi, 3, true);
  edges.convertTo(blurred, CV_32F, 1.0 / 255.0);
  if (options.contour_blur > 0) cv::GaussianBlur(blurred, blurred, cv::Size(0, 0), options.contour_blur);
  double maxv = 0;
  cv::minMaxLoc(blurred, nullptr, &maxv);
  if (!(maxv > 0)) return out;
  for (int y = 0; y < h; ++y) {
    const float* row = blurred.ptr<float>(y);
    for (int x = 0; x < w; ++x) out(x0 + x, y0 + y) = static_cast<float>(std::clamp(row[x] / maxv, 0.0, 1.0));
  }
  return out;
}

/// The unary costs of Eq. 11, front layer first:
///   E_u(p, l_j) = w_unary (1 − (1 − clamp(Σ_{k<j} c_{l_k}(p), 0, 1)) c_{l_j}(p));
/// without front_priority the sum is left out: w_unary (1 − c_{l_j}(p)).
/// @param confidence     per layer, W×H (layer_confidences)
/// @param front_to_back  the layer indices, nearest first
/// @return W×H×#layers, 0 on the background
inline ImageF unary_costs(const std::vector<ImageF>& confidence, const std::vector<int>& front_to_back,
                          const Mask& mask, double w_unary = 1.0, bool front_priority = true) {
  const int L = static_cast<int>(confidence.size());
  if (L == 0 || static_cast<int>(front_to_back.size()) != L)
    throw std::invalid_argument("unary_costs: need one confidence image per layer and every layer in the order");
  const int W = mask.width, H = mask.height;
  for (const ImageF& c : confidence)
    if (c.width != W || c.height != H) throw std::invalid_argument("unary_costs: confidence and mask sizes differ");
  ImageF out(W, H, L, 0.f);
  for (std::size_t i = 0; i < mask.data.size(); ++i)
    if (mask.data[i] >= 128)
      detail::segment::unary_at(confidence, front_to_back, i, w_unary, front_priority,
                                out.data.data() + i * static_cast<std::size_t>(L));
  return out;
}

/// The pairwise weight of Eq. 13 for target pixels p = (px, py), q = (qx, qy):
///   w_pair exp(−‖f(p) − f(q)‖²/σ_c²) exp(−‖p − q‖²/σ_e²) exp(−max(C(p), C(q))²/σ_d²),
/// paid when their labels differ (the last factor is 1 without contour_aware).
inline double pair_weight(const ImageF& rgb, const ImageF& contour, int px, int py, int qx, int qy,
                          const LayerSegmentationOptions& o = {}) {
  const float* a = rgb.pixel(px, py);
  const float* b = rgb.pixel(qx, qy);
  const double d0 = a[0] - b[0], d1 = a[1] - b[1], d2 = a[2] - b[2];
  const double dc2 = d0 * d0 + d1 * d1 + d2 * d2;
  const double de2 = double(px - qx) * (px - qx) + double(py - qy) * (py - qy);
  double e = dc2 / (o.sigma_c * o.sigma_c) + de2 / (o.sigma_e * o.sigma_e);
  if (o.contour_aware) {
    const double c = std::max(contour(px, py), contour(qx, qy));
    e += c * c / (o.sigma_d * o.sigma_d);
  }
  return o.w_pair * std::exp(-e);
}

/// E(L) of Eq. 14 for any labelling of the character pixels: Σ_p E_u(p, L(p))
/// + Σ over the pairs within pair_radius with different labels of Eq. 13.
/// @param seg     a segmentation of the frame (its confidences, layer order and
///                contour are used; options as for it)
/// @param rgb     the target it was computed from
/// @param labels  W×H, a layer index on every pixel seg labels, ignored elsewhere
inline double layer_energy(const LayerSegmentation& seg, const ImageF& rgb, const LabelImage& labels,
                           const LayerSegmentationOptions& options = {}) {
  const int W = seg.labels.width, H = seg.labels.height, L = static_cast<int>(seg.confidence.size());
  if (labels.width != W || labels.height != H || rgb.width != W || rgb.height != H)
    throw std::invalid_argument("layer_energy: sizes differ");
  const std::vector<std::array<int, 2>> offsets = detail::segment::half_disc(options.pair_radius);
  std::vector<float> u(static_cast<std::size_t>(L));
  double e = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (seg.labels(x, y) < 0) continue;
      const int a = labels(x, y);
      if (a < 0 || a >= L) throw std::invalid_argument("layer_energy: a character pixel has no layer label");
      detail::segment::unary_at(seg.confidence, seg.front_to_back, static_cast<std::size_t>(y) * W + x,
                                options.w_unary, options.front_priority, u.data());
      e += u[static_cast<std::size_t>(a)];
      for (const auto& o : offsets) {
        const int qx = x + o[0], qy = y + o[1];
        if (!seg.labels.contains(qx, qy) || seg.labels(qx, qy) < 0 || labels(qx, qy) == a) continue;
        e += pair_weight(rgb, seg.contour, x, y, qx, qy, options);
      }
    }
  return e;
}

/// Segments the character pixels of a target frame into the layers of a
/// puppet registered at `pose` (docs/method.md §6): confidences (Eq. 12), unary costs
/// (Eq. 11), contour probability and pairwise weights (Eq. 13), then
/// α-expansion on the energy of Eq. 14 from the best unary label, with the
/// narrow band of the options.
/// @param puppet  a built puppet
/// @param pose    its pose in the frame (must fit)
/// @param rgb     W×H×3 frame, colours in [0, 1]
/// @param mask    W×H character mask (≥ 128: character; the rest is background)
inline LayerSegmentation segment_layers(const Puppet& puppet, const Pose& pose, const ImageF& rgb, const Mask& mask,
                                        const LayerSegmentationOptions& options = {}) {
  const auto t0 = std::chrono::steady_clock::now();
  detail::segment::check_target(rgb, mask, "segment_layers");
  if (puppet.layer_count() == 0) throw std::invalid_argument("segment_layers: the puppet has no layer");
  const int W = rgb.width, H = rgb.height, L = puppet.layer_count();
  const std::size_t N = static_cast<std::size_t>(W) * H;
  LayerSegmentation seg;
  seg.front_to_back = detail::segment::front_to_back(puppet);
  seg.confidence = layer_confidences(puppet, pose, rgb, mask, options);
  seg.contour = options.contour_aware ? contour_probability(rgb, mask, options) : ImageF(W, H, 1, 0.f);
  seg.labels = LabelImage(W, H, 1, -1);
  seg.free = Mask(W, H, 1, 0);
  const auto t1 = std::chrono::steady_clock::now();
  std::vector<float> ubuf(static_cast<std::size_t>(L));  // E_u(p, ·) of one pixel
  // The character's bounding box: every loop below stays inside it.
  int cx0 = W, cy0 = H, cx1 = -1, cy1 = -1;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (mask(x, y) >= 128) {
        cx0 = std::min(cx0, x);
        cx1 = std::max(cx1, x);
        cy0 = std::min(cy0, y);
        cy1 = std::max(cy1, y);
      }

  // Starting labels: the best unary among the layers that reach the pixel
  // (ties: the nearer layer); how certain it is.
  LabelImage& init = seg.initial;
  init = LabelImage(W, H, 1, -1);
  std::vector<std::uint8_t> uncertain(N, 0), unreached(N, 0);
  const bool restrict = options.restrict_labels && L <= 64;
  std::vector<std::uint64_t> allowed;  // with restrict: per pixel, the labels it may take
  std::vector<int> queue;
  bool any_unreached = false;
  for (int y = cy0; y <= cy1; ++y)
    for (int x = cx0; x <= cx1; ++x) {
      if (mask(x, y) < 128) continue;
      ++seg.character_pixels;
      const std::size_t i = static_cast<std::size_t>(y) * W + x;
      bool reached = false;
      for (int l = 0; l < L; ++l) reached = reached || seg.confidence[static_cast<std::size_t>(l)](x, y) > 0.f;
      if (!reached) {
        unreached[i] = 1;
        any_unreached = true;
        continue;
      }
      // The best among the layers that reach p (ties: the nearer).
      detail::segment::unary_at(seg.confidence, seg.front_to_back, i, options.w_unary, options.front_priority,
                                ubuf.data());
      const float* u = ubuf.data();
      int best = -1;
      double b1 = std::numeric_limits<double>::infinity();
      for (int l : seg.front_to_back)
        if (u[l] < b1 && seg.confidence[static_cast<std::size_t>(l)](x, y) > 0.f) {
          b1 = u[l];
          best = l;
        }
      init(x, y) = best;
      queue.push_back(static_cast<int>(i));
    }
  // Unreached pixels: the label of the nearest reached pixel (breadth first,
  // 8-neighbours, through the whole frame); none reached: the nearest layer.
  if (any_unreached) {
    LabelImage fill = init;
    for (std::size_t k = 0; k < queue.size(); ++k) {
      const int i = queue[k], x = i % W, y = i / W;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const int qx = x + dx, qy = y + dy;
          if (!fill.contains(qx, qy) || fill(qx, qy) >= 0) continue;
          fill(qx, qy) = fill(x, y);
          queue.push_back(qy * W + qx);
        }
    }
    for (std::size_t i = 0; i < N; ++i)
      if (unreached[i]) init.data[i] = fill.data[i] >= 0 ? fill.data[i] : seg.front_to_back.front();
  }

  // The labels each pixel may take (restrict_labels), and whether its
  // starting label is certain: the second best of those is at least
  // certain_gap above it.
  if (restrict) {
    allowed.assign(N, 0);
    const int bw = std::max(0, cx1 - cx0 + 1), bh = std::max(0, cy1 - cy0 + 1);
    const int r = static_cast<int>(std::ceil(options.band_radius));
    const cv::Mat square = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * r + 1, 2 * r + 1));
    cv::Mat mine(bh, bw, CV_8U), grown;
    for (int l = 0; l < L && bw > 0 && bh > 0; ++l) {
      const std::uint64_t bit = std::uint64_t(1) << l;
      const ImageF& c = seg.confidence[static_cast<std::size_t>(l)];
      for (int y = cy0; y <= cy1; ++y) {
        std::uint8_t* row = mine.ptr<std::uint8_t>(y - cy0);
        for (int x = cx0; x <= cx1; ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          row[x - cx0] = init.data[i] == l ? 255 : 0;
          if (c.data[i] > 0.f) allowed[i] |= bit;
        }
      }
      cv::dilate(mine, grown, square);
      for (int y = cy0; y <= cy1; ++y) {
        const std::uint8_t* row = grown.ptr<std::uint8_t>(y - cy0);
        for (int x = cx0; x <= cx1; ++x)
          if (row[x - cx0]) allowed[static_cast<std::size_t>(y) * W + x] |= bit;
      }
    }
    for (std::size_t i = 0; i < N; ++i)
      if (unreached[i]) allowed[i] = ~std::uint64_t(0);
  }
  for (int y = cy0; y <= cy1; ++y)
    for (int x = cx0; x <= cx1; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * W + x;
      if (mask.data[i] < 128 || unreached[i]) continue;
      detail::segment::unary_at(seg.confidence, seg.front_to_back, i, options.w_unary, options.front_priority,
                                ubuf.data());
      const float* u = ubuf.data();
      const int best = init.data[i];
      double b2 = std::numeric_limits<double>::infinity();
      for (int l = 0; l < L; ++l)
        if (l != best && (!restrict || (allowed[i] >> l & 1u))) b2 = std::min(b2, double(u[l]));
      uncertain[i] = !(b2 - u[best] >= options.certain_gap * options.w_unary);
    }

  // Free pixels: near a boundary of the starting labels, uncertain, or unreached.
  const std::vector<std::array<int, 2>> half = detail::segment::half_disc(options.pair_radius);
  std::vector<std::uint8_t> is_free(N, 0);
  if (!options.narrow_band) {
    for (std::size_t i = 0; i < N; ++i) is_free[i] = mask.data[i] >= 128;
  } else {
    // Over the character's box (every boundary pixel is a character pixel).
    const int bw = std::max(0, cx1 - cx0 + 1), bh = std::max(0, cy1 - cy0 + 1);
    cv::Mat not_boundary(bh, bw, CV_8U, cv::Scalar(255)), dist;
    for (int y = cy0; y <= cy1; ++y)
      for (int x = cx0; x <= cx1; ++x) {
        const int a = init(x, y);
        if (a < 0) continue;
        for (const auto& o : half) {
          const int qx = x + o[0], qy = y + o[1];
          if (!init.contains(qx, qy)) continue;
          const int b = init(qx, qy);
          if (b >= 0 && b != a) {
            not_boundary.at<std::uint8_t>(y - cy0, x - cx0) = 0;
            not_boundary.at<std::uint8_t>(qy - cy0, qx - cx0) = 0;
          }
        }
      }
    if (bw > 0 && bh > 0) cv::distanceTransform(not_boundary, dist, cv::DIST_L2, cv::DIST_MASK_5);
    for (int y = cy0; y <= cy1; ++y) {
      const float* d = dist.ptr<float>(y - cy0);
      for (int x = cx0; x <= cx1; ++x) {
        const std::size_t i = static_cast<std::size_t>(y) * W + x;
        if (mask.data[i] < 128) continue;
        is_free[i] = d[x - cx0] <= options.band_radius || uncertain[i] || unreached[i];
      }
    }
  }

  // The graph: free pixels and the fixed pixels within pair_radius of them.
  std::vector<int> node(N, -1);
  std::vector<int> pixel_of;
  {
    std::vector<std::uint8_t> needed(N, 0);
    const int r = static_cast<int>(std::floor(options.pair_radius + 1e-9));
    const double r2 = options.pair_radius * options.pair_radius + 1e-9;
    for (int y = cy0; y <= cy1; ++y)
      for (int x = cx0; x <= cx1; ++x) {
        if (!is_free[static_cast<std::size_t>(y) * W + x]) continue;
        for (int dy = -r; dy <= r; ++dy)
          for (int dx = -r; dx <= r; ++dx) {
            const int qx = x + dx, qy = y + dy;
            if (dx * dx + dy * dy > r2 || qx < 0 || qy < 0 || qx >= W || qy >= H) continue;
            const std::size_t j = static_cast<std::size_t>(qy) * W + qx;
            if (mask.data[j] >= 128) needed[j] = 1;
          }
      }
    for (std::size_t i = 0; i < N; ++i)
      if (needed[i]) {
        node[i] = static_cast<int>(pixel_of.size());
        pixel_of.push_back(static_cast<int>(i));
      }
  }
  const int M = static_cast<int>(pixel_of.size());
  std::vector<PairwiseTerm> edges;
  edges.reserve(static_cast<std::size_t>(M) * half.size());
  const double min_w = options.min_pair_weight * options.w_pair;
  for (int u = 0; u < M; ++u) {
    const int i = pixel_of[static_cast<std::size_t>(u)], x = i % W, y = i / W;
    for (const auto& o : half) {
      const int qx = x + o[0], qy = y + o[1];
      if (qx < 0 || qy < 0 || qx >= W || qy >= H) continue;
      const std::size_t j = static_cast<std::size_t>(qy) * W + qx;
      const int v = node[j];
      if (v < 0 || !(is_free[static_cast<std::size_t>(i)] || is_free[j])) continue;
      const double w = pair_weight(rgb, seg.contour, x, y, qx, qy, options);
      if (w > 0 && w >= min_w) edges.push_back(PairwiseTerm{u, v, w});
    }
  }
  std::vector<double> costs(static_cast<std::size_t>(M) * L);
  const double inf = std::numeric_limits<double>::infinity();
  AlphaExpansionOptions ao;
  ao.initial_labels.resize(static_cast<std::size_t>(M));
  ao.band.resize(static_cast<std::size_t>(M));
  ao.max_cycles = options.max_cycles;
  for (int u = 0; u < M; ++u) {
    const std::size_t i = static_cast<std::size_t>(pixel_of[static_cast<std::size_t>(u)]);
    detail::segment::unary_at(seg.confidence, seg.front_to_back, i, options.w_unary, options.front_priority,
                              ubuf.data());
    const float* c = ubuf.data();
    for (int l = 0; l < L; ++l)
      costs[static_cast<std::size_t>(u) * L + l] = restrict && !(allowed[i] >> l & 1u) ? inf : double(c[l]);
    ao.initial_labels[static_cast<std::size_t>(u)] = init.data[i];
    ao.band[static_cast<std::size_t>(u)] = is_free[i];
  }
  // Pixels outside the graph keep their starting labels; their unary costs
  // are a constant of the energy (no pair of two of them has different labels).
  double outside = 0;
  for (std::size_t i = 0; i < N; ++i) {
    if (mask.data[i] < 128) continue;
    seg.labels.data[i] = init.data[i];
    if (node[i] < 0) {
      detail::segment::unary_at(seg.confidence, seg.front_to_back, i, options.w_unary, options.front_priority,
                                ubuf.data());
      outside += ubuf[static_cast<std::size_t>(init.data[i])];
    }
    if (is_free[i]) {
      seg.free.data[i] = 255;
      ++seg.free_pixels;
    }
  }
  seg.graph_nodes = M;
  seg.graph_edges = static_cast<int>(edges.size());
  const auto t2 = std::chrono::steady_clock::now();
  if (M > 0) {
    AlphaExpansion<DenseUnary> ae(M, L, DenseUnary{costs.data(), L}, edges);
    seg.initial_energy = outside + ae.energy(ao.initial_labels);
    const AlphaExpansionResult r = ae.minimize(ao);
    for (int u = 0; u < M; ++u)
      seg.labels.data[static_cast<std::size_t>(pixel_of[static_cast<std::size_t>(u)])] = r.labels[static_cast<std::size_t>(u)];
    seg.energy = outside + r.energy;
    seg.moves = r.moves;
    seg.converged = r.converged;
  } else {
    seg.initial_energy = seg.energy = outside;
    seg.converged = true;
  }
  const auto t3 = std::chrono::steady_clock::now();
  seg.seconds = std::chrono::duration<double>(t3 - t0).count();
  seg.seconds_terms = std::chrono::duration<double>(t1 - t0).count();
  seg.seconds_graph = std::chrono::duration<double>(t2 - t1).count();
  seg.seconds_cut = std::chrono::duration<double>(t3 - t2).count();
  return seg;
}

/// A colour per layer for pictures of a segmentation (distinct hues by the
/// golden angle, fixed by the index).
inline std::array<float, 3> layer_color(int layer) {
  const double h = std::fmod(0.61803398874989485 * layer + 0.05, 1.0) * 6.0;
  const double s = layer % 2 ? 0.65 : 0.9, v = layer % 3 == 2 ? 0.75 : 0.95;
  const int k = static_cast<int>(h);
  const double f = h - k, p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  double r = v, g = t, b = p;
  switch (k % 6) {
    case 0: r = v; g = t; b = p; break;
    case 1: r = q; g = v; b = p; break;
    case 2: r = p; g = v; b = t; break;
    case 3: r = p; g = q; b = v; break;
    case 4: r = t; g = p; b = v; break;
    default: r = v; g = p; b = q; break;
  }
  return {static_cast<float>(r), static_cast<float>(g), static_cast<float>(b)};
}

/// The labels as a colour image (layer_color per layer, `background` where −1).
inline ImageF colorize_labels(const LabelImage& labels, std::array<float, 3> background = {0.f, 0.f, 0.f}) {
  ImageF out(labels.width, labels.height, 3, 0.f);
  for (int y = 0; y < labels.height; ++y)
    for (int x = 0; x < labels.width; ++x) {
      const int l = labels(x, y);
      const std::array<float, 3> c = l >= 0 ? layer_color(l) : background;
      for (int ch = 0; ch < 3; ++ch) out(x, y, ch) = c[static_cast<std::size_t>(ch)];
    }
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/segment/layers.hpp ----
// ---- begin lpuppet/segment/soft_masks.hpp ----
/// @file soft_masks.hpp
/// Soft masks of the layers of a target frame (paper §4.3, Eq. 15–16;
/// docs/method.md §6.6): the hard segmentation (layers.hpp) grown, per layer, by the
/// pixels whose own label is doubtful and that lie near the layer, so that
/// the next registration step may still match them to it.
///
/// - backward confidence (Eq. 15), over the reference frame of layer l: the
///   target pixels p labelled l are mapped back by the layer's inverse map
///   P⁻¹(Θ, p) and compared with the texture there; c^b_l(q) = 1 − the mean
///   difference over those that land (rounded) within the (2n+1)² window of
///   q, 0 where none lands;
/// - layer confidence (Eq. 16, the mean instead of the paper's sum so that it
///   stays on the scale of c(p)): c(l) = ½ (mean of c^b_l over the opaque
///   reference pixels of l + mean of c_l(p) over the target pixels labelled l);
/// - the soft mask A_l holds the pixels labelled l, and each character pixel
///   p with c_{L(p)}(p) < 0.75 c(l) and d(p, L_l) < D exp(−c(l)/σ_ml), d the
///   distance to the nearest pixel labelled l, D the character's diagonal.
///
/// Measured on generated characters (tests/segment/soft_masks.cpp): at the
/// true pose the masks hold about two thirds of the pixels the hard labels
/// got wrong, at a pose 3 px / 2° off about a quarter, and they add about 2.5
/// times the mislabelled area (2.6x and 2.5x; 3.5x with the plain window of
/// Eq. 12, LayerSegmentationOptions::window_sigma = 0), mostly doubtful but
/// correct pixels along every label boundary: docs/method.md §6.6's "at most twice" is
/// not reached with its constants, the window of Eq. 12 making every pixel
/// within a few px of a boundary doubtful.



namespace lpuppet {

/// The constants of docs/method.md §6.6, with their defaults and equations.
struct SoftMaskOptions {
  int window = 5;                  ///< n of Eq. 15, px (c_l(p) of Eq. 12 comes with the segmentation)
  double uncertain_factor = 0.75;  ///< p is doubtful when c_{L(p)}(p) < uncertain_factor · c(l)
  double sigma_ml = 0.25;          ///< σ_ml: reach D exp(−c(l)/σ_ml)
  double diagonal = 0;             ///< D, px; 0: the diagonal of the character's bounding box in the target
};

/// Soft masks and the confidences behind them. Per layer l:
struct SoftMasks {
  std::vector<Mask> masks;                ///< W×H target: 255 in A_l, else 0 (background always 0)
  std::vector<ImageF> backward;           ///< reference frame of l: c^b_l(q) (Eq. 15), 0 where no pixel maps near
  std::vector<double> forward_mean;       ///< mean of c_l(p) over the pixels labelled l (0 if none)
  std::vector<double> backward_mean;      ///< mean of c^b_l(q) over the opaque reference pixels of l (0 if none)
  std::vector<double> layer_confidence;   ///< c(l) = (forward_mean + backward_mean) / 2 (Eq. 16)
  std::vector<double> reach;              ///< D exp(−c(l)/σ_ml), px
  double diagonal = 0;                    ///< D used
};

/// The backward confidence of Eq. 15 for one layer, over its reference frame.
/// @param labels  W×H target labels (the hard segmentation)
/// @return reference-frame sized image, c^b_l(q) at the opaque pixels q of the layer
inline ImageF backward_confidence(const Puppet& puppet, const Pose& pose, int layer_index, const ImageF& rgb,
                                  const Mask& mask, const LabelImage& labels, int window = 5) {
  detail::segment::check_target(rgb, mask, "backward_confidence");
  if (!pose.fits(puppet)) throw std::invalid_argument("backward_confidence: the pose does not fit the puppet");
  if (layer_index < 0 || layer_index >= puppet.layer_count())
    throw std::out_of_range("backward_confidence: no such layer");
  if (labels.width != rgb.width || labels.height != rgb.height)
    throw std::invalid_argument("backward_confidence: labels and frame sizes differ");
  if (window < 0) throw std::invalid_argument("backward_confidence: negative window");
  const Layer& layer = puppet.layers[static_cast<std::size_t>(layer_index)];
  const int W = rgb.width, H = rgb.height, RW = layer.alpha.width, RH = layer.alpha.height, n = window;
  ImageF out(RW, RH, 1, 0.f);
  if (RW <= 0 || RH <= 0) return out;
  Eigen::MatrixX2d posed;
  {
    Eigen::Matrix<double, Eigen::Dynamic, 2> v;
    skin_vertices<double>(layer, pose.layers[static_cast<std::size_t>(layer_index)].data(), v);
    for (int i = 0; i < v.rows(); ++i)
      v.row(i) = apply_scale<double>(pose.scale, puppet.centroid, v.row(i).transpose()).transpose();
    posed = v;
  }
  std::vector<float> sum(static_cast<std::size_t>(RW) * RH, 0.f), cnt(static_cast<std::size_t>(RW) * RH, 0.f);
  int bx0 = RW, by0 = RH, bx1 = -1, by1 = -1;
  const double inv_sqrt3 = 1.0 / std::sqrt(3.0);
  detail::segment::for_each_covered_pixel(layer, posed, W, H, [&](int x, int y, double rx, double ry) {
    if (labels(x, y) != layer_index || mask(x, y) < 128) return;
    const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
    if (ix < 0 || iy < 0 || ix >= RW || iy >= RH) return;
    // A transparent reference point matched to a character pixel: the
    // maximum difference (the paper's empty against non-empty).
    double a;
    sample_bilinear<double>(layer.alpha, rx, ry, &a);
    a = std::clamp(a / 255.0, 0.0, 1.0);
    double d = 1.0;
    if (a > 0) {
      double I[3];
      sample_bilinear<double>(layer.texture, rx, ry, I);
      const float* f = rgb.pixel(x, y);
      const double e0 = I[0] - f[0], e1 = I[1] - f[1], e2 = I[2] - f[2];
      d = a * std::min(1.0, std::sqrt(e0 * e0 + e1 * e1 + e2 * e2) * inv_sqrt3) + (1.0 - a);
    }
    const std::size_t i = static_cast<std::size_t>(iy) * RW + ix;
    sum[i] += static_cast<float>(d);
    cnt[i] += 1.f;
    bx0 = std::min(bx0, ix);
    by0 = std::min(by0, iy);
    bx1 = std::max(bx1, ix);
    by1 = std::max(by1, iy);
  });
  if (bx1 < 0) return out;
  const int rx0 = std::max(0, bx0 - n), ry0 = std::max(0, by0 - n);
  const int rx1 = std::min(RW - 1, bx1 + n), ry1 = std::min(RH - 1, by1 + n);
  detail::segment::BoxSum box_sum, box_cnt;
  box_sum.build(bx0, by0, bx1, by1, [&](int x, int y) { return double(sum[static_cast<std::size_t>(y) * RW + x]); });
  box_cnt.build(bx0, by0, bx1, by1, [&](int x, int y) { return double(cnt[static_cast<std::size_t>(y) * RW + x]); });
  for (int y = ry0; y <= ry1; ++y)
    for (int x = rx0; x <= rx1; ++x) {
      if (layer.alpha(x, y) < 128) continue;
      const double c = box_cnt.sum(x - n, y - n, x + n, y + n);
      if (c <= 0) continue;
      out(x, y) = static_cast<float>(std::clamp(1.0 - box_sum.sum(x - n, y - n, x + n, y + n) / c, 0.0, 1.0));
    }
  return out;
}

/// The soft masks of docs/method.md §6.6 from a hard segmentation of the same frame
/// at the same pose (segment_layers(puppet, pose, rgb, mask)).
inline SoftMasks soft_masks(const Puppet& puppet, const Pose& pose, const ImageF& rgb, const Mask& mask,
                            const LayerSegmentation& seg, const SoftMaskOptions& options = {}) {
  detail::segment::check_target(rgb, mask, "soft_masks");
  const int W = rgb.width, H = rgb.height, L = puppet.layer_count();
  if (seg.labels.width != W || seg.labels.height != H || static_cast<int>(seg.confidence.size()) != L)
    throw std::invalid_argument("soft_masks: the segmentation is not of this frame and puppet");
  SoftMasks out;
  // D: the character's diagonal.
  int cx0 = W, cy0 = H, cx1 = -1, cy1 = -1;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (mask(x, y) >= 128) {
        cx0 = std::min(cx0, x);
        cx1 = std::max(cx1, x);
        cy0 = std::min(cy0, y);
        cy1 = std::max(cy1, y);
      }
  out.diagonal = options.diagonal > 0 ? options.diagonal
                 : cx1 >= 0           ? std::hypot(double(cx1 - cx0 + 1), double(cy1 - cy0 + 1))
                                      : 0.0;
  // Forward means over the labelled pixels, and each pixel's confidence in its own label.
  std::vector<double> fs(static_cast<std::size_t>(L), 0.0);
  std::vector<long> fn(static_cast<std::size_t>(L), 0);
  std::vector<float> own(static_cast<std::size_t>(W) * H, 0.f);
  for (std::size_t i = 0; i < own.size(); ++i) {
    const int a = seg.labels.data[i];
    if (a < 0 || a >= L) continue;
    own[i] = seg.confidence[static_cast<std::size_t>(a)].data[i];
    fs[static_cast<std::size_t>(a)] += own[i];
    ++fn[static_cast<std::size_t>(a)];
  }
  for (int l = 0; l < L; ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    out.backward.push_back(backward_confidence(puppet, pose, l, rgb, mask, seg.labels, options.window));
    const ImageF& b = out.backward.back();
    double bs = 0;
    long bn = 0;
    for (std::size_t i = 0; i < layer.alpha.data.size(); ++i)
      if (layer.alpha.data[i] >= 128) {
        bs += b.data[i];
        ++bn;
      }
    const std::size_t k = static_cast<std::size_t>(l);
    out.forward_mean.push_back(fn[k] ? fs[k] / fn[k] : 0.0);
    out.backward_mean.push_back(bn ? bs / bn : 0.0);
    const double c = 0.5 * (out.forward_mean.back() + out.backward_mean.back());
    out.layer_confidence.push_back(c);
    out.reach.push_back(out.diagonal * std::exp(-c / options.sigma_ml));
  }
  // The masks, over the character's box (all candidates and all labelled
  // pixels are inside it, so the distances there are exact).
  const int bw = std::max(0, cx1 - cx0 + 1), bh = std::max(0, cy1 - cy0 + 1);
  cv::Mat not_l(bh, bw, CV_8U), dist;
  for (int l = 0; l < L; ++l) {
    Mask m(W, H, 1, 0);
    bool any = false;
    for (int y = cy0; y <= cy1; ++y) {
      std::uint8_t* row = not_l.ptr<std::uint8_t>(y - cy0);
      for (int x = cx0; x <= cx1; ++x) {
        const bool mine = seg.labels(x, y) == l;
        row[x - cx0] = mine ? 0 : 255;
        if (mine) m(x, y) = 255;
        any = any || mine;
      }
    }
    if (any) {
      cv::distanceTransform(not_l, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);
      const double doubt = options.uncertain_factor * out.layer_confidence[static_cast<std::size_t>(l)];
      const double reach = out.reach[static_cast<std::size_t>(l)];
      for (int y = cy0; y <= cy1; ++y) {
        const float* d = dist.ptr<float>(y - cy0);
        for (int x = cx0; x <= cx1; ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          if (mask.data[i] < 128 || m.data[i]) continue;
          if (own[i] < doubt && d[x - cx0] < reach) m.data[i] = 255;
        }
      }
    }
    out.masks.push_back(std::move(m));
  }
  return out;
}

/// Precision and recall of a mask against a true region.
struct MaskScore {
  long mask_pixels = 0;   ///< |A|
  long true_pixels = 0;   ///< |T|
  long hits = 0;          ///< |A ∩ T|
  double precision() const { return mask_pixels ? double(hits) / mask_pixels : 1.0; }
  double recall() const { return true_pixels ? double(hits) / true_pixels : 1.0; }
};

/// Soft masks against the true layer regions (e.g. TruthFrame::labels == l),
/// and what they add to the hard labels.
struct SoftMaskReport {
  std::vector<MaskScore> soft;  ///< per layer: A_l against T_l
  std::vector<MaskScore> hard;  ///< per layer: {L = l} against T_l
  long character_pixels = 0;    ///< pixels with a true label
  long mislabelled = 0;         ///< character pixels whose hard label is wrong
  long recovered = 0;           ///< of those, how many the soft mask of their true layer holds
  long added = 0;               ///< Σ_l |A_l \ {L = l}|: what the soft masks add to the hard labels
  double recovered_fraction() const { return mislabelled ? double(recovered) / mislabelled : 1.0; }
  double added_per_mislabelled() const { return mislabelled ? double(added) / mislabelled : (added ? 1e300 : 0.0); }
};

/// @param truth  W×H true labels (−1 background)
/// @param hard   W×H hard labels the masks were made from
inline SoftMaskReport score_soft_masks(const SoftMasks& masks, const LabelImage& hard, const LabelImage& truth) {
  const int L = static_cast<int>(masks.masks.size());
  if (hard.width != truth.width || hard.height != truth.height)
    throw std::invalid_argument("score_soft_masks: sizes differ");
  for (const Mask& m : masks.masks)
    if (m.width != truth.width || m.height != truth.height) throw std::invalid_argument("score_soft_masks: sizes differ");
  SoftMaskReport r;
  r.soft.resize(static_cast<std::size_t>(L));
  r.hard.resize(static_cast<std::size_t>(L));
  for (std::size_t i = 0; i < truth.data.size(); ++i) {
    const int t = truth.data[i], h = hard.data[i];
    if (t >= 0) ++r.character_pixels;
    if (t >= 0 && t != h) {
      ++r.mislabelled;
      if (t < L && masks.masks[static_cast<std::size_t>(t)].data[i]) ++r.recovered;
    }
    for (int l = 0; l < L; ++l) {
      const bool in_soft = masks.masks[static_cast<std::size_t>(l)].data[i] != 0, in_hard = h == l, in_true = t == l;
      MaskScore& s = r.soft[static_cast<std::size_t>(l)];
      MaskScore& k = r.hard[static_cast<std::size_t>(l)];
      s.mask_pixels += in_soft;
      s.true_pixels += in_true;
      s.hits += in_soft && in_true;
      k.mask_pixels += in_hard;
      k.true_pixels += in_true;
      k.hits += in_hard && in_true;
      r.added += in_soft && !in_hard;
    }
  }
  return r;
}

}  // namespace lpuppet
// ---- end lpuppet/segment/soft_masks.hpp ----

// fit: registration of a puppet to a frame (docs/method.md §7), many frames as one job (docs/method.md §8)
// ---- begin lpuppet/fit/bare_pixels.hpp ----
/// @file bare_pixels.hpp
/// [choice] E_bare, a term beyond docs/method.md §3: the character pixels that the
/// puppet leaves bare. E_color (Eq. 8) runs over the puppet's own pixels and
/// charges those that land off the character (its 1 − m), but asks nothing
/// of the character pixels no layer reaches: a deformable layer fitted
/// compact inside a character drawn stretched (a ghost's skirt half as wide
/// again) matches its colours everywhere and costs almost nothing. Each bare
/// character pixel p is paired, as in ICP, with the reference point q of
/// the rendered pixel nearest to it:
///   E_bare = (1 / N) Σ_p ‖P(Θ, q) − p‖²,
/// N the character's sampled pixels, so that the term is the mean over the
/// character and vanishes once the puppet covers it. The pairs are made
/// again from each iteration's fit (capture_pose), and are plain squares:
/// bare pixels 20–40 px away must pull hardest, not least.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).

// ---- begin lpuppet/fit/target_frame.hpp ----
/// @file target_frame.hpp
/// A target frame f_i (docs/method.md §7): RGB and the character mask. The mask comes
/// from the frame's alpha, from a known background colour (every pixel within
/// 12/255 per channel of it that is connected to the image border is
/// background, so that white eyes and buttons inside outlines stay character),
/// or from a mask image given with the frame.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// Frames smaller than this on a side are refused (check_target_frame): too
/// few pixels to match and segment.
constexpr int kMinFrameSide = 8;

struct TargetFrame {
  ImageF rgb;  ///< W by H by 3, colours in [0, 1]
  Mask mask;   ///< W by H, the character where >= 128 (soft edges kept for the colour term)
  int width() const { return rgb.width; }
  int height() const { return rgb.height; }
};

/// The number of character pixels (mask >= 128).
template <class Deferred = void>
inline long character_pixel_count(const Mask& mask) {
  long n = 0;
  for (std::uint8_t v : mask.data) n += v >= 128;
  return n;
}

/// The character mask of an RGB frame on a background colour (docs/method.md §7):
/// background = the pixels within `tolerance` (per channel, colours in [0, 1])
/// of `background` that are 4-connected to the image border; everything else
/// is character (255).
/// @param rgb         W by H by 3
/// @param background  the background colour, [0, 1] per channel
template <class Deferred = void>
inline Mask mask_from_background(const ImageF& rgb, const std::array<float, 3>& background,
                                 double tolerance = 12.0 / 255.0) {
  const int W = rgb.width, H = rgb.height;
  Mask mask(W, H, 1, 255);
  if (W <= 0 || H <= 0) return mask;
  const float tol = static_cast<float>(tolerance) + 1e-6f;
  auto near_bg = [&](int x, int y) {
    const float* p = rgb.pixel(x, y);
    for (int c = 0; c < 3; ++c)
      if (std::fabs(p[c] - background[c]) > tol) return false;
    return true;
  };
  std::vector<int> stack;
  auto push = [&](int x, int y) {
    if (mask(x, y) == 255 && near_bg(x, y)) {
      mask(x, y) = 0;
      stack.push_back(y * W + x);
    }
  };
  for (int x = 0; x < W; ++x) push(x, 0), push(x, H - 1);
  for (int y = 0; y < H; ++y) push(0, y), push(W - 1, y);
  while (!stack.empty()) {
    const int i = stack.back();
    stack.pop_back();
    const int x = i % W, y = i / W;
    if (x > 0) push(x - 1, y);
    if (x + 1 < W) push(x + 1, y);
    if (y > 0) push(x, y - 1);
    if (y + 1 < H) push(x, y + 1);
  }
  return mask;
}

/// Checks a frame before it is fitted: sizes agree, and it shows a character.
/// @param file  named in the error
template <class Deferred = void>
inline void check_target_frame(const TargetFrame& f, const std::string& file) {
  if (f.rgb.empty() || f.rgb.channels != 3) throw Error(file, "the frame has no RGB pixels");
  if (f.rgb.width < kMinFrameSide || f.rgb.height < kMinFrameSide)
    throw Error(file, "the frame is " + std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height) +
                          " px, too small to fit: frames must be at least " + std::to_string(kMinFrameSide) + " px on a side");
  if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height || f.mask.channels != 1)
    throw Error(file, "the mask is " + std::to_string(f.mask.width) + "x" + std::to_string(f.mask.height) +
                          ", the frame " + std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
  if (character_pixel_count(f.mask) == 0) throw Error(file, "empty frame: no character pixels");
}

}  // namespace lpuppet
// ---- end lpuppet/fit/target_frame.hpp ----

namespace lpuppet {

struct BarePixelOptions {
  int stride = 2;                   ///< every stride-th pixel in x and y is sampled
  double max_distance_px = 40;      ///< a bare pixel farther than this from the puppet pulls nothing (<= 0: none pulls)
  /// Only layers of several handles are pulled: a rigid layer cannot
  /// stretch over bare pixels, and pulled toward those of a missing limb it
  /// would only leave its own place. [choice]
  bool bendable_layers_only = true;
  /// [choice] With bendable_layers_only, a bare pixel nearer to a rigid
  /// layer than to any bendable one pulls nothing: it is most likely that
  /// rigid limb's, misplaced or hidden, and a body pulled over it is bent
  /// out of shape.
  bool skip_beside_rigid_layers = true;
};

/// Whether E_bare can pull any layer of the puppet: with
/// bendable_layers_only, only a puppet with a layer of several handles.
template <class Deferred = void>
inline bool bare_pixels_can_pull(const Puppet& puppet, const BarePixelOptions& options = {}) {
  if (!options.bendable_layers_only) return true;
  for (const Layer& l : puppet.layers)
    if (l.handle_count() > 1) return true;
  return false;
}

/// The pairs of E_bare at a rendered pose, as correspondences: layer, the
/// reference point under the rendered pixel nearest to a bare pixel, and
/// the bare pixel. Each has the weight n / N (n pairs, N sampled character
/// pixels, those left out by `judged` included: the term stays a mean over
/// the whole character), so that E_corrs's mean over the pairs is E_bare's
/// mean over the character.
/// @param puppet    the puppet rendered
/// @param rendered  the puppet at the pose, W by H (render)
/// @param mask      W by H, the character where >= 128
/// @param judged    optional, W by H: only its non-zero pixels may be bare
///                  (detail::capture::judged_pixels leaves out parts the
///                  reference drawing hid behind a nearer layer)
template <class Deferred = void>
inline std::vector<Correspondence> bare_pixel_pairs(const Puppet& puppet, const Rendering& rendered, const Mask& mask,
                                                    const BarePixelOptions& options = {},
                                                    const Mask* judged = nullptr) {
  const int W = mask.width, H = mask.height;
  if (rendered.layer.width != W || rendered.layer.height != H)
    throw Error("", "bare_pixel_pairs: the rendering is not the size of the mask");
  if (judged && (judged->width != W || judged->height != H))
    throw Error("", "bare_pixel_pairs: the judged pixels are not the size of the mask");
  if (!bare_pixels_can_pull(puppet, options)) return {};
  std::vector<std::uint8_t> shown(static_cast<std::size_t>(W) * static_cast<std::size_t>(H), 0);
  for (std::size_t i = 0; i < shown.size(); ++i) {
    const int l = rendered.layer.data[i];
    shown[i] = l >= 0 && (!options.bendable_layers_only || puppet.layers[static_cast<std::size_t>(l)].handle_count() > 1);
  }
  const std::vector<int> nearest = nearest_marked_pixel(shown, W, H);
  // The nearest rendered pixel of any layer, where rigid layers are left out above.
  std::vector<int> nearest_any;
  if (options.bendable_layers_only && options.skip_beside_rigid_layers) {
    std::vector<std::uint8_t> any(shown.size(), 0);
    for (std::size_t i = 0; i < any.size(); ++i) any[i] = rendered.layer.data[i] >= 0;
    nearest_any = nearest_marked_pixel(any, W, H);
  }
  auto squared_distance = [W](int j, int x, int y) { return double(j % W - x) * (j % W - x) + double(j / W - y) * (j / W - y); };
  const int s = std::max(1, options.stride);
  // A limit of 0 or less (or NaN) leaves no pair.
  const double max_d2 = options.max_distance_px > 0 ? options.max_distance_px * options.max_distance_px : -1.0;
  std::vector<Correspondence> out;
  long sampled = 0;
  for (int y = 0; y < H; y += s)
    for (int x = 0; x < W; x += s) {
      if (mask(x, y) < 128) continue;
      ++sampled;
      const std::size_t i = static_cast<std::size_t>(y) * W + x;
      // Bare: no layer shows the pixel (the rendered coverage is below half).
      if (rendered.alpha.data[i] >= 128 || rendered.layer.data[i] >= 0 || (judged && !judged->data[i])) continue;
      const int j = nearest[i];
      if (j < 0) continue;
      const int nx = j % W, ny = j / W;
      const double d2 = squared_distance(j, x, y);
      if (!(d2 <= max_d2)) continue;
      if (!nearest_any.empty() && nearest_any[i] >= 0 && squared_distance(nearest_any[i], x, y) < d2) continue;
      const Vec2d q(rendered.reference(nx, ny, 0), rendered.reference(nx, ny, 1));
      if (!q.allFinite()) continue;
      out.push_back({rendered.layer(nx, ny), q, Vec2d(x, y), 1.0});
    }
  const double weight = static_cast<double>(out.size()) / static_cast<double>(std::max(1L, sampled));
  for (Correspondence& c : out) c.weight = weight;
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/fit/bare_pixels.hpp ----
// ---- begin lpuppet/fit/baselines.hpp ----
/// @file baselines.hpp
/// The baselines of docs/method.md §11 (paper §6.3), as puppets fitted by the same code:
/// - single-layer ARAP (after Sýkora et al. 2009): one layer for the whole
///   character (the reference composite), handles on a regular grid;
/// - layered rigid (after GOTT, Zhu et al. 2016): every layer one handle.
/// Fitted with the same CaptureOptions, E_bare included: it pulls the
/// single layer (bendable) and leaves layered rigid's layers alone.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// A model fitted in place of the puppet, and which of its layers stands for
/// each layer of the puppet (for tracks, errors and labels).
struct ModelPuppet {
  Puppet puppet;
  std::vector<int> layer_of;  ///< per puppet layer, the model layer carrying its reference pixels
};

/// The puppet itself as a model (the identity map).
template <class Deferred = void>
inline ModelPuppet layered_model(const Puppet& puppet) {
  ModelPuppet m{puppet, {}};
  for (int l = 0; l < puppet.layer_count(); ++l) m.layer_of.push_back(l);
  return m;
}

/// Single-layer ARAP baseline: one layer "character" holding the reference
/// composite (what the drawing shows), with handles on a regular grid of
/// `grid` cells along the longer side of the character's bounding box: one
/// handle per cell that has opaque pixels, at the opaque pixel nearest the
/// cell centre.
/// @param puppet  a built puppet (its layers give the composite)
/// @param grid    cells along the longer side (≥ 1); 3 is coarse, 6 fine
template <class Deferred = void>
inline ModelPuppet single_layer_model(const Puppet& puppet, int grid, const BuildOptions& build = {}) {
  if (grid < 1) throw Error("--grid", "the grid needs at least one cell");
  const Rendering ref = composite_reference(puppet);
  Layer layer;
  layer.name = "character";
  layer.image = "character.png";
  layer.texture = ref.color;
  layer.alpha = ref.alpha;
  int x0 = puppet.width, y0 = puppet.height, x1 = -1, y1 = -1;
  for (int y = 0; y < puppet.height; ++y)
    for (int x = 0; x < puppet.width; ++x)
      if (opaque(ref.alpha, x, y)) x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x), y1 = std::max(y1, y);
  if (x1 < 0) throw Error("", "the puppet has no opaque pixel");
  const double cell = std::max(x1 - x0 + 1, y1 - y0 + 1) / static_cast<double>(grid);
  const int nx = std::max(1, static_cast<int>(std::ceil((x1 - x0 + 1) / cell)));
  const int ny = std::max(1, static_cast<int>(std::ceil((y1 - y0 + 1) / cell)));
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const double cx = x0 + (i + 0.5) * cell - 0.5, cy = y0 + (j + 0.5) * cell - 0.5;
      double best = std::numeric_limits<double>::infinity();
      Vec2d pick;
      for (int y = static_cast<int>(y0 + j * cell); y < std::min<double>(y0 + (j + 1) * cell, y1 + 1); ++y)
        for (int x = static_cast<int>(x0 + i * cell); x < std::min<double>(x0 + (i + 1) * cell, x1 + 1); ++x) {
          if (!opaque(ref.alpha, x, y)) continue;
          const double d = (x - cx) * (x - cx) + (y - cy) * (y - cy);
          if (d < best) best = d, pick = Vec2d(x, y);
        }
      if (best < std::numeric_limits<double>::infinity()) layer.handles.push_back(pick);
    }
  ModelPuppet m;
  m.puppet.width = puppet.width;
  m.puppet.height = puppet.height;
  m.puppet.layers.push_back(std::move(layer));
  build_puppet(m.puppet, build);
  m.layer_of.assign(puppet.layers.size(), 0);
  return m;
}

/// Layered rigid baseline: the puppet's layers, depths and joints, each with
/// one handle (the handle nearest its opaque centroid), so that it moves rigidly.
template <class Deferred = void>
inline ModelPuppet layered_rigid_model(const Puppet& puppet, const BuildOptions& build = {}) {
  ModelPuppet m = layered_model(puppet);
  for (Layer& l : m.puppet.layers) {
    if (l.handle_count() <= 1) continue;
    const Vec2d c = mask_centroid(l.alpha);
    Vec2d best = l.handles[0];
    for (const Vec2d& h : l.handles)
      if ((h - c).squaredNorm() < (best - c).squaredNorm()) best = h;
    l.handles = {best};
    build_layer(l, build);
  }
  m.puppet.centroid = opaque_centroid(m.puppet);
  return m;
}

/// Where a reference point of puppet layer `layer` lands under a model's fitted pose.
template <class Deferred = void>
inline Vec2d model_point(const ModelPuppet& model, const Pose& pose, int layer, const Vec2d& at) {
  const int m = model.layer_of.at(static_cast<std::size_t>(layer));
  const Layer& ml = model.puppet.layers[static_cast<std::size_t>(m)];
  const MeshLocator loc(ml.mesh);
  return apply_scale<double>(pose.scale, model.puppet.centroid,
                             skin_point<double>(ml, pose.layers[static_cast<std::size_t>(m)].data(), loc.locate(at)));
}

/// The labels of a model's fit in terms of the puppet's layers: where the
/// model is the puppet (or keeps its layers), its own labels; for the
/// single-layer model, the puppet layer the reference composite shows at
/// each pixel's reference point.
/// @param labels          W by H model labels (−1 background)
/// @param correspondence  W by H by 2 reference points (CaptureResult::correspondence)
/// @param puppet_reference composite_reference(puppet) of the original puppet
template <class Deferred = void>
inline LabelImage puppet_labels(const ModelPuppet& model, const LabelImage& labels, const ImageF& correspondence,
                                const Rendering& puppet_reference) {
  const bool same = model.puppet.layer_count() == static_cast<int>(model.layer_of.size());
  if (same) return labels;
  LabelImage out(labels.width, labels.height, 1, -1);
  for (int y = 0; y < labels.height; ++y)
    for (int x = 0; x < labels.width; ++x) {
      if (labels(x, y) < 0) continue;
      const float rx = correspondence(x, y, 0), ry = correspondence(x, y, 1);
      if (!std::isfinite(rx) || !std::isfinite(ry)) continue;
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!puppet_reference.layer.contains(ix, iy)) continue;
      out(x, y) = puppet_reference.layer(ix, iy);
    }
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/fit/baselines.hpp ----
// ---- begin lpuppet/fit/capture.hpp ----
/// @file capture.hpp
/// Capturing the pose of one frame (paper §4, docs/method.md §7): repeat
///   sparse correspondence (§2.1: the reference drawing, then the puppet as
///     the last fit posed it, matched to the frame; per layer from the second
///     iteration on)
///   → dense registration layer by layer in tree order, τ_color = 3·it (§2.2),
///     with [choice] E_bare's pull toward the character pixels the last fit
///     left bare (bare_pixels.hpp) from the second iteration on
///   → hard segmentation (§2.3) → soft masks (§2.4)
/// until no vertex moves more than 0.05 px or 12 iterations. The puppet is
/// read, never changed: texture completion (§2.5) is a separate, explicit step
/// (texture_completion.hpp).
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).

// ---- begin lpuppet/fit/dense_registration.hpp ----
/// @file dense_registration.hpp
/// Dense registration (paper §4.2, docs/method.md §3): minimise
///   E(Θ) = τ_corrs E_corrs + τ_color E_color + τ_joint E_joint + τ_arap E_arap
/// (+ τ_bare E_bare, fit/bare_pixels.hpp, where capture_pose gives its pairs)
/// layer by layer in tree order, each parent held fixed for its children's
/// joints, the global scale solved with the root and held for the children,
/// coarse to fine over blurred copies of the target so that the basin is wide.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// Turns a layer's skinned shape by φ about the point c (unscaled coordinates):
/// θ_i += φ, t_i = R(φ)(h_i + t_i − c) + c − h_i.
template <class Deferred = void>
inline void turn_layer(const Layer& layer, double phi, const Vec2d& c, double* params) {
  for (int i = 0; i < layer.handle_count(); ++i) {
    const Vec2d h = layer.handles[i];
    const Vec2d t = rotate<double>(phi, h + Vec2d(params[3 * i + 1], params[3 * i + 2]) - c) + c - h;
    params[3 * i] += phi;
    params[3 * i + 1] = t.x();
    params[3 * i + 2] = t.y();
  }
}

/// The pivot of a layer's rotation search: its first joint where the layer
/// puts it now, or (the root, or no joint) the posed centroid of its opaque pixels.
template <class Deferred = void>
inline Vec2d layer_pivot(const Layer& layer, const MeshLocator& locator, const double* params) {
  if (!layer.joints.empty()) return skin_point<double>(layer, params, locator.locate(layer.joints[0].at));
  return skin_point<double>(layer, params, locator.locate(mask_centroid(layer.alpha, Vec2d::Zero(), 2)));
}

/// The local rotation of a skinned layer at a reference point: the rotation
/// part of the deformation gradient of the face holding it (θ for one handle).
template <class Deferred = void>
inline double layer_rotation_at(const Layer& layer, const double* params, const MeshPoint& mp) {
  if (layer.handle_count() == 1 || mp.face < 0) return params[0];
  Vec2d rest[3], posed[3];
  for (int k = 0; k < 3; ++k) {
    const int v = layer.mesh.F(mp.face, k);
    rest[k] = layer.mesh.vertex(v);
    posed[k] = blend<double>(params, layer.handles, layer.weights.row(v).transpose(), rest[k]);
  }
  Eigen::Matrix2d A, B;
  A << rest[1] - rest[0], rest[2] - rest[0];
  B << posed[1] - posed[0], posed[2] - posed[0];
  if (std::abs(A.determinant()) < 1e-12) return params[0];
  const Eigen::Matrix2d F = B * A.inverse();
  return std::atan2(F(1, 0) - F(0, 1), F(0, 0) + F(1, 1));
}

/// [choice] Carries a child layer along with its parent's motion: turns it by
/// the change of the parent's local rotation at their joint and moves it so
/// that its joint lands where the parent now puts the joint. Without it a
/// limb whose parent turned by 90° starts far from its joint.
template <class Deferred = void>
inline void carry_child(const Layer& parent, const MeshLocator& parent_locator, const double* parent_before,
                        const double* parent_after, const Layer& child, const MeshLocator& child_locator,
                        double* child_params) {
  if (child.joints.empty()) return;
  const Vec2d j = child.joints[0].at;
  const MeshPoint pm = parent_locator.locate(j);
  const double phi = layer_rotation_at(parent, parent_after, pm) - layer_rotation_at(parent, parent_before, pm);
  const Vec2d target = skin_point<double>(parent, parent_after, pm);
  const MeshPoint cm = child_locator.locate(j);
  const Vec2d now = skin_point<double>(child, child_params, cm);
  turn_layer(child, phi, now, child_params);
  for (int i = 0; i < child.handle_count(); ++i) {
    child_params[3 * i + 1] += target.x() - now.x();
    child_params[3 * i + 2] += target.y() - now.y();
  }
}

/// [choice] The global scale that the sparse matches tell: the mode of
/// ‖p_i − p_j‖ / ‖q_i − q_j‖ over pairs of matches (q → p) of one layer whose
/// reference points lie at least min_distance px apart. A layer moves nearly
/// rigidly, so such a distance changes by the scale alone; wrong matches
/// scatter the ratio, and the mode (the densest window of ±window in log)
/// stands when at least min_support pairs and a tenth of all agree.
/// @param corrs         sparse matches (weight ≤ 0: ignored)
/// @param min_distance  px between the two reference points of a pair
/// @param window        half width of the mode's window, in log of the ratio
/// @param min_support   pairs the mode needs (and a tenth of all pairs)
/// @param max_per_layer at most this many matches of a layer (every n-th)
/// @return the scale, or 0 when the matches tell none
template <class Deferred = void>
inline double scale_from_matches(const std::vector<Correspondence>& corrs, double min_distance = 20.0,
                                 double window = 0.03, int min_support = 30, int max_per_layer = 60) {
  std::vector<std::vector<const Correspondence*>> by_layer;
  for (const Correspondence& c : corrs) {
    if (c.weight <= 0 || c.layer < 0) continue;
    if (static_cast<int>(by_layer.size()) <= c.layer) by_layer.resize(static_cast<std::size_t>(c.layer) + 1);
    by_layer[static_cast<std::size_t>(c.layer)].push_back(&c);
  }
  std::vector<double> log_ratio;
  for (const auto& all : by_layer) {
    const std::size_t step = std::max<std::size_t>(1, (all.size() + max_per_layer - 1) / std::max(1, max_per_layer));
    for (std::size_t i = 0; i < all.size(); i += step)
      for (std::size_t j = i + step; j < all.size(); j += step) {
        const double dq = (all[i]->reference - all[j]->reference).norm(), dp = (all[i]->target - all[j]->target).norm();
        if (dq >= min_distance && dp > 0) log_ratio.push_back(std::log(dp / dq));
      }
  }
  if (static_cast<int>(log_ratio.size()) < min_support) return 0;
  std::sort(log_ratio.begin(), log_ratio.end());
  std::size_t best_lo = 0, best_n = 0;
  for (std::size_t lo = 0, hi = 0; lo < log_ratio.size(); ++lo) {
    while (hi < log_ratio.size() && log_ratio[hi] <= log_ratio[lo] + 2 * window) ++hi;
    if (hi - lo > best_n) best_n = hi - lo, best_lo = lo;
  }
  if (static_cast<int>(best_n) < min_support || 10 * best_n < log_ratio.size()) return 0;
  return std::exp(log_ratio[best_lo + best_n / 2]);  // the median of the densest window
}

/// τ_corrs E_corrs of one layer under a Cauchy loss of scale delta px (the rotation search's score).
template <class Deferred = void>
inline double correspondence_cost(const Puppet& puppet, int l, const MeshLocator& locator, const double* params,
                                  double scale, const std::vector<Correspondence>& corrs, double tau, double delta) {
  double sum = 0;
  int n = 0;
  const double d2 = delta * delta;
  for (const Correspondence& c : corrs) {
    if (c.layer != l || c.weight <= 0) continue;
    const Vec2d p = apply_scale<double>(scale, puppet.centroid,
                                        skin_point<double>(puppet.layers[l], params, locator.locate(c.reference)));
    sum += c.weight * d2 * std::log1p((p - c.target).squaredNorm() / d2);
    ++n;
  }
  return n > 0 ? tau * sum / static_cast<double>(corrs.size()) : 0.0;  // the mean over all correspondences
}

/// Per target pixel, the layer that the puppet at `pose`, without the layers
/// in `without`, shows there in the target's colour (mean squared difference
/// per channel at most `tolerance`, colours in [0, 1]); −1 where no layer
/// covers the pixel or the one that does shows another colour.
template <class Deferred = void>
inline LabelImage explaining_layers(const Puppet& puppet, const Pose& pose, const std::vector<int>& without,
                                    const ColorTarget& target, double tolerance = 0.01) {
  const int W = target.width(), H = target.height();
  std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
  for (int m : without) posed[static_cast<std::size_t>(m)].setConstant(-1e7);  // off every frame
  const Rendering r = render_vertices(puppet, posed, RenderOptions{W, H});
  LabelImage out(W, H, 1, -1);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (r.layer(x, y) < 0) continue;
      double d = 0;
      for (int c = 0; c < 3; ++c) {
        const double e = double(r.color(x, y, c)) - double(target.rgb[0](x, y, c));
        d += e * e;
      }
      if (d / 3.0 <= tolerance) out(x, y) = r.layer(x, y);
    }
  return out;
}

/// Character pixels of the target that the puppet at `pose`, without the
/// layers in `without`, does not show in their colour (explaining_layers).
template <class Deferred = void>
inline Mask unexplained_pixels(const Puppet& puppet, const Pose& pose, const std::vector<int>& without,
                               const ColorTarget& target, double tolerance = 0.01) {
  const LabelImage shown = explaining_layers(puppet, pose, without, target, tolerance);
  Mask out(target.width(), target.height(), 1, 0);
  for (std::size_t i = 0; i < out.data.size(); ++i)
    if (target.mask[0].data[i] >= 0.5f && shown.data[i] < 0) out.data[i] = 255;
  return out;
}

/// τ times the mean, over a layer's colour points, of (1 − E_pixel) for the
/// points that land on an unexplained pixel (unexplained_pixels): how much of
/// what nobody else shows this placement of the layer shows.
template <class Deferred = void>
inline double coverage_reward(const Puppet& puppet, const LayerColorPoints& cp, const double* params, double scale,
                              const ColorTarget& target, int level, const Mask& unexplained, double tau) {
  if (cp.points.empty()) return 0.0;
  const Layer& layer = puppet.layers[static_cast<std::size_t>(cp.layer)];
  double sum = 0;
  for (std::size_t k = 0; k < cp.points.size(); ++k) {
    const Eigen::Vector3d v = skinned_pose<double>(cp.points[k], layer.handles, params);
    const Vec2d q = apply_scale<double>(scale, puppet.centroid, Vec2d(v[0], v[1]));
    const int x = static_cast<int>(std::lround(q.x())), y = static_cast<int>(std::lround(q.y()));
    if (x < 0 || y < 0 || x >= unexplained.width || y >= unexplained.height || unexplained(x, y) < 128) continue;
    sum += 1.0 - color_pixel_energy(target, level, cp.colours[k], q);
  }
  return tau * sum / static_cast<double>(cp.points.size());
}

struct DenseRegistrationOptions {
  double tau_color = 3.0;   ///< τ_color (docs/method.md §3: 3·it in iteration it)
  double tau_corrs = 1.0;   ///< τ_corrs
  double tau_joint = 1.0;   ///< τ_joint
  double tau_arap = 1.0;    ///< τ_arap
  /// [choice] Cauchy loss on each correspondence with this scale in px (0: the
  /// plain squares of docs/method.md §3); a wrong match then pulls with bounded force.
  double correspondence_loss_px = 0;
  /// Coarse-to-fine: the levels of the ColorTarget used, coarsest first
  /// (all its levels by default, down to 0, the frame itself).
  int coarsest_level = -1;
  /// Solve the global scale (docs/method.md §2). Colour alone cannot tell the root's
  /// scale (a shrunken root hides its occluded and boundary pixels), so [choice]:
  /// the scale starts from the ratio of the character's areas in the target and
  /// in the current render (or the sparse matches': match_scale_tolerance), is
  /// held while the layers are solved one by one, and is solved in the final
  /// joint refinement of all layers.
  bool solve_scale = true;
  /// Start the scale from the ratio of the character's areas (see solve_scale);
  /// false: from `start` (capture_pose does so after its first iteration).
  bool scale_from_areas = true;
  /// [choice] Where the sparse matches tell a scale (scale_from_matches) that
  /// differs from the ratio of areas by more than this (in log; 0: never),
  /// start from the matches': a limb hidden in one frame and shown in the
  /// next changes the area by its own, and the layers were then searched and
  /// solved at a scale 10% off (the demo's frame 1 lost an arm so).
  double match_scale_tolerance = 0.05;
  /// Before the coarsest level, try turning the layer about its joint (the
  /// root: about its centroid) by ±k·rotation_step up to ±rotation_range and
  /// start from the best, or from the best of search_candidates once each is
  /// solved [choice: two limbs of one colour make the colour energy bimodal,
  /// and its coarse levels alone do not always pick the right mode].
  /// The search scores the colour term plus the layer's correspondences under
  /// a Cauchy loss (scale search_loss_px). It runs for a layer hidden at the
  /// start too. Ranges: the whole circle for a child layer (limbs turn
  /// up to ±90° from any start), ±30° for the root.
  double rotation_range = 3.1415926535897931;
  double root_rotation_range = 0.52359877559829882;
  /// The layers searched, by layer index (empty: every layer; a layer past
  /// the end of a shorter vector is not searched).
  std::vector<bool> searched_layers;
  double rotation_step = 0.17453292519943295;  ///< 10°
  double search_loss_px = 5.0;
  /// [choice] The search also rewards a placement for showing what the
  /// layers placed so far leave unexplained (coverage_reward, this weight
  /// times τ_color; 0: off). Colour alone lets a limb hide behind a body
  /// part of its own colour, where its pixels match as well as anywhere.
  double search_coverage_weight = 0.5;
  /// [choice] Also try a bendable leaf layer unbent (its reference shape,
  /// rigid, about its joint): a limb bent in the previous frame and straight
  /// in this one matches no rotation of its previous shape.
  bool search_unbent = true;
  /// [choice] In the search, a match of the searched layer (or one below it)
  /// whose target pixel a layer placed earlier in this pass already shows in
  /// its colour does not vote: two limbs alike match each other's pixels, and
  /// such matches led a limb onto its twin (bench_accuracy, mixed).
  bool search_skip_explained_matches = true;
  /// [choice] Below a non-root layer, each child (with its descendants) is
  /// turned about its joint to its best angle for every candidate angle of
  /// the layer (36 × 36 placements of an upper arm and its forearm): a bent
  /// elbow matches no angle of the upper arm with the forearm held at the
  /// start's bend. false: the children are carried rigidly.
  bool search_nested = true;
  /// [choice] At most about this many colour points a layer in the search
  /// (every n-th; 0: all): it scores the blurred coarsest level.
  int search_point_count = 400;
  /// [choice] The search keeps up to this many placements (1: its best
  /// only): those of distinct angles (search_candidate_separation apart)
  /// whose score is within search_candidate_margin · |best| of the best.
  /// Each is solved coarse to fine, and the one that scores best on the
  /// finest level (the same score: colour − coverage + matches) is kept. The
  /// coarse score is on a knife edge between two modes (8-bit rounding of
  /// the same frame flipped it); the solved, sharp score tells them apart.
  int search_candidates = 3;
  /// [choice] The start placement is solved and scored with the candidates
  /// (capture_pose sets it after its first iteration, whose start is a fit
  /// already): a search then never leaves a fit for a placement that scores
  /// worse once solved.
  bool search_keeps_start = false;
  double search_candidate_margin = 0.25;
  double search_candidate_separation = 0.52359877559829882;  ///< 30°
  /// Carry each child along with its parent once the parent is solved (carry_child).
  bool carry_children = true;
  /// [choice] On a blurred level k the colour term uses 1 in 4^k of the layer's
  /// pixels (never fewer than min_level_points); the finest level uses all.
  bool subsample_levels = true;
  /// [choice] Before a child layer is solved, its correspondences must agree
  /// with its joint: a match q → p is dropped when | ‖p − J‖ − s‖q − j‖ | exceeds
  /// joint_consistency_px + joint_consistency_fraction · s‖q − j‖ (J: where the
  /// placed parent puts the joint j). 0: keep every match.
  double joint_consistency_px = 8.0;
  double joint_consistency_fraction = 0.1;
  /// [choice] E_bare (fit/bare_pixels.hpp): the pairs that pull the puppet
  /// over the character pixels it leaves bare, weighted by tau_bare (0:
  /// off), plain squares, in every solve. capture_pose sets both in each
  /// iteration (from CaptureOptions::tau_bare and the last fit; what is
  /// set here is overwritten). The rotation search neither scores them nor
  /// uses them to choose among its solved candidates.
  std::vector<Correspondence> bare_pairs;
  double tau_bare = 0;
  int min_level_points = 1000;
  /// After the layer-by-layer pass, refine all layers and the scale together
  /// on the finest level (the same energy, every block free).
  bool joint_refinement = true;
  /// [choice] Each solve stops when the cost changes by less than 1e-5 of
  /// itself (or the step by 1e-5 of the parameters): the loop of docs/method.md §7
  /// solves again with new matches, masks and τ_color, so the last digits of
  /// one solve are not worth their iterations. Against 1e-7 (bench_accuracy,
  /// 5 seeds × 6 frames a kind): 10–35 % less time a frame, the same errors
  /// but where a frame's retries took another path.
  SolverOptions solver = [] {
    SolverOptions o;
    o.max_iterations = 30;
    o.function_tolerance = 1e-5;
    o.parameter_tolerance = 1e-5;
    return o;
  }();
};

struct DenseRegistrationReport {
  std::vector<SolverSummary> layers;  ///< the last level's summary of each layer, by layer index
  SolverSummary joint;                ///< the joint refinement of all layers
  int solves = 0;
  double seconds = 0;
};

/// Registers the puppet to a target frame, starting from `start`.
/// @param target         the frame and the character mask, with blurred levels
/// @param layer_targets  optional, per layer: a target with that layer's soft mask
///                       (docs/method.md §6.6; null entries or an empty vector: `target`)
/// @param corrs          sparse correspondences (may be empty)
/// @return the registered pose
template <class Deferred = void>
inline Pose register_dense(const Puppet& puppet, const Pose& start, const ColorTarget& target,
                           const std::vector<Correspondence>& corrs, const DenseRegistrationOptions& options = {},
                           const std::vector<const ColorTarget*>& layer_targets = {},
                           DenseRegistrationReport* report = nullptr) {
  Pose pose = start;
  double scale = pose.scale;
  const Rendering current = render(puppet, start, RenderOptions{target.width(), target.height()});
  if (options.solve_scale && options.scale_from_areas) {
    double target_area = 0, render_area = 0;
    for (float m : target.mask[0].data) target_area += m;
    for (std::uint8_t a : current.alpha.data) render_area += a / 255.0;
    if (target_area > 0 && render_area > 0) scale = std::clamp(scale * std::sqrt(target_area / render_area), 0.25, 4.0);
    // Where the matches tell a scale off the areas' by more than
    // match_scale_tolerance, a part hidden in one pose and shown in the
    // other has changed the area: start from the matches' instead.
    const double matched = options.match_scale_tolerance > 0 ? scale_from_matches(corrs) : 0.0;
    if (matched > 0 && std::abs(std::log(matched / scale)) > options.match_scale_tolerance)
      scale = std::clamp(matched, 0.25, 4.0);
  }
  std::vector<MeshLocator> locators;
  locators.reserve(puppet.layers.size());
  for (const Layer& l : puppet.layers) locators.emplace_back(l.mesh);
  if (report) report->layers.assign(puppet.layers.size(), SolverSummary{});
  const auto t0 = std::chrono::steady_clock::now();
  // The colour points of every layer (visible at the start) and each layer's descendants.
  std::vector<LayerColorPoints> points(puppet.layers.size());
  std::vector<std::vector<int>> subtree(puppet.layers.size());
  std::vector<long> opaque_count(puppet.layers.size(), 0);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    points[l] = color_points(puppet, l, locators[l], visible_reference_pixels(puppet, pose, l, current, locators[l]));
    opaque_count[l] = static_cast<long>(opaque_pixels(puppet.layers[l]).size());
    for (int a = puppet.layers[l].parent, guard = 0; a >= 0 && guard < puppet.layer_count(); a = puppet.layers[a].parent, ++guard)
      subtree[a].push_back(l);
  }
  // Level k of the target is blurred by σ = 2^k: 1 in min(4^k, n/min_level_points) points suffices there.
  auto at_level = [&](const LayerColorPoints& cp, int level) {
    int step = 1;
    for (int k = 0; k < level; ++k) step *= 4;
    step = std::min(step, std::max(1, static_cast<int>(cp.points.size()) / std::max(1, options.min_level_points)));
    return every_nth_point(cp, options.subsample_levels ? step : 1);
  };
  auto target_of = [&](int l) -> const ColorTarget& {
    return (static_cast<int>(layer_targets.size()) > l && layer_targets[l]) ? *layer_targets[l] : target;
  };
  // The correspondences in use: those of a child layer that disagree with its
  // joint get weight 0 once its parent is placed (the mean stays over all).
  std::vector<Correspondence> active = corrs;
  std::vector<char> placed(puppet.layers.size(), 0);
  for (int l : puppet.tree_order()) {
    const Layer& layer = puppet.layers[l];
    const ColorTarget& t = target_of(l);
    if (options.joint_consistency_px > 0 && layer.parent >= 0 && !layer.joints.empty()) {
      // A point at distance r from the joint in the reference lands at about
      // s·r from where the parent now puts the joint (rigid about the hinge).
      const Vec2d j = layer.joints[0].at;
      const Vec2d J = apply_scale<double>(
          scale, puppet.centroid,
          skin_point<double>(puppet.layers[layer.parent], pose.layers[layer.parent].data(), locators[layer.parent].locate(j)));
      // When most of the layer's weight disagrees, the parent is the one that
      // is wrong (its matches may be all wrong): keep them, they will move it
      // in the joint refinement.
      std::vector<std::size_t> drop;
      double kept = 0, total = 0;
      for (std::size_t i = 0; i < active.size(); ++i) {
        const Correspondence& c = active[i];
        if (c.layer != l || c.weight <= 0) continue;
        const double r = scale * (c.reference - j).norm(), d = (c.target - J).norm();
        total += c.weight;
        if (std::abs(d - r) > options.joint_consistency_px + options.joint_consistency_fraction * r)
          drop.push_back(i);
        else
          kept += c.weight;
      }
      if (kept >= 0.5 * total)
        for (std::size_t i : drop) active[i].weight = 0;
    }
    const LayerColorPoints& cp = points[l];
    const Eigen::VectorXd before = pose.layers[l];
    // One coarse-to-fine step of the layer: solve it on `level` (false: nothing to solve).
    auto solve_at = [&](int level) {
      Problem problem;
      double* params = pose.layers[l].data();
      problem.add_parameter_block(params, layer.parameter_count());
      problem.add_parameter_block(&scale, 1);
      if (options.tau_color > 0)
        add_color_residuals(problem, puppet, at_level(cp, level), params, &scale, t, options.tau_color, level);
      if (options.tau_corrs > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, active, options.tau_corrs,
                                     options.correspondence_loss_px);
      if (options.tau_bare > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, options.bare_pairs,
                                     options.tau_bare);
      if (options.tau_arap > 0) add_arap_residuals(problem, layer, params, options.tau_arap);
      if (layer.parent >= 0 && !layer.joints.empty() && options.tau_joint > 0) {
        double* parent_params = pose.layers[layer.parent].data();
        add_joint_residuals(problem, puppet, l, parent_params, params, options.tau_joint);
        problem.set_parameter_block_constant(parent_params);
      }
      problem.set_parameter_block_constant(&scale);
      if (problem.residual_blocks().empty()) return false;
      SolverOptions so = options.solver;
      if (layer.handle_count() > 1) {
        // Reject a step that inverts a face (docs/method.md §3).
        so.step_check = [&layer, params] {
          Eigen::Matrix<double, Eigen::Dynamic, 2> V;
          skin_vertices<double>(layer, params, V);
          return no_inverted_face(layer, V);
        };
      }
      const SolverSummary s = solve(so, problem);
      if (report) {
        report->layers[l] = s;
        ++report->solves;
      }
      return true;
    };
    const int coarsest = options.coarsest_level < 0 ? t.levels() - 1 : std::min(options.coarsest_level, t.levels() - 1);
    for (int level = coarsest; level >= 0; --level) {
      const bool layer_searched = options.searched_layers.empty() ||
                                  (static_cast<std::size_t>(l) < options.searched_layers.size() &&
                                   options.searched_layers[static_cast<std::size_t>(l)]);
      const double range = !layer_searched ? 0.0 : layer.parent < 0 ? options.root_rotation_range : options.rotation_range;
      if (level == coarsest && range > 0 && options.rotation_step > 0 && opaque_count[l] > 0) {
        // Rotation search on the coarsest level: the layer turns about its
        // joint with its descendants attached; scored by the colour term and
        // the correspondences of the layer and its descendants.
        const Vec2d c = layer_pivot(layer, locators[l], pose.layers[l].data());
        std::vector<int> moved = {l};
        moved.insert(moved.end(), subtree[l].begin(), subtree[l].end());
        std::vector<int> moved_index(puppet.layers.size(), -1);  // layer → its index in `moved`, −1: not moved
        for (std::size_t i = 0; i < moved.size(); ++i) moved_index[moved[i]] = static_cast<int>(i);
        std::vector<Eigen::VectorXd> keep, best;
        std::vector<LayerColorPoints> search_points;
        // The search samples the blurred coarsest level (search_point_count).
        auto thin = [&](const LayerColorPoints& cp) {
          const int n = static_cast<int>(cp.points.size());
          return options.search_point_count > 0 && n > options.search_point_count
                     ? every_nth_point(cp, n / options.search_point_count)
                     : cp;
        };
        bool hidden_at_start = false;
        for (int m : moved) {
          keep.push_back(pose.layers[m]);
          // All visible points: the search decides the mode. [choice] A layer
          // mostly hidden at the start (behind another in the previous
          // frame's pose) is scored by all its opaque pixels: by its visible
          // ones alone it would have nothing to show where it went.
          if (2 * points[m].points.size() < static_cast<std::size_t>(opaque_count[m])) {
            search_points.push_back(thin(color_points(puppet, m, locators[m], opaque_pixels(puppet.layers[m]))));
            hidden_at_start = true;
          } else {
            search_points.push_back(thin(points[m]));
          }
        }
        best = keep;
        Mask unexplained;
        if (options.search_coverage_weight > 0 && options.tau_color > 0) {
          pose.scale = scale;
          unexplained = unexplained_pixels(puppet, pose, moved, target);
        }
        std::vector<Correspondence> searched = active;  // the matches the search scores
        if (options.search_skip_explained_matches) {
          // A match on a pixel that a placed layer shows is that layer's
          // (search_skip_explained_matches).
          std::vector<int> unplaced;
          for (int m = 0; m < puppet.layer_count(); ++m)
            if (!placed[static_cast<std::size_t>(m)]) unplaced.push_back(m);  // the moved layers among them
          pose.scale = scale;
          const LabelImage shown_by_placed = explaining_layers(puppet, pose, unplaced, target);
          for (Correspondence& c : searched) {
            if (c.weight <= 0 || moved_index[static_cast<std::size_t>(c.layer)] < 0) continue;
            const int x = static_cast<int>(std::lround(c.target.x())), y = static_cast<int>(std::lround(c.target.y()));
            if (shown_by_placed.contains(x, y) && shown_by_placed(x, y) >= 0) c.weight = 0;
          }
        }
        double best_cost = std::numeric_limits<double>::infinity();
        const int steps = static_cast<int>(std::floor(range / options.rotation_step + 1e-9));
        // A bendable leaf layer (several handles, a joint, no descendants) is
        // also tried unbent (search_unbent): its reference shape, rigid,
        // turned about the joint to every angle of the full circle.
        const bool unbent = options.search_unbent && moved.size() == 1 && layer.handle_count() > 1 &&
                            !layer.joints.empty() && layer.parent >= 0;
        const int circle_steps = static_cast<int>(std::floor(2 * 3.14159265358979323846 / options.rotation_step + 1e-9));
        const int rest_steps = unbent ? circle_steps : 0;
        // The score of moved layer i where it is now: colour − coverage + matches.
        auto score_at = [&](std::size_t i, int at) {
          const int m = moved[i];
          const ColorTarget& tm = target_of(m);
          const int lv = std::min(at, tm.levels() - 1);
          double v = 0;
          if (options.tau_color > 0)
            v += color_cost(puppet, search_points[i], pose.layers[m].data(), scale, tm, options.tau_color, lv);
          if (!unexplained.data.empty())
            v -= coverage_reward(puppet, search_points[i], pose.layers[m].data(), scale, tm, lv, unexplained,
                                 options.search_coverage_weight * options.tau_color);
          if (options.tau_corrs > 0)
            v += correspondence_cost(puppet, m, locators[m], pose.layers[m].data(), scale, searched, options.tau_corrs,
                                     options.search_loss_px);
          return v;
        };
        auto score = [&](std::size_t i) { return score_at(i, level); };
        // Below a non-root layer, each child group is turned to its best
        // angle for every angle of the layer (search_nested).
        std::vector<std::vector<std::size_t>> groups;  // per direct child: its indices in `moved`
        if (options.search_nested && layer.parent >= 0)
          for (std::size_t i = 1; i < moved.size(); ++i)
            if (puppet.layers[moved[i]].parent == l && !puppet.layers[moved[i]].joints.empty()) {
              std::vector<std::size_t> g = {i};
              for (int d : subtree[moved[i]]) g.push_back(static_cast<std::size_t>(moved_index[d]));
              groups.push_back(std::move(g));
            }
        std::vector<char> grouped(moved.size(), 0);
        for (const auto& g : groups)
          for (std::size_t i : g) grouped[i] = 1;
        struct Candidate {
          double cost;
          double phi;
          bool rest;
          std::vector<Eigen::VectorXd> placement;
        };
        std::vector<Candidate> tried;
        for (int k = 0; k <= 2 * steps + rest_steps; ++k) {
          const bool rest = k > 2 * steps;
          const double phi = rest ? (k - 2 * steps - 1) * options.rotation_step
                                  : (k % 2 ? 1 : -1) * ((k + 1) / 2) * options.rotation_step;  // 0, −Δ, +Δ, −2Δ, ...
          double cost = 0;
          for (std::size_t i = 0; i < moved.size(); ++i) {
            const int m = moved[i];
            pose.layers[m] = keep[i];
            if (rest) {
              // x ↦ R(φ)(x − j) + c for every handle: θ_i = φ, t_i = (R − I)(h_i − j) + c − j.
              const Vec2d j = layer.joints[0].at;
              for (int h = 0; h < layer.handle_count(); ++h) {
                const Vec2d t = rotate<double>(phi, layer.handles[h] - j) - (layer.handles[h] - j) + c - j;
                pose.layers[m][3 * h] = phi;
                pose.layers[m][3 * h + 1] = t.x();
                pose.layers[m][3 * h + 2] = t.y();
              }
            } else {
              turn_layer(puppet.layers[m], phi, c, pose.layers[m].data());
            }
            if (!grouped[i]) cost += score(i);
          }
          for (const auto& g : groups) {
            const int ch = moved[g[0]];
            const Vec2d cj = layer_pivot(puppet.layers[ch], locators[ch], pose.layers[ch].data());
            std::vector<Eigen::VectorXd> base, chosen;
            for (std::size_t i : g) base.push_back(pose.layers[moved[i]]);
            chosen = base;
            double best_g = std::numeric_limits<double>::infinity();
            for (int kk = 0; kk < circle_steps; ++kk) {
              const double psi = (kk % 2 ? 1 : -1) * ((kk + 1) / 2) * options.rotation_step;
              double v = 0;
              for (std::size_t a = 0; a < g.size(); ++a) {
                pose.layers[moved[g[a]]] = base[a];
                turn_layer(puppet.layers[moved[g[a]]], psi, cj, pose.layers[moved[g[a]]].data());
                v += score(g[a]);
              }
              if (v < best_g) {
                best_g = v;
                for (std::size_t a = 0; a < g.size(); ++a) chosen[a] = pose.layers[moved[g[a]]];
              }
            }
            for (std::size_t a = 0; a < g.size(); ++a) pose.layers[moved[g[a]]] = chosen[a];
            cost += best_g;
          }
          if (cost < best_cost) {
            best_cost = cost;
            for (std::size_t i = 0; i < moved.size(); ++i) best[i] = pose.layers[moved[i]];
          }
          if (options.search_candidates > 1) {
            std::vector<Eigen::VectorXd> at;
            for (int m : moved) at.push_back(pose.layers[m]);
            tried.push_back({cost, phi, rest, std::move(at)});
          }
        }
        // The candidates: the best, then those of distinct angles within the margin (search_candidates).
        std::vector<const Candidate*> chosen;
        if (options.search_candidates > 1 && std::isfinite(best_cost)) {
          std::vector<const Candidate*> order;
          for (const Candidate& cd : tried) order.push_back(&cd);
          std::stable_sort(order.begin(), order.end(), [](const Candidate* a, const Candidate* b) { return a->cost < b->cost; });
          const double limit = best_cost + options.search_candidate_margin * std::abs(best_cost);
          for (const Candidate* cd : order) {
            if (static_cast<int>(chosen.size()) >= options.search_candidates || cd->cost > limit) break;
            bool distinct = true;
            for (const Candidate* o : chosen) {
              const double d = std::remainder(cd->phi - o->phi, 2 * 3.14159265358979323846);
              distinct = distinct && (cd->rest != o->rest || std::abs(d) >= options.search_candidate_separation);
            }
            if (distinct) chosen.push_back(cd);
          }
        }
        // The start itself is a candidate (search_keeps_start).
        Candidate start_candidate, best_candidate;  // filled only when used
        if (options.search_keeps_start && std::isfinite(best_cost)) {
          start_candidate = {0, 0, false, keep};
          best_candidate = {best_cost, 0, false, best};
          if (chosen.empty()) chosen.push_back(&best_candidate);
          bool there = false;
          for (const Candidate* cd : chosen) there = there || cd->placement == keep;
          if (!there) chosen.push_back(&start_candidate);
        }
        // It turned out of hiding: its colour points are those visible now.
        auto refresh_points = [&] {
          if (!hidden_at_start || pose.layers[moved[0]] == keep[0]) return;
          pose.scale = scale;
          const Rendering now = render(puppet, pose, RenderOptions{target.width(), target.height()});
          for (int m : moved) points[m] = color_points(puppet, m, locators[m], visible_reference_pixels(puppet, pose, m, now, locators[m]));
        };
        if (chosen.size() > 1) {
          // Solve each candidate coarse to fine; keep the one the finest level scores best.
          std::vector<LayerColorPoints> points_before;
          for (int m : moved) points_before.push_back(points[m]);
          double best_final = std::numeric_limits<double>::infinity();
          std::vector<Eigen::VectorXd> best_solved = best;
          std::vector<LayerColorPoints> best_points = points_before;
          for (const Candidate* cd : chosen) {
            for (std::size_t i = 0; i < moved.size(); ++i) pose.layers[moved[i]] = cd->placement[i], points[moved[i]] = points_before[i];
            refresh_points();
            for (int lv = level; lv >= 0; --lv)
              if (!solve_at(lv)) break;
            double final_cost = 0;
            for (std::size_t i = 0; i < moved.size(); ++i) final_cost += score_at(i, 0);
            if (final_cost < best_final) {
              best_final = final_cost;
              for (std::size_t i = 0; i < moved.size(); ++i) best_solved[i] = pose.layers[moved[i]], best_points[i] = points[moved[i]];
            }
          }
          for (std::size_t i = 0; i < moved.size(); ++i) pose.layers[moved[i]] = best_solved[i], points[moved[i]] = best_points[i];
          break;  // every level of the layer is solved
        }
        for (std::size_t i = 0; i < moved.size(); ++i) pose.layers[moved[i]] = best[i];
        refresh_points();
      }
      if (!solve_at(level)) break;
    }
    placed[static_cast<std::size_t>(l)] = 1;
    if (options.carry_children)
      for (int c = 0; c < puppet.layer_count(); ++c)
        if (puppet.layers[c].parent == l)
          carry_child(layer, locators[l], before.data(), pose.layers[l].data(), puppet.layers[c], locators[c],
                      pose.layers[c].data());
  }
  if (options.joint_refinement) {
    Problem problem;
    std::vector<std::vector<Vec2d>> pixels(puppet.layers.size());
    for (int l = 0; l < puppet.layer_count(); ++l) {
      const Layer& layer = puppet.layers[l];
      const ColorTarget& t =
          (static_cast<int>(layer_targets.size()) > l && layer_targets[l]) ? *layer_targets[l] : target;
      double* params = pose.layers[l].data();
      problem.add_parameter_block(params, layer.parameter_count());
      if (options.tau_color > 0)
        add_color_residuals(problem, puppet, l, locators[l], params, &scale,
                            visible_reference_pixels(puppet, pose, l, current, locators[l]), t, options.tau_color, 0);
      if (options.tau_corrs > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, active, options.tau_corrs,
                                     options.correspondence_loss_px);
      if (options.tau_bare > 0)
        add_correspondence_residuals(problem, puppet, l, locators[l], params, &scale, options.bare_pairs,
                                     options.tau_bare);
      if (options.tau_arap > 0) add_arap_residuals(problem, layer, params, options.tau_arap);
      if (layer.parent >= 0 && !layer.joints.empty() && options.tau_joint > 0)
        add_joint_residuals(problem, puppet, l, pose.layers[layer.parent].data(), params, options.tau_joint);
    }
    problem.add_parameter_block(&scale, 1);
    if (!options.solve_scale) problem.set_parameter_block_constant(&scale);
    SolverOptions so = options.solver;
    so.step_check = [&] {
      for (int l = 0; l < puppet.layer_count(); ++l) {
        if (puppet.layers[l].handle_count() <= 1) continue;
        Eigen::Matrix<double, Eigen::Dynamic, 2> V;
        skin_vertices<double>(puppet.layers[l], pose.layers[l].data(), V);
        if (!no_inverted_face(puppet.layers[l], V)) return false;
      }
      return true;
    };
    const SolverSummary s = solve(so, problem);
    if (report) {
      report->joint = s;
      ++report->solves;
    }
  }
  pose.scale = scale;
  if (report) report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return pose;
}

}  // namespace lpuppet
// ---- end lpuppet/fit/dense_registration.hpp ----

namespace lpuppet {

/// Every parameter of docs/method.md §7, with its default.
struct CaptureOptions {
  int max_iterations = 12;            ///< docs/method.md §7: it = 1..12
  double convergence_px = 0.05;       ///< stop when no vertex moved more than this in an iteration
  /// [choice] Which vertices the convergence test (and rematch_until_px)
  /// looks at: only those the frame shows, i.e. whose pixel the hard
  /// segmentation gives to their own layer. A hidden limb has no colour and
  /// few matches to hold it and creeps by a pixel an iteration without
  /// changing a visible pixel; counting it (docs/method.md §7 literally: every vertex,
  /// `false`) keeps nearly every frame at 12 iterations for no gain in
  /// accuracy (bench_accuracy, iterations-4 against lpuppet).
  bool converge_on_visible_vertices = true;
  /// [choice] Once the matches and soft masks are held (rematch_until_px), an
  /// iteration that moves no visible vertex more than this also ends the
  /// loop (0: only convergence_px). What is left then is the drift of the
  /// τ_color = 3·it schedule: a layer of several handles bends by about a
  /// tenth of a pixel an iteration as colour gains weight over ARAP, and a
  /// frame would otherwise always take 12 iterations.
  double settled_px = 0.25;
  /// [choice] Once the matches and soft masks are held, an iteration whose
  /// visible vertices (as converge_on_visible_vertices) move less than this
  /// on average also ends the loop (0: off). A limb or tail that its soft
  /// mask holds back creeps out a pixel or two an iteration while the rest
  /// is still; settled_px, a maximum, waits for it to 12 iterations.
  /// Measured (bench_accuracy, 5 seeds × 6 frames a kind, against 0): mixed
  /// 1.21 → 1.12 px and a median of 2.50 → 1.42 s a frame (8 → 4
  /// iterations), the other kinds within 0.01 px and 10–20 % faster.
  double settled_mean_px = 0.1;
  double tau_color_per_iteration = 3; ///< τ_color = 3·it (docs/method.md §3)
  /// Coarse-to-fine levels of the first iteration (1 + blurred copies, σ = 2^k);
  /// later iterations start near the answer and use `refine_levels`.
  int levels = 4;
  int refine_levels = 1;
  /// [choice] The iterations that search layer rotations (DenseRegistrationOptions;
  /// 0: none, 1: the first only, max_iterations: every one): a limb that the first pass
  /// put in the wrong place can still jump to the right one once the others
  /// are fitted and the matches are made per layer, inside the soft masks.
  int search_iterations = 2;
  /// The dense registration; its layer rotation search runs in the first
  /// search_iterations iterations, later ones start from the previous pose.
  DenseRegistrationOptions dense;
  ImageMatchOptions matching;
  LayerSegmentationOptions segmentation;
  SoftMaskOptions soft_masks;
  /// Paper §4.1: "we treat the resulting deformed puppet f_0 = P(Θ_0) as an
  /// image": from this iteration on, the sparse step matches the frame
  /// against the puppet rendered at the current pose (the start, then the
  /// last fit), and each keypoint found on that rendering becomes the
  /// reference point under it (the inverse map); before it, against the
  /// reference drawing. 0: the reference drawing in every iteration. From the
  /// second iteration, once a fit is near, the descriptors of the posed
  /// puppet and the frame agree and the vote's similarity transforms are near
  /// the identity: the wrong matches of the second iteration drop from 14–17 %
  /// to 3–9 % of the weight (tests/fit/capture.cpp). [choice] From the first
  /// too (1): the previous frame's fit is matched, which on an animation's
  /// frames is near the next (in the first iteration too: tests/fit/capture.cpp).
  /// Where the start is the fit of an unrelated pose its errors are matched
  /// too, and a retry or restart from the reference pose matches the drawing
  /// (the reference posed). Measured against 2 (bench_accuracy, README
  /// session 13): on a smooth walk deformable 1.57 → 1.13 px, mixed 0.77 →
  /// 0.53; on independent poses articulated 0.59 → 0.49, low-texture 1.94 →
  /// 1.48, deformable 2.23 → 2.45. The figures of rematch_iterations below
  /// were measured at 2.
  int match_posed_from = 1;
  /// Correspondences whose confidence ω(q, corr q)/max ω is below this are dropped [choice].
  double min_match_confidence = 0.05;
  /// [choice] Sparse correspondences and soft masks are computed again in each
  /// iteration until one moves no vertex more than this, then held: a re-vote
  /// or a segmentation that flips a few matches or border pixels moves the pose
  /// by a few tenths of a pixel forever, and the loop would never meet convergence_px.
  double rematch_until_px = 1.0;
  /// [choice] ... and in at most this many iterations (0: no limit). The
  /// matches against the posed puppet (match_posed_from) change with every
  /// pose, and a vertex or two then moves a pixel or more in each iteration
  /// while the fit stays where it is: matching on to iteration 12 gives about
  /// the same errors as stopping after 6 (mixed 0.96 against 1.01 px) at
  /// 1.2× the median seconds a frame; after 3 or 4, mixed 1.12 and 1.03 px.
  int rematch_iterations = 6;
  /// [choice] robust loss on the correspondence term: Cauchy with this scale
  /// in px (0: plain squares as docs/method.md §3 writes E_corrs). A wrong match then
  /// pulls with a bounded force instead of one that grows with its error; a fit
  /// that this leaves doubtful is retried with plain squares.
  double correspondence_loss_px = 5;
  /// [choice] Below this confidence the fit is tried again (capture_pose); 0: never.
  double retry_below_confidence = 0.75;
  /// [choice] A fit whose confidence is at least retry_below_confidence but
  /// below this is tried again (capture_pose; 0: never): from its start with
  /// plain squares, from the reference pose when it started elsewhere, and
  /// from its start by colour alone (retry_without_correspondences). The
  /// previous frame's fit can hold a limb on the wrong side of another, where
  /// the robust loss does not let the matches pull it back; and the matches
  /// of a character stretched far from its drawing can hold it compact (a
  /// ghost whose skirt's teeth matched the wrong teeth: 8.3 px at confidence
  /// 0.82 from the reference, 2.1 px at 0.92 by colour alone). 0.88 since
  /// E_bare (tau_bare): the ghosts it stretches but whose wrong matches still
  /// hold them off score 0.855–0.87, and the fit without the matches then
  /// wins (bench_accuracy, deformable seed 2 frame 0, with E_bare: 5.35 px at
  /// 0.86 with the restart below 0.86, 1.18 px at 0.95 with it below 0.88).
  double restart_below_confidence = 0.88;
  /// [choice] Retries also fit by colour alone, without the sparse matches
  /// (E_bare, a pull toward the character too, stays: tau_bare)
  /// (retries: from `start` first and from the reference last; restarts:
  /// from `start` last; capture_pose): where the layers have little texture
  /// the matches point anywhere
  /// (bench_accuracy, low-texture: 9.45 → 2.51 px mean), and on a character
  /// stretched far from its drawing the matches of a flat region land where
  /// the vote's similarity transforms would put it unstretched.
  bool retry_without_correspondences = true;
  /// [choice] Iterations of each retry; the retry that wins is then run on
  /// from where it stopped (a doubtful frame costs about one fit more, not three).
  int retry_iterations = 3;
  /// [choice] When the puppet at the start pose overlaps the frame's character
  /// by less than this IoU, the root is first moved so that the centroids
  /// agree (the character may be anywhere in a frame of another size).
  double recentre_below_iou = 0.3;

  // Ablations (the paper's Figure 8) and the one-pass variant.
  // E_bare is not one of the paper's terms: tau_bare = 0 turns it off, and
  // use_correspondences = false leaves it on.
  bool use_correspondences = true;
  bool use_color = true;
  bool use_arap = true;
  bool use_joints = true;
  bool use_soft_masks = true;  ///< false: every layer is registered to the whole character mask
  /// [choice] τ_bare of E_bare (fit/bare_pixels.hpp; 0: off): from the
  /// second iteration on, each character pixel that the last fit leaves
  /// bare pulls the nearest rendered pixel of a bendable layer, the pairs
  /// made again every iteration (ICP). Measured (bench_accuracy, 5 seeds ×
  /// 6 frames, against 0): see README.
  double tau_bare = 0.3;
  BarePixelOptions bare;
  int threads = 1;             ///< for the solver and the matching (results do not depend on it)
};

/// What the progress callback is told after each iteration.
struct CaptureProgress {
  int iteration = 0;     ///< 1-based
  int max_iterations = 0;
  double energy = 0;     ///< E(Θ) at the end of the iteration
  double moved_px = 0;   ///< largest vertex motion of the iteration (of the visible ones: CaptureOptions)
  double seconds = 0;    ///< since the start of the capture
};

/// Called after every iteration; return false to cancel (the result so far is
/// returned, `cancelled` set). A retried fit (CaptureOptions::retry_below_confidence)
/// reports its iterations again from 1.
using CaptureCallback = std::function<bool(const CaptureProgress&)>;

/// The terms of E(Θ) (docs/method.md §3) at the fitted pose, each the mean over its
/// elements summed over layers, E_bare (bare_pixels.hpp) over the pairs of
/// the last iteration (made from the pose before its solve, so not 0 at a
/// fit that now covers the character), and the weighted total. tau_bare is
/// 0 unless set: energy_terms leaves E_bare out of the total, and
/// capture_pose sets the weights it used (0 in a fit's first iteration).
struct EnergyTerms {
  double corrs = 0, color = 0, joint = 0, arap = 0, bare = 0;
  double tau_corrs = 1, tau_color = 1, tau_joint = 1, tau_arap = 1, tau_bare = 0;
  double total() const {
    return tau_corrs * corrs + tau_color * color + tau_joint * joint + tau_arap * arap + tau_bare * bare;
  }
};

struct CaptureResult {
  Pose pose;                  ///< the fitted pose (handle parameters and the global scale)
  LabelImage labels;          ///< W by H: the layer of each character pixel (hard segmentation), −1 background
  std::vector<Mask> soft_masks;  ///< per layer, W by H: A_l of the last iteration
  /// W by H by 2: per character pixel the reference point on its labelled
  /// layer (P⁻¹ through the layer's posed mesh, margin included), NaN where
  /// the layer's mesh does not reach.
  ImageF correspondence;
  Rendering rendering;        ///< the puppet at the fitted pose, frame size
  std::vector<Correspondence> matches;  ///< the sparse correspondences of the last iteration
  EnergyTerms energy;
  /// In [0, 1]: the mean colour confidence c_{L(p)}(p) over the character
  /// times the overlap (IoU) of the fitted puppet with the character. Low
  /// when the fit is doubtful (for instance a frame of another character).
  /// [choice] Both leave out the character pixels that the fitted puppet
  /// leaves bare where a layer shows a part the reference drawing hid behind
  /// a nearer layer (detail::capture::judged_pixels): the puppet cannot tell
  /// what is there, so they speak neither for the fit nor against it.
  double confidence = 0;
  double color_agreement = 0, overlap = 0;  ///< its two factors
  int iterations = 0;
  int attempts = 1;  ///< fits tried (retries of a doubtful fit and restarts included; see retry_below_confidence, restart_below_confidence)
  bool converged = false;
  bool cancelled = false;
  double seconds = 0;
};

namespace detail {
namespace capture {

/// Calls f(distance) for each posed vertex, the distance it moved between
/// two poses: every vertex, or with `visible_in` only those whose pixel (at
/// pose b) shows their own layer.
template <class F>
void for_each_vertex_motion(const Puppet& puppet, const Pose& a, const Pose& b, const LabelImage* visible_in, F&& f) {
  const std::vector<Eigen::MatrixX2d> va = posed_vertices(puppet, a), vb = posed_vertices(puppet, b);
  for (std::size_t l = 0; l < va.size(); ++l)
    for (Eigen::Index i = 0; i < va[l].rows(); ++i) {
      if (visible_in) {
        const int x = static_cast<int>(std::lround(vb[l](i, 0))), y = static_cast<int>(std::lround(vb[l](i, 1)));
        if (x < 0 || y < 0 || x >= visible_in->width || y >= visible_in->height) continue;
        if ((*visible_in)(x, y) != static_cast<int>(l)) continue;
      }
      f((va[l].row(i) - vb[l].row(i)).norm());
    }
}

/// Largest distance a posed vertex (global scale applied) moved between two
/// poses. With `visible_in`, only vertices whose pixel at pose b is labelled
/// with their own layer count (no such vertex: 0).
template <class Deferred = void>
inline double max_vertex_motion(const Puppet& puppet, const Pose& a, const Pose& b,
                                const LabelImage* visible_in = nullptr) {
  double m = 0;
  for_each_vertex_motion(puppet, a, b, visible_in, [&m](double d) { m = std::max(m, d); });
  return m;
}

/// The mean distance the posed vertices moved between two poses, over the
/// vertices max_vertex_motion counts (all, or those visible in `visible_in`);
/// 0 where none counts.
template <class Deferred = void>
inline double mean_vertex_motion(const Puppet& puppet, const Pose& a, const Pose& b,
                                 const LabelImage* visible_in = nullptr) {
  double sum = 0;
  long n = 0;
  for_each_vertex_motion(puppet, a, b, visible_in, [&](double d) {
    sum += d;
    ++n;
  });
  return n ? sum / static_cast<double>(n) : 0.0;
}

/// The character pixels a fit can be judged on (CaptureResult::confidence):
/// 255 at every character pixel of the target except those the fitted
/// puppet leaves bare (rendered alpha < 128) where the posed mesh of a layer
/// puts one of its reference points that the reference drawing shows covered
/// by a nearer layer: a part hidden in the drawing, transparent in the
/// layer's PNG, that the frame may show.
/// @param posed      per layer the posed mesh vertices (posed_vertices)
/// @param fitted     the puppet rendered at that pose, target size
/// @param reference  composite_reference(puppet)
/// @param mask       W×H character mask of the target
template <class Deferred = void>
inline Mask judged_pixels(const Puppet& puppet, const std::vector<Eigen::MatrixX2d>& posed, const Rendering& fitted,
                          const Rendering& reference, const Mask& mask) {
  const int W = mask.width, H = mask.height;
  Mask out(W, H, 1, 0);
  for (std::size_t i = 0; i < mask.data.size(); ++i) out.data[i] = mask.data[i] >= 128 ? 255 : 0;
  for (int l = 0; l < puppet.layer_count() && l < static_cast<int>(posed.size()); ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    detail::segment::for_each_covered_pixel(layer, posed[static_cast<std::size_t>(l)], W, H,
                                            [&](int x, int y, double rx, double ry) {
      if (!out(x, y) || fitted.alpha(x, y) >= 128) return;
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!reference.layer.contains(ix, iy) || opaque(layer.alpha, ix, iy)) return;
      const int front = reference.layer(ix, iy);
      if (front >= 0 && front != l && puppet.layers[static_cast<std::size_t>(front)].depth < layer.depth) out(x, y) = 0;
    });
  }
  return out;
}

/// IoU of two masks (>= 128). With `judged` (judged_pixels), the pixels of b
/// that a leaves bare count only where judged is non-zero.
template <class Deferred = void>
inline double mask_iou(const Mask& a, const Mask& b, const Mask* judged = nullptr) {
  long inter = 0, uni = 0;
  for (std::size_t i = 0; i < a.data.size() && i < b.data.size(); ++i) {
    const bool x = a.data[i] >= 128, y = b.data[i] >= 128;
    if (y && !x && judged && !judged->data[i]) continue;
    inter += x && y;
    uni += x || y;
  }
  return uni > 0 ? double(inter) / double(uni) : 0.0;
}

/// The reference point under a sub-pixel position of a rendering: its inverse
/// map interpolated bilinearly where the four pixels around `pos` show the
/// same layer, else the nearest pixel's (NaN where no layer is). On
/// composite_reference the map is the identity, and this returns `pos`.
template <class Deferred = void>
inline Vec2d reference_point_at(const Rendering& source, const Vec2d& pos, int* layer) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const int x = static_cast<int>(std::lround(pos.x())), y = static_cast<int>(std::lround(pos.y()));
  *layer = source.layer.contains(x, y) ? source.layer(x, y) : -1;
  if (*layer < 0) return Vec2d(nan, nan);
  const int x0 = static_cast<int>(std::floor(pos.x())), y0 = static_cast<int>(std::floor(pos.y()));
  bool same = true;
  for (int dy = 0; dy <= 1 && same; ++dy)
    for (int dx = 0; dx <= 1 && same; ++dx)
      same = source.layer.contains(x0 + dx, y0 + dy) && source.layer(x0 + dx, y0 + dy) == *layer;
  if (!same) return Vec2d(source.reference(x, y, 0), source.reference(x, y, 1));
  // All four pixels around pos show the layer: the inverse map, bilinearly.
  double q[2];
  sample_bilinear<double>(source.reference, pos.x(), pos.y(), q);
  return Vec2d(q[0], q[1]);
}

/// Sparse matches → correspondences of the energy: each keypoint of the
/// source image (the puppet rendered at some pose) becomes the reference
/// point under it on the layer it shows (the rendering's inverse map), with
/// the weight ω of its match.
template <class Deferred = void>
inline std::vector<Correspondence> to_correspondences(const ImageMatch& m, const Rendering& source,
                                                      double min_confidence) {
  std::vector<Correspondence> out;
  for (std::size_t q = 0; q < m.ref.size(); ++q) {
    const int p = m.result.corr[q];
    if (p < 0 || m.result.confidence[q] < min_confidence) continue;
    int layer = -1;
    const Vec2d r = reference_point_at(source, m.ref[q].pos, &layer);
    if (layer < 0 || !r.allFinite()) continue;
    out.push_back({layer, r, m.tgt[static_cast<std::size_t>(p)].pos, m.result.confidence[q]});
  }
  return out;
}

}  // namespace capture
}  // namespace detail

/// The energy terms of docs/method.md §3 at a pose.
/// @param layer_targets  per layer the target of its colour term (null or empty: `target`)
/// @param bare_pairs     E_bare's pairs (bare_pixel_pairs; empty: E_bare = 0)
template <class Deferred = void>
inline EnergyTerms energy_terms(const Puppet& puppet, const Pose& pose, const ColorTarget& target,
                                const std::vector<Correspondence>& corrs,
                                const std::vector<const ColorTarget*>& layer_targets = {},
                                const std::vector<Correspondence>& bare_pairs = {}) {
  EnergyTerms e;
  const Rendering r = render(puppet, pose, RenderOptions{target.width(), target.height()});
  e.corrs = correspondence_energy(puppet, pose, corrs);
  e.bare = correspondence_energy(puppet, pose, bare_pairs);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[l];
    const MeshLocator loc(layer.mesh);
    const ColorTarget& t =
        (static_cast<int>(layer_targets.size()) > l && layer_targets[l]) ? *layer_targets[l] : target;
    e.color += color_energy(puppet, pose, l, visible_reference_pixels(puppet, pose, l, r, loc), t, 0);
    if (layer.parent >= 0) e.joint += joint_energy(puppet, pose, l);
    if (layer.handle_count() > 1) {
      Eigen::Matrix<double, Eigen::Dynamic, 2> V;
      skin_vertices<double>(layer, pose.layers[l].data(), V);
      e.arap += arap_energy(layer, V);
    }
  }
  return e;
}

/// Per target pixel labelled l, its reference point on layer l (P⁻¹ through
/// the posed mesh of l, which covers the layer's transparent margin too).
/// @return W by H by 2, NaN where the labelled layer's mesh does not reach
template <class Deferred = void>
inline ImageF labelled_correspondence(const Puppet& puppet, const Pose& pose, const LabelImage& labels) {
  const int W = labels.width, H = labels.height;
  ImageF out(W, H, 2, std::numeric_limits<float>::quiet_NaN());
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
  for (int l = 0; l < puppet.layer_count(); ++l)
    detail::segment::for_each_covered_pixel(puppet.layers[l], posed[l], W, H, [&](int x, int y, double rx, double ry) {
      if (labels(x, y) != l) return;
      out(x, y, 0) = static_cast<float>(rx);
      out(x, y, 1) = static_cast<float>(ry);
    });
  return out;
}

namespace detail {
namespace capture {
template <class Deferred = void>
inline CaptureResult capture_once(const Puppet& puppet, const Pose& start, const TargetFrame& frame,
                                  const CaptureOptions& options, const CaptureCallback& progress,
                                  int first_iteration = 1, const std::vector<Correspondence>* first_matches = nullptr);
}  // namespace capture
}  // namespace detail

/// Fits the puppet, from `start`, to one frame (docs/method.md §7).
/// [choice] A fit whose confidence is below options.retry_below_confidence is
/// tried again, each for retry_iterations, until one is confident: from
/// `start` by colour alone (retry_without_correspondences) and with plain
/// squares on the correspondences; then, if it did not start there, from the
/// reference pose as the first fit, with plain squares and by colour alone; a retry
/// more confident than the first fit is run on to max_iterations, and the most
/// confident fit is returned. A fit that is confident but less than
/// options.restart_below_confidence is tried again the same way, from `start`
/// with plain squares, then from the reference pose (if it started
/// elsewhere), then from `start` by colour alone, until one reaches
/// restart_below_confidence. ("By colour alone": without the sparse
/// matches; E_bare stays, CaptureOptions::tau_bare.)
/// @param puppet    a built puppet
/// @param start     the starting pose Θ_0 (the reference, or the fit of the frame this one follows)
/// @param frame     the target: RGB and the character mask (any size)
/// @param progress  optional; called after each iteration, returns false to cancel
/// @param first_matches  optional: the sparse correspondences of the first
///                  iteration of the first fit, instead of matching (for
///                  instance the cycle-consistent matches of a job,
///                  cycle_matches.hpp); retries and restarts match afresh
template <class Deferred = void>
inline CaptureResult capture_pose(const Puppet& puppet, const Pose& start, const TargetFrame& frame,
                                  const CaptureOptions& options = {}, const CaptureCallback& progress = {},
                                  const std::vector<Correspondence>* first_matches = nullptr) {
  const auto t0 = std::chrono::steady_clock::now();
  CaptureResult best = detail::capture::capture_once(puppet, start, frame, options, progress, 1, first_matches);
  const Pose reference = Pose::reference(puppet);
  bool at_reference = true;
  for (std::size_t l = 0; l < start.layers.size(); ++l)
    at_reference = at_reference && start.layers[l].isZero() && start.scale == 1.0;
  const bool doubtful = best.confidence < options.retry_below_confidence;
  const bool restart = !doubtful && best.confidence < options.restart_below_confidence;
  if (best.cancelled || !(doubtful || restart)) return best;
  std::vector<std::pair<Pose, CaptureOptions>> tries;
  CaptureOptions plain = options;
  plain.correspondence_loss_px = 0;
  CaptureOptions colour_alone = options;
  colour_alone.use_correspondences = false;
  const bool colour_retry = options.retry_without_correspondences && options.use_correspondences;
  if (restart) {
    if (options.correspondence_loss_px > 0) tries.emplace_back(start, plain);
    if (!at_reference) tries.emplace_back(reference, options);
    if (colour_retry) tries.emplace_back(start, colour_alone);
  } else {
    if (colour_retry) tries.emplace_back(start, colour_alone);
    if (options.correspondence_loss_px > 0) tries.emplace_back(start, plain);
    if (!at_reference) {
      tries.emplace_back(reference, options), tries.emplace_back(reference, plain);
      if (colour_retry) tries.emplace_back(reference, colour_alone);
    }
  }
  const double enough = restart ? options.restart_below_confidence : options.retry_below_confidence;
  int attempts = 1;
  const CaptureOptions* winner = nullptr;  // options of the best retry, if one beats the first fit
  for (const auto& [s, o] : tries) {
    CaptureOptions short_run = o;
    short_run.max_iterations = std::max(1, std::min(o.max_iterations, options.retry_iterations));
    CaptureResult r = detail::capture::capture_once(puppet, s, frame, short_run, progress);
    ++attempts;
    if (r.cancelled) return r;
    if (r.confidence > best.confidence) best = std::move(r), winner = &o;
    if (!(best.confidence < enough)) break;
  }
  if (winner && !best.converged && best.iterations < options.max_iterations) {
    // Run the winning retry on from its pose and iteration (matches and soft masks made afresh).
    CaptureResult r = detail::capture::capture_once(puppet, best.pose, frame, *winner, progress, best.iterations + 1);
    ++attempts;
    if (r.cancelled) return r;
    if (r.confidence >= best.confidence) best = std::move(r);
  }
  best.attempts = attempts;
  best.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return best;
}

namespace detail {
namespace capture {
template <class Deferred>
inline CaptureResult capture_once(const Puppet& puppet, const Pose& start, const TargetFrame& frame,
                                  const CaptureOptions& options, const CaptureCallback& progress,
                                  int first_iteration, const std::vector<Correspondence>* first_matches) {
  using namespace detail::capture;
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };
  check_target_frame(frame, "");
  if (!start.fits(puppet)) throw Error("", "the start pose does not fit the puppet");
  const int W = frame.width(), H = frame.height(), L = puppet.layer_count();
  const RenderOptions at_frame{W, H};

  CaptureResult out;
  Pose pose = start;
  // The character may be anywhere in the frame: recentre a start that misses it.
  {
    const Rendering r0 = render(puppet, pose, at_frame);
    if (mask_iou(r0.alpha, frame.mask) < options.recentre_below_iou && character_pixel_count(r0.alpha) > 0) {
      const Vec2d d = mask_centroid(frame.mask) - mask_centroid(r0.alpha);
      // Moving the root moves everything attached to it: every layer follows by the same offset.
      for (int l = 0; l < L; ++l)
        for (int i = 0; i < puppet.layers[l].handle_count(); ++i) {
          pose.layers[l][3 * i + 1] += d.x() / pose.scale;
          pose.layers[l][3 * i + 2] += d.y() / pose.scale;
        }
    }
  }

  const Rendering reference = composite_reference(puppet);
  const ColorTarget whole = make_color_target(frame.rgb, frame.mask, std::max(options.levels, options.refine_levels));
  std::vector<ColorTarget> per_layer;
  std::vector<const ColorTarget*> layer_targets;
  std::vector<Mask> soft;
  std::vector<Correspondence> corrs;
  LayerSegmentation seg;
  DenseRegistrationOptions dense = options.dense;
  dense.solver.num_threads = options.threads;
  dense.tau_corrs = options.use_correspondences ? options.dense.tau_corrs : 0.0;
  dense.tau_joint = options.use_joints ? options.dense.tau_joint : 0.0;
  dense.tau_arap = options.use_arap ? options.dense.tau_arap : 0.0;
  dense.correspondence_loss_px = options.correspondence_loss_px;
  ImageMatchOptions matching = options.matching;
  matching.match.threads = options.threads;

  const long frame_pixels = character_pixel_count(frame.mask);
  bool rematch = true;
  for (int it = std::max(1, first_iteration); it <= std::max(1, options.max_iterations); ++it) {
    // The puppet at the pose this iteration starts from, rendered once for
    // the sparse step and E_bare's pairs (whichever asks first).
    Rendering at_start;
    bool rendered_at_start = false;
    auto start_rendering = [&]() -> const Rendering& {
      if (!rendered_at_start) at_start = render(puppet, pose, at_frame), rendered_at_start = true;
      return at_start;
    };
    // §2.1 sparse correspondence; per layer inside the soft masks from the second iteration.
    if (options.use_correspondences && it == 1 && first_matches) {
      corrs = *first_matches;
    } else if (options.use_correspondences && rematch) {
      // [choice] The first iteration has no soft masks yet: every layer is
      // matched within the whole character, still voting per layer.
      const std::vector<Mask> whole_masks(static_cast<std::size_t>(L), frame.mask);
      // Paper §4.1: the puppet deformed by the current parameters is the image matched.
      // A fit that left the frame, or shrank to a speck, falls back on the drawing.
      const bool try_posed = options.match_posed_from > 0 && it >= options.match_posed_from;
      const bool match_posed = try_posed && 10 * character_pixel_count(start_rendering().alpha) >= frame_pixels;
      const Rendering& source = match_posed ? start_rendering() : reference;
      const ImageMatch m = match_images(source.color, source.alpha, frame.rgb, frame.mask, matching, &source.layer,
                                        soft.empty() ? &whole_masks : &soft);
      corrs = to_correspondences(m, source, options.min_match_confidence);
    }
    // §2.2 dense registration.
    dense.tau_color = options.use_color ? options.tau_color_per_iteration * it : 0.0;
    if (it > 1) {
      // [choice] The scale from the ratio of areas is a start for the first
      // iteration; later ones keep the solved scale (reset each time it
      // moved every vertex by up to a pixel and the loop never settled).
      dense.scale_from_areas = false;
      dense.coarsest_level = std::max(0, options.refine_levels - 1);
      dense.search_keeps_start = true;
    }
    if (it > options.search_iterations) dense.rotation_range = dense.root_rotation_range = 0;
    // E_bare's pairs, from the last fit (bare_pixels.hpp).
    dense.tau_bare = it > 1 ? options.tau_bare : 0.0;
    dense.bare_pairs.clear();
    if (dense.tau_bare > 0 && bare_pixels_can_pull(puppet, options.bare)) {  // no render for a puppet of rigid layers
      const Rendering& fitted = start_rendering();
      const Mask judged = judged_pixels(puppet, posed_vertices(puppet, pose), fitted, reference, frame.mask);
      dense.bare_pairs = bare_pixel_pairs(puppet, fitted, frame.mask, options.bare, &judged);
    }
    const Pose before = pose;
    pose = register_dense(puppet, pose, whole, corrs, dense, layer_targets);
    // §2.3 hard segmentation, §2.4 soft masks.
    seg = segment_layers(puppet, pose, frame.rgb, frame.mask, options.segmentation);
    if (rematch || soft.empty()) {
      const SoftMasks sm = soft_masks(puppet, pose, frame.rgb, frame.mask, seg, options.soft_masks);
      soft = sm.masks;
    }
    if (options.use_soft_masks && (rematch || per_layer.empty())) {
      per_layer.clear();
      per_layer.reserve(static_cast<std::size_t>(L));
      for (int l = 0; l < L; ++l)
        per_layer.push_back(make_color_target(frame.rgb, soft[static_cast<std::size_t>(l)], options.refine_levels));
      layer_targets.clear();
      for (const ColorTarget& t : per_layer) layer_targets.push_back(&t);
    }
    out.iterations = it;
    // The largest and the mean vertex motion, in one walk.
    double moved = 0, moved_sum = 0;
    long moved_count = 0;
    for_each_vertex_motion(puppet, before, pose, options.converge_on_visible_vertices ? &seg.labels : nullptr,
                           [&](double d) {
                             moved = std::max(moved, d);
                             moved_sum += d;
                             ++moved_count;
                           });
    const double moved_mean = moved_count ? moved_sum / static_cast<double>(moved_count) : 0.0;
    CaptureProgress pr;
    pr.iteration = it;
    pr.max_iterations = std::max(1, options.max_iterations);
    pr.moved_px = moved;
    pr.seconds = elapsed();
    if (progress) {
      EnergyTerms e = energy_terms(puppet, pose, whole, corrs, layer_targets, dense.bare_pairs);
      e.tau_color = dense.tau_color, e.tau_corrs = dense.tau_corrs, e.tau_joint = dense.tau_joint,
      e.tau_arap = dense.tau_arap, e.tau_bare = dense.tau_bare;
      pr.energy = e.total();
      if (!progress(pr)) {
        out.cancelled = true;
        break;
      }
    }
    const bool held = !rematch;
    if (moved < options.rematch_until_px || (options.rematch_iterations > 0 && it >= options.rematch_iterations))
      rematch = false;
    const bool settled_on_average = held && options.settled_mean_px > 0 && moved_mean < options.settled_mean_px;
    if (moved < options.convergence_px || (held && moved < options.settled_px) || settled_on_average) {
      out.converged = true;
      break;
    }
  }

  out.pose = pose;
  out.rendering = render(puppet, pose, at_frame);
  out.labels = seg.labels;
  out.soft_masks = soft;
  out.matches = corrs;
  out.correspondence = labelled_correspondence(puppet, pose, seg.labels);
  out.energy = energy_terms(puppet, pose, whole, corrs, layer_targets, dense.bare_pairs);
  out.energy.tau_color = dense.tau_color, out.energy.tau_corrs = dense.tau_corrs;
  out.energy.tau_joint = dense.tau_joint, out.energy.tau_arap = dense.tau_arap;
  out.energy.tau_bare = dense.tau_bare;
  // Confidence: colour agreement of the labelled layers × overlap, over the
  // pixels the puppet can be judged on.
  const Mask judged = judged_pixels(puppet, posed_vertices(puppet, pose), out.rendering, reference, frame.mask);
  double agree = 0;
  long n = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (!judged(x, y)) continue;  // background, or not to be judged
      const int l = seg.labels(x, y);
      agree += l >= 0 ? seg.confidence[static_cast<std::size_t>(l)](x, y) : 0.0;
      ++n;
    }
  out.color_agreement = n > 0 ? agree / double(n) : 0.0;
  out.overlap = mask_iou(out.rendering.alpha, frame.mask, &judged);
  out.confidence = std::clamp(out.color_agreement * out.overlap, 0.0, 1.0);
  out.seconds = elapsed();
  return out;
}
}  // namespace capture
}  // namespace detail

}  // namespace lpuppet
// ---- end lpuppet/fit/capture.hpp ----
// ---- begin lpuppet/fit/sequence.hpp ----
/// @file sequence.hpp
/// Many frames as one job (paper §5, docs/method.md §8):
///   every frame read once and reduced to a thumbnail
///   → the fitting order: the minimum spanning tree of the L2 distances
///     between the thumbnails of the reference and the frames, rooted at the
///     reference (or the given order, a chain)
///   → each frame fitted (capture_pose) from its tree parent's fit, seeing the
///     texture completed (docs/method.md §7.7) by the frames of the tree's earlier
///     levels (or by its ancestors only), the frames of a level (or of
///     different subtrees) at once on several threads
///   → the puppet's texture completed by every frame, merged breadth first.
/// Every result is the same at any thread count: what a frame depends on is
/// fixed by the tree, and so is the merge order.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <condition_variable>
#include <mutex>
#include <optional>

// ---- begin lpuppet/fit/cycle_matches.hpp ----
/// @file cycle_matches.hpp
/// Cycle consistency over the frames of a job (paper §5, docs/method.md §8): the
/// reference drawing and every frame described once, matched pairwise
/// (docs/method.md §5), the pairwise ω stacked and projected onto a non-negative
/// low-rank A Aᵀ (match/cycle_consistency.hpp), and the improved ω of each
/// (reference, frame) pair turned into the sparse correspondences of that
/// frame's first iteration.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).

// ---- begin lpuppet/match/cycle_consistency.hpp ----
/// @file cycle_consistency.hpp
/// Cycle consistency over many frames (docs/method.md §8, paper §5 "Synchronization for
/// cycle-consistency"): the pairwise ω of many frame pairs, stacked into one
/// symmetric Ω ∈ R^{|Q|×|Q|} (Q = the keypoints of all images), are projected
/// onto a non-negative low-rank A Aᵀ ≈ Ω (symmetric NMF); the improved ω of a
/// pair is the matching block of A Aᵀ, read at the pair's compatible
/// candidates only.
///
/// Why it helps: a column of A acts as one "universe" point seen in many
/// images; A Aᵀ is large for two keypoints that load on the same columns,
/// that is, that are linked by many consistent paths through other images,
/// and small for a match that no cycle confirms.
///
/// Symmetric NMF, min_{A ≥ 0} ‖Ω − A Aᵀ‖_F², two proven algorithms:
/// - exact cyclic coordinate descent (Vandaele, Gillis, Lei, Zhong & Dhillon
///   2016, "Efficient and non-convex coordinate descent for symmetric NMF"):
///   each entry A(i,k) in turn is set to the minimiser over x ≥ 0 of the
///   objective in that entry, a quartic (the largest root of a cubic, or 0).
///   A stays sparse (entries become exactly 0), and the work per sweep is
///   about nnz(Ω)·s + n·r·s for s non-zeros per row of A. Sequential;
/// - the damped multiplicative update of Ding, He & Simon 2005,
///   A ← A ∘ (1 − β + β (ΩA) ⊘ (A AᵀA)), β = ½: dense (n·r² per iteration),
///   parallel, slower to converge.
/// Neither forms the dense n × n product A Aᵀ. The random start is that of
/// Kuang, Ding & Park 2012 (uniform, so that the mean of A Aᵀ is the mean of
/// Ω); any start is first scaled by the α minimising ‖Ω − α² A Aᵀ‖.
/// ‖Ω − AAᵀ‖² is evaluated as ‖Ω‖² − 2 tr(AᵀΩA) + ‖AᵀA‖². On an exact
/// rank-10 Ω of size 200, coordinate descent reaches a relative residual of
/// 1e-8 in 47 sweeps, the multiplicative update 2e-3 in 1000.
///
/// Many frames with few pairs: cycle_consistent_matches fits only the blocks
/// of Ω that pairs observed (detail::cycle::Blocks), so that a pair not
/// matched counts as unknown rather than as "no match"; both algorithms then
/// use, for the rows of image I, the Gram matrix Σ_{J observed with I} A_Jᵀ A_J.
/// Memory: the sparse rows of A plus one r × r Gram matrix per image.
///
/// Determinism: the result depends on the inputs and the seed only. Parallel
/// passes cut the rows into a fixed number of chunks (independent of the
/// thread count) and sum their partial results in order.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <set>


namespace lpuppet {

/// The algorithm of symmetric_nmf.
enum class SymmetricNmfMethod {
  coordinate_descent,  ///< Vandaele et al. 2016: exact cyclic coordinate descent, sparse A, sequential
  multiplicative,      ///< Ding, He & Simon 2005, β = ½: dense, parallel
};

struct SymmetricNmfOptions {
  int rank = 10;              ///< r, columns of A (at least 1)
  int max_iterations = 300;   ///< sweeps (coordinate descent) or updates (multiplicative), at most; 0: the start only
  /// Stop when an iteration lowers the relative residual ‖Ω − AAᵀ‖_F/‖Ω‖_F by
  /// less than tolerance times its value (or the residual is below tolerance²).
  double tolerance = 1e-4;
  SymmetricNmfMethod method = SymmetricNmfMethod::coordinate_descent;
  /// false: the diagonal of Ω is not fitted (the objective sums over i ≠ j only).
  bool fit_diagonal = true;
  std::uint64_t seed = 0;     ///< seed of the random start
  /// Threads of the parallel passes (the multiplicative update; the residual
  /// and Gram passes of coordinate descent, whose sweeps are sequential).
  /// Does not change the result.
  int threads = 1;

  void validate() const {
    if (rank < 1) throw Error("SymmetricNmfOptions", "rank is " + std::to_string(rank) + "; it must be at least 1");
    if (max_iterations < 0)
      throw Error("SymmetricNmfOptions", "max_iterations is " + std::to_string(max_iterations) + "; it must be at least 0");
    if (!(tolerance >= 0) || !std::isfinite(tolerance))
      throw Error("SymmetricNmfOptions", "tolerance is " + std::to_string(tolerance) + "; it must be finite and at least 0");
    if (method != SymmetricNmfMethod::coordinate_descent && method != SymmetricNmfMethod::multiplicative)
      throw Error("SymmetricNmfOptions", "unknown method");
    if (threads < 1 || threads > 1024)
      throw Error("SymmetricNmfOptions", "threads is " + std::to_string(threads) + "; it must be 1 to 1024");
  }
};

struct SymmetricNmfSummary {
  int iterations = 0;             ///< sweeps or updates made
  double initial_residual = 0;    ///< ‖Ω − AAᵀ‖_F/‖Ω‖_F at the (scaled) start
  double relative_residual = 0;   ///< ‖Ω − AAᵀ‖_F/‖Ω‖_F of the returned A (0 when Ω = 0)
  bool converged = false;         ///< stopped by the tolerance rather than max_iterations
  double nonzero_share = 0;       ///< share of the entries of A that are not 0
  double seconds = 0;             ///< wall time
};

namespace detail {
namespace cycle {

/// A sparse row of A: (column, value > 0), by increasing column.
using Row = std::vector<std::pair<int, double>>;
using Rows = std::vector<Row>;

/// Uniform in (0, 1] from one draw (the same on every platform).
template <class Deferred = void>
inline double unit_draw(std::mt19937_64& rng) { return static_cast<double>((rng() >> 11) + 1) * 0x1.0p-53; }

template <class Deferred = void>
inline Rows to_rows(const Eigen::MatrixXd& A) {
  Rows rows(static_cast<std::size_t>(A.rows()));
  for (Eigen::Index i = 0; i < A.rows(); ++i)
    for (Eigen::Index k = 0; k < A.cols(); ++k)
      if (A(i, k) > 0) rows[static_cast<std::size_t>(i)].emplace_back(static_cast<int>(k), A(i, k));
  return rows;
}

template <class Deferred = void>
inline Eigen::MatrixXd to_dense(const Rows& rows, Eigen::Index r) {
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(rows.size()), r);
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (const auto& kv : rows[i]) A(static_cast<Eigen::Index>(i), kv.first) = kv.second;
  return A;
}

/// Dot product of two sparse rows.
template <class Deferred = void>
inline double dot(const Row& a, const Row& b) {
  double s = 0;
  std::size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (a[i].first < b[j].first) ++i;
    else if (b[j].first < a[i].first) ++j;
    else s += a[i++].second * b[j++].second;
  }
  return s;
}

/// Throws unless Ω is square, finite, non-negative and symmetric (to 1e-10 of its largest entry).
template <class Deferred = void>
inline void check_symmetric_nonnegative(const Eigen::SparseMatrix<double>& Omega) {
  const char* where = "symmetric_nmf";
  if (Omega.rows() != Omega.cols())
    throw Error(where, "Ω is " + std::to_string(Omega.rows()) + " by " + std::to_string(Omega.cols()) + "; it must be square");
  double largest = 0;
  for (Eigen::Index c = 0; c < Omega.outerSize(); ++c)
    for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, c); it; ++it) {
      if (!std::isfinite(it.value())) throw Error(where, "Ω has a non-finite entry");
      if (it.value() < 0) throw Error(where, "Ω has a negative entry");
      largest = std::max(largest, it.value());
    }
  // Walk the columns of Ω and of Ωᵀ together (both have sorted inner indices).
  const Eigen::SparseMatrix<double> T = Omega.transpose();
  const double tol = 1e-10 * largest;
  for (Eigen::Index c = 0; c < Omega.outerSize(); ++c) {
    Eigen::SparseMatrix<double>::InnerIterator a(Omega, c), b(T, c);
    while (a || b) {
      double d;
      if (a && (!b || a.index() < b.index())) {
        d = a.value();
        ++a;
      } else if (b && (!a || b.index() < a.index())) {
        d = b.value();
        ++b;
      } else {
        d = a.value() - b.value();
        ++a;
        ++b;
      }
      if (std::abs(d) > tol) throw Error(where, "Ω is not symmetric");
    }
  }
}

/// Blocks of rows (the images) and the pairs of blocks that the objective
/// counts: Σ over counted block pairs (I, J) of ‖Ω_IJ − A_I A_Jᵀ‖². The
/// counted pairs are symmetric and include every (I, I); one block is the
/// plain ‖Ω − AAᵀ‖².
struct Blocks {
  std::vector<Eigen::Index> offset;  ///< #blocks + 1 row offsets, from 0 to n
  std::vector<char> counted;         ///< #blocks², row-major: (I, J) counted
  int count() const { return static_cast<int>(offset.size()) - 1; }
  bool pair(int I, int J) const { return counted[static_cast<std::size_t>(I) * static_cast<std::size_t>(count()) + static_cast<std::size_t>(J)] != 0; }
  static Blocks single(Eigen::Index n) {
    Blocks b;
    b.offset = {0, n};
    b.counted = {1};
    return b;
  }
};

/// Work units of the parallel passes: fixed sub-ranges of each block, the
/// split depending on the blocks only (never on the thread count).
struct Unit {
  int block;
  Eigen::Index begin, end;
};
template <class Deferred = void>
inline std::vector<Unit> units_of(const Blocks& blocks) {
  const int B = blocks.count(), sub = std::max(1, 32 / std::max(1, B));
  std::vector<Unit> u;
  for (int I = 0; I < B; ++I) {
    const Eigen::Index a = blocks.offset[static_cast<std::size_t>(I)], len = blocks.offset[static_cast<std::size_t>(I) + 1] - a;
    for (int c = 0; c < sub; ++c) u.push_back({I, a + len * c / sub, a + len * (c + 1) / sub});
  }
  return u;
}

/// H = Σ_{J counted with I} G_J, from the total of all G_J when that is shorter.
template <class Deferred = void>
inline void counted_gram(const Blocks& blocks, const std::vector<Eigen::MatrixXd>& G, const Eigen::MatrixXd& total, int I,
                         Eigen::MatrixXd& H) {
  const int B = blocks.count();
  int counted = 0;
  for (int J = 0; J < B; ++J) counted += blocks.pair(I, J) ? 1 : 0;
  if (2 * counted <= B) {
    H.setZero(total.rows(), total.cols());
    for (int J = 0; J < B; ++J)
      if (blocks.pair(I, J)) H += G[static_cast<std::size_t>(J)];
  } else {
    H = total;
    for (int J = 0; J < B; ++J)
      if (!blocks.pair(I, J)) H -= G[static_cast<std::size_t>(J)];
  }
}

/// Σ over counted (I, J) of ‖A_I A_Jᵀ‖² = Σ_I ⟨G_I, H_I⟩.
template <class Deferred = void>
inline double counted_gram_norm(const Blocks& blocks, const std::vector<Eigen::MatrixXd>& G, const Eigen::MatrixXd& total) {
  double s = 0;
  Eigen::MatrixXd H;
  for (int I = 0; I < blocks.count(); ++I) {
    counted_gram(blocks, G, total, I, H);
    s += (G[static_cast<std::size_t>(I)].array() * H.array()).sum();
  }
  return s;
}

/// Per block G_I = A_Iᵀ A_I (r by r), their total, tr(AᵀΩA) and Σ_i ‖A_i‖⁴, of sparse rows.
template <class Deferred = void>
inline void gram_and_trace(const Eigen::SparseMatrix<double>& Omega, const Rows& rows, Eigen::Index r, int threads,
                           const Blocks& blocks, std::vector<Eigen::MatrixXd>& G, Eigen::MatrixXd& total, double& trace,
                           double& diag4) {
  const std::vector<Unit> units = units_of(blocks);
  const bool whole = units.size() == static_cast<std::size_t>(blocks.count());  // a unit per block: no partial sums
  std::vector<Eigen::MatrixXd> partial_gram(whole ? 0 : units.size());
  std::vector<double> partial_trace(units.size(), 0.0), partial_diag4(units.size(), 0.0);
  G.resize(static_cast<std::size_t>(blocks.count()));
  parallel_for_chunks(static_cast<int>(units.size()), threads, [&](int c) {
    const Unit& u = units[static_cast<std::size_t>(c)];
    Eigen::MatrixXd& g = whole ? G[static_cast<std::size_t>(u.block)] : partial_gram[static_cast<std::size_t>(c)];
    g = Eigen::MatrixXd::Zero(r, r);
    std::vector<double> dense(static_cast<std::size_t>(r), 0.0);
    double t = 0, d4 = 0;
    for (Eigen::Index i = u.begin; i < u.end; ++i) {
      const Row& row = rows[static_cast<std::size_t>(i)];
      double norm2 = 0;
      for (const auto& x : row) {
        dense[static_cast<std::size_t>(x.first)] = x.second;
        norm2 += x.second * x.second;
        for (const auto& y : row) g(y.first, x.first) += x.second * y.second;
      }
      d4 += norm2 * norm2;
      // A_i · (ΩA)_i = Σ_j Ω_ij A_i · A_j (Ω symmetric: its column i is its row i).
      for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, i); it; ++it) {
        double d = 0;
        for (const auto& y : rows[static_cast<std::size_t>(it.index())]) d += dense[static_cast<std::size_t>(y.first)] * y.second;
        t += it.value() * d;
      }
      for (const auto& x : row) dense[static_cast<std::size_t>(x.first)] = 0.0;
    }
    partial_trace[static_cast<std::size_t>(c)] = t;
    partial_diag4[static_cast<std::size_t>(c)] = d4;
  });
  if (!whole) {
    for (Eigen::MatrixXd& g : G) g = Eigen::MatrixXd::Zero(r, r);
    for (std::size_t c = 0; c < units.size(); ++c) G[static_cast<std::size_t>(units[c].block)] += partial_gram[c];
  }
  total = Eigen::MatrixXd::Zero(r, r);
  trace = diag4 = 0;
  for (std::size_t c = 0; c < units.size(); ++c) {
    trace += partial_trace[c];
    diag4 += partial_diag4[c];
  }
  for (const Eigen::MatrixXd& g : G) total += g;
}

/// argmin_{x ≥ 0} x⁴/4 + a x²/2 + b x: 0 or the largest real root of
/// x³ + a x + b (Cardano), whichever is lower (Vandaele et al. 2016, §3).
template <class Deferred = void>
inline double quartic_argmin(double a, double b) {
  const double p3 = a / 3.0, q2 = b / 2.0;
  const double disc = q2 * q2 + p3 * p3 * p3;
  double x;
  if (disc >= 0) {  // one real root: u + v with u v = −a/3, |u| the larger of the two
    const double u = std::cbrt(-q2 - std::copysign(std::sqrt(disc), q2));
    x = u != 0 ? u - p3 / u : 0.0;
  } else {  // three real roots (a < 0): the largest
    const double c = std::max(-1.0, std::min(1.0, -q2 / std::sqrt(-p3 * p3 * p3)));
    x = 2.0 * std::sqrt(-p3) * std::cos(std::acos(c) / 3.0);
  }
  const double curvature = 3.0 * x * x + a;  // one Newton step against rounding
  if (curvature > 0) x -= (x * x * x + a * x + b) / curvature;
  if (!(x > 0)) return 0.0;
  return x * x * (0.25 * x * x + 0.5 * a) + b * x < 0 ? x : 0.0;
}

/// One cyclic sweep of exact coordinate descent over the rows of A, block by
/// block. For row i of block I: H = the counted Gram matrix of I without row
/// i's own share (fixed while row i is updated), W = Σ_{j≠i} Ω_ij A_j,
/// h = A_i H; for x = A(i,k) (old value x0, q = ‖A_i‖² − x0²) the counted
/// objective is 4 (x⁴/4 + a x²/2 + b x) + const with
/// a = H_kk + q − Ω_ii,  b = h_k − x0 H_kk − W_k.
/// Without the diagonal (fit_diagonal false) the x⁴ term and q − Ω_ii drop:
/// x = max(0, −b/H_kk). G and total are brought up to date block by block.
template <class Deferred = void>
inline void coordinate_sweep(const Eigen::SparseMatrix<double>& Omega, Rows& rows, const Blocks& blocks,
                             std::vector<Eigen::MatrixXd>& G, Eigen::MatrixXd& total, bool fit_diagonal) {
  const Eigen::Index r = total.rows();
  std::vector<double> W(static_cast<std::size_t>(r), 0.0), h(static_cast<std::size_t>(r), 0.0), x(static_cast<std::size_t>(r), 0.0);
  Eigen::MatrixXd H;
  auto outer = [&](const Row& row, double sign) {  // H += sign · A_iᵀ A_i
    for (const auto& u : row)
      for (const auto& v : row) H(v.first, u.first) += sign * u.second * v.second;
  };
  for (int I = 0; I < blocks.count(); ++I) {
    counted_gram(blocks, G, total, I, H);
    const Eigen::Index begin = blocks.offset[static_cast<std::size_t>(I)], end = blocks.offset[static_cast<std::size_t>(I) + 1];
    for (Eigen::Index i = begin; i < end; ++i) {
      double dii = 0;
      for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, i); it; ++it) {
        if (it.index() == i) {
          dii = it.value();
          continue;
        }
        const double w = it.value();
        for (const auto& v : rows[static_cast<std::size_t>(it.index())]) W[static_cast<std::size_t>(v.first)] += w * v.second;
      }
      Row& row = rows[static_cast<std::size_t>(i)];
      outer(row, -1.0);
      double norm2 = 0;
      std::fill(h.begin(), h.end(), 0.0);
      Eigen::Map<Eigen::VectorXd> hv(h.data(), r);
      for (const auto& u : row) {
        x[static_cast<std::size_t>(u.first)] = u.second;
        norm2 += u.second * u.second;
        hv.noalias() += u.second * H.col(u.first);
      }
      for (Eigen::Index k = 0; k < r; ++k) {
        const std::size_t ks = static_cast<std::size_t>(k);
        const double x0 = x[ks], hkk = H(k, k);
        const double b = h[ks] - x0 * hkk - W[ks];
        double x1;
        if (fit_diagonal) {
          const double a = hkk + std::max(0.0, norm2 - x0 * x0) - dii;
          if (x0 == 0 && a >= 0 && b >= 0) continue;  // the quartic rises from 0
          x1 = quartic_argmin(a, b);
        } else {
          if ((x0 == 0 && b >= 0) || !(hkk > 0)) continue;
          x1 = std::max(0.0, -b / hkk);
        }
        if (x1 == x0) continue;
        hv.noalias() += (x1 - x0) * H.col(k);
        norm2 += x1 * x1 - x0 * x0;
        x[ks] = x1;
      }
      row.clear();
      for (Eigen::Index k = 0; k < r; ++k) {
        const std::size_t ks = static_cast<std::size_t>(k);
        if (x[ks] > 0) row.emplace_back(static_cast<int>(k), x[ks]);
        x[ks] = 0.0;
        W[ks] = 0.0;
      }
      outer(row, 1.0);
    }
    // The block's Gram matrix afresh from its new rows, and the total.
    Eigen::MatrixXd g = Eigen::MatrixXd::Zero(r, r);
    for (Eigen::Index i = begin; i < end; ++i)
      for (const auto& u : rows[static_cast<std::size_t>(i)])
        for (const auto& v : rows[static_cast<std::size_t>(i)]) g(v.first, u.first) += u.second * v.second;
    total += g - G[static_cast<std::size_t>(I)];
    G[static_cast<std::size_t>(I)].swap(g);
  }
}

/// Stopping rule shared by both methods.
template <class Deferred = void>
inline bool stalled(double e, double previous, int it, double tolerance) {
  return e <= tolerance * tolerance || (it > 0 && previous - e <= tolerance * previous);
}

/// Coordinate descent from rows (scaled first); the result replaces rows.
template <class Deferred = void>
inline void factorize_coordinate(const Eigen::SparseMatrix<double>& Omega, const SymmetricNmfOptions& o, double omega2,
                                 const Blocks& blocks, Rows& rows, SymmetricNmfSummary& s) {
  const Eigen::Index r = o.rank;
  std::vector<Eigen::MatrixXd> G;
  Eigen::MatrixXd total;
  double trace = 0, diag4 = 0;
  gram_and_trace(Omega, rows, r, o.threads, blocks, G, total, trace, diag4);
  // ‖A Aᵀ‖² over the counted entries (without the diagonal: less Σ_i ‖A_i‖⁴).
  auto fitted_norm = [&] { return counted_gram_norm(blocks, G, total) - (o.fit_diagonal ? 0.0 : diag4); };
  double g2 = fitted_norm();
  if (trace > 0 && g2 > 0) {  // A ← α A, α² = tr(AᵀΩA)/‖AAᵀ‖² (counted entries)
    const double alpha2 = trace / g2, alpha = std::sqrt(alpha2);
    for (Row& row : rows)
      for (auto& v : row) v.second *= alpha;
    for (Eigen::MatrixXd& g : G) g *= alpha2;
    total *= alpha2;
    trace *= alpha2;
    g2 *= alpha2 * alpha2;
  }
  auto residual = [&] { return std::sqrt(std::max(0.0, omega2 - 2.0 * trace + g2) / omega2); };
  double previous = residual();
  s.initial_residual = s.relative_residual = previous;
  for (int it = 0; it < o.max_iterations; ++it) {
    coordinate_sweep(Omega, rows, blocks, G, total, o.fit_diagonal);
    gram_and_trace(Omega, rows, r, o.threads, blocks, G, total, trace, diag4);  // afresh, against drift
    g2 = fitted_norm();
    const double e = residual();
    s.iterations = it + 1;
    s.relative_residual = e;
    if (stalled(e, previous, 1, o.tolerance)) {
      s.converged = true;
      break;
    }
    previous = e;
  }
  if (s.relative_residual <= o.tolerance * o.tolerance) s.converged = true;
}

/// The multiplicative update from A (scaled first); the result replaces A.
/// With blocks, A AᵀA becomes A_I H_I row block by row block; without the
/// diagonal, less ‖A_i‖² A_i.
template <class Deferred = void>
inline void factorize_multiplicative(const Eigen::SparseMatrix<double>& Omega, const SymmetricNmfOptions& o,
                                     double omega2, const Blocks& blocks, Eigen::MatrixXd& A, SymmetricNmfSummary& s) {
  const Eigen::Index n = A.rows(), r = A.cols();
  const int B = blocks.count();
  const std::vector<Unit> units = units_of(blocks);
  Eigen::MatrixXd B1(n, r);  // the update
  std::vector<Eigen::MatrixXd> partial_gram(units.size()), G(static_cast<std::size_t>(B)), H(static_cast<std::size_t>(B));
  std::vector<double> partial_trace(units.size()), partial_diag4(units.size());
  const double beta = 0.5;
  double g2 = 0;
  // One pass: the Gram matrices, then per unit ΩA (rows of ΩA are columns of
  // the symmetric Ω, transposed), its share of tr(AᵀΩA) and, if update,
  // B1 = A ∘ (1 − β + β (ΩA) ⊘ (A_I H_I)). Returns tr(AᵀΩA).
  auto pass = [&](bool update) {
    parallel_for_chunks(static_cast<int>(units.size()), o.threads, [&](int c) {
      const Unit& u = units[static_cast<std::size_t>(c)];
      Eigen::MatrixXd& g = partial_gram[static_cast<std::size_t>(c)];
      g = Eigen::MatrixXd::Zero(r, r);
      g.selfadjointView<Eigen::Lower>().rankUpdate(A.middleRows(u.begin, u.end - u.begin).transpose());
    });
    for (int I = 0; I < B; ++I) G[static_cast<std::size_t>(I)] = Eigen::MatrixXd::Zero(r, r);
    for (std::size_t c = 0; c < units.size(); ++c) G[static_cast<std::size_t>(units[c].block)] += partial_gram[c];
    Eigen::MatrixXd total = Eigen::MatrixXd::Zero(r, r);
    for (Eigen::MatrixXd& g : G) {
      g = g.selfadjointView<Eigen::Lower>();
      total += g;
    }
    for (int I = 0; I < B; ++I) counted_gram(blocks, G, total, I, H[static_cast<std::size_t>(I)]);
    g2 = 0;
    for (int I = 0; I < B; ++I) g2 += (G[static_cast<std::size_t>(I)].array() * H[static_cast<std::size_t>(I)].array()).sum();
    parallel_for_chunks(static_cast<int>(units.size()), o.threads, [&](int c) {
      const Unit& u = units[static_cast<std::size_t>(c)];
      const Eigen::Index a = u.begin, len = u.end - u.begin;
      const Eigen::MatrixXd WA = Omega.middleCols(a, len).transpose() * A;
      partial_trace[static_cast<std::size_t>(c)] = (A.middleRows(a, len).array() * WA.array()).sum();
      const Eigen::VectorXd norm2 = A.middleRows(a, len).rowwise().squaredNorm();
      partial_diag4[static_cast<std::size_t>(c)] = norm2.squaredNorm();
      if (!update) return;
      const Eigen::MatrixXd AG = A.middleRows(a, len) * H[static_cast<std::size_t>(u.block)];
      for (Eigen::Index k = 0; k < r; ++k)
        for (Eigen::Index i = 0; i < len; ++i) {
          const double den = o.fit_diagonal ? AG(i, k) : AG(i, k) - norm2(i) * A(a + i, k);
          B1(a + i, k) = A(a + i, k) * (1.0 - beta + beta * (den > 0 ? WA(i, k) / den : 0.0));
        }
    });
    double trace = 0;
    for (std::size_t c = 0; c < units.size(); ++c) {
      trace += partial_trace[c];
      if (!o.fit_diagonal) g2 -= partial_diag4[c];
    }
    return trace;
  };
  {
    const double trace = pass(false);
    if (trace > 0 && g2 > 0) A *= std::sqrt(std::sqrt(trace / g2));
  }
  double previous = std::numeric_limits<double>::infinity();
  for (int it = 0;; ++it) {
    const bool last = it == o.max_iterations;
    const double trace = pass(!last);
    const double e = std::sqrt(std::max(0.0, omega2 - 2.0 * trace + g2) / omega2);
    if (it == 0) s.initial_residual = e;
    s.relative_residual = e;
    if (stalled(e, previous, it, o.tolerance)) {
      s.converged = true;
      break;  // A is returned; the update in B1 is dropped
    }
    if (last) break;
    previous = e;
    A.swap(B1);
    s.iterations = it + 1;
  }
}

/// symmetric_nmf on sparse rows (see there), fitting the counted blocks of Ω
/// only; `initial` may be null. The entries of Ω outside counted blocks are
/// dropped.
template <class Deferred = void>
inline Rows factorize(const Eigen::SparseMatrix<double>& Omega_in, const SymmetricNmfOptions& options,
                      SymmetricNmfSummary* summary, const Eigen::MatrixXd* initial, const Blocks& blocks) {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  const char* where = "symmetric_nmf";
  options.validate();
  check_symmetric_nonnegative(Omega_in);
  const Eigen::Index n = Omega_in.rows(), r = options.rank;
  const int B = blocks.count();
  if (B < 1 || blocks.offset.front() != 0 || blocks.offset.back() != n ||
      blocks.counted.size() != static_cast<std::size_t>(B) * static_cast<std::size_t>(B))
    throw Error(where, "inconsistent blocks");
  std::vector<int> block_of(static_cast<std::size_t>(n));
  bool all = true;
  for (int I = 0; I < B; ++I) {
    if (blocks.offset[static_cast<std::size_t>(I) + 1] < blocks.offset[static_cast<std::size_t>(I)] || !blocks.pair(I, I))
      throw Error(where, "inconsistent blocks");
    for (Eigen::Index i = blocks.offset[static_cast<std::size_t>(I)]; i < blocks.offset[static_cast<std::size_t>(I) + 1]; ++i)
      block_of[static_cast<std::size_t>(i)] = I;
    for (int J = 0; J < B; ++J) {
      if (blocks.pair(I, J) != blocks.pair(J, I)) throw Error(where, "inconsistent blocks");
      all = all && blocks.pair(I, J);
    }
  }
  // Ω without the entries that are not fitted.
  Eigen::SparseMatrix<double> masked;
  const bool keep_all = all && options.fit_diagonal;
  if (!keep_all) {
    masked = Omega_in;
    masked.prune([&](Eigen::Index i, Eigen::Index j, double) {
      return (options.fit_diagonal || i != j) &&
             blocks.pair(block_of[static_cast<std::size_t>(i)], block_of[static_cast<std::size_t>(j)]);
    });
  }
  const Eigen::SparseMatrix<double>& Omega = keep_all ? Omega_in : masked;
  if (initial) {
    if (initial->rows() != n || initial->cols() != r)
      throw Error(where, "the initial A is " + std::to_string(initial->rows()) + " by " + std::to_string(initial->cols()) +
                             "; it must be " + std::to_string(n) + " by " + std::to_string(r));
    if (!initial->allFinite() || (initial->size() > 0 && initial->minCoeff() < 0))
      throw Error(where, "the initial A must be finite and non-negative");
  }
  SymmetricNmfSummary s;
  Rows rows(static_cast<std::size_t>(n));
  const double omega2 = n > 0 ? Omega.squaredNorm() : 0.0;
  if (omega2 > 0) {
    Eigen::MatrixXd A;
    if (initial) {
      A = *initial;
    } else {
      // Kuang, Ding & Park 2012: uniform in (0, 2 √(mean Ω / r)], row by row.
      const double mean = Omega.sum() / (static_cast<double>(n) * static_cast<double>(n));
      const double scale = 2.0 * std::sqrt(mean / static_cast<double>(r));
      std::mt19937_64 rng(detail::match::mix_seed(options.seed, 0));
      A.resize(n, r);
      for (Eigen::Index i = 0; i < n; ++i)
        for (Eigen::Index k = 0; k < r; ++k) A(i, k) = scale * unit_draw(rng);
    }
    if (options.method == SymmetricNmfMethod::multiplicative) {
      factorize_multiplicative(Omega, options, omega2, blocks, A, s);
      rows = to_rows(A);
    } else {
      rows = to_rows(A);
      A = Eigen::MatrixXd();
      factorize_coordinate(Omega, options, omega2, blocks, rows, s);
    }
    std::size_t nz = 0;
    for (const Row& row : rows) nz += row.size();
    s.nonzero_share = static_cast<double>(nz) / (static_cast<double>(n) * static_cast<double>(r));
  } else {
    s.converged = true;
  }
  s.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  if (summary) *summary = s;
  return rows;
}

}  // namespace cycle
}  // namespace detail

/// Symmetric non-negative matrix factorisation (docs/method.md §8): A ≥ 0 minimising
/// ‖Ω − A Aᵀ‖_F² for a symmetric non-negative Ω.
/// @param Omega    n by n, symmetric (checked), non-negative, sparse
/// @param options  rank r, method, iterations, tolerance, seed, threads (validated)
/// @param summary  optional: iterations, relative residuals, sparsity, seconds
/// @param initial  optional: the start, n by r, non-negative (with the
///                 multiplicative update an entry that is 0 stays 0); null:
///                 the seeded random start of Kuang, Ding & Park 2012
/// @return A, n by r, non-negative
template <class Deferred = void>
inline Eigen::MatrixXd symmetric_nmf(const Eigen::SparseMatrix<double>& Omega, const SymmetricNmfOptions& options,
                                     SymmetricNmfSummary* summary = nullptr, const Eigen::MatrixXd* initial = nullptr) {
  return detail::cycle::to_dense(
      detail::cycle::factorize(Omega, options, summary, initial, detail::cycle::Blocks::single(Omega.rows())), options.rank);
}

/// One pairwise match of a multi-image problem.
struct PairMatch {
  int ref_image = 0;  ///< image of the reference keypoints (rows of match)
  int tgt_image = 0;  ///< image of the target keypoints (entries of match.compatible)
  MatchResult match;  ///< voting's result (docs/method.md §5); compatible and omega are read
};

/// How cycle_consistent_matches chooses the rank of A.
enum class CycleRank {
  /// [choice] ceil(rank_scale · the largest keypoint count of one image), at
  /// most |Q|: the keypoints of one image are distinct points, so the number
  /// of "universe" points is at least that.
  largest_image,
  /// nmf.rank as given.
  given,
};

struct CycleConsistencyOptions {
  /// The factorisation; its rank is used with CycleRank::given only.
  /// [choice] tolerance 1e-3 and at most 100 sweeps: the matches settle long
  /// before the residual does (tests/match/cycle_consistency.cpp).
  SymmetricNmfOptions nmf = [] {
    SymmetricNmfOptions o;
    o.tolerance = 1e-3;
    o.max_iterations = 100;
    return o;
  }();
  CycleRank rank_rule = CycleRank::largest_image; ///< the rank of A
  /// CycleRank::largest_image: rank = ceil(rank_scale · max_i #Q_i).
  /// [choice] 1.5: one image sees only part of the points seen over all
  /// images; measured on synthetic problems, a rank below the number of
  /// distinct points costs much precision, a rank above it little.
  double rank_scale = 1.5;
  /// [choice] Ω's diagonal: ω of a keypoint with itself, on the scale of the
  /// pair blocks (each divided by its largest ω, so 1 = a pair's best match).
  /// Measured on the synthetic tests: 0 (fitted) gives 1–4 points more
  /// precision than 1; not fitting the diagonal (nmf.fit_diagonal) much less.
  double self_weight = 1.0;
  /// [choice] Start the factorisation from columns of Ω (see
  /// cycle_consistent_matches) rather than from symmetric_nmf's random start.
  bool start_from_matches = true;
  /// With start_from_matches: uniform (0, start_floor] added to every entry of
  /// the start. 0 keeps it sparse (coordinate descent grows entries itself);
  /// the multiplicative update never grows an exact 0, give it e.g. 0.01.
  double start_floor = 0.0;
  /// [choice] Fit only the blocks of Ω that some pair observed (both
  /// orientations) and each image with itself, so that pairs not given are
  /// unknown rather than "no match"; the same as false when all pairs are given.
  bool observed_only = true;

  void validate() const {
    SymmetricNmfOptions o = nmf;
    if (rank_rule == CycleRank::largest_image) o.rank = 1;  // not used
    o.validate();
    if (rank_rule != CycleRank::largest_image && rank_rule != CycleRank::given)
      throw Error("CycleConsistencyOptions", "unknown rank_rule");
    if (!(rank_scale > 0) || !std::isfinite(rank_scale))
      throw Error("CycleConsistencyOptions", "rank_scale is " + std::to_string(rank_scale) + "; it must be positive");
    if (!(self_weight >= 0) || !std::isfinite(self_weight))
      throw Error("CycleConsistencyOptions", "self_weight is " + std::to_string(self_weight) + "; it must be at least 0");
    if (!(start_floor >= 0) || !std::isfinite(start_floor))
      throw Error("CycleConsistencyOptions", "start_floor is " + std::to_string(start_floor) + "; it must be at least 0");
  }
};

struct CycleConsistencySummary {
  Eigen::Index keypoints = 0;   ///< |Q|, rows of Ω
  Eigen::Index nonzeros = 0;    ///< stored entries of Ω
  int rank = 0;                 ///< columns of A
  SymmetricNmfSummary nmf;      ///< the factorisation
  double seconds = 0;           ///< wall time, all of it
};

/// Cycle-consistent pairwise matches (docs/method.md §8, paper §5).
///
/// Ω, |Q| by |Q| with Q the keypoints of all images in order (image i's
/// keypoints at offset_i = Σ_{j<i} #Q_j): each pair's ω(q, p) is divided by
/// the pair's largest ω (so that pairs are on one scale) and placed at
/// (offset_ref + q, offset_tgt + p) and at its transpose; where both
/// directions of a pair hold an entry, Ω has their mean [choice]; the diagonal
/// is self_weight (every keypoint matches itself) [choice]; keypoints of one
/// image are not linked (a block of zeros, fitted). Ω ≈ A Aᵀ (symmetric_nmf,
/// over the observed blocks with observed_only), and each pair gets
/// ω'(q, N(q)_j) = (A Aᵀ)(offset_ref + q, offset_tgt + N(q)_j), on the scale
/// of the normalised Ω.
///
/// Start [choice, with start_from_matches]: column k of A is the column of Ω
/// of one keypoint (that keypoint and its matches), taking every keypoint of
/// the largest image first (distinct points, in a seeded order), then
/// keypoints of the other images in a seeded random order.
/// @param keypoints_per_image  #images, #Q_i of each image
/// @param pairs    the pairwise matches; match.compatible #Q_ref by K (−1 where
///                 fewer), match.omega the same shape, ω ≥ 0; each ordered
///                 pair at most once, never an image with itself
/// @param options  rank rule, diagonal, start, factorisation (validated)
/// @param summary  optional: |Q|, nonzeros, rank, the factorisation's summary, seconds
/// @return per pair, in the order of pairs: the same compatible,
///         feature_distance, mutual and rounds_cast; omega from A Aᵀ (0 where
///         compatible is −1); corr and confidence recomputed from it as
///         voting does (argmax over N(q), ω(q, corr q) / the pair's max ω)
template <class Deferred = void>
inline std::vector<MatchResult> cycle_consistent_matches(const std::vector<int>& keypoints_per_image,
                                                         const std::vector<PairMatch>& pairs,
                                                         const CycleConsistencyOptions& options,
                                                         CycleConsistencySummary* summary = nullptr) {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  const char* where = "cycle_consistent_matches";
  options.validate();
  const int M = static_cast<int>(keypoints_per_image.size());
  std::vector<Eigen::Index> offset(static_cast<std::size_t>(M) + 1, 0);
  int largest = 0;
  for (int i = 0; i < M; ++i) {
    const int c = keypoints_per_image[static_cast<std::size_t>(i)];
    if (c < 0) throw Error(where, "image " + std::to_string(i) + " has a negative keypoint count");
    offset[static_cast<std::size_t>(i) + 1] = offset[static_cast<std::size_t>(i)] + c;
    largest = std::max(largest, c);
  }
  const Eigen::Index n = offset[static_cast<std::size_t>(M)];
  if (n > std::numeric_limits<int>::max()) throw Error(where, "too many keypoints");

  // Check every pair before any work.
  std::set<std::pair<int, int>> seen;
  std::size_t entries = 0;
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const PairMatch& pm = pairs[k];
    const std::string name = "pair " + std::to_string(k) + " (image " + std::to_string(pm.ref_image) + " to image " +
                             std::to_string(pm.tgt_image) + ")";
    if (pm.ref_image < 0 || pm.ref_image >= M || pm.tgt_image < 0 || pm.tgt_image >= M)
      throw Error(where, name + ": an image index out of 0.." + std::to_string(M - 1));
    if (pm.ref_image == pm.tgt_image) throw Error(where, name + ": an image matched with itself");
    if (!seen.emplace(pm.ref_image, pm.tgt_image).second) throw Error(where, name + ": the pair is given twice");
    const MatchResult& m = pm.match;
    const int R = keypoints_per_image[static_cast<std::size_t>(pm.ref_image)];
    const int T = keypoints_per_image[static_cast<std::size_t>(pm.tgt_image)];
    if (m.compatible.rows() != R)
      throw Error(where, name + ": compatible has " + std::to_string(m.compatible.rows()) + " rows, the image has " +
                             std::to_string(R) + " keypoints");
    if (m.omega.rows() != m.compatible.rows() || m.omega.cols() != m.compatible.cols())
      throw Error(where, name + ": omega and compatible differ in shape");
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j) {
        const int p = m.compatible(q, j);
        if (p < -1 || p >= T)
          throw Error(where, name + ": candidate " + std::to_string(p) + " is not a keypoint of the target (" +
                                 std::to_string(T) + ")");
        const double w = m.omega(q, j);
        if (!std::isfinite(w) || w < 0) throw Error(where, name + ": ω must be finite and non-negative");
      }
    entries += static_cast<std::size_t>(m.compatible.size());
  }

  CycleConsistencySummary cs;
  cs.keypoints = n;
  cs.rank = options.rank_rule == CycleRank::given
                ? options.nmf.rank
                : static_cast<int>(std::min<double>(
                      static_cast<double>(std::max<Eigen::Index>(1, n)),
                      std::max(1.0, std::ceil(options.rank_scale * static_cast<double>(largest) - 1e-9))));

  // Ω: both orientations of every pair entry, the mean where the two
  // directions of a pair meet (at most two values per entry: candidates are
  // deduplicated per row and each ordered pair is given once), the diagonal.
  std::vector<Eigen::Triplet<double>> triplets;
  triplets.reserve(2 * entries + static_cast<std::size_t>(n));
  std::vector<char> observed(pairs.size(), 0);
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const PairMatch& pm = pairs[k];
    const MatchResult& m = pm.match;
    double top = 0;
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j)
        if (m.compatible(q, j) >= 0) top = std::max(top, m.omega(q, j));
    if (!(top > 0)) continue;  // no votes: the pair says nothing
    observed[k] = 1;
    const Eigen::Index oref = offset[static_cast<std::size_t>(pm.ref_image)];
    const Eigen::Index otgt = offset[static_cast<std::size_t>(pm.tgt_image)];
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j) {
        const int p = m.compatible(q, j);
        if (p < 0) continue;
        bool repeated = false;
        for (Eigen::Index jj = 0; jj < j; ++jj) repeated = repeated || m.compatible(q, jj) == p;
        if (repeated) continue;
        const double w = m.omega(q, j) / top;
        const int a = static_cast<int>(oref + q), b = static_cast<int>(otgt + p);
        triplets.emplace_back(a, b, w);
        triplets.emplace_back(b, a, w);
      }
  }
  if (options.self_weight > 0)
    for (Eigen::Index i = 0; i < n; ++i) triplets.emplace_back(static_cast<int>(i), static_cast<int>(i), options.self_weight);
  Eigen::SparseMatrix<double> Omega(n, n);
  Omega.setFromTriplets(triplets.begin(), triplets.end(), [](double x, double y) { return 0.5 * (x + y); });
  std::vector<Eigen::Triplet<double>>().swap(triplets);
  Omega.prune(0.0);
  cs.nonzeros = Omega.nonZeros();

  SymmetricNmfOptions no = options.nmf;
  no.rank = std::max(1, cs.rank);
  Eigen::MatrixXd A0;
  if (options.start_from_matches && n > 0) {
    std::mt19937_64 rng(detail::match::mix_seed(no.seed, 1));
    const int big = static_cast<int>(std::max_element(keypoints_per_image.begin(), keypoints_per_image.end()) -
                                     keypoints_per_image.begin());
    std::vector<Eigen::Index> first, rest;
    for (Eigen::Index i = 0; i < n; ++i)
      (i >= offset[static_cast<std::size_t>(big)] && i < offset[static_cast<std::size_t>(big) + 1] ? first : rest).push_back(i);
    for (std::size_t i = first.size(); i > 1; --i) std::swap(first[i - 1], first[detail::match::draw_below(rng, i)]);
    for (std::size_t i = rest.size(); i > 1; --i) std::swap(rest[i - 1], rest[detail::match::draw_below(rng, i)]);
    first.insert(first.end(), rest.begin(), rest.end());
    A0 = Eigen::MatrixXd::Zero(n, no.rank);
    for (Eigen::Index k = 0; k < no.rank; ++k) {
      if (options.start_floor > 0)
        for (Eigen::Index i = 0; i < n; ++i) A0(i, k) = options.start_floor * detail::cycle::unit_draw(rng);
      const Eigen::Index c = first[static_cast<std::size_t>(k % n)];
      for (Eigen::SparseMatrix<double>::InnerIterator it(Omega, c); it; ++it)
        if (it.index() != c) A0(it.index(), k) += it.value();
      A0(c, k) += 1.0;  // the keypoint itself, on the scale of a pair's best match
    }
  }
  detail::cycle::Blocks blocks = detail::cycle::Blocks::single(n);
  if (options.observed_only && M > 0) {
    blocks.offset = offset;
    blocks.counted.assign(static_cast<std::size_t>(M) * static_cast<std::size_t>(M), 0);
    for (int i = 0; i < M; ++i) blocks.counted[static_cast<std::size_t>(i) * static_cast<std::size_t>(M + 1)] = 1;
    for (std::size_t k = 0; k < pairs.size(); ++k)
      if (observed[k]) {
        const std::size_t a = static_cast<std::size_t>(pairs[k].ref_image), b = static_cast<std::size_t>(pairs[k].tgt_image);
        blocks.counted[a * static_cast<std::size_t>(M) + b] = blocks.counted[b * static_cast<std::size_t>(M) + a] = 1;
      }
  }
  const detail::cycle::Rows A = detail::cycle::factorize(Omega, no, &cs.nmf, A0.size() > 0 ? &A0 : nullptr, blocks);
  A0 = Eigen::MatrixXd();

  // ω' at the candidates: dot products of rows of A.
  std::vector<MatchResult> out(pairs.size());
  parallel_for_chunks(static_cast<int>(pairs.size()), options.nmf.threads, [&](int k) {
    const PairMatch& pm = pairs[static_cast<std::size_t>(k)];
    const Eigen::Index oref = offset[static_cast<std::size_t>(pm.ref_image)];
    const Eigen::Index otgt = offset[static_cast<std::size_t>(pm.tgt_image)];
    MatchResult m;
    m.compatible = pm.match.compatible;
    m.feature_distance = pm.match.feature_distance;
    m.mutual = pm.match.mutual;
    m.rounds_cast = pm.match.rounds_cast;
    m.omega = Eigen::MatrixXd::Zero(m.compatible.rows(), m.compatible.cols());
    for (Eigen::Index q = 0; q < m.compatible.rows(); ++q)
      for (Eigen::Index j = 0; j < m.compatible.cols(); ++j) {
        const int p = m.compatible(q, j);
        if (p >= 0)
          m.omega(q, j) = detail::cycle::dot(A[static_cast<std::size_t>(oref + q)], A[static_cast<std::size_t>(otgt + p)]);
      }
    detail::match::finish_result(m);
    out[static_cast<std::size_t>(k)] = std::move(m);
  });
  cs.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  if (summary) *summary = cs;
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/match/cycle_consistency.hpp ----

namespace lpuppet {

struct CycleMatchOptions {
  /// Up to this many frames every pair of images is matched (the reference
  /// and n frames: n(n+1)/2 pairs); beyond, each frame is matched with the
  /// reference, its tree parent and its `neighbours` nearest frames by image
  /// distance, so that the cost grows with n rather than n².
  int all_pairs_up_to = 12;
  int neighbours = 4;
  CycleConsistencyOptions factor;  ///< the factorisation (match/cycle_consistency.hpp)

  void validate() const {
    if (all_pairs_up_to < 0) throw Error("CycleMatchOptions", "all_pairs_up_to must be at least 0");
    if (neighbours < 0) throw Error("CycleMatchOptions", "neighbours must be at least 0");
    factor.validate();
  }
};

/// What the cycle-consistent matching made, per frame (index in the job).
struct CycleMatches {
  /// The first iteration's correspondences of each frame: the (reference,
  /// frame) matches with ω improved (reference points on the drawing).
  std::vector<std::vector<Correspondence>> improved;
  /// The same matches from ω as voted, for comparison.
  std::vector<std::vector<Correspondence>> voted;
  int pairs = 0;           ///< image pairs matched
  double seconds = 0;      ///< all of it: describing, matching, factorising
  double factor_seconds = 0;
  CycleConsistencySummary summary;
};

/// The image pairs matched for cycle consistency: node 0 the reference, 1..n
/// the frames; each pair (a, b) with a < b.
/// @param distances  (n+1) by (n+1) image distances (for the neighbours)
/// @param tree_parent  per frame its parent frame (−1 the reference)
template <class Deferred = void>
inline std::vector<std::pair<int, int>> cycle_pairs(const Eigen::MatrixXd& distances, const std::vector<int>& tree_parent,
                                                    const CycleMatchOptions& o) {
  const int n = static_cast<int>(tree_parent.size());
  std::vector<std::pair<int, int>> out;
  std::vector<char> chosen(static_cast<std::size_t>(n + 1) * static_cast<std::size_t>(n + 1), 0);
  auto add = [&](int a, int b) {
    if (a == b) return;
    if (a > b) std::swap(a, b);
    char& c = chosen[static_cast<std::size_t>(a) * static_cast<std::size_t>(n + 1) + static_cast<std::size_t>(b)];
    if (!c) c = 1, out.emplace_back(a, b);
  };
  if (n <= o.all_pairs_up_to) {
    for (int a = 0; a <= n; ++a)
      for (int b = a + 1; b <= n; ++b) add(a, b);
  } else {
    for (int i = 1; i <= n; ++i) {
      add(0, i);
      add(tree_parent[static_cast<std::size_t>(i - 1)] + 1, i);
      std::vector<int> others;
      for (int j = 1; j <= n; ++j)
        if (j != i) others.push_back(j);
      const int k = std::min(o.neighbours, static_cast<int>(others.size()));
      std::partial_sort(others.begin(), others.begin() + k, others.end(), [&](int a, int b) {
        return distances(i, a) < distances(i, b) || (distances(i, a) == distances(i, b) && a < b);
      });
      for (int j = 0; j < k; ++j) add(i, others[static_cast<std::size_t>(j)]);
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

/// Cycle-consistent first matches of every frame of a job (docs/method.md §8).
/// @param puppet     the puppet (its reference drawing is image 0)
/// @param load       reads frame i (0-based)
/// @param frames     the number of frames
/// @param distances  (frames+1) by (frames+1) image distances, node 0 the reference
/// @param tree_parent  per frame its parent frame (−1 the reference)
/// @param matching   the sparse step's options (CaptureOptions::matching)
/// @param min_confidence  correspondences below this confidence are dropped (CaptureOptions::min_match_confidence)
/// @param threads    for the pairwise matches (the result does not depend on it)
template <class Deferred = void>
inline CycleMatches cycle_consistent_first_matches(const Puppet& puppet, const std::function<TargetFrame(int)>& load,
                                                   int frames, const Eigen::MatrixXd& distances,
                                                   const std::vector<int>& tree_parent, const ImageMatchOptions& matching,
                                                   double min_confidence, const CycleMatchOptions& options,
                                                   int threads = 1) {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  options.validate();
  CycleMatches out;
  out.improved.resize(static_cast<std::size_t>(frames));
  out.voted.resize(static_cast<std::size_t>(frames));
  if (frames <= 0) return out;
  const Rendering reference = composite_reference(puppet);
  // Every image described once, at the scale match_images uses.
  const int M = frames + 1;
  std::vector<std::vector<Keypoint>> kp(static_cast<std::size_t>(M));
  std::vector<Eigen::MatrixXf> desc(static_cast<std::size_t>(M));
  std::vector<double> diagonal(static_cast<std::size_t>(M), 0);
  std::vector<std::pair<int, int>> size(static_cast<std::size_t>(M), {0, 0});
  const CharacterImage ri = prepare_character(reference.color, reference.alpha, matching.keypoints);
  if (ri.opaque_count == 0) throw Error("", "cycle consistency: the reference drawing has no opaque pixel");
  kp[0] = detect_keypoints(ri, matching.keypoints);
  desc[0] = describe_keypoints(ri, kp[0], matching.descriptors);
  diagonal[0] = ri.diagonal;
  parallel_for_chunks(frames, threads, [&](int i) {
    const TargetFrame f = load(i);
    KeypointOptions tk = matching.keypoints;
    const double area = static_cast<double>(character_pixel_count(f.mask));
    tk.diagonal = std::min(ri.diagonal * std::sqrt(area / double(ri.opaque_count)),
                           std::hypot(double(f.width()), double(f.height())));
    const CharacterImage ci = prepare_character(f.rgb, f.mask, tk);
    const std::size_t k = static_cast<std::size_t>(i + 1);
    kp[k] = detect_keypoints(ci, tk);
    desc[k] = describe_keypoints(ci, kp[k], matching.descriptors);
    diagonal[k] = ci.diagonal;
    size[k] = {f.width(), f.height()};
  });
  {
    std::vector<Eigen::MatrixXf*> all;
    for (Eigen::MatrixXf& d : desc) all.push_back(&d);
    normalize_jointly(all);
  }
  // The reference's keypoints vote per layer, as in a fit's first iteration.
  LayerRestriction by_layer;
  for (const Keypoint& k : kp[0]) {
    const int x = static_cast<int>(std::lround(k.pos.x())), y = static_cast<int>(std::lround(k.pos.y()));
    by_layer.ref_layer.push_back(reference.layer.contains(x, y) ? reference.layer(x, y) : -1);
  }
  const std::vector<std::pair<int, int>> pairs = cycle_pairs(distances, tree_parent, options);
  std::vector<PairMatch> matched(pairs.size());
  MatchOptions mo = matching.match;
  mo.threads = 1;
  parallel_for_chunks(static_cast<int>(pairs.size()), threads, [&](int k) {
    const auto [a, b] = pairs[static_cast<std::size_t>(k)];
    PairMatch& pm = matched[static_cast<std::size_t>(k)];
    pm.ref_image = a, pm.tgt_image = b;
    const std::size_t ua = static_cast<std::size_t>(a), ub = static_cast<std::size_t>(b);
    if (kp[ua].empty() || kp[ub].empty()) {
      pm.match.compatible = Eigen::MatrixXi::Constant(static_cast<Eigen::Index>(kp[ua].size()), std::max(1, mo.K), -1);
      pm.match.omega = Eigen::MatrixXd::Zero(pm.match.compatible.rows(), pm.match.compatible.cols());
      return;
    }
    // Reference to frame: voting per layer, every layer within the whole
    // character, as a fit's first iteration (capture.hpp) matches.
    LayerRestriction whole;
    if (a == 0) {
      whole.ref_layer = by_layer.ref_layer;
      const Mask inside(size[ub].first, size[ub].second, 1, 255);
      whole.target_masks.assign(static_cast<std::size_t>(puppet.layer_count()), inside);
    }
    pm.match = match_keypoints(kp[ua], desc[ua], kp[ub], desc[ub], diagonal[ua], mo, a == 0 ? &whole : nullptr);
  });
  out.pairs = static_cast<int>(pairs.size());
  std::vector<int> counts;
  for (const auto& k : kp) counts.push_back(static_cast<int>(k.size()));
  const auto tf = clock::now();
  const std::vector<MatchResult> improved = cycle_consistent_matches(counts, matched, options.factor, &out.summary);
  out.factor_seconds = std::chrono::duration<double>(clock::now() - tf).count();
  // The (reference, frame) pairs become each frame's correspondences.
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    if (pairs[k].first != 0) continue;
    const int i = pairs[k].second - 1;
    ImageMatch m;
    m.ref = kp[0];
    m.tgt = kp[static_cast<std::size_t>(i + 1)];
    m.result = matched[k].match;
    out.voted[static_cast<std::size_t>(i)] = detail::capture::to_correspondences(m, reference, min_confidence);
    m.result = improved[k];
    out.improved[static_cast<std::size_t>(i)] = detail::capture::to_correspondences(m, reference, min_confidence);
  }
  out.seconds = std::chrono::duration<double>(clock::now() - t0).count();
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/fit/cycle_matches.hpp ----
// ---- begin lpuppet/fit/texture_completion.hpp ----
/// @file texture_completion.hpp
/// Texture completion (paper §4.4, docs/method.md §7.7): target pixels that the warped
/// puppet does not cover, labelled l, whose reference point P⁻¹(Θ, p) on layer
/// l has never been seen, give layer l their colour. P⁻¹ reaches them through
/// the layer's transparent margin (docs/method.md §2). The puppet grows as frames are fitted.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// One reference pixel that a frame completed: layer, pixel, colour.
struct CompletedTexel {
  int layer = -1;
  int x = 0, y = 0;  ///< reference pixel
  float rgb[3] = {0, 0, 0};
};

/// What texture completion (docs/method.md §7.7) takes from a fitted frame, without
/// changing the puppet: target pixels that the warped puppet does not cover,
/// labelled l, whose reference point on layer l has never been seen
/// (Layer::textured is 0 there), each reference pixel once (the first target
/// pixel in scan order that reaches it).
/// @param puppet  the puppet that was fitted
/// @param fit     capture_pose's result for `frame`
/// @return the texels, layer by layer in scan order of the frame
template <class Deferred = void>
inline std::vector<CompletedTexel> texture_completion(const Puppet& puppet, const CaptureResult& fit,
                                                      const TargetFrame& frame) {
  const int W = frame.width(), H = frame.height();
  std::vector<CompletedTexel> out;
  if (fit.labels.width != W || fit.labels.height != H || !fit.pose.fits(puppet)) return out;
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, fit.pose);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    if (layer.textured.empty()) continue;
    Mask taken = layer.textured;  // seen before, or taken by an earlier pixel of this frame
    detail::segment::for_each_covered_pixel(layer, posed[static_cast<std::size_t>(l)], W, H,
                                            [&](int x, int y, double rx, double ry) {
      if (frame.mask(x, y) < 128 || fit.labels(x, y) != l) return;
      if (fit.rendering.alpha.contains(x, y) && fit.rendering.alpha(x, y) >= 128) return;  // covered by the puppet
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!taken.contains(ix, iy) || taken(ix, iy) != 0) return;
      taken(ix, iy) = 255;
      CompletedTexel t;
      t.layer = l, t.x = ix, t.y = iy;
      const float* c = frame.rgb.pixel(x, y);
      t.rgb[0] = c[0], t.rgb[1] = c[1], t.rgb[2] = c[2];
      out.push_back(t);
    });
  }
  return out;
}

/// Writes completed texels into the puppet's texture and marks them textured,
/// skipping those already textured (an earlier completion wins).
/// @return per layer, the number of reference pixels written
template <class Deferred = void>
inline std::vector<long> apply_texture_completion(Puppet& puppet, const std::vector<CompletedTexel>& texels) {
  std::vector<long> added(puppet.layers.size(), 0);
  for (const CompletedTexel& t : texels) {
    if (t.layer < 0 || t.layer >= puppet.layer_count()) continue;
    Layer& layer = puppet.layers[static_cast<std::size_t>(t.layer)];
    if (!layer.textured.contains(t.x, t.y) || layer.textured(t.x, t.y) != 0) continue;
    float* c = layer.texture.pixel(t.x, t.y);
    c[0] = t.rgb[0], c[1] = t.rgb[1], c[2] = t.rgb[2];
    layer.textured(t.x, t.y) = 255;
    ++added[static_cast<std::size_t>(t.layer)];
  }
  return added;
}

/// Copies the colours of a fitted frame into the never-seen texture of its
/// labelled layers (docs/method.md §7.7) and marks them textured (Layer::textured):
/// texture_completion, then apply_texture_completion.
/// Alpha is left as it is: the fit of later frames uses the drawn shape, and
/// save_puppet writes the completed pixels opaque.
/// @param puppet  the puppet that was fitted (changed in place)
/// @param fit     capture_pose's result for `frame`
/// @return per layer, the number of reference pixels completed
template <class Deferred = void>
inline std::vector<long> complete_texture(Puppet& puppet, const CaptureResult& fit, const TargetFrame& frame) {
  return apply_texture_completion(puppet, texture_completion(puppet, fit, frame));
}

}  // namespace lpuppet
// ---- end lpuppet/fit/texture_completion.hpp ----

namespace lpuppet {

/// In which order the frames are fitted, and so which fit each starts from.
enum class FittingOrder {
  tree,   ///< docs/method.md §8: the minimum spanning tree of image distances, rooted at the reference
  given,  ///< the order given, each frame after the previous one (a chain)
};

/// Where each frame starts.
enum class FrameStart {
  parent,     ///< its tree parent's fit (the reference pose for the reference's children)
  reference,  ///< the reference pose: every frame on its own (the tree is a star)
};

/// Whose texture completion (docs/method.md §7.7) a frame sees.
enum class TextureSharing {
  /// Every frame of the earlier levels of the tree (nearer the reference),
  /// ancestors included; the frames of one level are fitted at once, a level
  /// after the one before. In the given order (a chain): every frame before.
  earlier_levels,
  /// Its tree ancestors only: every subtree on its own, at once.
  ancestors,
};

struct SequenceOptions {
  FittingOrder order = FittingOrder::tree;
  FrameStart start = FrameStart::parent;
  /// Side of the square thumbnails whose L2 distances give the fitting order:
  /// the character's bounding box, padded to a square, premultiplied RGB and
  /// its mask (so that the order does not depend on where in the frame, or at
  /// what size, the character is drawn).
  int thumbnail_size = 48;
  bool complete_texture = true;  ///< docs/method.md §7.7, frame by frame along the tree
  TextureSharing texture_sharing = TextureSharing::earlier_levels;
  /// Threads for the whole job: frames of different subtrees are fitted at
  /// once, and a frame alone gets them for its own matching and solves. The
  /// results do not depend on it.
  int threads = 1;
  CaptureOptions capture;  ///< each frame's fit (its `threads` is set by the job)
  /// docs/method.md §8: the first iteration of each frame matches the reference
  /// drawing with ω made cycle consistent over the job's images
  /// (cycle_matches.hpp), instead of matching the frame alone.
  bool cycle_consistency = false;
  CycleMatchOptions cycle;

  /// Throws lpuppet::Error("SequenceOptions", ...) for a value out of range.
  void validate() const {
    if (thumbnail_size < 4 || thumbnail_size > 1024)
      throw Error("SequenceOptions", "thumbnail_size is " + std::to_string(thumbnail_size) + "; it must be 4 to 1024");
    if (threads < 1 || threads > 1024)
      throw Error("SequenceOptions", "threads is " + std::to_string(threads) + "; it must be 1 to 1024");
    if (cycle_consistency) cycle.validate();
  }
};

/// The frames of a job, in the user's order.
struct SequenceInput {
  /// File names, unique (outputs are named after them); their order is the
  /// order of SequenceResult::frames and of the given fitting order.
  std::vector<std::string> names;
  /// Reads frame i (0-based); throws lpuppet::Error naming the file. Called
  /// once per frame for the order and once more when the frame is fitted, so
  /// that a long job does not hold every frame in memory; with several
  /// threads, from several at once.
  std::function<TargetFrame(int)> load;
  /// Optional, empty or one per frame: start this frame from the pose given
  /// (a correction) instead of its parent's fit.
  std::vector<std::optional<Pose>> start;
  /// Optional, empty or one per frame: the frame is not fitted again, its
  /// pose is this one (its children start from it); it completes no texture.
  std::vector<std::optional<Pose>> fitted;
};

/// A frame just fitted, handed to SequenceCallbacks::frame_done.
struct FrameFit {
  int index = -1;             ///< in SequenceInput::names
  int parent = -1;            ///< the frame its start came from; −1: the reference pose (or SequenceInput::start)
  const TargetFrame* frame = nullptr;
  const CaptureResult* fit = nullptr;
  double seconds = 0;         ///< its fit and texture completion
};

/// What the progress callback is told: after each iteration of a frame.
struct SequenceProgress {
  int done = 0;               ///< frames finished so far
  int total = 0;              ///< frames to fit
  int frame = -1;             ///< the frame that reports (index in SequenceInput::names)
  CaptureProgress capture;    ///< its iteration
};

struct SequenceCallbacks {
  /// After each iteration of any frame, one call at a time; return false to
  /// cancel the job (the frames under way stop, none starts).
  std::function<bool(const SequenceProgress&)> progress;
  /// When a frame is fitted, one call at a time, in the order frames finish
  /// (which depends on the threads; what each call carries does not).
  std::function<void(const FrameFit&)> frame_done;
};

/// Fits one frame; the default is capture_pose. @param index  the frame's
/// index; @param first_matches  the first iteration's correspondences
/// (SequenceOptions::cycle_consistency), or null: the fit matches itself
using FrameFitter = std::function<CaptureResult(int index, const Puppet& puppet, const Pose& start,
                                                const TargetFrame& frame, const CaptureOptions& options,
                                                const CaptureCallback& progress,
                                                const std::vector<Correspondence>* first_matches)>;

/// One frame of the job's result.
struct SequenceFrame {
  bool fitted = false;        ///< fitted in this job (false: SequenceInput::fitted, or cancelled before)
  int parent = -1;            ///< the frame it started from (index), −1 the reference pose
  Pose pose;
  double energy = 0, confidence = 0, seconds = 0;
  int iterations = 0, attempts = 0;
  long texels_completed = 0;  ///< reference pixels this frame completed
};

struct SequenceResult {
  /// Per frame its parent in the fitting tree (index; −1: the reference), as
  /// used for the texture; SequenceFrame::parent is where its start came from.
  std::vector<int> tree_parent;
  std::vector<int> breadth_first;      ///< the frames in tree breadth-first order, ties by index
  std::vector<SequenceFrame> frames;   ///< in SequenceInput order
  Puppet puppet;                       ///< the input puppet with every frame's completion merged breadth first
  bool cancelled = false;
  double order_seconds = 0;            ///< reading the frames and finding the order
  CycleMatches cycle;                  ///< with SequenceOptions::cycle_consistency: the first matches
  double seconds = 0;                  ///< the whole job
};

// ---- the fitting order -----------------------------------------------------

/// A frame reduced for the fitting order: its character's bounding box padded
/// to a square about the box's centre, resized to size × size (area
/// averaging), premultiplied RGB and the mask in [0, 1].
/// @param rgb   W by H by 3
/// @param mask  W by H (character where >= 128)
/// @return size·size·4 values, row-major, channels r, g, b, mask
template <class Deferred = void>
inline Eigen::VectorXf order_thumbnail(const ImageF& rgb, const Mask& mask, int size) {
  Eigen::VectorXf out = Eigen::VectorXf::Zero(static_cast<Eigen::Index>(size) * size * 4);
  int x0 = mask.width, y0 = mask.height, x1 = -1, y1 = -1;
  for (int y = 0; y < mask.height; ++y)
    for (int x = 0; x < mask.width; ++x)
      if (mask(x, y) >= 128) x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
  if (x1 < 0) return out;
  const double side = std::max(x1 - x0 + 1, y1 - y0 + 1);
  const double cx = 0.5 * (x0 + x1), cy = 0.5 * (y0 + y1), cell = side / size;
  // Area averaging on a fixed 4×4 grid of samples a cell: cheap, and the
  // same for any frame size.
  constexpr int S = 4;
  for (int ty = 0; ty < size; ++ty)
    for (int tx = 0; tx < size; ++tx) {
      float acc[4] = {0, 0, 0, 0};
      for (int sy = 0; sy < S; ++sy)
        for (int sx = 0; sx < S; ++sx) {
          const int x = static_cast<int>(std::lround(cx - 0.5 * side + (tx + (sx + 0.5) / S) * cell - 0.5));
          const int y = static_cast<int>(std::lround(cy - 0.5 * side + (ty + (sy + 0.5) / S) * cell - 0.5));
          if (!mask.contains(x, y)) continue;
          const float m = mask(x, y) / 255.f;
          const float* c = rgb.pixel(x, y);
          acc[0] += m * c[0], acc[1] += m * c[1], acc[2] += m * c[2], acc[3] += m;
        }
      for (int c = 0; c < 4; ++c)
        out[(static_cast<Eigen::Index>(ty) * size + tx) * 4 + c] = acc[c] / float(S * S);
    }
  return out;
}

/// The minimum spanning tree of a complete graph rooted at node 0 (Prim's
/// algorithm; ties go to the smaller index, so the tree is unique).
/// @param distances  n by n, symmetric, finite, non-negative
/// @return per node its parent, −1 for node 0
template <class Deferred = void>
inline std::vector<int> minimum_spanning_tree(const Eigen::MatrixXd& distances) {
  const int n = static_cast<int>(distances.rows());
  if (distances.cols() != n) throw Error("minimum_spanning_tree", "the distance matrix is not square");
  std::vector<int> parent(static_cast<std::size_t>(n), -1);
  if (n == 0) return parent;
  std::vector<double> best(static_cast<std::size_t>(n), std::numeric_limits<double>::infinity());
  std::vector<char> in(static_cast<std::size_t>(n), 0);
  best[0] = 0;
  for (int k = 0; k < n; ++k) {
    int u = -1;
    for (int v = 0; v < n; ++v)
      if (!in[static_cast<std::size_t>(v)] && (u < 0 || best[static_cast<std::size_t>(v)] < best[static_cast<std::size_t>(u)]))
        u = v;
    in[static_cast<std::size_t>(u)] = 1;
    for (int v = 0; v < n; ++v)
      if (!in[static_cast<std::size_t>(v)] && distances(u, v) < best[static_cast<std::size_t>(v)])
        best[static_cast<std::size_t>(v)] = distances(u, v), parent[static_cast<std::size_t>(v)] = u;
  }
  return parent;
}

/// L2 distances between thumbnails (order_thumbnail, equal sizes).
/// @return #thumbnails by #thumbnails, symmetric
template <class Deferred = void>
inline Eigen::MatrixXd thumbnail_distances(const std::vector<Eigen::VectorXf>& thumbnails) {
  const Eigen::Index n = static_cast<Eigen::Index>(thumbnails.size());
  Eigen::MatrixXd d = Eigen::MatrixXd::Zero(n, n);
  for (Eigen::Index a = 0; a < n; ++a)
    for (Eigen::Index b = a + 1; b < n; ++b)
      d(a, b) = d(b, a) =
          static_cast<double>((thumbnails[static_cast<std::size_t>(a)] - thumbnails[static_cast<std::size_t>(b)]).norm());
  return d;
}

/// The fitting tree over the frames (docs/method.md §8).
/// @param distances  (n+1) by (n+1) image distances, node 0 the reference, then the frames
/// @param order      tree: their minimum spanning tree; given: a chain
/// @return per frame (n of them) its parent frame, −1 the reference
template <class Deferred = void>
inline std::vector<int> fitting_tree(const Eigen::MatrixXd& distances, FittingOrder order) {
  const int n = static_cast<int>(distances.rows()) - 1;
  std::vector<int> parent(static_cast<std::size_t>(std::max(0, n)), -1);
  if (n <= 0) return parent;
  if (order == FittingOrder::given) {
    for (int i = 0; i < n; ++i) parent[static_cast<std::size_t>(i)] = i - 1;
    return parent;
  }
  const std::vector<int> node_parent = minimum_spanning_tree(distances);
  for (int i = 0; i < n; ++i) parent[static_cast<std::size_t>(i)] = node_parent[static_cast<std::size_t>(i + 1)] - 1;
  return parent;
}

/// The frames in breadth-first order of a tree given by parents (−1: a child
/// of the root), ties by index.
template <class Deferred = void>
inline std::vector<int> breadth_first_order(const std::vector<int>& parent) {
  const int n = static_cast<int>(parent.size());
  std::vector<int> depth(static_cast<std::size_t>(n), -1), order;
  std::function<int(int)> depth_of = [&](int i) -> int {
    int& d = depth[static_cast<std::size_t>(i)];
    if (d < 0) {
      d = 0;  // guards a cycle
      const int p = parent[static_cast<std::size_t>(i)];
      d = p < 0 ? 0 : 1 + depth_of(p);
    }
    return d;
  };
  for (int i = 0; i < n; ++i) depth_of(i), order.push_back(i);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return depth[static_cast<std::size_t>(a)] < depth[static_cast<std::size_t>(b)]; });
  return order;
}

// ---- the job ---------------------------------------------------------------

/// Fits every frame of a job (paper §5, docs/method.md §8).
/// @param puppet     a built puppet (read, not changed; SequenceResult::puppet is the completed copy)
/// @param input      the frames, in the user's order, and optional starts and known fits
/// @param options    validated first
/// @param callbacks  optional progress (and cancel) and per-frame results
/// @param fitter     optional; the fit of one frame (default capture_pose)
/// Throws lpuppet::Error for bad options, an input whose optional vectors are
/// not one per frame, a pose that does not fit the puppet, and whatever
/// reading a frame throws (every frame is read before the first is fitted).
template <class Deferred = void>
inline SequenceResult fit_sequence(const Puppet& puppet, const SequenceInput& input, const SequenceOptions& options = {},
                                   const SequenceCallbacks& callbacks = {}, const FrameFitter& fitter = {}) {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  options.validate();
  const int n = static_cast<int>(input.names.size());
  if (!input.load) throw Error("fit_sequence", "no frame reader (SequenceInput::load)");
  if (!input.start.empty() && static_cast<int>(input.start.size()) != n)
    throw Error("fit_sequence", "SequenceInput::start must be empty or one per frame");
  if (!input.fitted.empty() && static_cast<int>(input.fitted.size()) != n)
    throw Error("fit_sequence", "SequenceInput::fitted must be empty or one per frame");
  for (const auto* poses : {&input.start, &input.fitted})
    for (std::size_t i = 0; i < poses->size(); ++i)
      if ((*poses)[i] && !(*poses)[i]->fits(puppet))
        throw Error(input.names[i], "the pose given for this frame does not fit the puppet");
  auto given = [](const std::vector<std::optional<Pose>>& v, int i) -> const Pose* {
    return v.empty() || !v[static_cast<std::size_t>(i)] ? nullptr : &*v[static_cast<std::size_t>(i)];
  };

  SequenceResult out;
  out.puppet = puppet;
  out.frames.resize(static_cast<std::size_t>(n));
  // Every frame read once: bad input stops the job before any fit.
  std::vector<Eigen::VectorXf> thumbnails;
  const bool need_thumbnails = (options.order == FittingOrder::tree && options.start == FrameStart::parent) ||
                               options.cycle_consistency;
  {
    const Rendering ref = composite_reference(puppet);
    thumbnails.push_back(order_thumbnail(ref.color, ref.alpha, options.thumbnail_size));
  }
  for (int i = 0; i < n; ++i) {
    const TargetFrame f = input.load(i);
    if (need_thumbnails) thumbnails.push_back(order_thumbnail(f.rgb, f.mask, options.thumbnail_size));
  }
  const Eigen::MatrixXd distances = need_thumbnails ? thumbnail_distances(thumbnails) : Eigen::MatrixXd::Zero(n + 1, n + 1);
  thumbnails.clear();
  out.tree_parent = options.start == FrameStart::reference ? std::vector<int>(static_cast<std::size_t>(n), -1)
                                                           : fitting_tree(distances, options.order);
  out.breadth_first = breadth_first_order(out.tree_parent);
  out.order_seconds = std::chrono::duration<double>(clock::now() - t0).count();
  if (options.cycle_consistency && options.capture.use_correspondences)
    out.cycle = cycle_consistent_first_matches(puppet, input.load, n, distances, out.tree_parent,
                                               options.capture.matching, options.capture.min_match_confidence,
                                               options.cycle, options.threads);

  // Per frame: what it completed (for its descendants and the merge).
  std::vector<std::vector<CompletedTexel>> completed(static_cast<std::size_t>(n));
  std::vector<char> done(static_cast<std::size_t>(n), 0), started(static_cast<std::size_t>(n), 0);
  int to_fit = 0;
  for (int i = 0; i < n; ++i) {
    SequenceFrame& sf = out.frames[static_cast<std::size_t>(i)];
    sf.parent = out.tree_parent[static_cast<std::size_t>(i)];
    if (const Pose* p = given(input.fitted, i)) {
      sf.pose = *p;
      done[static_cast<std::size_t>(i)] = started[static_cast<std::size_t>(i)] = 1;
    } else {
      ++to_fit;
    }
  }

  std::mutex m;  // guards everything below and the callbacks
  std::condition_variable cv;
  int finished = 0, running = 0, launched = 0;
  std::atomic<bool> cancel{false};
  std::exception_ptr error;
  // Depth in the tree (0: a child of the reference); with earlier_levels a
  // frame waits for every frame of the levels before its own.
  std::vector<int> depth(static_cast<std::size_t>(n), 0);
  for (int i : out.breadth_first) {
    const int p = out.tree_parent[static_cast<std::size_t>(i)];
    depth[static_cast<std::size_t>(i)] = p < 0 ? 0 : depth[static_cast<std::size_t>(p)] + 1;
  }
  const bool by_levels = options.texture_sharing == TextureSharing::earlier_levels && options.complete_texture;
  auto levels_done_below = [&](int d) {
    for (int j = 0; j < n; ++j)
      if (depth[static_cast<std::size_t>(j)] < d && !done[static_cast<std::size_t>(j)]) return false;
    return true;
  };
  auto is_ready = [&](int i) {
    const std::size_t k = static_cast<std::size_t>(i);
    if (started[k]) return false;
    const int p = out.tree_parent[k];
    if (p >= 0 && !done[static_cast<std::size_t>(p)]) return false;
    return !by_levels || levels_done_below(depth[k]);
  };
  // Ready frames, in breadth-first order so that the job's progress is even.
  auto next_ready = [&]() -> int {
    for (int i : out.breadth_first)
      if (is_ready(i)) return i;
    return -1;
  };
  auto ready_count = [&]() {
    int c = 0;
    for (int i = 0; i < n; ++i) c += is_ready(i);
    return c;
  };

  auto fit_one = [&](int i, int inner_threads) {
    const auto t1 = clock::now();
    const std::size_t k = static_cast<std::size_t>(i);
    // The frame's puppet: the input's, with the completions it sees
    // (TextureSharing), nearest the reference first.
    Puppet own = puppet;
    std::vector<int> chain;
    if (by_levels) {
      for (auto a = out.breadth_first.rbegin(); a != out.breadth_first.rend(); ++a)
        if (depth[static_cast<std::size_t>(*a)] < depth[k]) chain.push_back(*a);
    } else {
      for (int a = out.tree_parent[k]; a >= 0; a = out.tree_parent[static_cast<std::size_t>(a)]) chain.push_back(a);
    }
    Pose start = Pose::reference(puppet);
    int start_from = -1;
    {
      std::lock_guard<std::mutex> lock(m);
      for (auto a = chain.rbegin(); a != chain.rend(); ++a) apply_texture_completion(own, completed[static_cast<std::size_t>(*a)]);
      if (const Pose* s = given(input.start, i)) {
        start = *s;
      } else if (options.start == FrameStart::parent && out.tree_parent[k] >= 0) {
        start_from = out.tree_parent[k];
        start = out.frames[static_cast<std::size_t>(start_from)].pose;
      }
    }
    const TargetFrame frame = input.load(i);
    CaptureOptions co = options.capture;
    co.threads = inner_threads;
    const CaptureCallback report = [&](const CaptureProgress& p) {
      if (cancel) return false;
      if (!callbacks.progress) return true;
      std::lock_guard<std::mutex> lock(m);
      SequenceProgress sp;
      sp.done = finished, sp.total = to_fit, sp.frame = i, sp.capture = p;
      if (!callbacks.progress(sp)) cancel = true;
      return !cancel;
    };
    const std::vector<Correspondence>* first =
        out.cycle.improved.size() == static_cast<std::size_t>(n) ? &out.cycle.improved[k] : nullptr;
    const CaptureResult r =
        fitter ? fitter(i, own, start, frame, co, report, first) : capture_pose(own, start, frame, co, report, first);
    std::vector<CompletedTexel> texels;
    if (options.complete_texture && !r.cancelled) texels = texture_completion(own, r, frame);
    const double seconds = std::chrono::duration<double>(clock::now() - t1).count();
    std::lock_guard<std::mutex> lock(m);
    if (r.cancelled || cancel) return;
    SequenceFrame& sf = out.frames[k];
    sf.fitted = true;
    sf.parent = start_from;
    sf.pose = r.pose;
    sf.energy = r.energy.total();
    sf.confidence = r.confidence;
    sf.seconds = seconds;
    sf.iterations = r.iterations;
    sf.attempts = r.attempts;
    sf.texels_completed = static_cast<long>(texels.size());
    completed[k] = std::move(texels);
    ++finished;
    if (callbacks.frame_done) {
      FrameFit ff;
      ff.index = i, ff.parent = start_from, ff.frame = &frame, ff.fit = &r, ff.seconds = seconds;
      callbacks.frame_done(ff);
    }
  };

  auto worker = [&] {
    std::unique_lock<std::mutex> lock(m);
    for (;;) {
      int i = -1;
      cv.wait(lock, [&] { return cancel || error || launched == to_fit || (i = next_ready()) >= 0; });
      if (cancel || error || i < 0) break;
      started[static_cast<std::size_t>(i)] = 1;
      ++running, ++launched;
      // A frame alone gets the threads no other frame can use now.
      const int busy = running + ready_count();
      const int inner = std::max(1, options.threads / std::max(1, std::min(options.threads, busy)));
      lock.unlock();
      try {
        fit_one(i, inner);
      } catch (...) {
        std::lock_guard<std::mutex> g(m);
        if (!error) error = std::current_exception();
        cancel = true;  // the frames under way stop
      }
      lock.lock();
      --running;
      done[static_cast<std::size_t>(i)] = 1;
      cv.notify_all();
    }
    cv.notify_all();
  };
  const int workers = std::max(1, std::min(options.threads, to_fit));
  std::vector<std::thread> pool;
  for (int t = 1; t < workers; ++t) pool.emplace_back(worker);
  worker();
  for (std::thread& t : pool) t.join();
  if (error) std::rethrow_exception(error);
  out.cancelled = cancel;

  // The puppet of the whole job: every completion, breadth first.
  if (options.complete_texture)
    for (int i : out.breadth_first) apply_texture_completion(out.puppet, completed[static_cast<std::size_t>(i)]);
  out.seconds = std::chrono::duration<double>(clock::now() - t0).count();
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/fit/sequence.hpp ----

// apps: in-betweens, motion transfer, edit propagation (docs/method.md §9)
// ---- begin lpuppet/apps/animate.hpp ----
/// @file animate.hpp
/// In-betweens (docs/method.md §9, paper §7 and Figure 15): poses between fitted key
/// poses. Per handle, θ is interpolated along the shorter arc, the
/// translations and the global scale (in log) linearly or along a Catmull–Rom
/// spline through the keys, each key with a hold and an easing of the motion
/// that leaves it. A child layer tied to its parent by joints is then shifted
/// as a whole (its weights sum to one, so a common translation moves every
/// point alike) so that its joints follow the parent's motion rather than the
/// straight chord of its own translation: hinges hold along the in-betweens.
/// Where the keys themselves leave a gap at a joint (a fit is not exact), the
/// gap is interpolated too, so the keys come back unchanged.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// How the motion leaving a key is spaced in time (u ∈ [0, 1] from this key to the next).
enum class Easing {
  linear,      ///< even spacing: u
  ease_in,     ///< starts slowly and speeds up towards the next key: u²
  ease_out,    ///< leaves quickly and slows into the next key: 1 − (1 − u)²
  ease_in_out  ///< slow at both keys: 3u² − 2u³
};

/// "linear", "ease-in", "ease-out", "ease-in-out".
template <class Deferred = void>
inline const char* to_string(Easing e) {
  switch (e) {
    case Easing::linear: return "linear";
    case Easing::ease_in: return "ease-in";
    case Easing::ease_out: return "ease-out";
    case Easing::ease_in_out: return "ease-in-out";
  }
  return "?";
}

/// The easing named `name` (as to_string prints it). Throws lpuppet::Error("", problem).
template <class Deferred = void>
inline Easing parse_easing(const std::string& name) {
  for (Easing e : {Easing::linear, Easing::ease_in, Easing::ease_out, Easing::ease_in_out})
    if (name == to_string(e)) return e;
  throw Error("", "unknown easing '" + name + "' (expected linear, ease-in, ease-out or ease-in-out)");
}

/// The eased parameter: ease(e, 0) = 0, ease(e, 1) = 1, increasing in between.
template <class Deferred = void>
inline double ease(Easing e, double u) {
  u = std::clamp(u, 0.0, 1.0);
  switch (e) {
    case Easing::linear: return u;
    case Easing::ease_in: return u * u;
    case Easing::ease_out: return 1.0 - (1.0 - u) * (1.0 - u);
    case Easing::ease_in_out: return u * u * (3.0 - 2.0 * u);
  }
  return u;
}

/// The path through the keys.
enum class Curve {
  linear,  ///< straight from key to key
  smooth   ///< a Catmull–Rom spline through the keys (the end keys repeated), no corner at a key
};

template <class Deferred = void>
inline const char* to_string(Curve c) { return c == Curve::linear ? "linear" : "smooth"; }

/// The curve named `name` ("linear" or "smooth"). Throws lpuppet::Error("", problem).
template <class Deferred = void>
inline Curve parse_curve(const std::string& name) {
  if (name == "linear") return Curve::linear;
  if (name == "smooth") return Curve::smooth;
  throw Error("", "unknown curve '" + name + "' (expected linear or smooth)");
}

/// The timing of one key (TIMING.json, io/timing_io.hpp).
struct KeyTiming {
  int hold = 0;                    ///< extra frames the key stays on screen (0: shown once)
  Easing easing = Easing::linear;  ///< of the motion from this key to the next
  int inbetweens = -1;             ///< in-betweens after this key; −1: InbetweenOptions::inbetweens

  static constexpr int kMaxHold = 100000;
  static constexpr int kMaxInbetweens = 1000;

  /// Throws lpuppet::Error("", problem) for a negative or absurd hold or count.
  void validate() const {
    if (hold < 0 || hold > kMaxHold)
      throw Error("", "hold " + std::to_string(hold) + " out of range (0 to " + std::to_string(kMaxHold) + " frames)");
    if (inbetweens < -1 || inbetweens > kMaxInbetweens)
      throw Error("", "in-betweens " + std::to_string(inbetweens) + " out of range (0 to " +
                          std::to_string(kMaxInbetweens) + ")");
  }
};

struct InbetweenOptions {
  int inbetweens = 3;           ///< frames between consecutive keys (a key's KeyTiming may say otherwise)
  Curve curve = Curve::linear;  ///< the path through the keys
  /// Shift every child layer tied to its parent by joints so that the joints
  /// follow the parent (the keys' own gap interpolated); false: each handle
  /// follows its own interpolated parameters alone (the chord).
  bool follow_joints = true;

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (inbetweens < 0 || inbetweens > KeyTiming::kMaxInbetweens)
      throw Error("inbetweens", "is " + std::to_string(inbetweens) + "; it must be from 0 to " +
                                    std::to_string(KeyTiming::kMaxInbetweens));
  }
};

/// One frame of an animation through keys.
struct AnimationFrame {
  int key = 0;      ///< the key it is or follows (index into the keys)
  int step = 0;     ///< 0: the key itself; 1..steps: the in-betweens after it
  int steps = 0;    ///< how many in-betweens follow the key
  double time = 0;  ///< where on the track through the keys: key + eased(step / (steps + 1)); key k is at time k
  int repeat = 1;   ///< how many frames it stays on screen (1 + the hold for a key, 1 for an in-between)
  Pose pose;
};

namespace detail {

/// The joints of a layer to its parent, each as a point followed on the
/// parent (first) and on the layer (second), without the global scale (as
/// E_joint compares them, energy/joint.hpp).
struct JointAnchors {
  int layer = -1;
  std::vector<std::pair<SkinnedPoint, SkinnedPoint>> points;
};

/// Per layer (index = layer), its joint anchors; layers without a parent or joints have none.
template <class Deferred = void>
inline std::vector<JointAnchors> joint_anchors(const Puppet& puppet) {
  std::vector<JointAnchors> out(puppet.layers.size());
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& c = puppet.layers[l];
    out[l].layer = l;
    if (c.parent < 0 || c.joints.empty()) continue;
    const Layer& p = puppet.layers[c.parent];
    const MeshLocator lp(p.mesh), lc(c.mesh);
    for (const Joint& j : c.joints)
      out[l].points.emplace_back(make_skinned_point(p, lp, j.at, 0, false), make_skinned_point(c, lc, j.at, 1, false));
  }
  return out;
}

/// Mean over a layer's joints of P_parent(Θ, j) − P_child(Θ, j) (no global scale): the shift that closes them.
template <class Deferred = void>
inline Vec2d joint_offset(const Puppet& puppet, const Pose& pose, const JointAnchors& a) {
  Vec2d sum = Vec2d::Zero();
  if (a.points.empty()) return sum;
  const Layer& c = puppet.layers[a.layer];
  const Layer& p = puppet.layers[c.parent];
  for (const auto& pc : a.points) {
    const Eigen::Vector3d on_parent = skinned_pose<double>(pc.first, p.handles, pose.layers[c.parent].data());
    const Eigen::Vector3d on_child = skinned_pose<double>(pc.second, c.handles, pose.layers[a.layer].data());
    sum += Vec2d(on_parent[0] - on_child[0], on_parent[1] - on_child[1]);
  }
  return sum / static_cast<double>(a.points.size());
}

/// Adds d to every handle's translation of a layer (a common motion of the whole layer).
template <class Deferred = void>
inline void shift_layer(Eigen::VectorXd& params, const Vec2d& d) {
  for (Eigen::Index k = 0; k + 2 < params.size(); k += 3) {
    params[k + 1] += d.x();
    params[k + 2] += d.y();
  }
}

/// Throws Error("", problem) unless every pose fits the puppet with finite values and a positive scale.
template <class Deferred = void>
inline void check_poses(const Puppet& puppet, const std::vector<Pose>& poses, const char* what) {
  for (std::size_t k = 0; k < poses.size(); ++k) {
    const Pose& p = poses[k];
    const std::string name = std::string(what) + " " + std::to_string(k);
    if (!p.fits(puppet)) throw Error("", name + " does not fit the puppet (layer or handle count)");
    if (!(std::isfinite(p.scale) && p.scale > 0)) throw Error("", name + ": the scale is not a positive number");
    for (const Eigen::VectorXd& q : p.layers)
      if (!q.allFinite()) throw Error("", name + ": a handle parameter is not finite");
  }
}

/// The poses of the keys as one track of values per key: every handle's θ
/// (unwrapped: each key within π of the one before, the shorter arc), tx, ty,
/// then log s; and per layer with joints the keys' own joint gap.
class KeyTrack {
 public:
  KeyTrack(const Puppet& puppet, const std::vector<Pose>& keys, const InbetweenOptions& options)
      : puppet_(&puppet), keys_(&keys), options_(options) {
    options.validate();
    if (keys.empty()) throw Error("", "no key poses");
    check_poses(puppet, keys, "key");
    order_ = puppet.tree_order();
    if (options.follow_joints) anchors_ = joint_anchors(puppet);
    Eigen::Index n = 1;
    for (const Layer& l : puppet.layers) n += l.parameter_count();
    values_.assign(keys.size(), Eigen::VectorXd(n));
    for (std::size_t k = 0; k < keys.size(); ++k) {
      Eigen::VectorXd& v = values_[k];
      Eigen::Index i = 0;
      for (int l = 0; l < puppet.layer_count(); ++l) {
        const Eigen::VectorXd& q = keys[k].layers[l];
        for (Eigen::Index h = 0; h + 2 < q.size(); h += 3, i += 3) {
          // θ along the shorter arc from the previous key
          v[i] = k == 0 ? q[h] : values_[k - 1][i] + wrap_angle(q[h] - values_[k - 1][i]);
          v[i + 1] = q[h + 1];
          v[i + 2] = q[h + 2];
        }
      }
      v[i] = std::log(keys[k].scale);
    }
    if (!anchors_.empty()) {
      gaps_.assign(keys.size(), Eigen::VectorXd::Zero(2 * puppet.layer_count()));
      for (std::size_t k = 0; k < keys.size(); ++k)
        for (int l = 0; l < puppet.layer_count(); ++l) {
          // the offset the key leaves, to be left along the in-betweens too
          const Vec2d g = joint_offset(puppet, keys[k], anchors_[l]);
          gaps_[k][2 * l] = g.x();
          gaps_[k][2 * l + 1] = g.y();
        }
    }
  }

  int key_count() const { return static_cast<int>(values_.size()); }

  /// The pose at `time` (clamped to [0, #keys − 1]); at a whole number, that key exactly.
  Pose at(double time) const {
    const int n = key_count();
    time = std::clamp(std::isfinite(time) ? time : 0.0, 0.0, static_cast<double>(n - 1));
    const double whole = std::floor(time);
    if (time == whole) return (*keys_)[static_cast<std::size_t>(whole)];
    const int k = std::min(static_cast<int>(whole), n - 2);
    const double u = time - k;
    const Eigen::VectorXd v = blend(values_, k, u);
    Pose pose;
    pose.layers.reserve(puppet_->layers.size());
    Eigen::Index i = 0;
    for (const Layer& l : puppet_->layers) {
      Eigen::VectorXd q(l.parameter_count());
      for (Eigen::Index h = 0; h < q.size(); ++h) q[h] = v[i++];
      pose.layers.push_back(std::move(q));
    }
    pose.scale = std::exp(v[i]);
    if (!anchors_.empty()) {
      const Eigen::VectorXd g = blend(gaps_, k, u);
      for (int l : order_) {
        if (anchors_[l].points.empty()) continue;
        const Vec2d d = joint_offset(*puppet_, pose, anchors_[l]) - Vec2d(g[2 * l], g[2 * l + 1]);
        shift_layer(pose.layers[l], d);
      }
    }
    return pose;
  }

 private:
  /// The track between keys k and k + 1 at u ∈ [0, 1].
  Eigen::VectorXd blend(const std::vector<Eigen::VectorXd>& v, int k, double u) const {
    const Eigen::VectorXd& p1 = v[k];
    const Eigen::VectorXd& p2 = v[k + 1];
    if (options_.curve == Curve::linear) return (1.0 - u) * p1 + u * p2;
    const Eigen::VectorXd& p0 = v[k > 0 ? k - 1 : k];
    const Eigen::VectorXd& p3 = v[k + 2 < key_count() ? k + 2 : k + 1];
    // Uniform Catmull–Rom: through p1 at u = 0 and p2 at u = 1, tangents (p2 − p0) / 2 and (p3 − p1) / 2.
    const double u2 = u * u, u3 = u2 * u;
    return 0.5 * ((2.0 * p1) + (p2 - p0) * u + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u2 +
                  (3.0 * p1 - p0 - 3.0 * p2 + p3) * u3);
  }

  const Puppet* puppet_;
  const std::vector<Pose>* keys_;
  InbetweenOptions options_;
  std::vector<int> order_;
  std::vector<JointAnchors> anchors_;
  std::vector<Eigen::VectorXd> values_, gaps_;
};

}  // namespace detail

/// The pose at `time` on the track through the keys (key k at time k; between
/// k and k + 1 the in-between at u = time − k, before any easing).
/// @param puppet  a built puppet (meshes and weights follow the joints)
/// @param keys    ≥ 1 poses that fit the puppet
/// @param time    in [0, #keys − 1] (clamped); at a whole number the key itself, exactly
/// Throws lpuppet::Error for bad keys or options.
template <class Deferred = void>
inline Pose interpolate_keys(const Puppet& puppet, const std::vector<Pose>& keys, double time,
                             const InbetweenOptions& options = {}) {
  return detail::KeyTrack(puppet, keys, options).at(time);
}

/// Every frame of the animation through the keys, in order: each key (held
/// for 1 + its hold frames), then, before the next key, its in-betweens at
/// u = s / (n + 1), s = 1..n, eased by the key's easing.
/// @param puppet  a built puppet
/// @param keys    ≥ 1 poses that fit the puppet
/// @param timing  empty (every key: no hold, linear, options.inbetweens) or one per key
/// @return        #keys + Σ in-betweens frames (a hold is a repeat count, not extra frames)
/// Throws lpuppet::Error for bad keys, timing or options.
template <class Deferred = void>
inline std::vector<AnimationFrame> inbetween_frames(const Puppet& puppet, const std::vector<Pose>& keys,
                                                    const std::vector<KeyTiming>& timing = {},
                                                    const InbetweenOptions& options = {}) {
  const detail::KeyTrack track(puppet, keys, options);
  if (!timing.empty() && timing.size() != keys.size())
    throw Error("", std::to_string(timing.size()) + " key timings for " + std::to_string(keys.size()) + " keys");
  for (std::size_t k = 0; k < timing.size(); ++k) {
    try {
      timing[k].validate();
    } catch (const Error& e) {
      throw Error("", "key " + std::to_string(k) + ": " + e.problem());
    }
  }
  std::vector<AnimationFrame> out;
  const int n = static_cast<int>(keys.size());
  for (int k = 0; k < n; ++k) {
    const KeyTiming t = timing.empty() ? KeyTiming{} : timing[static_cast<std::size_t>(k)];
    const int steps = k + 1 < n ? (t.inbetweens >= 0 ? t.inbetweens : options.inbetweens) : 0;
    AnimationFrame key;
    key.key = k;
    key.steps = steps;
    key.time = k;
    key.repeat = 1 + t.hold;
    key.pose = keys[static_cast<std::size_t>(k)];
    out.push_back(std::move(key));
    for (int s = 1; s <= steps; ++s) {
      AnimationFrame f;
      f.key = k;
      f.step = s;
      f.steps = steps;
      f.time = k + ease(t.easing, static_cast<double>(s) / (steps + 1));
      f.pose = track.at(f.time);
      out.push_back(std::move(f));
    }
  }
  return out;
}

/// The gap at every joint, in output pixels (global scale applied):
/// ‖P_parent(Θ, j) − P_child(Θ, j)‖, joints in puppet.json order (layer by
/// layer, each layer's joints in order); 0 where a joint holds. The joints are
/// located on the meshes once, for many poses.
class JointGaps {
 public:
  /// @param puppet  a built puppet (kept by reference)
  explicit JointGaps(const Puppet& puppet) : puppet_(&puppet), anchors_(detail::joint_anchors(puppet)) {}

  /// @param pose  fits the puppet
  std::vector<double> operator()(const Pose& pose) const {
    const Puppet& puppet = *puppet_;
    detail::check_poses(puppet, {pose}, "pose");
    std::vector<double> out;
    for (const detail::JointAnchors& a : anchors_) {
      if (a.points.empty()) continue;
      const Layer& c = puppet.layers[a.layer];
      for (const auto& pc : a.points) {
        const Eigen::Vector3d p = skinned_pose<double>(pc.first, puppet.layers[c.parent].handles,
                                                       pose.layers[c.parent].data());
        const Eigen::Vector3d q = skinned_pose<double>(pc.second, c.handles, pose.layers[a.layer].data());
        out.push_back(pose.scale * std::hypot(p[0] - q[0], p[1] - q[1]));
      }
    }
    return out;
  }

  /// The largest gap of a pose (0 for a puppet without joints).
  double largest(const Pose& pose) const {
    const std::vector<double> g = (*this)(pose);
    return g.empty() ? 0.0 : *std::max_element(g.begin(), g.end());
  }

 private:
  const Puppet* puppet_;
  std::vector<detail::JointAnchors> anchors_;
};

/// JointGaps for one pose.
template <class Deferred = void>
inline std::vector<double> joint_gaps(const Puppet& puppet, const Pose& pose) { return JointGaps(puppet)(pose); }

}  // namespace lpuppet
// ---- end lpuppet/apps/animate.hpp ----
// ---- begin lpuppet/apps/propagate.hpp ----
/// @file propagate.hpp
/// Edit propagation (docs/method.md §9, paper §7 and Figures 1 and 17): a layer's
/// drawing is changed once, in the reference frame, and the change is carried
/// into every fitted frame through the fitted deformation, where the fit
/// labels that layer; the rest of the drawing is left as it is.
///
/// Per frame and edited layer L (several edits: back to front), with the
/// pose Θ and the fitted labels, each pixel p with its reference point
/// q = P_L⁻¹(Θ, p) on L's posed mesh:
/// - labelled L, q on L's old or new shape: the new drawing at q over what
///   lies behind L (the puppet's layers drawn before L, at Θ, the other edits
///   included; nothing: transparent, or the background colour of a drawing
///   without alpha). Where the new shape is smaller, the layers behind show;
/// - labelled with a layer behind L or the background, q on the new shape
///   but not the old: the new drawing over the drawing (the shape grew);
/// - the region to fill: pixels labelled L that the warped layer does not
///   reach (the labels follow the drawing, the warp is a fit), and the gaps
///   the paper finds (§7): reference neighbours of different layers, one of
///   them a pixel the edit added to L, that the frame pulls apart by more
///   than `gap` and at most `max_gap` pixels (farther, the layers slide past
///   each other rather than open); the pixels on the segment between them
///   that the labels give to L or to the background. They are filled from
///   the edited layer: each takes the colour of the nearest pixel where the
///   warped new drawing is opaque;
/// - labelled with a layer nearer than L: untouched (it hides L).
/// The new shape moves with L's mesh, which covers the old shape plus a
/// margin (docs/method.md §2); new pixels beyond the mesh do not show.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// A layer's new drawing, in the puppet's reference frame (what its PNG in the puppet folder holds).
struct LayerEdit {
  int layer = -1;   ///< index into Puppet::layers
  ImageF texture;   ///< W by H by 3, RGB in [0, 1], W by H the puppet's reference size
  Mask alpha;       ///< W by H, the new shape (opaque where >= 128)
};

struct PropagateOptions {
  /// What shows where an edit leaves nothing, in a drawing without alpha (RGB in [0, 1]).
  std::array<float, 3> background = {1.f, 1.f, 1.f};
  /// Reference neighbours farther apart than this in the frame (pixels, times
  /// the pose's global scale) leave a gap to fill (paper §7).
  double gap = 1.5;
  /// Farther apart than this (pixels, times the scale), the two layers slide
  /// past each other rather than open a gap: nothing is filled between them.
  double max_gap = 8;

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    for (float c : background)
      if (!(c >= 0.f && c <= 1.f)) throw Error("background", "each channel must be in [0, 1]");
    if (!(std::isfinite(gap) && gap >= 1.0 && gap <= 1000.0)) throw Error("gap", "must be from 1 to 1000 pixels");
    if (!(std::isfinite(max_gap) && max_gap >= gap && max_gap <= 1000.0))
      throw Error("max_gap", "must be from gap to 1000 pixels");
  }
};

/// What an edit did to a frame, in pixels (summed over the edits).
struct PropagationCounts {
  long recoloured = 0;   ///< labelled with an edited layer, showing its new drawing
  long uncovered = 0;    ///< labelled with an edited layer that its new shape leaves: what lies behind shows
  long grown = 0;        ///< beyond the layer's labels, covered by its new shape
  long filled = 0;       ///< filled from the edited layer (see the file comment)
};

/// One frame after propagation.
struct PropagatedFrame {
  ImageF rgb;                ///< W by H by 3, the frame's size
  Mask alpha;                ///< W by H (255 everywhere for a drawing without alpha)
  PropagationCounts counts;
};

/// The edits of a puppet prepared once for many frames.
class EditPropagator {
 public:
  /// @param puppet  a built puppet, the one the poses fit (its meshes carry the edits)
  /// @param edits   at most one per layer; sizes as LayerEdit says
  /// Throws lpuppet::Error for a bad edit or option.
  EditPropagator(const Puppet& puppet, std::vector<LayerEdit> edits, const PropagateOptions& options = {})
      : puppet_(&puppet), options_(options), edited_(puppet) {
    options.validate();
    if (edits.empty()) throw Error("", "no edit to propagate");
    const std::vector<int> order = puppet.back_to_front();
    rank_.assign(puppet.layers.size(), 0);
    for (std::size_t r = 0; r < order.size(); ++r) rank_[order[r]] = static_cast<int>(r);
    for (const LayerEdit& e : edits) {
      if (e.layer < 0 || e.layer >= puppet.layer_count()) throw Error("", "an edit names no layer of the puppet");
      const Layer& l = puppet.layers[e.layer];
      const std::string size = std::to_string(puppet.width) + "x" + std::to_string(puppet.height);
      if (e.texture.width != puppet.width || e.texture.height != puppet.height || e.texture.channels != 3)
        throw Error("", "the new drawing of layer '" + l.name + "' is " + std::to_string(e.texture.width) + "x" +
                            std::to_string(e.texture.height) + " (" + std::to_string(e.texture.channels) +
                            " channels); the puppet's layers are " + size + " RGB");
      if (e.alpha.width != puppet.width || e.alpha.height != puppet.height || e.alpha.channels != 1)
        throw Error("", "the new alpha of layer '" + l.name + "' is not " + size + " (1 channel)");
      for (const LayerEdit& other : edits)
        if (&other != &e && other.layer == e.layer) throw Error("", "layer '" + l.name + "' is edited twice");
    }
    std::sort(edits.begin(), edits.end(), [&](const LayerEdit& a, const LayerEdit& b) { return rank_[a.layer] < rank_[b.layer]; });
    for (const LayerEdit& e : edits) {
      Layer& l = edited_.layers[e.layer];
      l.texture = e.texture;
      l.alpha = e.alpha;
    }
    const Rendering reference = composite_reference(edited_);
    std::vector<MeshLocator> locators;
    for (const Layer& l : puppet.layers) locators.emplace_back(l.mesh);
    for (LayerEdit& e : edits) {
      Prepared p;
      p.layer = e.layer;
      const Layer& old = puppet.layers[e.layer];
      // The gap pairs (paper §7): a pixel the edit added to L, visible in the
      // edited reference, next to a visible pixel of another layer.
      const MeshLocator& on_l = locators[static_cast<std::size_t>(e.layer)];
      const int W = puppet.width, H = puppet.height;
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          if (reference.layer(x, y) != e.layer || opaque(old.alpha, x, y)) continue;
          const int nx[4] = {x + 1, x - 1, x, x}, ny[4] = {y, y, y + 1, y - 1};
          for (int k = 0; k < 4; ++k) {
            if (nx[k] < 0 || ny[k] < 0 || nx[k] >= W || ny[k] >= H) continue;
            const int other = reference.layer(nx[k], ny[k]);
            if (other < 0 || other == e.layer) continue;
            p.pairs.push_back({on_l.locate(Vec2d(x, y)), other, locators[other].locate(Vec2d(nx[k], ny[k]))});
          }
        }
      p.edit = std::move(e);
      prepared_.push_back(std::move(p));
    }
  }

  /// The frame with every edit carried into it.
  /// @param pose    the frame's fitted pose (fits the puppet)
  /// @param labels  W by H fitted labels: −1 background, else the layer index (STEM.labels.png minus 1)
  /// @param rgb     W by H by 3, the drawing
  /// @param alpha   W by H, the drawing's alpha; null for a drawing without alpha (on options.background)
  /// Throws lpuppet::Error for a pose that does not fit, or sizes or labels that do not match.
  PropagatedFrame operator()(const Pose& pose, const LabelImage& labels, const ImageF& rgb, const Mask* alpha) const {
    const Puppet& puppet = *puppet_;
    if (!pose.fits(puppet)) throw Error("", "the pose does not fit the puppet (layer or handle count)");
    const int W = rgb.width, H = rgb.height;
    if (rgb.channels != 3 || W <= 0 || H <= 0) throw Error("", "the drawing is empty or not RGB");
    if (labels.width != W || labels.height != H)
      throw Error("", "the labels are " + std::to_string(labels.width) + "x" + std::to_string(labels.height) +
                          ", the drawing " + std::to_string(W) + "x" + std::to_string(H));
    if (alpha && (alpha->width != W || alpha->height != H)) throw Error("", "the drawing's alpha is not its size");
    for (int v : labels.data)
      if (v < -1 || v >= puppet.layer_count())
        throw Error("", "the labels name layer " + std::to_string(v) + " but the puppet has " +
                            std::to_string(puppet.layer_count()) + " layers");
    PropagatedFrame out;
    out.rgb = rgb;
    out.alpha = alpha ? *alpha : Mask(W, H, 1, 255);
    const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
    const std::size_t N = static_cast<std::size_t>(W) * H;
    for (const Prepared& p : prepared_) {
      const int L = p.layer;
      const Layer& layer = puppet.layers[L];
      const Warp warp = warp_layer(layer, posed[L], W, H);
      // What lies behind L: the layers drawn before it (the others collapsed to a point draw nothing).
      std::vector<Eigen::MatrixX2d> behind_posed = posed;
      for (int l = 0; l < puppet.layer_count(); ++l)
        if (rank_[l] >= rank_[L]) behind_posed[l].setZero();
      const Rendering behind = render_vertices(edited_, behind_posed, RenderOptions{W, H});
      auto nearer = [&](int label) { return label >= 0 && rank_[label] > rank_[L]; };
      std::vector<std::uint8_t> fill(N, 0), source(N, 0);
      ImageF new_colour(W, H, 3, 0.f);
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          const int label = labels(x, y);
          if (nearer(label)) continue;
          double old_a = 0, new_a = 0, c[3] = {0, 0, 0};
          const float qx = warp.reference(x, y, 0), qy = warp.reference(x, y, 1);
          const bool reached = std::isfinite(qx) && inside(puppet, qx, qy);
          if (reached) {
            sample_bilinear<double>(layer.alpha, double(qx), double(qy), &old_a);
            sample_bilinear<double>(p.edit.alpha, double(qx), double(qy), &new_a);
            sample_bilinear<double>(p.edit.texture, double(qx), double(qy), c);
            old_a /= 255.0;
            new_a /= 255.0;
            if (new_a >= 0.5) {
              source[i] = 1;
              for (int k = 0; k < 3; ++k) new_colour(x, y, k) = static_cast<float>(c[k]);
            }
          }
          if (label == L) {
            if (reached && (old_a >= 0.5 || new_a >= 0.5)) {
              put(out, x, y, c, new_a, behind.color.pixel(x, y), behind.alpha(x, y) / 255.0, alpha != nullptr);
              ++(new_a >= 0.5 ? out.counts.recoloured : out.counts.uncovered);
            } else {
              fill[i] = 1;
            }
          } else if (reached && new_a > old_a && old_a < 0.5) {
            // the shape grew here: the new drawing over what the frame shows
            float under[3] = {out.rgb(x, y, 0), out.rgb(x, y, 1), out.rgb(x, y, 2)};
            put(out, x, y, c, new_a, under, out.alpha(x, y) / 255.0, alpha != nullptr);
            out.counts.grown += new_a >= 0.5;
          }
        }
      // The gaps between a part the edit added to L and the layer it touched in the reference.
      const double reach = options_.gap * pose.scale, longest = options_.max_gap * pose.scale;
      for (const Pair& pr : p.pairs) {
        const Vec2d a = apply_scale<double>(pose.scale, puppet.centroid,
                                            skin_point<double>(layer, pose.layers[L].data(), pr.on_layer));
        const Vec2d b = apply_scale<double>(pose.scale, puppet.centroid,
                                            skin_point<double>(puppet.layers[pr.other], pose.layers[pr.other].data(), pr.on_other));
        const double d = (b - a).norm();
        if (!(d > reach) || d > longest) continue;  // held together, or sliding layers rather than an opening
        const int steps = static_cast<int>(std::ceil(2 * d));
        for (int s = 0; s <= steps; ++s) {
          const Vec2d q = a + (b - a) * (static_cast<double>(s) / steps);
          const int x = static_cast<int>(std::lround(q.x())), y = static_cast<int>(std::lround(q.y()));
          if (x < 0 || y < 0 || x >= W || y >= H) continue;
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          const int label = labels(x, y);
          if (!source[i] && (label < 0 || label == L)) fill[i] = 1;  // what another layer shows there stays
        }
      }
      // The fill: the colour of the nearest pixel of the warped new drawing.
      const bool any_source = std::find(source.begin(), source.end(), 1) != source.end();
      const std::vector<int> nearest = any_source ? nearest_marked_pixel(source, W, H) : std::vector<int>();
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          if (!fill[i]) continue;
          if (any_source) {
            const int s = nearest[i];
            for (int k = 0; k < 3; ++k) out.rgb(x, y, k) = new_colour.data[3 * static_cast<std::size_t>(s) + k];
            out.alpha(x, y) = 255;
            ++out.counts.filled;
          } else if (labels(x, y) == L) {  // L is nowhere in this frame's warp: what lies behind
            const double none[3] = {0, 0, 0};
            put(out, x, y, none, 0.0, behind.color.pixel(x, y), behind.alpha(x, y) / 255.0, alpha != nullptr);
            ++out.counts.uncovered;
          }
        }
    }
    return out;
  }

 private:
  struct Pair {
    MeshPoint on_layer;  ///< the pixel the edit added, on L's mesh
    int other = -1;      ///< the layer it touched
    MeshPoint on_other;  ///< the touching pixel on that layer's mesh
  };
  struct Prepared {
    int layer = -1;
    LayerEdit edit;
    std::vector<Pair> pairs;
  };
  struct Warp {
    ImageF reference;  ///< W by H by 2: the reference point of L at each pixel its posed mesh covers, NaN elsewhere
  };

  static bool inside(const Puppet& p, double x, double y) {
    return x >= -0.5 && y >= -0.5 && x <= p.width - 0.5 && y <= p.height - 0.5;
  }

  /// Rasterises one layer's posed mesh, margin included (the first face over each pixel, as render does).
  static Warp warp_layer(const Layer& layer, const Eigen::MatrixX2d& P, int W, int H) {
    Warp w;
    w.reference = ImageF(W, H, 2, std::numeric_limits<float>::quiet_NaN());
    const Eigen::MatrixX2d& R = layer.mesh.V;
    for (int f = 0; f < layer.mesh.face_count(); ++f) {
      const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
      detail::rasterize_triangle(P.row(i).transpose(), P.row(j).transpose(), P.row(k).transpose(), W, H,
                                 [&](int x, int y, double l0, double l1, double l2) {
                                   float* r = w.reference.pixel(x, y);
                                   if (std::isfinite(r[0])) return;
                                   r[0] = static_cast<float>(l0 * R(i, 0) + l1 * R(j, 0) + l2 * R(k, 0));
                                   r[1] = static_cast<float>(l0 * R(i, 1) + l1 * R(j, 1) + l2 * R(k, 1));
                                 });
    }
    return w;
  }

  /// Colour c with alpha a over (under, under_a) into the output pixel; a
  /// drawing without alpha gets the rest of the background colour.
  template <class U>
  void put(PropagatedFrame& out, int x, int y, const double* c, double a, const U* under, double under_a,
           bool has_alpha) const {
    a = std::clamp(a, 0.0, 1.0);
    under_a = std::clamp(under_a, 0.0, 1.0);
    const double A = a + (1 - a) * under_a;
    for (int k = 0; k < 3; ++k) {
      double v = A > 0 ? (a * c[k] + (1 - a) * under_a * double(under[k])) / A : 0.0;
      if (!has_alpha) v = A * v + (1 - A) * options_.background[static_cast<std::size_t>(k)];
      out.rgb(x, y, k) = static_cast<float>(v);
    }
    out.alpha(x, y) = has_alpha ? static_cast<std::uint8_t>(std::lround(255 * A)) : 255;
  }

  const Puppet* puppet_;
  PropagateOptions options_;
  Puppet edited_;  ///< the puppet with every edit applied (what lies behind a layer)
  std::vector<int> rank_;  ///< per layer, its place in back-to-front order
  std::vector<Prepared> prepared_;  ///< back to front
};

/// One frame with the edits carried into it (EditPropagator for one frame;
/// for many frames make the EditPropagator once).
template <class Deferred = void>
inline PropagatedFrame propagate_edits(const Puppet& puppet, const std::vector<LayerEdit>& edits, const Pose& pose,
                                       const LabelImage& labels, const ImageF& rgb, const Mask* alpha,
                                       const PropagateOptions& options = {}) {
  return EditPropagator(puppet, edits, options)(pose, labels, rgb, alpha);
}

}  // namespace lpuppet
// ---- end lpuppet/apps/propagate.hpp ----
// ---- begin lpuppet/apps/retarget.hpp ----
/// @file retarget.hpp
/// Motion transfer (docs/method.md §9, paper §7 and Figure 16): the poses of a source
/// puppet carried to a target puppet through a map between their handles.
/// Each mapped handle's motion relative to the reference pose (its θ, and its
/// translation times the ratio of the puppets' sizes) is given to its target
/// handle; the global scale is kept. Target handles the map leaves out follow:
/// a handle of a mapped layer moves rigidly with the nearest mapped handle of
/// its layer; a layer with no mapped handle moves rigidly with its parent at
/// its joint (an unmapped root stays at rest). Then, parents first, each
/// mapped child layer with joints is shifted as a whole so that its joints
/// follow its parent with the source's own gap there (scaled): puppets of
/// other proportions stay joined, and the identity map gives the source poses
/// back unchanged.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).


namespace lpuppet {

/// A source handle whose motion drives a target handle.
struct HandlePair {
  int source_layer = -1;   ///< index into the source puppet's layers
  int source_handle = -1;  ///< index into that layer's handles
  int target_layer = -1;
  int target_handle = -1;
};

/// Which source handle drives each target handle (MAP.json, io/retarget_map_io.hpp).
/// A target handle appears at most once; a source handle may drive several.
struct RetargetMap {
  std::vector<HandlePair> pairs;
};

/// Throws lpuppet::Error("", problem) unless every pair names existing layers
/// and handles, no target handle is driven twice, and some handle is mapped.
template <class Deferred = void>
inline void check_retarget_map(const RetargetMap& map, const Puppet& source, const Puppet& target) {
  if (map.pairs.empty()) throw Error("", "the map pairs no handles");
  std::vector<std::vector<int>> driven(target.layers.size());
  for (int l = 0; l < target.layer_count(); ++l) driven[l].assign(target.layers[l].handles.size(), -1);
  for (std::size_t i = 0; i < map.pairs.size(); ++i) {
    const HandlePair& p = map.pairs[i];
    const std::string at = "pair " + std::to_string(i) + ": ";
    if (p.source_layer < 0 || p.source_layer >= source.layer_count()) throw Error("", at + "no such source layer");
    if (p.target_layer < 0 || p.target_layer >= target.layer_count()) throw Error("", at + "no such target layer");
    const Layer& sl = source.layers[p.source_layer];
    const Layer& tl = target.layers[p.target_layer];
    if (p.source_handle < 0 || p.source_handle >= sl.handle_count())
      throw Error("", at + "source layer '" + sl.name + "' has no handle " + std::to_string(p.source_handle));
    if (p.target_handle < 0 || p.target_handle >= tl.handle_count())
      throw Error("", at + "target layer '" + tl.name + "' has no handle " + std::to_string(p.target_handle));
    int& d = driven[p.target_layer][p.target_handle];
    if (d >= 0)
      throw Error("", at + "target handle " + std::to_string(p.target_handle) + " of '" + tl.name +
                          "' is already driven (by pair " + std::to_string(d) + ")");
    d = static_cast<int>(i);
  }
}

/// Pairs the handles of two mapped layers in their puppet.json order (as many
/// as the smaller layer has), skipping target handles the map already drives.
template <class Deferred = void>
inline void map_layer_handles(RetargetMap& map, const Puppet& source, int source_layer, const Puppet& target,
                              int target_layer) {
  const int n = std::min(source.layers[source_layer].handle_count(), target.layers[target_layer].handle_count());
  for (int h = 0; h < n; ++h) {
    bool driven = false;
    for (const HandlePair& p : map.pairs) driven = driven || (p.target_layer == target_layer && p.target_handle == h);
    if (!driven) map.pairs.push_back({source_layer, h, target_layer, h});
  }
}

/// The map of layers of the same name, their handles in order (what to use
/// when the two puppets were built alike). Throws lpuppet::Error if no name is shared.
template <class Deferred = void>
inline RetargetMap map_layers_by_name(const Puppet& source, const Puppet& target) {
  RetargetMap map;
  for (int t = 0; t < target.layer_count(); ++t) {
    const int s = source.find_layer(target.layers[t].name);
    if (s >= 0) map_layer_handles(map, source, s, target, t);
  }
  if (map.pairs.empty()) throw Error("", "the two puppets have no layer name in common (give a map)");
  return map;
}

/// The size of a puppet: the diagonal of the bounding box of the opaque
/// pixels of all its layers (0 if it has none).
template <class Deferred = void>
inline double puppet_size(const Puppet& puppet) {
  int x0 = std::numeric_limits<int>::max(), y0 = x0, x1 = -1, y1 = -1;
  for (const Layer& l : puppet.layers)
    for (int y = 0; y < l.alpha.height; ++y)
      for (int x = 0; x < l.alpha.width; ++x)
        if (opaque(l.alpha, x, y)) x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x), y1 = std::max(y1, y);
  return x1 < 0 ? 0.0 : std::hypot(x1 - x0 + 1.0, y1 - y0 + 1.0);
}

struct RetargetOptions {
  /// Translations are multiplied by this; 0: puppet_size(target) / puppet_size(source).
  double translation_scale = 0;
  /// Shift mapped child layers so that their joints follow their parent (with
  /// the source's gap, scaled); false: the carried parameters alone.
  bool follow_joints = true;

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (!(std::isfinite(translation_scale) && translation_scale >= 0 && translation_scale <= 1e3))
      throw Error("translation_scale", "must be from 0 (automatic) to 1000");
  }
};

namespace detail {

/// What retargeting needs of the two puppets, computed once for many poses.
class Retargeter {
 public:
  Retargeter(const Puppet& source, const Puppet& target, const RetargetMap& map, const RetargetOptions& options)
      : source_(&source), target_(&target), options_(options) {
    options.validate();
    check_retarget_map(map, source, target);
    ratio_ = options.translation_scale;
    if (ratio_ == 0) {
      const double s = puppet_size(source), t = puppet_size(target);
      if (!(s > 0 && t > 0)) throw Error("", "a puppet without opaque pixels has no size to scale translations by");
      ratio_ = t / s;
    }
    driver_.resize(target.layers.size());
    source_of_.assign(target.layers.size(), -1);
    for (int l = 0; l < target.layer_count(); ++l) driver_[l].assign(target.layers[l].handles.size(), {-1, -1});
    for (const HandlePair& p : map.pairs) {
      driver_[p.target_layer][p.target_handle] = {p.source_layer, p.source_handle};
      if (source_of_[p.target_layer] < 0) source_of_[p.target_layer] = p.source_layer;
    }
    order_ = target.tree_order();
    target_anchors_ = joint_anchors(target);
    source_anchors_ = joint_anchors(source);
    // Unmapped layers follow their parent at their first joint (or the mean of their handles).
    follow_.resize(target.layers.size());
    for (int l = 0; l < target.layer_count(); ++l) {
      const Layer& L = target.layers[l];
      if (source_of_[l] >= 0 || L.parent < 0) continue;
      Vec2d a = Vec2d::Zero();
      if (!L.joints.empty()) {
        a = L.joints[0].at;
      } else {
        for (const Vec2d& h : L.handles) a += h;
        a /= std::max(1, L.handle_count());
      }
      const Layer& P = target.layers[L.parent];
      follow_[l] = make_skinned_point(P, MeshLocator(P.mesh), a, 0, false);
    }
  }

  double ratio() const { return ratio_; }

  Pose operator()(const Pose& from) const {
    const Puppet& S = *source_;
    const Puppet& T = *target_;
    Pose out = Pose::reference(T);
    out.scale = from.scale;
    for (int l : order_) {
      const Layer& L = T.layers[l];
      Eigen::VectorXd& q = out.layers[l];
      if (source_of_[l] < 0) {
        if (L.parent < 0) continue;  // an unmapped root stays at rest
        // rigidly with the parent's local transform at the anchor
        const Eigen::Vector3d at = skinned_pose<double>(follow_[l], T.layers[L.parent].handles, out.layers[L.parent].data());
        const Vec2d a = follow_[l].rest, moved(at[0], at[1]);
        for (int h = 0; h < L.handle_count(); ++h) {
          const Vec2d t = rotate<double>(at[2], L.handles[h] - a) + moved - L.handles[h];
          q[3 * h] = at[2];
          q[3 * h + 1] = t.x();
          q[3 * h + 2] = t.y();
        }
        continue;
      }
      std::vector<int> mapped;
      for (int h = 0; h < L.handle_count(); ++h) {
        const auto [sl, sh] = driver_[l][h];
        if (sl < 0) continue;
        const double* p = from.layers[sl].data() + 3 * sh;
        q[3 * h] = p[0];
        q[3 * h + 1] = ratio_ * p[1];
        q[3 * h + 2] = ratio_ * p[2];
        mapped.push_back(h);
      }
      for (int h = 0; h < L.handle_count(); ++h) {
        if (driver_[l][h].first >= 0) continue;
        // rigidly with the nearest mapped handle of the layer
        int m = mapped.front();
        for (int k : mapped)
          if ((L.handles[k] - L.handles[h]).squaredNorm() < (L.handles[m] - L.handles[h]).squaredNorm()) m = k;
        const Vec2d moved = handle_transform<double>(q.data() + 3 * m, L.handles[m], L.handles[h]);
        q[3 * h] = q[3 * m];
        q[3 * h + 1] = moved.x() - L.handles[h].x();
        q[3 * h + 2] = moved.y() - L.handles[h].y();
      }
      if (!options_.follow_joints || target_anchors_[l].points.empty()) continue;
      // The source's own gap at this joint, when the source layer is a child of the layer driving the parent.
      Vec2d gap = Vec2d::Zero();
      const int sl = source_of_[l];
      if (S.layers[sl].parent >= 0 && S.layers[sl].parent == source_of_[L.parent])
        gap = ratio_ * joint_offset(S, from, source_anchors_[sl]);
      shift_layer(q, joint_offset(T, out, target_anchors_[l]) - gap);
    }
    return out;
  }

 private:
  const Puppet* source_;
  const Puppet* target_;
  RetargetOptions options_;
  double ratio_ = 1;
  std::vector<std::vector<std::pair<int, int>>> driver_;  ///< per target handle: (source layer, handle) or (−1, −1)
  std::vector<int> source_of_;                            ///< per target layer: the source layer of its first mapped handle
  std::vector<int> order_;
  std::vector<JointAnchors> target_anchors_, source_anchors_;
  std::vector<SkinnedPoint> follow_;
};

}  // namespace detail

/// The source poses carried to the target (see the file comment).
/// @param source        a built puppet, the one `poses` fit
/// @param target        a built puppet
/// @param map           which source handle drives which target handle (check_retarget_map)
/// @param poses         poses of the source
/// @return              one pose of the target per source pose
/// Throws lpuppet::Error for a bad map, pose or option.
template <class Deferred = void>
inline std::vector<Pose> retarget_poses(const Puppet& source, const Puppet& target, const RetargetMap& map,
                                        const std::vector<Pose>& poses, const RetargetOptions& options = {}) {
  detail::check_poses(source, poses, "source pose");
  const detail::Retargeter carry(source, target, map, options);
  std::vector<Pose> out;
  out.reserve(poses.size());
  for (const Pose& p : poses) out.push_back(carry(p));
  return out;
}

/// One source pose carried to the target (retarget_poses for one pose).
template <class Deferred = void>
inline Pose retarget_pose(const Puppet& source, const Puppet& target, const RetargetMap& map, const Pose& pose,
                          const RetargetOptions& options = {}) {
  return retarget_poses(source, target, map, {pose}, options).front();
}

}  // namespace lpuppet
// ---- end lpuppet/apps/retarget.hpp ----

// io: puppet folders, images, poses, video frames, GIFs and videos, timing and retarget maps (docs/method.md §10)
// ---- begin lpuppet/io/frame_io.hpp ----
/// @file frame_io.hpp
/// Reading a target frame (docs/method.md §10): an RGBA PNG (alpha = character), RGB on
/// a background colour, or RGB with a mask image of the same size.
///
/// What a frame must be, checked before anything is fitted: at least
/// kMinFrameSide px on a side, at most kMaxFramePixels (the fit's memory grows
/// with the frame's area), with a character that neither is empty nor covers
/// (almost) the whole frame: an RGB frame read without a background colour or
/// mask, or given a background colour its border does not have, would make the
/// whole rectangle the character and a meaningless fit.

// ---- begin lpuppet/io/image_io.hpp ----
/// @file image_io.hpp
/// Images to and from files: PNG (or anything OpenCV decodes) as RGB floats in
/// [0, 1] plus 8-bit alpha (opaque where alpha >= 128, docs/method.md §2), 8-bit masks,
/// and lossless float PFM. Writes are atomic (temporary sibling + rename,
/// docs/method.md §10). Every failure throws lpuppet::Error(path, problem).
#include <cstring>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

// ---- begin lpuppet/io/file_util.hpp ----
/// @file file_util.hpp
/// Reading whole files with a size limit, and writing files so that nothing
/// half-written is ever left as if it were complete (docs/method.md §10): the bytes go to
/// a temporary sibling which is then renamed into place. Every failure throws
/// lpuppet::Error naming the file.
#include <filesystem>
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
/// then a rename over the target (docs/method.md §10: nothing half-written).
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

/// The width and height a PNG's header gives (0, 0 when `bytes` does not start as a PNG).
inline std::pair<std::uint64_t, std::uint64_t> png_header_size(const std::string& bytes) {
  static const unsigned char sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (bytes.size() < 24 || std::memcmp(bytes.data(), sig, 8) != 0) return {0, 0};
  auto be32 = [&](std::size_t at) {
    return (std::uint32_t(static_cast<unsigned char>(bytes[at])) << 24) |
           (std::uint32_t(static_cast<unsigned char>(bytes[at + 1])) << 16) |
           (std::uint32_t(static_cast<unsigned char>(bytes[at + 2])) << 8) |
           std::uint32_t(static_cast<unsigned char>(bytes[at + 3]));
  };
  return {be32(16), be32(20)};
}

/// For a PNG, refuse absurd sizes from the header before decoding.
inline void check_png_header(const std::string& bytes, const std::string& path) {
  const auto [w, h] = png_header_size(bytes);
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

/// The size a PNG file's header claims, read without decoding (0, 0 for a
/// file that is not a PNG). Throws Error when the file cannot be read.
inline std::pair<std::uint64_t, std::uint64_t> png_file_size(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return {0, 0};  // read_rgba names the problem
  std::string head(24, '\0');
  in.read(&head[0], 24);
  head.resize(static_cast<std::size_t>(std::max<std::streamsize>(0, in.gcount())));
  return io_detail::png_header_size(head);
}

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

/// PNG bytes of RGB + alpha (the layer format of docs/method.md §10).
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

/// A label image as docs/method.md §10's STEM.labels.png: 8-bit, 0 background, k = 1 + the layer's index.
inline void write_labels_png(const std::string& path, const LabelImage& labels) {
  Mask m(labels.width, labels.height, 1, 0);
  for (std::size_t i = 0; i < labels.data.size(); ++i) {
    const int v = labels.data[i];
    if (v > 254) throw Error(path, "cannot write a label image with more than 255 layers");
    m.data[i] = static_cast<std::uint8_t>(v < 0 ? 0 : v + 1);
  }
  write_mask_png(path, m);
}

/// Reads a label image of docs/method.md §10 back: −1 background, else the layer index.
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

namespace lpuppet {

/// How a frame's character mask is found.
struct FrameSource {
  /// RGB on this background colour ([0, 1] per channel), for frames whose
  /// alpha would make (almost) the whole frame the character (no alpha, or
  /// an opaque one); unset: the file's alpha. A frame whose alpha leaves more
  /// than 2 % of it transparent keeps its alpha even when a colour is given.
  std::optional<std::array<float, 3>> background;
  /// A mask image given with the frame ("" for none): its alpha if it has one, else grey >= 128.
  std::string mask_path;
  double background_tolerance = 12.0 / 255.0;  ///< docs/method.md §7: within 12/255 per channel
};

/// Where a frame's character mask came from.
enum class MaskOrigin { alpha, background, mask_file };

/// [choice] The largest frame fitted: 2048 x 2048 pixels (4.2 million). The
/// fit's peak memory grows with the frame: 0.97 GB measured for one frame of a
/// generated character at 1000 x 1000, so some 4 GB at this size.
constexpr std::uint64_t kMaxFramePixels = std::uint64_t(2048) * 2048;
/// [choice] A character covering more of the frame than this is refused
/// (check_character_extent).
constexpr double kMaxCharacterCover = 0.98;

namespace io_detail {
inline std::string colour_text(const std::array<float, 3>& c) {
  auto v = [](float x) { return std::to_string(static_cast<int>(std::lround(255.0 * x))); };
  return v(c[0]) + "," + v(c[1]) + "," + v(c[2]);
}

/// The commonest colour of the frame's border (8-bit per channel), for a message.
inline std::array<float, 3> border_colour(const ImageF& rgb) {
  std::vector<std::uint32_t> keys;
  auto add = [&](int x, int y) {
    std::uint32_t k = 0;
    for (int c = 0; c < 3; ++c) k = (k << 8) | to_byte(rgb(x, y, c));
    keys.push_back(k);
  };
  for (int x = 0; x < rgb.width; ++x) add(x, 0), add(x, rgb.height - 1);
  for (int y = 1; y + 1 < rgb.height; ++y) add(0, y), add(rgb.width - 1, y);
  std::sort(keys.begin(), keys.end());
  std::uint32_t best = keys.empty() ? 0 : keys[0];
  std::size_t best_n = 0;
  for (std::size_t i = 0; i < keys.size();) {
    std::size_t j = i;
    while (j < keys.size() && keys[j] == keys[i]) ++j;
    if (j - i > best_n) best_n = j - i, best = keys[i];
    i = j;
  }
  return {((best >> 16) & 255) / 255.f, ((best >> 8) & 255) / 255.f, (best & 255) / 255.f};
}
}  // namespace io_detail

/// Refuses a frame whose character is (almost) the whole frame, saying which
/// way of giving the mask to use instead. A mask file is taken as given (a
/// close-up may fill the frame): only masks found from alpha or a colour are refused.
/// @param background  the colour the mask was made from (origin background)
inline void check_character_extent(const TargetFrame& f, const std::string& file, MaskOrigin origin,
                                   const std::optional<std::array<float, 3>>& background = std::nullopt) {
  const double area = static_cast<double>(f.rgb.width) * f.rgb.height;
  const double cover = static_cast<double>(character_pixel_count(f.mask)) / std::max(1.0, area);
  if (cover <= kMaxCharacterCover || origin == MaskOrigin::mask_file) return;
  const std::string pct = std::to_string(static_cast<int>(std::floor(100 * cover))) + "%";
  switch (origin) {
    case MaskOrigin::alpha:
      throw Error(file, "the character would be " + pct + " of the frame (its alpha is missing or opaque): give the background colour (--background R,G,B) or masks (--masks DIR)");
    case MaskOrigin::background:
      throw Error(file, "the character would be " + pct + " of the frame: almost none of its border has the background colour " +
                            io_detail::colour_text(*background) + " (the border is mostly " +
                            io_detail::colour_text(io_detail::border_colour(f.rgb)) + "); give that colour to --background, or masks (--masks DIR)");
    case MaskOrigin::mask_file:
      return;
  }
}

/// Reads a frame and its character mask; throws Error naming the file on a
/// frame that cannot be read, is too small or too large, has a mask of
/// another size, an empty character, or a character that is the whole frame.
/// @param origin  if given, set to where the mask came from
inline TargetFrame read_frame(const std::string& path, const FrameSource& source = {}, MaskOrigin* origin = nullptr) {
  const auto [hw, hh] = png_file_size(path);
  auto too_large = [&](std::uint64_t w, std::uint64_t h) {
    return Error(path, "the frame is " + std::to_string(w) + "x" + std::to_string(h) +
                           " px; lpuppet fits frames of at most 4.2 million pixels (2048x2048): scale it down");
  };
  if (hw * hh > kMaxFramePixels) throw too_large(hw, hh);
  TargetFrame f;
  Mask alpha;
  read_rgba(path, f.rgb, alpha);
  if (static_cast<std::uint64_t>(f.rgb.width) * static_cast<std::uint64_t>(f.rgb.height) > kMaxFramePixels)
    throw too_large(static_cast<std::uint64_t>(f.rgb.width), static_cast<std::uint64_t>(f.rgb.height));
  MaskOrigin from = MaskOrigin::alpha;
  // The alpha says where the character is when it leaves some of the frame
  // transparent; an RGB file reads as opaque alpha.
  const double area = static_cast<double>(f.rgb.width) * f.rgb.height;
  const bool transparent = static_cast<double>(character_pixel_count(alpha)) <= kMaxCharacterCover * area;
  if (!source.mask_path.empty()) {
    from = MaskOrigin::mask_file;
    f.mask = read_mask(source.mask_path);
    if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height)
      throw Error(source.mask_path, "the mask is " + std::to_string(f.mask.width) + "x" +
                                        std::to_string(f.mask.height) + ", its frame " + path + " is " +
                                        std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
    if (character_pixel_count(f.mask) == 0) throw Error(source.mask_path, "empty mask: no character pixels");
  } else if (source.background && !transparent) {
    from = MaskOrigin::background;
    f.mask = mask_from_background(f.rgb, *source.background, source.background_tolerance);
  } else {
    f.mask = std::move(alpha);
  }
  check_target_frame(f, path);
  check_character_extent(f, from == MaskOrigin::mask_file ? source.mask_path : path, from, source.background);
  if (origin) *origin = from;
  return f;
}

}  // namespace lpuppet
// ---- end lpuppet/io/frame_io.hpp ----
// ---- begin lpuppet/io/gif.hpp ----
/// @file gif.hpp
/// Animated GIFs for a web page, with giflib (Debian libgif-dev; this is the
/// only lpuppet header that includes <gif_lib.h>, and it needs -lgif).
///
/// Writing. The frames are composited over a background colour (white by
/// default: antialiased outlines look right on a light page, where GIF's
/// one-bit transparency would leave a jagged fringe); optionally the pixels
/// with alpha < 128 stay transparent instead (docs/method.md §2's opaque test) and the
/// rest are composited over the background. All frames share one palette of
/// at most 256 colours, found by median cut over a 5-5-5-bit histogram of
/// every frame (weighted means, ties broken by order: the same frames give
/// the same bytes), without dithering: flat cartoon colours stay flat, and a
/// drawing of at most 255 colours in distinct 5-bit cells comes back exact.
/// Identical consecutive frames become one longer frame; an opaque GIF stores
/// each frame as the rectangle that changed. Delays are whole hundredths of a
/// second (the rounding spread so that the total time stays right), at least
/// 2 (browsers slow shorter ones down to 10). The file loops forever unless
/// told otherwise and is written atomically (docs/method.md §10).
///
/// Reading (read_gif) gives every frame composited as a viewer shows it, for
/// tests and tools. Every failure throws lpuppet::Error(path, problem).
#include <gif_lib.h>



namespace lpuppet {

struct GifOptions {
  std::array<std::uint8_t, 3> background = {255, 255, 255};  ///< RGB the frames are composited over
  bool transparent = false;  ///< pixels with alpha < 128 transparent (and the rest over the background)
  int loops = 0;             ///< times the animation plays; 0: forever
  int colours = 256;         ///< palette size, transparent entry included (2 to 256)

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (loops < 0 || loops > 65535) throw Error("loops", "must be from 0 (forever) to 65535");
    if (colours < 2 || colours > 256) throw Error("colours", "must be from 2 to 256");
  }
};

/// A decoded GIF: every frame as a viewer shows it.
struct GifAnimation {
  int width = 0, height = 0;
  std::vector<ImageF> frames;   ///< W by H by 3, RGB in [0, 1]
  std::vector<Mask> alpha;      ///< W by H, 0 where transparent, else 255
  std::vector<double> seconds;  ///< how long each frame shows
  int loops = 1;                ///< 0: forever (the NETSCAPE2.0 extension); 1 without it
};

namespace io_detail {

/// One 8-bit frame as the writer keeps it: RGB composited, plus the opaque flag.
struct GifFrame {
  std::vector<std::uint8_t> rgb;     ///< W·H·3
  std::vector<std::uint8_t> opaque;  ///< W·H, 1 where shown
  double seconds = 0;
};

inline int gif_cell(const std::uint8_t* c) { return (c[0] >> 3) << 10 | (c[1] >> 3) << 5 | (c[2] >> 3); }

/// Median cut over the occupied 5-5-5 cells: palette colours and, per cell, its palette index.
inline std::vector<std::array<std::uint8_t, 3>> median_cut(const std::vector<GifFrame>& frames, int colours,
                                                           std::vector<std::uint8_t>& cell_index) {
  constexpr int kCells = 1 << 15;
  std::vector<double> count(kCells, 0), sum(3 * kCells, 0);
  for (const GifFrame& f : frames)
    for (std::size_t i = 0; i < f.opaque.size(); ++i) {
      if (!f.opaque[i]) continue;
      const std::uint8_t* c = &f.rgb[3 * i];
      const int k = gif_cell(c);
      count[k] += 1;
      for (int ch = 0; ch < 3; ++ch) sum[3 * k + ch] += c[ch];
    }
  struct Cell {
    int index;
    double n;
    std::array<double, 3> mean;
  };
  std::vector<Cell> cells;
  for (int k = 0; k < kCells; ++k)
    if (count[k] > 0) cells.push_back({k, count[k], {sum[3 * k] / count[k], sum[3 * k + 1] / count[k], sum[3 * k + 2] / count[k]}});
  // A box: a range of `cells`, its squared error and the axis of its largest spread.
  struct Box {
    std::size_t lo, hi;
    double error = 0;
    int axis = 0;
  };
  auto measure = [&](Box& b) {
    double n = 0;
    std::array<double, 3> m{0, 0, 0}, v{0, 0, 0};
    for (std::size_t i = b.lo; i < b.hi; ++i) {
      n += cells[i].n;
      for (int a = 0; a < 3; ++a) m[a] += cells[i].n * cells[i].mean[a];
    }
    for (int a = 0; a < 3; ++a) m[a] /= n;
    for (std::size_t i = b.lo; i < b.hi; ++i)
      for (int a = 0; a < 3; ++a) v[a] += cells[i].n * (cells[i].mean[a] - m[a]) * (cells[i].mean[a] - m[a]);
    b.error = b.hi - b.lo > 1 ? v[0] + v[1] + v[2] : 0.0;
    b.axis = static_cast<int>(std::max_element(v.begin(), v.end()) - v.begin());
  };
  std::vector<Box> boxes;
  if (!cells.empty()) {
    boxes.push_back({0, cells.size()});
    measure(boxes[0]);
  }
  while (static_cast<int>(boxes.size()) < colours) {
    std::size_t pick = 0;
    for (std::size_t b = 1; b < boxes.size(); ++b)
      if (boxes[b].error > boxes[pick].error) pick = b;
    if (boxes.empty() || boxes[pick].error <= 0) break;
    Box b = boxes[pick];
    const int axis = b.axis;
    std::stable_sort(cells.begin() + static_cast<std::ptrdiff_t>(b.lo), cells.begin() + static_cast<std::ptrdiff_t>(b.hi),
                     [axis](const Cell& x, const Cell& y) { return x.mean[axis] < y.mean[axis]; });
    double total = 0, run = 0;
    for (std::size_t i = b.lo; i < b.hi; ++i) total += cells[i].n;
    std::size_t cut = b.lo + 1;
    for (std::size_t i = b.lo; i + 1 < b.hi; ++i) {
      run += cells[i].n;
      cut = i + 1;
      if (run >= 0.5 * total) break;
    }
    Box left{b.lo, cut}, right{cut, b.hi};
    measure(left);
    measure(right);
    boxes[pick] = left;
    boxes.push_back(right);
  }
  std::vector<std::array<std::uint8_t, 3>> palette;
  cell_index.assign(kCells, 0);
  for (const Box& b : boxes) {
    double n = 0;
    std::array<double, 3> m{0, 0, 0};
    for (std::size_t i = b.lo; i < b.hi; ++i) {
      n += cells[i].n;
      for (int a = 0; a < 3; ++a) m[a] += cells[i].n * cells[i].mean[a];
    }
    std::array<std::uint8_t, 3> c{};
    for (int a = 0; a < 3; ++a) c[a] = static_cast<std::uint8_t>(std::clamp(std::lround(m[a] / n), 0L, 255L));
    palette.push_back(c);
  }
  // Each occupied cell to its nearest palette colour (its own box's colour is not always the nearest).
  for (const Cell& cell : cells) {
    double best = 1e300;
    for (std::size_t p = 0; p < palette.size(); ++p) {
      double d = 0;
      for (int a = 0; a < 3; ++a) d += (cell.mean[a] - palette[p][a]) * (cell.mean[a] - palette[p][a]);
      if (d < best) best = d, cell_index[cell.index] = static_cast<std::uint8_t>(p);
    }
  }
  return palette;
}

inline std::string gif_error(int code) {
  const char* s = GifErrorString(code);
  return s ? s : "giflib error " + std::to_string(code);
}

struct GifFileCloser {
  void operator()(GifFileType* f) const {
    int err = 0;
    if (f) EGifCloseFile(f, &err);
  }
};
struct GifDecoderCloser {
  void operator()(GifFileType* f) const {
    int err = 0;
    if (f) DGifCloseFile(f, &err);
  }
};
struct GifMapDeleter {
  void operator()(ColorMapObject* m) const { GifFreeMapObject(m); }
};

inline int gif_append(GifFileType* f, const GifByteType* bytes, int n) {
  static_cast<std::string*>(f->UserData)->append(reinterpret_cast<const char*>(bytes), static_cast<std::size_t>(n));
  return n;
}

struct GifSource {
  const std::string* bytes;
  std::size_t at = 0;
};
inline int gif_read(GifFileType* f, GifByteType* out, int n) {
  GifSource* s = static_cast<GifSource*>(f->UserData);
  const std::size_t k = std::min(static_cast<std::size_t>(std::max(n, 0)), s->bytes->size() - s->at);
  std::memcpy(out, s->bytes->data() + s->at, k);
  s->at += k;
  return static_cast<int>(k);
}

}  // namespace io_detail

/// Collects frames, then writes them as one animated GIF (see the file comment).
class GifWriter {
 public:
  /// @param path  the .gif to write (nothing is written before write())
  /// @param width, height  the size of every frame
  GifWriter(std::string path, int width, int height, const GifOptions& options = {})
      : path_(std::move(path)), width_(width), height_(height), options_(options) {
    options.validate();
    if (width <= 0 || height <= 0 || width > 65535 || height > 65535)
      throw Error(path_, "cannot write a GIF of " + std::to_string(width) + "x" + std::to_string(height) + " pixels");
  }

  /// Adds a frame shown for `seconds` (> 0).
  /// @param rgb    W by H by 3, RGB in [0, 1]
  /// @param alpha  W by H, or empty for an opaque frame
  void add_frame(const ImageF& rgb, const Mask& alpha, double seconds) {
    if (rgb.width != width_ || rgb.height != height_ || rgb.channels != 3)
      throw Error(path_, "frame " + std::to_string(frames_.size()) + " is " + std::to_string(rgb.width) + "x" +
                             std::to_string(rgb.height) + "x" + std::to_string(rgb.channels) + ", the GIF is " +
                             std::to_string(width_) + "x" + std::to_string(height_) + "x3");
    if (!alpha.empty() && (alpha.width != width_ || alpha.height != height_ || alpha.channels != 1))
      throw Error(path_, "the alpha of frame " + std::to_string(frames_.size()) + " is not the GIF's size");
    if (!(std::isfinite(seconds) && seconds > 0 && seconds < 1e5))
      throw Error(path_, "frame " + std::to_string(frames_.size()) + ": its duration must be a positive number of seconds");
    io_detail::GifFrame f;
    const std::size_t n = static_cast<std::size_t>(width_) * height_;
    f.rgb.resize(3 * n);
    f.opaque.assign(n, 1);
    for (std::size_t i = 0; i < n; ++i) {
      const double a = alpha.empty() ? 1.0 : alpha.data[i] / 255.0;
      const bool shown = !options_.transparent || alpha.empty() || alpha.data[i] >= 128;
      f.opaque[i] = shown;
      for (int c = 0; c < 3; ++c) {
        const double v = std::clamp(static_cast<double>(rgb.data[3 * i + c]), 0.0, 1.0);
        const double mixed = shown ? a * 255.0 * v + (1 - a) * options_.background[static_cast<std::size_t>(c)] : 0.0;
        f.rgb[3 * i + c] = static_cast<std::uint8_t>(std::clamp(std::lround(mixed), 0L, 255L));
      }
    }
    if (!frames_.empty() && frames_.back().rgb == f.rgb && frames_.back().opaque == f.opaque) {
      frames_.back().seconds += seconds;  // the same picture: one longer frame
      return;
    }
    f.seconds = seconds;
    frames_.push_back(std::move(f));
  }

  int frame_count() const { return static_cast<int>(frames_.size()); }

  /// Quantises every frame with one palette and writes the file atomically.
  void write() const {
    using namespace io_detail;
    if (frames_.empty()) throw Error(path_, "cannot write a GIF without frames");
    const bool transparent = options_.transparent;
    const int colours = options_.colours - (transparent ? 1 : 0);
    std::vector<std::uint8_t> cell_index;
    const std::vector<std::array<std::uint8_t, 3>> palette = median_cut(frames_, colours, cell_index);
    const int used = static_cast<int>(palette.size()) + (transparent ? 1 : 0);
    int bits = 1;
    while ((1 << bits) < std::max(used, 2)) ++bits;
    std::vector<GifColorType> table(static_cast<std::size_t>(1) << bits, GifColorType{0, 0, 0});
    for (std::size_t p = 0; p < palette.size(); ++p) table[p] = GifColorType{palette[p][0], palette[p][1], palette[p][2]};
    const int clear = transparent ? static_cast<int>(palette.size()) : -1;
    if (transparent) {
      const auto& bg = options_.background;
      table[static_cast<std::size_t>(clear)] = GifColorType{bg[0], bg[1], bg[2]};
    }
    const std::unique_ptr<ColorMapObject, GifMapDeleter> map(GifMakeMapObject(1 << bits, table.data()));
    if (!map) throw Error(path_, "cannot write (out of memory)");

    std::string bytes;
    int err = 0;
    std::unique_ptr<GifFileType, GifFileCloser> gif(EGifOpen(&bytes, gif_append, &err));
    if (!gif) throw Error(path_, "cannot write (" + gif_error(err) + ")");
    auto check = [&](int status) {
      if (status != GIF_OK) throw Error(path_, "cannot write (" + gif_error(gif->Error) + ")");
    };
    EGifSetGifVersion(gif.get(), true);
    check(EGifPutScreenDesc(gif.get(), width_, height_, bits, transparent ? clear : 0, map.get()));
    if (options_.loops != 1) {  // NETSCAPE2.0: the number of repeats after the first play, 0 forever
      const int repeats = options_.loops == 0 ? 0 : options_.loops - 1;
      const GifByteType loop[3] = {1, static_cast<GifByteType>(repeats & 0xff), static_cast<GifByteType>(repeats >> 8)};
      check(EGifPutExtensionLeader(gif.get(), APPLICATION_EXT_FUNC_CODE));
      check(EGifPutExtensionBlock(gif.get(), 11, "NETSCAPE2.0"));
      check(EGifPutExtensionBlock(gif.get(), 3, loop));
      check(EGifPutExtensionTrailer(gif.get()));
    }
    const std::size_t n = static_cast<std::size_t>(width_) * height_;
    std::vector<GifPixelType> index(n), previous;
    double elapsed = 0;
    long shown_cs = 0;
    for (std::size_t f = 0; f < frames_.size(); ++f) {
      const GifFrame& fr = frames_[f];
      for (std::size_t i = 0; i < n; ++i)
        index[i] = fr.opaque[i] ? cell_index[gif_cell(&fr.rgb[3 * i])] : static_cast<GifPixelType>(clear);
      // The delay: the rounding spread over the frames, at least 2/100 s.
      elapsed += fr.seconds;
      const long delay = std::max(2L, std::lround(100.0 * elapsed) - shown_cs);
      shown_cs += delay;
      // The rectangle that changed (an opaque GIF keeps the previous frame under the next).
      int x0 = 0, y0 = 0, x1 = width_ - 1, y1 = height_ - 1;
      if (!transparent && !previous.empty()) {
        x0 = width_, y0 = height_, x1 = -1, y1 = -1;
        for (int y = 0; y < height_; ++y)
          for (int x = 0; x < width_; ++x) {
            const std::size_t i = static_cast<std::size_t>(y) * width_ + x;
            if (index[i] != previous[i]) x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x), y1 = std::max(y1, y);
          }
        if (x1 < 0) x0 = y0 = x1 = y1 = 0;  // same indices (different colours in one cell): one pixel
      }
      GraphicsControlBlock gcb;
      gcb.DisposalMode = transparent ? DISPOSE_BACKGROUND : DISPOSE_DO_NOT;
      gcb.UserInputFlag = false;
      gcb.DelayTime = static_cast<int>(std::min(delay, 65535L));
      gcb.TransparentColor = transparent ? clear : NO_TRANSPARENT_COLOR;
      GifByteType ext[4];
      const std::size_t len = EGifGCBToExtension(&gcb, ext);
      check(EGifPutExtension(gif.get(), GRAPHICS_EXT_FUNC_CODE, static_cast<int>(len), ext));
      check(EGifPutImageDesc(gif.get(), x0, y0, x1 - x0 + 1, y1 - y0 + 1, false, nullptr));
      for (int y = y0; y <= y1; ++y)
        check(EGifPutLine(gif.get(), &index[static_cast<std::size_t>(y) * width_ + x0], x1 - x0 + 1));
      previous = index;
    }
    GifFileType* raw = gif.release();
    if (EGifCloseFile(raw, &err) != GIF_OK) throw Error(path_, "cannot write (" + gif_error(err) + ")");
    write_file_atomic(path_, bytes);
  }

 private:
  std::string path_;
  int width_, height_;
  GifOptions options_;
  std::vector<io_detail::GifFrame> frames_;
};

/// Writes frames as an animated GIF (GifWriter in one call).
/// @param frames   each W by H by 3, RGB in [0, 1]
/// @param alpha    empty (opaque frames) or one W by H mask per frame
/// @param seconds  per frame, how long it shows (> 0)
inline void write_gif(const std::string& path, const std::vector<ImageF>& frames, const std::vector<Mask>& alpha,
                      const std::vector<double>& seconds, const GifOptions& options = {}) {
  if (frames.empty()) throw Error(path, "cannot write a GIF without frames");
  if (seconds.size() != frames.size() || (!alpha.empty() && alpha.size() != frames.size()))
    throw Error(path, "cannot write: " + std::to_string(frames.size()) + " frames, " + std::to_string(alpha.size()) +
                          " alphas and " + std::to_string(seconds.size()) + " durations");
  GifWriter w(path, frames[0].width, frames[0].height, options);
  for (std::size_t i = 0; i < frames.size(); ++i) w.add_frame(frames[i], alpha.empty() ? Mask() : alpha[i], seconds[i]);
  w.write();
}

/// Reads a GIF: every frame composited as a viewer shows it (disposal modes
/// applied, the canvas transparent where nothing was drawn).
inline GifAnimation read_gif(const std::string& path) {
  using namespace io_detail;
  const std::string bytes = read_file(path, std::uintmax_t(1) << 30);
  if (bytes.size() < 6 || (bytes.compare(0, 6, "GIF87a") != 0 && bytes.compare(0, 6, "GIF89a") != 0))
    throw Error(path, "not a GIF file");
  GifSource src{&bytes, 0};
  int err = 0;
  std::unique_ptr<GifFileType, GifDecoderCloser> gif(DGifOpen(&src, gif_read, &err));
  if (!gif) throw Error(path, "not a GIF file (" + gif_error(err) + ")");
  const int W = gif->SWidth, H = gif->SHeight;
  if (W <= 0 || H <= 0 || static_cast<std::uint64_t>(W) * static_cast<std::uint64_t>(H) > (std::uint64_t(1) << 28))
    throw Error(path, "not a usable GIF (" + std::to_string(W) + "x" + std::to_string(H) + " pixels)");
  if (DGifSlurp(gif.get()) != GIF_OK) throw Error(path, "cannot decode the GIF (" + gif_error(gif->Error) + ")");
  GifAnimation out;
  out.width = W;
  out.height = H;
  auto loops_in = [&](int count, const ExtensionBlock* blocks) {
    for (int b = 0; b + 1 < count; ++b)
      if (blocks[b].Function == APPLICATION_EXT_FUNC_CODE && blocks[b].ByteCount == 11 &&
          std::memcmp(blocks[b].Bytes, "NETSCAPE2.0", 11) == 0 && blocks[b + 1].ByteCount >= 3 && blocks[b + 1].Bytes[0] == 1) {
        const int repeats = blocks[b + 1].Bytes[1] | (blocks[b + 1].Bytes[2] << 8);
        out.loops = repeats == 0 ? 0 : repeats + 1;
      }
  };
  loops_in(gif->ExtensionBlockCount, gif->ExtensionBlocks);
  std::vector<std::uint8_t> canvas(3 * static_cast<std::size_t>(W) * H, 0), shown(static_cast<std::size_t>(W) * H, 0);
  for (int f = 0; f < gif->ImageCount; ++f) {
    const SavedImage& im = gif->SavedImages[f];
    loops_in(im.ExtensionBlockCount, im.ExtensionBlocks);
    GraphicsControlBlock gcb{DISPOSAL_UNSPECIFIED, false, 0, NO_TRANSPARENT_COLOR};
    DGifSavedExtensionToGCB(gif.get(), f, &gcb);
    const ColorMapObject* cmap = im.ImageDesc.ColorMap ? im.ImageDesc.ColorMap : gif->SColorMap;
    if (!cmap) throw Error(path, "frame " + std::to_string(f) + " has no colour table");
    const std::vector<std::uint8_t> saved_canvas = canvas, saved_shown = shown;
    const GifImageDesc& d = im.ImageDesc;
    for (int y = 0; y < d.Height; ++y)
      for (int x = 0; x < d.Width; ++x) {
        const int cx = d.Left + x, cy = d.Top + y;
        if (cx < 0 || cy < 0 || cx >= W || cy >= H) continue;
        const int k = im.RasterBits[static_cast<std::size_t>(y) * d.Width + x];
        if (k == gcb.TransparentColor || k >= cmap->ColorCount) continue;
        const std::size_t i = static_cast<std::size_t>(cy) * W + cx;
        canvas[3 * i] = cmap->Colors[k].Red;
        canvas[3 * i + 1] = cmap->Colors[k].Green;
        canvas[3 * i + 2] = cmap->Colors[k].Blue;
        shown[i] = 255;
      }
    ImageF rgb(W, H, 3);
    Mask a(W, H, 1);
    for (std::size_t i = 0; i < shown.size(); ++i) {
      for (int c = 0; c < 3; ++c) rgb.data[3 * i + c] = canvas[3 * i + c] / 255.0f;
      a.data[i] = shown[i];
    }
    out.frames.push_back(std::move(rgb));
    out.alpha.push_back(std::move(a));
    out.seconds.push_back(gcb.DelayTime / 100.0);
    if (gcb.DisposalMode == DISPOSE_BACKGROUND) {
      for (int y = std::max(0, d.Top); y < std::min(H, d.Top + d.Height); ++y)
        for (int x = std::max(0, d.Left); x < std::min(W, d.Left + d.Width); ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          shown[i] = 0;
          canvas[3 * i] = canvas[3 * i + 1] = canvas[3 * i + 2] = 0;
        }
    } else if (gcb.DisposalMode == DISPOSE_PREVIOUS) {
      canvas = saved_canvas;
      shown = saved_shown;
    }
  }
  if (out.frames.empty()) throw Error(path, "the GIF has no frames");
  return out;
}

}  // namespace lpuppet
// ---- end lpuppet/io/gif.hpp ----
// ---- begin lpuppet/io/pose_io.hpp ----
/// @file pose_io.hpp
/// Poses as JSON (docs/method.md §10): one pose is {"scale": s, "layers": {"torso":
/// [[θ, tx, ty], ...], ...}}; poses.json is {"frames": [{"image", "parent",
/// "scale", "layers", "energy", "confidence", "seconds"}, ...]}. Also the
/// points of `--track` (POINTS.json, {"points": [{"layer": "head", "at": [x, y]}]})
/// and tracks.json ({"frames": [{"image": ..., "points": [[x, y], ...]}]}).
/// Reading validates and throws lpuppet::Error naming the file and the field;
/// writing is atomic.

// ---- begin lpuppet/io/json_util.hpp ----
/// @file json_util.hpp
/// JSON reading and writing for the file formats of docs/method.md §10, with
/// nlohmann/json (docs/method.md §10: OpenCV's FileStorage rejects null and \u escapes and
/// cannot write keys such as "arm.L"). Parsing refuses duplicate keys and
/// nesting deeper than 64 levels; checks give one-line messages that name the
/// file, the place (e.g. `layer 'head'`) and the field.
#include <cstdio>
#include <initializer_list>
#include <nlohmann/json.hpp>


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

/// One fitted frame of poses.json (docs/method.md §10).
struct PoseFrame {
  std::string image;     ///< the frame's file name
  std::string parent;    ///< the frame it started from; "" for the reference pose
  Pose pose;
  double energy = 0;
  double confidence = 0; ///< in [0, 1]
  double seconds = 0;
};

/// A point to track (docs/method.md §10 POINTS.json): a layer and a reference point on it.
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

/// The pose in a JSON object with "layers" and optionally "scale" (default 1; other keys are the caller's).
inline Pose parse_pose(const Puppet& puppet, const json& j, const Where& w) {
  Pose pose;
  const json* scale = optional(j, "scale");
  pose.scale = scale ? get_number(*scale, "field \"scale\"", w, kMaxScale) : 1.0;  // default: the reference scale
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

/// {"scale": s, "layers": {"torso": [[θ, tx, ty], ...], ...}} (docs/method.md §10).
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

/// Reads poses.json (docs/method.md §10). "image" and "layers" are required; "scale"
/// (default 1), "parent" (default ""), "energy", "confidence" (in [0, 1]) and
/// "seconds" are optional, so that a pose can be written by hand.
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

/// Writes poses.json exactly as docs/method.md §10 (keys in its order), atomically.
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

/// Reads POINTS.json for `--track` (docs/method.md §10): {"points": [{"layer": "head", "at": [x, y]}, ...]},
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

/// Writes tracks.json (docs/method.md §10): {"frames": [{"image": ..., "points": [[x, y], ...]}]}, atomically.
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
/// The puppet folder of docs/method.md §10: `puppet.json` plus one RGBA PNG per layer,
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
constexpr double kJointReach = 3.0;   ///< docs/method.md §2/§6: a joint lies within 3 px of opaque pixels of both layers
constexpr int kMaxLayers = 255;       ///< docs/method.md §10: labels are 8-bit, k = 1 + layer index
constexpr int kMinCanvasSide = 8;     ///< layer images smaller than this on a side are refused (too small to mesh and fit)
/// Layer images larger than this are refused, as frames are (io/frame_io.hpp, kMaxFramePixels): the fit's memory grows with the area.
constexpr std::uint64_t kMaxCanvasPixels = std::uint64_t(2048) * 2048;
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

/// Parent indices from parent names; checks the layers form one tree (docs/method.md §2).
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
      const auto [hw, hh] = png_file_size(png);  // refused before decoding: a small file can claim a giant image
      if (hw * hh > kMaxCanvasPixels)
        throw Error(png, "image is " + std::to_string(hw) + "x" + std::to_string(hh) +
                             " px; a puppet is at most 4.2 million pixels (2048x2048): scale it down");
      read_rgba(png, l.texture, l.alpha);
      if (static_cast<std::uint64_t>(l.alpha.width) * static_cast<std::uint64_t>(l.alpha.height) > kMaxCanvasPixels)
        throw Error(png, "image is " + std::to_string(l.alpha.width) + "x" + std::to_string(l.alpha.height) +
                             " px; a puppet is at most 4.2 million pixels (2048x2048): scale it down");
    } catch (const Error& e) {
      throw Error(e.file(), who + ": " + e.problem());
    }
    if (i == 0) {
      if (l.alpha.width < kMinCanvasSide || l.alpha.height < kMinCanvasSide)
        throw Error(png, who + ": image is " + std::to_string(l.alpha.width) + "x" + std::to_string(l.alpha.height) +
                             " px, too small for a puppet: layer images must be at least " +
                             std::to_string(kMinCanvasSide) + " px on a side");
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
  // Joints: within 3 px of opaque pixels of both the layer and its parent (docs/method.md §10).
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

/// Reads and validates DIR/puppet.json and its layer PNGs (docs/method.md §10). Sets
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
/// (docs/method.md §7.7) marked pixels textured that are not opaque, they are written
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

/// read_puppet() followed by build_puppet(): meshes and skinning weights (docs/method.md §2).
inline Puppet load_puppet(const std::string& dir, const BuildOptions& options = {}) {
  Puppet puppet = read_puppet(dir);
  build_puppet(puppet, options);
  return puppet;
}

}  // namespace lpuppet
// ---- end lpuppet/io/puppet_io.hpp ----
// ---- begin lpuppet/io/retarget_map_io.hpp ----
/// @file retarget_map_io.hpp
/// MAP.json, the map of a motion transfer (apps/retarget.hpp):
///
///     {"layers": {"SOURCE_LAYER": "TARGET_LAYER", ...},
///      "handles": [["SOURCE_LAYER", i, "TARGET_LAYER", j], ...]}
///
/// The handles of two mapped layers pair up in their puppet.json order (as
/// many as the smaller layer has); a "handles" entry pairs handle i of a
/// source layer with handle j of a target layer explicitly, and takes
/// precedence over the order pairing for that target handle. Either field may
/// be left out, not both. Reading validates against the two puppets and
/// throws lpuppet::Error naming the file and the entry (a layer or handle that
/// does not exist, a target mapped twice).


namespace lpuppet {

namespace io_detail {

constexpr std::uintmax_t kMaxMapBytes = std::uintmax_t(16) << 20;

/// "its layers are 'a', 'b', 'c'" (at most 12).
inline std::string layer_list(const Puppet& p) {
  std::string s;
  for (int l = 0; l < p.layer_count() && l < 12; ++l) s += (l ? ", " : "") + sq(p.layers[l].name);
  if (p.layer_count() > 12) s += ", ...";
  return "its layers are " + s;
}

inline int map_layer(const Puppet& p, const std::string& name, const char* which, const Where& w) {
  const int l = p.find_layer(name);
  if (l < 0) throw w.fail("no layer " + sq(name) + " in the " + which + " puppet (" + layer_list(p) + ")");
  return l;
}

inline int map_handle(const Puppet& p, int layer, const json& j, const char* which, const Where& w) {
  const int h = get_int(j, std::string(which) + " handle", w, 1e9);
  const int n = p.layers[layer].handle_count();
  if (h < 0 || h >= n)
    throw w.fail("no handle " + std::to_string(h) + " in " + which + " layer " + sq(p.layers[layer].name) + " (it has " +
                 std::to_string(n) + (n == 1 ? " handle, 0" : " handles, 0 to " + std::to_string(n - 1)) + ")");
  return h;
}

}  // namespace io_detail

/// Reads MAP.json (see the file comment) between two puppets (built or not).
inline RetargetMap read_retarget_map(const std::string& path, const Puppet& source, const Puppet& target) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxMapBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"layers", "handles"}, where, "the top level");
    const json* layers = optional(doc, "layers");
    const json* handles = optional(doc, "handles");
    if (!layers && !handles) throw where.fail("maps nothing (give \"layers\", \"handles\" or both)");
    RetargetMap map;
    std::map<std::pair<int, int>, std::string> driven;  // target handle -> the entry that drives it
    if (handles) {
      if (!handles->is_array())
        throw where.fail("field \"handles\" must be an array of [\"SOURCE_LAYER\", i, \"TARGET_LAYER\", j], not " +
                         type_phrase(*handles));
      for (std::size_t i = 0; i < handles->size(); ++i) {
        const json& e = (*handles)[i];
        const std::string entry = "handles[" + std::to_string(i) + "]";
        const Where w = where.at(entry);
        if (!e.is_array() || e.size() != 4 || !e[0].is_string() || !e[2].is_string())
          throw w.fail("must be [\"SOURCE_LAYER\", i, \"TARGET_LAYER\", j], not " +
                       (e.is_array() ? show(e.dump()) : type_phrase(e)));
        HandlePair p;
        p.source_layer = map_layer(source, e[0].get<std::string>(), "source", w);
        p.source_handle = map_handle(source, p.source_layer, e[1], "source", w);
        p.target_layer = map_layer(target, e[2].get<std::string>(), "target", w);
        p.target_handle = map_handle(target, p.target_layer, e[3], "target", w);
        const auto [it, fresh] = driven.emplace(std::make_pair(p.target_layer, p.target_handle), entry);
        if (!fresh)
          throw w.fail("target handle " + std::to_string(p.target_handle) + " of " +
                       sq(target.layers[p.target_layer].name) + " is already mapped by " + it->second);
        map.pairs.push_back(p);
      }
    }
    if (layers) {
      if (!layers->is_object())
        throw where.fail("field \"layers\" must be an object {\"SOURCE_LAYER\": \"TARGET_LAYER\"}, not " +
                         type_phrase(*layers));
      std::map<int, std::string> target_of;  // target layer -> the source layer mapped to it
      for (auto it = layers->begin(); it != layers->end(); ++it) {
        const Where w = where.at("layers: " + sq(it.key()));
        const int s = map_layer(source, it.key(), "source", w);
        if (!it->is_string()) throw w.fail("must name a target layer (a string), not " + type_phrase(*it));
        const int t = map_layer(target, it->get<std::string>(), "target", w);
        const auto [prev, fresh] = target_of.emplace(t, it.key());
        if (!fresh)
          throw w.fail("target layer " + sq(target.layers[t].name) + " is already mapped from " + sq(prev->second));
        map_layer_handles(map, source, s, target, t);
      }
    }
    if (map.pairs.empty()) throw where.fail("maps no handle");
    try {
      check_retarget_map(map, source, target);
    } catch (const Error& e) {
      throw where.fail(e.problem());
    }
    return map;
  });
}

}  // namespace lpuppet
// ---- end lpuppet/io/retarget_map_io.hpp ----
// ---- begin lpuppet/io/timing_io.hpp ----
/// @file timing_io.hpp
/// TIMING.json, the timing of the keys of an animation (apps/animate.hpp):
///
///     {"default": {"hold": 0, "easing": "ease-in-out", "inbetweens": 3},
///      "keys": {"walk_03.png": {"hold": 4, "easing": "ease-out"}, "walk_07": {"inbetweens": 8}}}
///
/// Both fields are optional. A key is named by its frame's image name or that
/// name's stem; "hold" is the number of extra frames the key stays on screen,
/// "easing" the spacing of the motion from the key to the next (linear,
/// ease-in, ease-out, ease-in-out), "inbetweens" how many frames lie between
/// the key and the next. What a key does not say comes from "default", then
/// from the command line. Reading validates and throws lpuppet::Error naming
/// the file and the entry.


namespace lpuppet {

namespace io_detail {

constexpr std::uintmax_t kMaxTimingBytes = std::uintmax_t(16) << 20;

/// Fills the fields a timing object gives into `t` (the others stay as they are).
inline void parse_key_timing(const json& j, const Where& w, KeyTiming& t) {
  check_object(j, {"hold", "easing", "inbetweens"}, w, "a key's timing");
  if (const json* h = optional(j, "hold")) {
    t.hold = get_int(*h, "field \"hold\"", w, 1e9);
    if (t.hold < 0 || t.hold > KeyTiming::kMaxHold)
      throw w.fail("field \"hold\" is " + std::to_string(t.hold) + "; it must be from 0 to " +
                   std::to_string(KeyTiming::kMaxHold) + " frames");
  }
  if (const json* e = optional(j, "easing")) {
    const std::string name = get_string(*e, "easing", w);
    try {
      t.easing = parse_easing(name);
    } catch (const Error& err) {
      throw w.fail("field \"easing\": " + err.problem());
    }
  }
  if (const json* n = optional(j, "inbetweens")) {
    t.inbetweens = get_int(*n, "field \"inbetweens\"", w, 1e9);
    if (t.inbetweens < 0 || t.inbetweens > KeyTiming::kMaxInbetweens)
      throw w.fail("field \"inbetweens\" is " + std::to_string(t.inbetweens) + "; it must be from 0 to " +
                   std::to_string(KeyTiming::kMaxInbetweens));
  }
}

}  // namespace io_detail

/// Reads TIMING.json (see the file comment) for the keys named `key_names`
/// (the frames' image names, in key order).
/// @return  one KeyTiming per key; inbetweens −1 where neither the key nor "default" gives it
inline std::vector<KeyTiming> read_timing(const std::string& path, const std::vector<std::string>& key_names) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxTimingBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"default", "keys"}, where, "the top level");
    KeyTiming fallback;
    if (const json* d = optional(doc, "default")) parse_key_timing(*d, where.at("default"), fallback);
    std::vector<KeyTiming> out(key_names.size(), fallback);
    const json* keys = optional(doc, "keys");
    if (!keys) return out;
    if (!keys->is_object())
      throw where.fail("field \"keys\" must be an object {\"frame name\": {\"hold\": ..., ...}}, not " +
                       type_phrase(*keys));
    std::map<std::string, std::size_t> by_name;
    for (std::size_t k = 0; k < key_names.size(); ++k) {
      by_name.emplace(key_names[k], k);
      by_name.emplace(std::filesystem::path(key_names[k]).stem().string(), k);
    }
    std::vector<char> named(key_names.size(), 0);
    for (auto it = keys->begin(); it != keys->end(); ++it) {
      const Where w = where.at("keys: " + sq(it.key()));
      const auto found = by_name.find(it.key());
      if (found == by_name.end()) {
        std::string list;
        for (std::size_t k = 0; k < key_names.size() && k < 8; ++k) list += (k ? ", " : "") + sq(key_names[k]);
        if (key_names.size() > 8) list += ", ...";
        throw w.fail("no key of that name (the keys are " + list + ")");
      }
      if (named[found->second]) throw w.fail("names a key already given (by its name or its stem)");
      named[found->second] = 1;
      parse_key_timing(*it, w, out[found->second]);
    }
    return out;
  });
}

}  // namespace lpuppet
// ---- end lpuppet/io/timing_io.hpp ----
// ---- begin lpuppet/io/video_frames.hpp ----
/// @file video_frames.hpp
/// A video file as a source of target frames (docs/method.md §10): the video is decoded
/// once, front to back (no seeking, which is unreliable across codecs), and
/// every kept frame is held as lossless PNG bytes; load() decodes one frame
/// with its character mask. A video has no alpha, so the mask comes from a
/// background colour or from a mask image per frame, DIR/<frame name>.
/// With video_writer.hpp, the only lpuppet headers that include <opencv2/videoio.hpp>.
/// Every failure throws lpuppet::Error(path, problem).
#include <opencv2/videoio.hpp>
#include <opencv2/videoio/registry.hpp>


namespace lpuppet {

/// Which frames of a video are kept, and how their masks are found.
struct VideoFrameOptions {
  int every = 1;           ///< keep every K-th frame (0, K, 2K, ...), K >= 1
  FrameSource source;      ///< the background colour (and tolerance), as for RGB frames; mask_path must be ""
  std::string masks_dir;   ///< "" or a folder with one mask per kept frame, DIR/<frame name>

  /// Throws Error naming the option: every < 1, no way to find the masks
  /// (neither a background colour nor masks_dir), or a single mask_path.
  void validate() const {
    if (every < 1) throw Error("--every", "must be at least 1, got " + std::to_string(every));
    if (!source.mask_path.empty())
      throw Error(source.mask_path, "one mask file cannot serve a whole video: give --masks DIR");
    if (masks_dir.empty() && !source.background)
      throw Error("", "a video has no alpha: give --background R,G,B or --masks DIR");
  }
};

/// The kept frames of one video, decoded once and held as PNG bytes.
class VideoFrames {
 public:
  VideoFrames() = default;

  /// The video file.
  const std::string& path() const { return path_; }
  /// The number of kept frames.
  int size() const { return static_cast<int>(frames_.size()); }
  /// The name of kept frame k: "<video stem>_<index in the video, 6 digits>.png".
  /// @param k  0 <= k < size()
  const std::string& name(int k) const { return frames_[check(k)].name; }
  /// The index in the video (0 for its first frame) of kept frame k.
  /// @param k  0 <= k < size()
  int video_index(int k) const { return frames_[check(k)].index; }

  /// Kept frame k as RGB in [0, 1] with its character mask: the mask file
  /// DIR/<name(k)> when masks_dir is set, else from the background colour.
  /// Throws Error naming the mask file (unreadable, another size, empty) or
  /// "<path> frame N" (no character pixels).
  /// @param k  0 <= k < size()
  TargetFrame load(int k) const {
    const Kept& kept = frames_[check(k)];
    const std::string shown = path_ + " frame " + std::to_string(kept.index);
    cv::Mat bgr;
    try {
      bgr = cv::imdecode(kept.png, cv::IMREAD_COLOR);
    } catch (const cv::Exception&) {
      bgr = cv::Mat();
    }
    if (bgr.empty() || bgr.type() != CV_8UC3) throw Error(shown, "cannot decode the stored frame");
    TargetFrame f;
    f.rgb = ImageF(bgr.cols, bgr.rows, 3);
    float lut[256];
    for (int v = 0; v < 256; ++v) lut[v] = static_cast<float>(v) / 255.0f;  // as read_rgba
    for (int y = 0; y < bgr.rows; ++y) {
      const std::uint8_t* row = bgr.ptr<std::uint8_t>(y);
      for (int x = 0; x < bgr.cols; ++x, row += 3) {
        float* q = f.rgb.pixel(x, y);
        q[0] = lut[row[2]];
        q[1] = lut[row[1]];
        q[2] = lut[row[0]];
      }
    }
    if (!masks_dir_.empty()) {
      const std::string mask_path = mask_path_of(kept.name);
      f.mask = read_mask(mask_path);
      if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height)
        throw Error(mask_path, "the mask is " + std::to_string(f.mask.width) + "x" +
                                   std::to_string(f.mask.height) + ", its frame " + shown + " is " +
                                   std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
      if (character_pixel_count(f.mask) == 0) throw Error(mask_path, "empty mask: no character pixels");
      check_target_frame(f, shown);
      check_character_extent(f, mask_path, MaskOrigin::mask_file);
    } else {
      f.mask = mask_from_background(f.rgb, *source_.background, source_.background_tolerance);
      check_target_frame(f, shown);
      check_character_extent(f, shown, MaskOrigin::background, source_.background);
    }
    return f;
  }

 private:
  struct Kept {
    std::string name;
    int index = 0;
    std::vector<std::uint8_t> png;  ///< the frame, 8-bit BGR, PNG-compressed
  };

  std::size_t check(int k) const {
    if (k < 0 || k >= size())
      throw Error(path_, "no kept frame " + std::to_string(k) + " (" + std::to_string(size()) + " kept)");
    return static_cast<std::size_t>(k);
  }
  std::string mask_path_of(const std::string& name) const {
    return (std::filesystem::path(masks_dir_) / name).string();
  }

  std::string path_;
  FrameSource source_;
  std::string masks_dir_;
  std::vector<Kept> frames_;

  friend VideoFrames read_video_frames(const std::string& path, const VideoFrameOptions& options);
};

namespace io_detail {

/// A decoded video frame as 8-bit BGR; empty if it has an unusable layout.
inline cv::Mat video_frame_bgr8(const cv::Mat& m) {
  if (m.empty() || m.dims != 2) return cv::Mat();
  cv::Mat m8 = m;
  if (m.depth() == CV_16U) m.convertTo(m8, CV_8U, 1.0 / 257.0);
  else if (m.depth() != CV_8U) return cv::Mat();
  cv::Mat bgr;
  switch (m8.channels()) {
    case 1: cv::cvtColor(m8, bgr, cv::COLOR_GRAY2BGR); break;
    case 3: bgr = m8; break;
    case 4: cv::cvtColor(m8, bgr, cv::COLOR_BGRA2BGR); break;
    default: return cv::Mat();
  }
  return bgr;
}

}  // namespace io_detail

/// Reads a video: decodes it once, front to back, and keeps frames 0, K, 2K, ...
/// as PNG bytes. Throws Error naming the file: missing, bad options, not a
/// video OpenCV can open, no frames (see VideoFrameOptions::validate), a missing
/// masks folder or a missing mask file for a kept frame.
/// @param path     the video file
/// @param options  every K-th frame, and how the masks are found
inline VideoFrames read_video_frames(const std::string& path, const VideoFrameOptions& options = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw Error(path, "file not found");
  if (fs::is_directory(st)) throw Error(path, "is a folder, not a video file");
  try {
    options.validate();
  } catch (const Error& e) {
    throw Error(path, e.what());
  }
  if (!options.masks_dir.empty() && !fs::is_directory(options.masks_dir, ec))
    throw Error(options.masks_dir, "masks folder not found (for the video " + path + ")");

  VideoFrames out;
  out.path_ = path;
  out.source_ = options.source;
  out.masks_dir_ = options.masks_dir;
  const std::string stem = fs::path(path).stem().string();

  // FFmpeg's own messages (a broken file's "moov atom not found") would
  // stand beside the one-line error below: quiet unless the caller set a
  // level (OpenCV reads the variable when it first opens a video).
  ::setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);
  cv::VideoCapture cap;
  try {
    // FFmpeg when OpenCV has it: other backends may take a file name for an image sequence pattern.
    const int api = cv::videoio_registry::hasBackend(cv::CAP_FFMPEG) ? cv::CAP_FFMPEG : cv::CAP_ANY;
    cap.open(path, api);
  } catch (const cv::Exception&) {
    throw Error(path, "not a video (OpenCV cannot open it)");
  }
  if (!cap.isOpened()) throw Error(path, "not a video (OpenCV cannot open it)");

  int index = 0;
  for (;; ++index) {
    cv::Mat raw;
    bool got = false;
    const bool keep = index % options.every == 0;
    try {
      got = cap.grab() && (!keep || cap.retrieve(raw));
    } catch (const cv::Exception&) {
      got = false;
    }
    if (!got) break;
    if (!keep) continue;
    const std::string shown = path + " frame " + std::to_string(index);
    const cv::Mat bgr = io_detail::video_frame_bgr8(raw);
    if (bgr.empty()) throw Error(shown, "unsupported pixel format");
    if (static_cast<std::uint64_t>(bgr.cols) * static_cast<std::uint64_t>(bgr.rows) > kMaxFramePixels)
      throw Error(shown, "the frame is " + std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows) + " px; lpuppet fits frames of at most 4.2 million pixels (2048x2048): scale the video down");
    VideoFrames::Kept kept;
    char digits[16];
    std::snprintf(digits, sizeof digits, "%06d", index);
    kept.name = stem + "_" + digits + ".png";
    kept.index = index;
    bool ok = false;
    try {
      ok = cv::imencode(".png", bgr, kept.png);
    } catch (const cv::Exception&) {
      ok = false;
    }
    if (!ok) throw Error(shown, "cannot store the frame (PNG encoding failed)");
    out.frames_.push_back(std::move(kept));
  }
  if (out.frames_.empty()) throw Error(path, "no frames (the video is empty or cannot be decoded)");

  // Missing masks are found now, not at frame 800 of a long run.
  if (!out.masks_dir_.empty())
    for (const VideoFrames::Kept& kept : out.frames_)
      if (!fs::is_regular_file(out.mask_path_of(kept.name), ec))
        throw Error(out.mask_path_of(kept.name), "mask not found (for " + path + " frame " +
                                                   std::to_string(kept.index) + ")");
  return out;
}

/// Whether a file name is taken as a video, by its extension (any case):
/// .mp4 .m4v .mov .avi .mkv .webm .mpg .mpeg .wmv .ogv, and .gif (the OpenCV
/// image codecs do not read GIF; FFmpeg does, as a video without alpha).
/// @param path  a file name or path; a .png or other image is never a video
inline bool is_video_path(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  static const char* const kVideo[] = {".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm",
                                       ".mpg", ".mpeg", ".wmv", ".ogv", ".gif"};
  for (const char* v : kVideo)
    if (ext == v) return true;
  return false;
}

}  // namespace lpuppet
// ---- end lpuppet/io/video_frames.hpp ----
// ---- begin lpuppet/io/video_writer.hpp ----
/// @file video_writer.hpp
/// Frames to a video file that common players open, with OpenCV's
/// cv::VideoWriter: `.mp4` is H.264 (avc1) where the OpenCV build can encode
/// it, else MPEG-4 part 2 (mp4v); `.avi` is Motion JPEG. A video has no
/// alpha, so frames are composited over a background colour (white by
/// default); an odd width or height is padded by one pixel of background
/// (H.264 wants even sizes). The file is written to a temporary sibling and
/// renamed into place by close() (docs/method.md §10: nothing half-written). With
/// video_frames.hpp, the only lpuppet headers that include <opencv2/videoio.hpp>.
/// Every failure throws lpuppet::Error(path, problem).


namespace lpuppet {

struct VideoWriterOptions {
  double fps = 12;                                           ///< frames per second
  std::array<std::uint8_t, 3> background = {255, 255, 255};  ///< RGB under transparent pixels

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (!(std::isfinite(fps) && fps >= 0.1 && fps <= 240)) throw Error("fps", "must be from 0.1 to 240");
  }
};

/// Writes frames one at a time into a video file (see the file comment).
class VideoFileWriter {
 public:
  /// @param path           ends in .mp4 or .avi
  /// @param width, height  the size of every frame
  VideoFileWriter(std::string path, int width, int height, const VideoWriterOptions& options = {})
      : path_(std::move(path)), width_(width), height_(height), options_(options) {
    namespace fs = std::filesystem;
    options.validate();
    if (width <= 0 || height <= 0 || width > 16384 || height > 16384)
      throw Error(path_, "cannot write a video of " + std::to_string(width) + "x" + std::to_string(height) + " pixels");
    std::string ext = fs::path(path_).extension().string();
    for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (ext != ".mp4" && ext != ".avi") throw Error(path_, "cannot write a video of this type (use .mp4 or .avi)");
    std::error_code ec;
    if (fs::is_directory(path_, ec)) throw Error(path_, "cannot write (a folder of that name exists)");
    const fs::path target(path_);
    tmp_ = (target.parent_path() / ("." + target.stem().string() + ".tmp-" + io_detail::unique_suffix() + ext)).string();
    const cv::Size size(width + (width & 1), height + (height & 1));
    const char* tags[2][2] = {{"avc1", "H.264"}, {"mp4v", "MPEG-4 part 2"}};
    const char* avi[1][2] = {{"MJPG", "Motion JPEG"}};
    const int n = ext == ".mp4" ? 2 : 1;
    for (int i = 0; i < n && !writer_.isOpened(); ++i) {
      const char* const* t = ext == ".mp4" ? tags[i] : avi[i];
      try {
        writer_.open(tmp_, cv::CAP_FFMPEG, cv::VideoWriter::fourcc(t[0][0], t[0][1], t[0][2], t[0][3]), options.fps, size);
      } catch (const cv::Exception&) {
      }
      if (writer_.isOpened()) codec_ = t[1];
    }
    if (!writer_.isOpened()) {
      fs::remove(tmp_, ec);
      throw Error(path_, "cannot write (OpenCV cannot encode " + ext + " video here)");
    }
    frame_ = cv::Mat(size, CV_8UC3);
  }
  ~VideoFileWriter() {
    if (!closed_) {
      writer_.release();
      std::error_code ec;
      std::filesystem::remove(tmp_, ec);
    }
  }
  VideoFileWriter(const VideoFileWriter&) = delete;
  VideoFileWriter& operator=(const VideoFileWriter&) = delete;

  /// The codec in use ("H.264", "MPEG-4 part 2" or "Motion JPEG").
  const std::string& codec() const { return codec_; }
  int frames_written() const { return frames_; }

  /// Appends a frame `repeat` times.
  /// @param rgb    W by H by 3, RGB in [0, 1]
  /// @param alpha  W by H, or empty for an opaque frame
  void write(const ImageF& rgb, const Mask& alpha, int repeat = 1) {
    if (closed_) throw Error(path_, "cannot write: the video is closed");
    if (rgb.width != width_ || rgb.height != height_ || rgb.channels != 3)
      throw Error(path_, "frame " + std::to_string(frames_) + " is " + std::to_string(rgb.width) + "x" +
                             std::to_string(rgb.height) + ", the video " + std::to_string(width_) + "x" +
                             std::to_string(height_));
    if (!alpha.empty() && (alpha.width != width_ || alpha.height != height_))
      throw Error(path_, "the alpha of frame " + std::to_string(frames_) + " is not the video's size");
    const auto& bg = options_.background;
    frame_.setTo(cv::Scalar(bg[2], bg[1], bg[0]));
    for (int y = 0; y < height_; ++y) {
      cv::Vec3b* row = frame_.ptr<cv::Vec3b>(y);
      for (int x = 0; x < width_; ++x) {
        const float a = alpha.empty() ? 1.f : alpha(x, y) / 255.f;
        const float* p = rgb.pixel(x, y);
        for (int c = 0; c < 3; ++c) {
          const float v = std::min(1.f, std::max(0.f, p[c]));
          row[x][2 - c] = cv::saturate_cast<std::uint8_t>(a * 255.f * v + (1.f - a) * bg[static_cast<std::size_t>(c)]);
        }
      }
    }
    for (int r = 0; r < repeat; ++r) {
      writer_.write(frame_);
      ++frames_;
    }
  }

  /// Finishes the file and puts it in place.
  void close() {
    namespace fs = std::filesystem;
    if (closed_) return;
    if (frames_ == 0) throw Error(path_, "cannot write a video without frames");
    writer_.release();
    std::error_code ec;
    if (!fs::exists(tmp_, ec) || fs::file_size(tmp_, ec) == 0) throw Error(path_, "cannot write (the encoder wrote nothing)");
    fs::rename(tmp_, path_, ec);
    if (ec) throw Error(path_, "cannot write (" + ec.message() + ")");
    closed_ = true;
  }

 private:
  std::string path_, tmp_, codec_;
  int width_, height_;
  VideoWriterOptions options_;
  cv::VideoWriter writer_;
  cv::Mat frame_;
  int frames_ = 0;
  bool closed_ = false;
};

}  // namespace lpuppet
// ---- end lpuppet/io/video_writer.hpp ----

// The generator of cartoon characters (synth/) is not part of the library's
// umbrella: lpuppet/synth.hpp.
// ---- end lpuppet/lpuppet.hpp ----
