#include <doctest/doctest.h>

#include <cmath>
#include <ctime>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/segment/layers.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <opencv2/core.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "../support/hand_puppet.hpp"
#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

// ---- hand-made frames ------------------------------------------------------

/// A one-layer puppet: a rigid rectangle [x0, x1) × [y0, y1) of one colour.
Puppet flat_puppet(int W, int H, int x0, int y0, int x1, int y1, std::array<float, 3> colour) {
  Puppet p;
  p.width = W;
  p.height = H;
  p.layers.push_back(test::rect_layer("a", W, H, x0, y0, x1, y1, 1, {Vec2d(0.5 * (x0 + x1), 0.5 * (y0 + y1))}));
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < 3; ++c) p.layers[0].texture(x, y, c) = colour[static_cast<std::size_t>(c)];
  p.centroid = opaque_centroid(p);
  return p;
}

/// Two overlapping rigid rectangles, "front" (depth 1) over "back" (depth 2),
/// with their per-pixel textures (test::rect_layer).
Puppet two_layers() {
  Puppet p;
  p.width = 90;
  p.height = 60;
  p.layers.push_back(test::rect_layer("back", 90, 60, 10, 10, 50, 50, 2, {Vec2d(30, 30)}));
  p.layers.push_back(test::rect_layer("front", 90, 60, 35, 15, 70, 45, 1, {Vec2d(52, 30)}));
  p.layers[1].parent = 0;
  // Other colours than the back layer's (rect_layer draws the same pattern).
  for (float& v : p.layers[1].texture.data) v = 1.f - v;
  p.centroid = opaque_centroid(p);
  return p;
}

// ---- generated characters ---------------------------------------------------

struct Case {
  std::string name;
  const Puppet* puppet = nullptr;  // built, handed over
  Pose pose;                       // the true pose
  TruthFrame frame;
};

Case make_case(CharacterKind kind, std::uint64_t seed) {
  const GeneratedCharacter& ch = test::character(kind, seed);
  Case c;
  c.name = std::string(to_string(kind)) + " " + std::to_string(seed);
  c.puppet = &test::built(kind, seed);
  std::mt19937_64 rng(seed + 100);
  c.pose = random_pose(ch.truth, rng);
  c.frame = render_truth(ch.truth, c.pose, &ch.puppet);
  return c;
}

const std::vector<Case>& cases() {
  static const std::vector<Case> all = [] {
    std::vector<Case> v;
    v.push_back(make_case(CharacterKind::articulated, 0));
    v.push_back(make_case(CharacterKind::low_texture, 1));
    v.push_back(make_case(CharacterKind::deformable, 0));
    v.push_back(make_case(CharacterKind::mixed, 0));  // 8 layers
    return v;
  }();
  return all;
}

/// Each layer's parameters plus a random error: translation up to ±px per
/// axis, rotation up to ±angle (every handle of a layer alike).
Pose perturbed(const Puppet& p, Pose pose, std::uint64_t seed, double px, double angle) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int l = 0; l < p.layer_count(); ++l) {
    const double th = angle * u(rng), tx = px * u(rng), ty = px * u(rng);
    for (int h = 0; h < p.layers[static_cast<std::size_t>(l)].handle_count(); ++h) {
      pose.layers[static_cast<std::size_t>(l)][3 * h] += th;
      pose.layers[static_cast<std::size_t>(l)][3 * h + 1] += tx;
      pose.layers[static_cast<std::size_t>(l)][3 * h + 2] += ty;
    }
  }
  return pose;
}

struct Accuracy {
  long pixels = 0, wrong = 0;
  long outline = 0, outline_wrong = 0;  // pixels within 2 px of a true label boundary
  double overall() const { return pixels ? 1.0 - double(wrong) / pixels : 1.0; }
  double on_outlines() const { return outline ? 1.0 - double(outline_wrong) / outline : 1.0; }
  void add(const Accuracy& o) {
    pixels += o.pixels;
    wrong += o.wrong;
    outline += o.outline;
    outline_wrong += o.outline_wrong;
  }
};

