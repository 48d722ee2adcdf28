#pragma once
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
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "../core/image.hpp"
#include "../model/lbs.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "alpha_expansion.hpp"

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
