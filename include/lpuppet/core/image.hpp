#pragma once
/// @file image.hpp
/// A plain row-major image with interleaved channels, and bilinear sampling
/// templated on the scalar so that dual numbers carry sub-pixel derivatives.
/// Coordinates: integer (x, y) at pixel centres, x right, y down (docs/method.md §2).
#include <cmath>
#include <cstdint>
#include <vector>

#include "geometry.hpp"
#include "scalar.hpp"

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
