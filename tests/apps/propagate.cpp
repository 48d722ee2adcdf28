// Edit propagation (apps/propagate.hpp, docs/method.md §9, paper Figures 1 and 17) on
// drawings rendered from a generated character's true model, with the poses a
// fit would give (a little off) and labels that follow the drawing: a
// recoloured layer shows its new colour inside its labels and over most of
// them, and every pixel outside them is the drawing's; a grown layer covers
// more, a shrunk one uncovers what lies behind it.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <lpuppet/apps/propagate.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <vector>

#include "../support/hand_puppet.hpp"
#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

const float kMagenta[3] = {1.f, 0.f, 1.f};

bool magenta(const ImageF& img, int x, int y) {
  for (int c = 0; c < 3; ++c)
    if (std::abs(img(x, y, c) - kMagenta[c]) > 0.1f) return false;
  return true;
}

/// The layer repainted magenta; its shape grown (> 0) or shrunk (< 0) by `by` pixels.
LayerEdit repaint(const Puppet& p, int layer, int by = 0) {
  LayerEdit e;
  e.layer = layer;
  e.texture = ImageF(p.width, p.height, 3);
  for (std::size_t i = 0; i < e.texture.data.size(); ++i) e.texture.data[i] = kMagenta[i % 3];
  e.alpha = p.layers[layer].alpha;
  if (by != 0) {
    cv::Mat a = to_cv(e.alpha), out;
    const cv::Mat disc = cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * std::abs(by) + 1, 2 * std::abs(by) + 1));
    if (by > 0)
      cv::dilate(a, out, disc);
    else
      cv::erode(a, out, disc);
    e.alpha = from_cv<std::uint8_t>(out);
  }
  return e;
}

struct Frame {
  TruthFrame truth;
  Pose fitted;  ///< the true pose a little off, as a fit leaves it
};

std::vector<Frame> frames_of(const GeneratedCharacter& gc, std::uint64_t seed, int n) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<Frame> out;
  for (const Pose& p : random_sequence(gc.truth, seed, n)) {
    Frame f{render_truth(gc.truth, p, &gc.puppet), p};
    for (Eigen::VectorXd& q : f.fitted.layers)
      for (Eigen::Index k = 0; k < q.size(); ++k) q[k] += (k % 3 == 0 ? 0.005 : 0.4) * g(rng);
    out.push_back(std::move(f));
  }
  return out;
}

}  // namespace

TEST_CASE("a recoloured layer: its new colour inside its labels and over most of them, the rest the drawing") {
  for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::mixed}) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const GeneratedCharacter& gc = test::character(kind, 3);
    const Puppet& puppet = test::built(kind, 3);
    for (const char* name : {"arm_l", "torso"}) {
      CAPTURE(name);
      const int L = puppet.find_layer(name);
      REQUIRE(L >= 0);
      const EditPropagator propagate(puppet, {repaint(puppet, L)});
      for (const Frame& f : frames_of(gc, 4, 2)) {
        const TruthFrame& t = f.truth;
        const PropagatedFrame out = propagate(f.fitted, t.labels, t.rgb, &t.alpha);
        long shown = 0, inside = 0, labelled = 0, other_changed = 0;
        for (int y = 0; y < t.rgb.height; ++y)
          for (int x = 0; x < t.rgb.width; ++x) {
            const bool in = t.labels(x, y) == L, m = magenta(out.rgb, x, y);
            labelled += in;
            shown += m;
            inside += m && in;
            if (!in) {
              bool same = out.alpha(x, y) == t.alpha(x, y);
              for (int c = 0; c < 3; ++c) same = same && out.rgb(x, y, c) == t.rgb(x, y, c);
              other_changed += !same;
            }
          }
        REQUIRE(labelled > 100);
        CHECK(double(inside) / double(shown) >= 0.9);
        CHECK(double(inside) / double(labelled) >= 0.8);
        CHECK(other_changed == 0);
        CHECK(out.counts.grown == 0);
      }
    }
  }
}

