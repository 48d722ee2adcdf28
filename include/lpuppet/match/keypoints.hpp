#pragma once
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
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../core/image.hpp"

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
