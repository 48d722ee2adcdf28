#pragma once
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
#include <algorithm>
#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "blur.hpp"
#include "../core/image.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "../solve/problem.hpp"
#include "chained_cost.hpp"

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