Accuracy accuracy(const LabelImage& truth, const LabelImage& labels) {
  Accuracy a;
  for (int y = 0; y < truth.height; ++y)
    for (int x = 0; x < truth.width; ++x) {
      const int t = truth(x, y);
      if (t < 0) continue;
      const bool wrong = labels(x, y) != t;
      ++a.pixels;
      a.wrong += wrong;
      bool near = false;
      for (int dy = -2; dy <= 2 && !near; ++dy)
        for (int dx = -2; dx <= 2 && !near; ++dx)
          near = truth.contains(x + dx, y + dy) && truth(x + dx, y + dy) >= 0 && truth(x + dx, y + dy) != t;
      if (near) {
        ++a.outline;
        a.outline_wrong += wrong;
      }
    }
  return a;
}

double iou(const LabelImage& truth, const LabelImage& labels, int l, long* area = nullptr) {
  long inter = 0, uni = 0, n = 0;
  for (std::size_t i = 0; i < truth.data.size(); ++i) {
    const bool t = truth.data[i] == l, a = labels.data[i] == l;
    inter += t && a;
    uni += t || a;
    n += t;
  }
  if (area) *area = n;
  return uni ? double(inter) / uni : 1.0;
}

double cpu_seconds(std::clock_t since) { return double(std::clock() - since) / CLOCKS_PER_SEC; }

}  // namespace

// ---- Eq. 12 --------------------------------------------------------------------

