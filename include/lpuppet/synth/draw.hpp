#pragma once
/// @file draw.hpp
/// Drawing one layer of a generated cartoon character (synth/characters.hpp):
/// a hard-edged shape built from filled primitives, a flat fill colour, some
/// texture (stripes, dots, patches, faces) clipped inside the outline, and a
/// dark antialiased outline along the shape's contour, as cartoons are drawn.
///
/// Canvases are OpenCV images in RGB order (never written by OpenCV's
/// imwrite, so the BGR convention does not matter here): `shape` CV_8UC1
/// 0/255, `color` CV_8UC3. Coordinates are reference pixels (docs/method.md §2);
/// primitives take sub-pixel positions.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "../core/geometry.hpp"
#include "../core/image.hpp"
#include "random.hpp"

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
