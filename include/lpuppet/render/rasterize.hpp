#pragma once
/// @file rasterize.hpp
/// Rendering P(Θ) (docs/method.md §2): layers rasterised from back (largest depth) to
/// front, texture-mapped through the rest/deformed vertex pairs and
/// alpha-composited. Alongside the colour a rendering holds, per output pixel,
/// the visible layer and its reference point (the inverse map P⁻¹).
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "../core/image.hpp"
#include "../model/lbs.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"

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