TEST_CASE("layer confidence (Eq. 12): window mean of the colour difference, empties at the maximum") {
  // Layer "a" covers [20, 40) × [10, 30); the character [10, 50) × [10, 30).
  const std::array<float, 3> colour{0.2f, 0.4f, 0.6f};
  const Puppet p = flat_puppet(60, 40, 20, 10, 40, 30, colour);
  const Pose pose = Pose::reference(p);
  ImageF rgb(60, 40, 3, 0.f);
  Mask mask(60, 40, 1, 0);
  for (int y = 10; y < 30; ++y)
    for (int x = 10; x < 50; ++x) {
      mask(x, y) = 255;
      // From column 30 on the frame is 0.3 brighter per channel: difference 0.3.
      for (int c = 0; c < 3; ++c) rgb(x, y, c) = colour[static_cast<std::size_t>(c)] + (x >= 30 ? 0.3f : 0.f);
    }
  LayerSegmentationOptions o;
  REQUIRE(o.window == 5);
  o.window_sigma = 0;  // every point of the window alike, as docs/method.md §6 writes it
  const std::vector<ImageF> c = layer_confidences(p, pose, rgb, mask, o);
  REQUIRE(c.size() == 1);
  // Window columns 20..30: one column of 11 differs by 0.3 (rows outside the
  // character do not count, so the top row is the same).
  CHECK(c[0](25, 20) == doctest::Approx(1.0 - 0.3 / 11).epsilon(1e-5));
  CHECK(c[0](25, 10) == doctest::Approx(1.0 - 0.3 / 11).epsilon(1e-5));
  // Columns 17..19 are character pixels the layer does not cover: difference 1.
  CHECK(c[0](22, 20) == doctest::Approx(8.0 / 11).epsilon(1e-5));
  // Only column 20 of layer a in the window, ten empty columns.
  CHECK(c[0](15, 20) == doctest::Approx(1.0 / 11).epsilon(1e-5));
  // No point of a within n: c = 0; and 0 on the background.
  CHECK(c[0](14, 20) == 0.f);
  CHECK(c[0](25, 5) == 0.f);
  // Columns 30..39 of the window 29..39 differ by 0.3.
  CHECK(c[0](34, 20) == doctest::Approx(1.0 - 3.0 / 11).epsilon(1e-5));
  // Columns 31..39 differ by 0.3, columns 40 and 41 are empty.
  CHECK(c[0](36, 20) == doctest::Approx(1.0 - (9 * 0.3 + 2) / 11).epsilon(1e-5));

  // The plain mean of docs/method.md §6 (no empties): fully confident up to n px out.
  o.empty_penalty = false;
  const std::vector<ImageF> plain = layer_confidences(p, pose, rgb, mask, o);
  CHECK(plain[0](22, 20) == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(plain[0](15, 20) == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(plain[0](14, 20) == 0.f);

  // Under a pose: the layer moved by (+3, +2) px, the frame drawn there;
  // points are compared where they land.
  Pose moved = pose;
  moved.layers[0][1] = 3;
  moved.layers[0][2] = 2;
  ImageF rgb2(60, 40, 3, 0.f);
  Mask mask2(60, 40, 1, 0);
  for (int y = 12; y < 32; ++y)
    for (int x = 15; x < 50; ++x) {
      mask2(x, y) = 255;
      for (int c2 = 0; c2 < 3; ++c2) rgb2(x, y, c2) = colour[static_cast<std::size_t>(c2)];
    }
  o.empty_penalty = true;
  const std::vector<ImageF> cm = layer_confidences(p, moved, rgb2, mask2, o);
  CHECK(cm[0](33, 22) == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(cm[0](24, 22) == doctest::Approx(7.0 / 11).epsilon(1e-5));  // columns 19..22 empty
  CHECK(cm[0](17, 22) == 0.f);
}

TEST_CASE("layer confidence: a point landing off the character has the maximum difference") {
  const std::array<float, 3> colour{0.5f, 0.5f, 0.5f};
  const Puppet p = flat_puppet(60, 40, 20, 10, 40, 30, colour);
  ImageF rgb(60, 40, 3, 0.5f);
  Mask mask(60, 40, 1, 0);
  // The character covers only the left half of the layer.
  for (int y = 10; y < 30; ++y)
    for (int x = 20; x < 30; ++x) mask(x, y) = 255;
  LayerSegmentationOptions o;
  o.window_sigma = 0;
  const std::vector<ImageF> c = layer_confidences(p, Pose::reference(p), rgb, mask, o);
  // At (27, 20): window columns 22..32, 8 on the character (difference 0),
  // 3 off it (difference 1).
  CHECK(c[0](27, 20) == doctest::Approx(8.0 / 11).epsilon(1e-5));
  CHECK(c[0](33, 20) == 0.f);  // background
}

TEST_CASE("layer confidence: the Gaussian-weighted window against a brute-force weighted mean") {
  // A rectangle of one colour moved by (+2, +1) px onto a frame of random
  // colours: every pixel's c against the definition computed here point by
  // point, the window's points (landing within n in x and y) and empties
  // each weighted by g(dx) g(dy), g(d) = exp(−d²/(2σ²)).
  const std::array<float, 3> colour{0.3f, 0.5f, 0.7f};
  const Puppet p = flat_puppet(50, 40, 14, 9, 33, 28, colour);
  Pose pose = Pose::reference(p);
  pose.layers[0][1] = 2;
  pose.layers[0][2] = 1;
  ImageF rgb(50, 40, 3, 0.f);
  Mask mask(50, 40, 1, 0);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (int y = 6; y < 34; ++y)
    for (int x = 8; x < 40; ++x) {
      mask(x, y) = 255;
      for (int c = 0; c < 3; ++c) rgb(x, y, c) = u(rng);
    }
  LayerSegmentationOptions o;
  REQUIRE(o.window_sigma > 0);  // the default
  const int n = o.window;
  const double sigma = o.window_sigma;
  const ImageF c = layer_confidences(p, pose, rgb, mask, o)[0];
  // Per target pixel: the difference of the point landing there, or of an empty.
  auto landed = [](int x, int y) { return x >= 16 && x < 35 && y >= 10 && y < 29; };
  auto difference = [&](int x, int y) {
    if (mask(x, y) < 128) return 1.0;  // off the character
    double e = 0;
    for (int k = 0; k < 3; ++k) e += (colour[static_cast<std::size_t>(k)] - rgb(x, y, k)) * (colour[static_cast<std::size_t>(k)] - rgb(x, y, k));
    return std::min(1.0, std::sqrt(e / 3.0));
  };
  double worst = 0;
  int inside = 0;
  for (int y = 0; y < 40; ++y)
    for (int x = 0; x < 50; ++x) {
      double s = 0, w = 0;
      for (int dy = -n; dy <= n; ++dy)
        for (int dx = -n; dx <= n; ++dx) {
          const int qx = x + dx, qy = y + dy;
          if (qx < 0 || qy < 0 || qx >= 50 || qy >= 40) continue;
          const double g = std::exp(-0.5 * (dx * dx + dy * dy) / (sigma * sigma));
          if (landed(qx, qy)) {
            s += g * difference(qx, qy);
            w += g;
          } else if (mask(qx, qy) >= 128) {  // an empty: difference 1
            s += g;
            w += g;
          }
        }
      bool reached = false;
      for (int dy = -n; dy <= n && !reached; ++dy)
        for (int dx = -n; dx <= n && !reached; ++dx) reached = landed(x + dx, y + dy);
      const double expected = mask(x, y) >= 128 && reached ? std::clamp(1.0 - s / w, 0.0, 1.0) : 0.0;
      worst = std::max(worst, std::abs(c(x, y) - expected));
      inside += expected > 0.05 && expected < 0.95;
    }
  CHECK(inside > 100);  // the random colours: many values strictly inside (0, 1)
  CHECK(worst < 1e-5);
  // The weight falls with the offset: two columns left of where the layer
  // lands, mostly empties nearby, the weighted c is below the plain mean.
  LayerSegmentationOptions plain = o;
  plain.window_sigma = 0;
  const ImageF cp = layer_confidences(p, pose, rgb, mask, plain)[0];
  CHECK(c(14, 18) > 0.f);
  CHECK(cp(14, 18) > c(14, 18));
}

// ---- Eq. 11 ---------------------------------------------------------------------

TEST_CASE("unary cost (Eq. 11): front layers discount the ones behind") {
  Mask mask(1, 1, 1, 255);
  std::vector<ImageF> c(3, ImageF(1, 1, 1, 0.f));
  c[0](0, 0) = 0.3f;
  c[1](0, 0) = 0.8f;
  c[2](0, 0) = 0.6f;
  const std::vector<int> order = {2, 0, 1};  // layer 2 nearest
  ImageF u = unary_costs(c, order, mask, 1.0);
  CHECK(u(0, 0, 2) == doctest::Approx(1 - 0.6));
  CHECK(u(0, 0, 0) == doctest::Approx(1 - (1 - 0.6) * 0.3));
  CHECK(u(0, 0, 1) == doctest::Approx(1 - (1 - std::min(1.0, 0.6 + 0.3)) * 0.8));
  u = unary_costs(c, order, mask, 2.0);
  CHECK(u(0, 0, 0) == doctest::Approx(2 * (1 - (1 - 0.6) * 0.3)));
  // The sum of the front confidences is clamped at 1: nothing is left behind.
  c[0](0, 0) = 0.9f;
  c[2](0, 0) = 0.9f;
  u = unary_costs(c, order, mask, 1.0);
  CHECK(u(0, 0, 1) == doctest::Approx(1.0));
  // Without the front priority (an ablation): 1 − c.
  u = unary_costs(c, order, mask, 1.0, false);
  CHECK(u(0, 0, 1) == doctest::Approx(1 - 0.8));
  // Background: 0.
  Mask bg(1, 1, 1, 0);
  CHECK(unary_costs(c, order, bg)(0, 0, 1) == 0.f);
}

// ---- Eq. 13 ----------------------------------------------------------------------

TEST_CASE("pairwise weight (Eq. 13) and the 3 px neighbourhood") {
  ImageF rgb(4, 4, 3, 0.2f);
  rgb(1, 2, 0) = 0.5f;
  rgb(1, 2, 2) = 0.6f;  // q - p colour: (0.3, 0, 0.4), squared 0.25
  ImageF contour(4, 4, 1, 0.f);
  contour(0, 0) = 0.3f;
  contour(1, 2) = 0.7f;
  LayerSegmentationOptions o;
  REQUIRE(o.w_pair == 7.0);
  REQUIRE(o.sigma_c == 0.5);
  REQUIRE(o.sigma_e == 1.0);
  REQUIRE(o.sigma_d == 1.0);
  REQUIRE(o.pair_radius == 3.0);
  const double expected = 7.0 * std::exp(-0.25 / 0.25) * std::exp(-5.0) * std::exp(-0.49);
  CHECK(pair_weight(rgb, contour, 0, 0, 1, 2, o) == doctest::Approx(expected).epsilon(1e-6));
  CHECK(pair_weight(rgb, contour, 1, 2, 0, 0, o) == doctest::Approx(expected).epsilon(1e-6));
  o.contour_aware = false;
  CHECK(pair_weight(rgb, contour, 0, 0, 1, 2, o) == doctest::Approx(7.0 * std::exp(-1.0 - 5.0)).epsilon(1e-6));
  // Flat colour, neighbours: w_pair e^{-1}.
  CHECK(pair_weight(rgb, contour, 2, 2, 3, 2, o) == doctest::Approx(7.0 * std::exp(-1.0)).epsilon(1e-6));
  // All pixels within 3 px: 28 neighbours, each pair once.
  CHECK(detail::segment::half_disc(3.0).size() == 14);
  CHECK(detail::segment::half_disc(1.0).size() == 2);
}

TEST_CASE("contour probability: high on outlines, zero on flat colour, scaled to [0, 1]") {
  // A light disc with a dark outline 3 px wide on a grey character.
  const int W = 80, H = 80;
  ImageF rgb(W, H, 3, 0.6f);
  Mask mask(W, H, 1, 255);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const double r = std::hypot(x - 40.0, y - 40.0);
      if (r < 20) {
        rgb(x, y, 0) = 0.95f;
        rgb(x, y, 1) = 0.8f;
        rgb(x, y, 2) = 0.6f;
      } else if (r < 23) {
        for (int c = 0; c < 3; ++c) rgb(x, y, c) = 0.1f;
      }
    }
  const ImageF C = contour_probability(rgb, mask);
  float lo = 1, hi = 0;
  for (float v : C.data) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  CHECK(lo >= 0.f);
  CHECK(hi == doctest::Approx(1.0f));
  double on = 0, flat = 0;
  int n_on = 0, n_flat = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const double r = std::hypot(x - 40.0, y - 40.0);
      if (r >= 19 && r <= 24) on += C(x, y), ++n_on;
      if (r < 12 || (r > 30 && x > 4 && y > 4 && x < W - 5 && y < H - 5)) flat += C(x, y), ++n_flat;
    }
  CHECK(on / n_on > 0.3);
  CHECK(flat / n_flat < 0.01);
  // A flat frame has no contour at all.
  const ImageF none = contour_probability(ImageF(W, H, 3, 0.5f), mask);
  for (float v : none.data) REQUIRE(v == 0.f);
}

// ---- the segmentation -------------------------------------------------------------

TEST_CASE("segment_layers: character pixels only, unreached pixels labelled, energy of Eq. 14") {
  const Puppet p = two_layers();
  const Pose pose = Pose::reference(p);
  const Rendering r = render(p, pose);
  ImageF rgb = r.color;
  Mask mask(p.width, p.height, 1, 0);
  for (std::size_t i = 0; i < mask.data.size(); ++i) mask.data[i] = r.alpha.data[i] >= 128 ? 255 : 0;
  // A blob of character pixels left of the back layer: its pixels more than
  // n = 5 px from it (x < 5) are reached by no layer.
  for (int y = 25; y < 35; ++y)
    for (int x = 0; x < 10; ++x) {
      mask(x, y) = 255;
      for (int c = 0; c < 3; ++c) rgb(x, y, c) = 0.9f;
    }
  const LayerSegmentation s = segment_layers(p, pose, rgb, mask);
  REQUIRE(s.labels.width == p.width);
  REQUIRE(s.front_to_back.size() == 2);
  CHECK(s.front_to_back[0] == 1);  // "front", depth 1, nearest
  CHECK(s.front_to_back[1] == 0);
  long wrong = 0, n = 0, far_wrong = 0;
  for (int y = 0; y < p.height; ++y)
    for (int x = 0; x < p.width; ++x) {
      if (mask(x, y) < 128) {
        REQUIRE(s.labels(x, y) == -1);
        continue;
      }
      REQUIRE(s.labels(x, y) >= 0);
      if (x < 4) {
        // Far from every layer: c = 0 for both, labelled by the nearest reached pixel.
        CHECK(s.confidence[0](x, y) == 0.f);
        CHECK(s.confidence[1](x, y) == 0.f);
        CHECK(s.labels(x, y) == 0);
      }
      if (r.layer(x, y) >= 0) {
        // Farther than n = 5 px from the boundary between the layers (the
        // reach of the window of Eq. 12), the layer the frame shows.
        bool near = false;
        for (int dy = -5; dy <= 5; ++dy)
          for (int dx = -5; dx <= 5; ++dx)
            near = near || (r.layer.contains(x + dx, y + dy) && r.layer(x + dx, y + dy) >= 0 &&
                            r.layer(x + dx, y + dy) != r.layer(x, y));
        ++n;
        wrong += s.labels(x, y) != r.layer(x, y);
        if (!near && s.labels(x, y) != r.layer(x, y)) {
          ++far_wrong;
          MESSAGE("mislabelled at (" << x << ", " << y << "): " << s.labels(x, y) << " instead of " << r.layer(x, y));
        }
      }
    }
  MESSAGE("two rectangles: " << wrong << " of " << n << " pixels mislabelled, all within 5 px of the boundary");
  CHECK(far_wrong == 0);
  CHECK(double(wrong) / n < 0.03);
  CHECK(s.character_pixels == static_cast<int>(std::count(mask.data.begin(), mask.data.end(), std::uint8_t(255))));
  // The energy reported is E of Eq. 14 for the labels, and the graph cut lowered it.
  CHECK(layer_energy(s, rgb, s.labels) == doctest::Approx(s.energy).epsilon(1e-6));
  CHECK(layer_energy(s, rgb, s.initial) == doctest::Approx(s.initial_energy).epsilon(1e-6));
  CHECK(s.energy <= s.initial_energy + 1e-9);
  // Bad input.
  CHECK_THROWS(segment_layers(p, pose, rgb, Mask(3, 3, 1, 255)));
  Pose bad = pose;
  bad.layers.pop_back();
  CHECK_THROWS(segment_layers(p, bad, rgb, mask));
}

TEST_CASE("segment_layers on generated characters at the true pose: IoU per layer") {
  for (const Case& c : cases()) {
    CAPTURE(c.name);
    const Puppet& p = *c.puppet;
    const LayerSegmentation s = segment_layers(p, c.pose, c.frame.rgb, c.frame.alpha);
    const Accuracy a = accuracy(c.frame.labels, s.labels);
    std::ostringstream msg;
    msg << c.name << ": pixel accuracy " << a.overall() << " (outlines " << a.on_outlines() << "), IoU:";
    double sum = 0;
    int big = 0, above = 0;
    for (int l = 0; l < p.layer_count(); ++l) {
      long area = 0;
      const double v = iou(c.frame.labels, s.labels, l, &area);
      msg << " " << p.layers[static_cast<std::size_t>(l)].name << " " << v << " [" << area << " px]";
      if (area >= 1000) {
        CHECK(v > 0.9);
        sum += v;
        ++big;
        above += v >= 0.97;
      }
    }
    msg << "; mean over layers of >= 1000 px " << sum / big << ", " << above << " of " << big << " >= 0.97";
    MESSAGE(msg.str());
    CHECK(a.overall() > 0.97);
    CHECK(sum / big > 0.95);
    // Background stays background; every character pixel is labelled.
    for (std::size_t i = 0; i < s.labels.data.size(); ++i)
      REQUIRE((s.labels.data[i] >= 0) == (c.frame.alpha.data[i] >= 128));
    CHECK(s.energy <= s.initial_energy + 1e-9);
  }
}

TEST_CASE("segment_layers: the narrow band and the label restriction hardly change the result") {
  const Case& c = cases()[0];
  const LayerSegmentation banded = segment_layers(*c.puppet, c.pose, c.frame.rgb, c.frame.alpha);
  LayerSegmentationOptions o;
  o.narrow_band = false;
  const LayerSegmentation no_band = segment_layers(*c.puppet, c.pose, c.frame.rgb, c.frame.alpha, o);
  o.restrict_labels = false;
  const LayerSegmentation everything = segment_layers(*c.puppet, c.pose, c.frame.rgb, c.frame.alpha, o);
  CHECK(no_band.free_pixels == no_band.character_pixels);
  CHECK(banded.free_pixels < banded.character_pixels / 2);
  auto differ = [](const LayerSegmentation& a, const LayerSegmentation& b) {
    long n = 0;
    for (std::size_t i = 0; i < a.labels.data.size(); ++i) n += a.labels.data[i] != b.labels.data[i];
    return n;
  };
  MESSAGE(c.name << ": band " << banded.free_pixels << " of " << banded.character_pixels << " pixels free, E "
                 << banded.energy << "; every pixel free " << no_band.energy << " (" << differ(banded, no_band)
                 << " labels differ); and every label allowed " << everything.energy << " ("
                 << differ(banded, everything) << " labels differ)");
  CHECK(double(differ(banded, no_band)) / banded.character_pixels < 0.001);
  CHECK(banded.energy == doctest::Approx(no_band.energy).epsilon(0.002));
  // The label restriction is a speed choice: a pixel may not take a layer
  // that neither reaches it nor starts within band_radius (measured: 0.45% of
  // the labels and 0.5% of the energy).
  CHECK(double(differ(banded, everything)) / banded.character_pixels < 0.006);
  CHECK(everything.energy <= banded.energy * 1.001);
  CHECK(everything.energy >= banded.energy * 0.97);
}

TEST_CASE("segment_layers: the effect of each term") {
  // Per variant: accuracy summed over the cases, at the true pose and at a
  // perturbed pose (every layer off by up to ±3 px and ±2°).
  struct Variant {
    const char* name;
    LayerSegmentationOptions options;
    Accuracy truth, perturbed;
  };
  std::vector<Variant> v(5);
  v[0].name = "full";
  v[1].name = "without the pairwise term (w_pair = 0)";
  v[1].options.w_pair = 0;
  v[2].name = "without the contour factor of Eq. 13";
  v[2].options.contour_aware = false;
  v[3].name = "without the front priority of Eq. 11";
  v[3].options.front_priority = false;
  v[4].name = "without the empty penalty (the plain mean)";
  v[4].options.empty_penalty = false;
  for (const std::size_t k : {0, 1, 3}) {
    const Case& c = cases()[k];
    const Pose off = perturbed(*c.puppet, c.pose, 7, 3.0, 2.0 * 3.14159265358979 / 180);
    for (Variant& x : v) {
      x.truth.add(accuracy(c.frame.labels, segment_layers(*c.puppet, c.pose, c.frame.rgb, c.frame.alpha, x.options).labels));
      if (&x - &v[0] < 3)
        x.perturbed.add(accuracy(c.frame.labels, segment_layers(*c.puppet, off, c.frame.rgb, c.frame.alpha, x.options).labels));
    }
  }
  for (std::size_t k = 0; k < v.size(); ++k) {
    std::ostringstream msg;
    msg << v[k].name << ": true pose " << v[k].truth.overall() << " (outlines " << v[k].truth.on_outlines() << ")";
    if (k < 3) msg << ", perturbed pose " << v[k].perturbed.overall() << " (outlines " << v[k].perturbed.on_outlines() << ")";
    MESSAGE(msg.str());
  }
  // The pairwise term puts the label boundaries on the outlines when the
  // registration is off.
  CHECK(v[0].perturbed.on_outlines() > v[1].perturbed.on_outlines() + 0.03);
  CHECK(v[0].perturbed.overall() > v[1].perturbed.overall());
  // The front priority resolves where layers overlap. (With the plain window
  // it gained most on the outlines, 0.87 against 0.73; with the Gaussian
  // weight the outlines are about even, 0.90 against 0.92, and it gains
  // inside, where the layers overlap widely.)
  CHECK(v[0].truth.overall() > v[3].truth.overall() + 0.005);
  // Without the empties a layer is confident n px outside itself.
  CHECK(v[0].truth.overall() > v[4].truth.overall() + 0.05);
  // The contour factor moves labels on the outlines (reported above; on these
  // characters it does not improve them).
  CHECK(v[2].truth.wrong != v[0].truth.wrong);
}

TEST_CASE("segment_layers: a 300×400 frame with 8 layers (time reported, measured in bench_segment)") {
  const Case& c = cases()[3];
  REQUIRE(c.puppet->layer_count() == 8);
  REQUIRE(c.frame.rgb.width == 300);
  REQUIRE(c.frame.rgb.height == 400);
  const int threads = cv::getNumThreads();
  cv::setNumThreads(1);  // one core
  double best = 1e9, wall = 0;
  LayerSegmentation s;
  for (int rep = 0; rep < 3; ++rep) {
    const std::clock_t t = std::clock();
    s = segment_layers(*c.puppet, c.pose, c.frame.rgb, c.frame.alpha);
    const double cpu = cpu_seconds(t);
    if (cpu < best) best = cpu, wall = s.seconds;
  }
  cv::setNumThreads(threads);
  MESSAGE(c.name << ": segmentation " << best * 1e3 << " ms CPU (wall " << wall * 1e3 << " ms: terms "
                 << s.seconds_terms * 1e3 << ", graph " << s.seconds_graph * 1e3 << ", cut " << s.seconds_cut * 1e3
                 << "), " << s.character_pixels << " character pixels, " << s.free_pixels << " free, "
                 << s.graph_nodes << " nodes, " << s.graph_edges << " edges, " << s.moves << " moves");
  // Speed is measured in bench/, never asserted here (a loaded machine is slow).
  CHECK(s.character_pixels > 0);
  CHECK(s.moves > 0);
}

TEST_CASE("segment_layers: w_pair decides the thin slivers of the layers behind") {
  // A layer behind shows, beside the one in front, slivers a few px wide that
  // hold little but its outline, of the outline colour of the front layer: no
  // colour edge or contour makes the cut between them cheap (Eq. 13), and at
  // w_pair = 7 (docs/method.md §6) a cut through flat colour costs about 5 a pixel of
  // its length while the unary (Eq. 11) gains at most w_unary = 1 a pixel of
  // the sliver, so the front layer takes them. A weaker pairwise term keeps
  // them at the true pose and loses the outlines when the pose is off.
  struct Score {
    double smallest = 1;  // the lowest IoU of the layers of 100 to 1000 true pixels
    Accuracy truth, perturbed;
  };
  auto score = [](double w_pair) {
    Score s;
    LayerSegmentationOptions o;
    o.w_pair = w_pair;
    for (const Case& c : cases()) {
      const LayerSegmentation seg = segment_layers(*c.puppet, c.pose, c.frame.rgb, c.frame.alpha, o);
      s.truth.add(accuracy(c.frame.labels, seg.labels));
      for (int l = 0; l < c.puppet->layer_count(); ++l) {
        long area = 0;
        const double v = iou(c.frame.labels, seg.labels, l, &area);
        if (area >= 100 && area < 1000) s.smallest = std::min(s.smallest, v);
      }
      const Pose off = perturbed(*c.puppet, c.pose, 7, 3.0, 2.0 * 3.14159265358979 / 180);
      s.perturbed.add(accuracy(c.frame.labels, segment_layers(*c.puppet, off, c.frame.rgb, c.frame.alpha, o).labels));
    }
    return s;
  };
  const Score spec = score(7.0), weak = score(1.0);
  MESSAGE("w_pair 7: smallest layers' IoU >= " << spec.smallest << ", true pose " << spec.truth.overall()
                                               << " (outlines " << spec.truth.on_outlines() << "), perturbed "
                                               << spec.perturbed.overall() << " (outlines "
                                               << spec.perturbed.on_outlines() << ")");
  MESSAGE("w_pair 1: smallest layers' IoU >= " << weak.smallest << ", true pose " << weak.truth.overall()
                                               << " (outlines " << weak.truth.on_outlines() << "), perturbed "
                                               << weak.perturbed.overall() << " (outlines "
                                               << weak.perturbed.on_outlines() << ")");
  CHECK(spec.smallest < 0.9);
  CHECK(weak.smallest > spec.smallest + 0.05);
  CHECK(weak.truth.on_outlines() > spec.truth.on_outlines());
  CHECK(spec.perturbed.on_outlines() > weak.perturbed.on_outlines());
}