TEST_CASE("a grown layer covers more than its labels, a shrunk one uncovers what lies behind it") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, 3);
  const Puppet& puppet = test::built(CharacterKind::articulated, 3);
  const int L = puppet.find_layer("arm_l");
  const EditPropagator grow(puppet, {repaint(puppet, L, 4)}), shrink(puppet, {repaint(puppet, L, -4)});
  const EditPropagator same(puppet, {repaint(puppet, L)});
  for (const Frame& f : frames_of(gc, 5, 2)) {
    const TruthFrame& t = f.truth;
    const PropagatedFrame g = grow(f.fitted, t.labels, t.rgb, &t.alpha), s = shrink(f.fitted, t.labels, t.rgb, &t.alpha);
    const PropagatedFrame r = same(f.fitted, t.labels, t.rgb, &t.alpha);
    long grown = 0, uncovered = 0, far_changed = 0;
    // Distance to the layer's labels, to bound where the grown layer may reach.
    cv::Mat not_l(t.rgb.height, t.rgb.width, CV_8U), dist;
    for (int y = 0; y < t.rgb.height; ++y)
      for (int x = 0; x < t.rgb.width; ++x) not_l.at<std::uint8_t>(y, x) = t.labels(x, y) == L ? 0 : 255;
    cv::distanceTransform(not_l, dist, cv::DIST_L2, 3);
    for (int y = 0; y < t.rgb.height; ++y)
      for (int x = 0; x < t.rgb.width; ++x) {
        const bool in = t.labels(x, y) == L;
        if (!in && magenta(g.rgb, x, y)) ++grown;
        if (in && magenta(r.rgb, x, y) && !magenta(s.rgb, x, y)) ++uncovered;
        bool changed = g.alpha(x, y) != t.alpha(x, y);
        for (int c = 0; c < 3; ++c) changed = changed || g.rgb(x, y, c) != t.rgb(x, y, c);
        if (changed && !in && dist.at<float>(y, x) > 4 + PropagateOptions{}.max_gap + 1) ++far_changed;
      }
    MESSAGE("grown " << g.counts.grown << ", filled " << g.counts.filled << "; uncovered " << s.counts.uncovered);
    CHECK(grown > 50);
    CHECK(g.counts.grown > 50);
    CHECK(far_changed == 0);  // a 4 px growth, and the gaps it may fill
    CHECK(uncovered > 50);
    CHECK(s.counts.uncovered > 50);
  }
}

TEST_CASE("the gap a grown layer would open at its hinge is filled from it (paper section 7)") {
  // Two cut-outs touching side by side; the front one ("flap") hinged to the
  // other at their common bottom corner. The edit widens the flap 3 px onto
  // the base; turning the flap opens a wedge of background between them.
  const int W = 130, H = 80;
  Puppet p;
  p.width = W;
  p.height = H;
  p.layers.push_back(test::rect_layer("base", W, H, 10, 20, 60, 60, 2, {Vec2d(35, 40)}));
  p.layers.push_back(test::rect_layer("flap", W, H, 60, 20, 100, 60, 1, {Vec2d(80, 40)}, 6));
  p.layers[1].parent = 0;
  p.layers[1].joints.push_back({Vec2d(59.5, 59.5), JointType::hinge});
  p.centroid = opaque_centroid(p);
  Pose pose = Pose::reference(p);
  const double theta = 0.3;  // clockwise on screen: the flap's top leans away from the base
  const Vec2d j = p.layers[1].joints[0].at, h = p.layers[1].handles[0];
  const Vec2d t = j - h - rotate<double>(theta, j - h);
  pose.layers[1] << theta, t.x(), t.y();
  const Rendering drawing = render(p, pose);
  LayerEdit wider = repaint(p, 1);
  for (int y = 20; y < 60; ++y)
    for (int x = 57; x < 60; ++x) wider.alpha(x, y) = 255;
  const PropagatedFrame out = propagate_edits(p, {wider}, pose, drawing.layer, drawing.color, &drawing.alpha);
  PropagateOptions no_gaps;
  no_gaps.max_gap = no_gaps.gap;
  const PropagatedFrame without = propagate_edits(p, {wider}, pose, drawing.layer, drawing.color, &drawing.alpha, no_gaps);
  MESSAGE("filled " << out.counts.filled << " (without the gaps: " << without.counts.filled << ")");
  CHECK(without.counts.filled == 0);
  CHECK(out.counts.filled > 20);
  long wedge = 0, other_changed = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const bool changed = out.alpha(x, y) != without.alpha(x, y) || out.rgb(x, y, 1) != without.rgb(x, y, 1);
      if (!changed) continue;
      if (drawing.layer(x, y) < 0 && magenta(out.rgb, x, y) && out.alpha(x, y) == 255)
        ++wedge;  // background between the two, now the flap's colour
      else
        ++other_changed;
    }
  CHECK(wedge == out.counts.filled);
  CHECK(other_changed == 0);
}

