// lpuppet: pose capture of hand-drawn cartoon characters with layered puppets.
// GENERATED FILE, DO NOT EDIT. It is made by tools/amalgamate from
// include/lpuppet/synth.hpp; edit the headers under include/ and run
// tools/amalgamate again.
#pragma once
#include "lpuppet.hpp"
// ---- begin lpuppet/synth.hpp ----
/// @file synth.hpp
/// The generator of cartoon characters with exact ground truth (the demo,
/// the tests and the benchmarks use it): procedural puppets, their posing,
/// and the truth of every frame. Not part of the library's umbrella
/// (lpuppet.hpp); the root of the generated single_include/lpuppet/lpuppet_synth.hpp.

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

// ---- begin lpuppet/synth/draw.hpp ----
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
  /// What a user would hand over (docs/method.md §10): layers with names, images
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
/// t_k = G_k(h_k) − h_k, so that T_k = G_k (docs/method.md §2).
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
// ---- end lpuppet/synth.hpp ----
