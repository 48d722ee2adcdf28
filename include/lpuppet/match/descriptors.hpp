#pragma once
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
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include "../core/error.hpp"
#include "keypoints.hpp"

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