TEST_CASE("an RGB drawing: what an edit leaves shows the background colour") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, 3);
  const Puppet& puppet = test::built(CharacterKind::articulated, 3);
  const int L = puppet.find_layer("head");
  PropagateOptions o;
  o.background = {0.f, 1.f, 0.f};
  LayerEdit gone = repaint(puppet, L);
  gone.alpha.fill(0);  // the head erased
  const Frame f = frames_of(gc, 6, 1).front();
  ImageF on_white = f.truth.rgb;  // the drawing over white, without alpha
  for (int y = 0; y < on_white.height; ++y)
    for (int x = 0; x < on_white.width; ++x)
      for (int c = 0; c < 3; ++c) {
        const float a = f.truth.alpha(x, y) / 255.f;
        on_white(x, y, c) = a * on_white(x, y, c) + (1 - a);
      }
  const PropagatedFrame out = propagate_edits(puppet, {gone}, f.fitted, f.truth.labels, on_white, nullptr, o);
  long green = 0, labelled = 0;
  for (int y = 0; y < on_white.height; ++y)
    for (int x = 0; x < on_white.width; ++x) {
      CHECK(out.alpha(x, y) == 255);
      if (f.truth.labels(x, y) != L) continue;
      ++labelled;
      green += out.rgb(x, y, 0) < 0.05f && out.rgb(x, y, 1) > 0.95f && out.rgb(x, y, 2) < 0.05f;
    }
  CHECK(double(green) / double(labelled) > 0.5);  // the rest: the torso behind the head, where it reaches
}

TEST_CASE("bad edits and frames are refused with a clear message") {
  const Puppet& puppet = test::built(CharacterKind::articulated, 3);
  const int L = puppet.find_layer("arm_l");
  LayerEdit small = repaint(puppet, L);
  small.texture = ImageF(10, 10, 3);
  CHECK_THROWS_WITH_AS(EditPropagator(puppet, {small}), doctest::Contains("is 10x10"), Error);
  CHECK_THROWS_WITH_AS(EditPropagator(puppet, {repaint(puppet, L), repaint(puppet, L)}), doctest::Contains("edited twice"), Error);
  CHECK_THROWS_WITH_AS(EditPropagator(puppet, {}), doctest::Contains("no edit"), Error);
  const EditPropagator p(puppet, {repaint(puppet, L)});
  const Pose pose = Pose::reference(puppet);
  const ImageF rgb(puppet.width, puppet.height, 3, 1.f);
  const Mask alpha(puppet.width, puppet.height, 1, 255);
  CHECK_THROWS_WITH_AS(p(pose, LabelImage(5, 5, 1, -1), rgb, &alpha), doctest::Contains("the labels are 5x5"), Error);
  LabelImage labels(puppet.width, puppet.height, 1, -1);
  labels(3, 3) = 40;
  CHECK_THROWS_WITH_AS(p(pose, labels, rgb, &alpha), doctest::Contains("name layer 40"), Error);
  Pose wrong = pose;
  wrong.layers.pop_back();
  CHECK_THROWS_WITH_AS(p(wrong, LabelImage(puppet.width, puppet.height, 1, -1), rgb, &alpha), doctest::Contains("does not fit"), Error);
}
