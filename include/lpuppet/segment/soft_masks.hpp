#pragma once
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
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "../core/image.hpp"
#include "../model/lbs.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "layers.hpp"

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
