#pragma once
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
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../core/image.hpp"
#include "../model/build.hpp"
#include "../model/mesh.hpp"
#include "../model/triangulate.hpp"
#include "../model/weights.hpp"
#include "../model/puppet.hpp"
#include "draw.hpp"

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
