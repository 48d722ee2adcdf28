// Texture completion (docs/method.md §7.7, fit/texture_completion.hpp) against ground
// truth: a layer of the handed-over puppet lacks part of its drawing; a frame
// shows it; the missing reference pixels it shows get its colours, nothing
// already textured changes, and a second pass adds nothing.
#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/fit/texture_completion.hpp>
#include <lpuppet/model/build.hpp>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>
#include <string>
#include <vector>

#include "../support/fit_truth.hpp"

using namespace lpuppet;

namespace {

struct CutPuppet {
  GeneratedCharacter gc;  // its truth keeps the whole drawing
  Puppet puppet;          // built, layer `layer` without its erased pixels
  int layer = -1;
  Mask erased;            // reference frame: the erased pixels of `layer`
  long erased_count = 0;
};

/// An articulated character whose left leg lost the bottom `rows` rows of its
/// drawing in the puppet handed over (alpha cleared, texture set to what lies
/// outside the drawing), within the transparent margin of its mesh.
CutPuppet cut_leg(std::uint64_t seed, int rows) {
  CutPuppet c;
  c.gc = make_character(CharacterKind::articulated, seed);
  Puppet p = c.gc.puppet;
  c.layer = p.find_layer("leg_l");
  REQUIRE(c.layer >= 0);
  Layer& l = p.layers[c.layer];
  int y1 = -1;
  for (int y = 0; y < l.alpha.height; ++y)
    for (int x = 0; x < l.alpha.width; ++x)
      if (opaque(l.alpha, x, y)) y1 = std::max(y1, y);
  REQUIRE(y1 > rows);
  // What the generator puts outside a layer's drawing (the outline colour).
  int ox = 0, oy = 0;
  while (opaque(l.alpha, ox, oy)) ++ox;
  const std::vector<float> outside(l.texture.pixel(ox, oy), l.texture.pixel(ox, oy) + 3);
  c.erased = Mask(l.alpha.width, l.alpha.height, 1, 0);
  for (int y = y1 - rows + 1; y <= y1; ++y)
    for (int x = 0; x < l.alpha.width; ++x) {
      if (l.alpha(x, y) == 0) continue;  // soft edge pixels are erased too
      if (opaque(l.alpha, x, y)) c.erased(x, y) = 255, ++c.erased_count;
      l.alpha(x, y) = 0;
      for (int k = 0; k < 3; ++k) l.texture(x, y, k) = outside[static_cast<std::size_t>(k)];
    }
  build_puppet(p);
  p.centroid = c.gc.truth.centroid;  // one Pose means the same on both
  c.puppet = std::move(p);
  return c;
}

/// A CaptureResult at a known pose, as capture_pose would give it for a
/// perfect fit: the true labels, the puppet rendered at the pose.
CaptureResult known_fit(const Puppet& puppet, const Pose& pose, const TruthFrame& f) {
  CaptureResult r;
  r.pose = pose;
  r.labels = f.labels;
  r.rendering = render(puppet, pose, RenderOptions{f.rgb.width, f.rgb.height});
  r.correspondence = labelled_correspondence(puppet, pose, f.labels);
  return r;
}

struct Completion {
  long visible = 0;    // erased pixels visible in the frame
  long completed = 0;  // of those, textured after completion
  long elsewhere = 0;  // textured pixels of the cut layer that were not erased (must be 0)
  double color_diff = 0;  // mean abs difference to the truth's texture over the completed erased pixels
};

Completion measure(const CutPuppet& c, const Layer& after, const TruthFrame& f) {
  Completion m;
  const Layer& before = c.puppet.layers[c.layer];
  const Layer& truth = c.gc.truth.layers[c.layer];
  long n = 0;
  for (int y = 0; y < after.alpha.height; ++y)
    for (int x = 0; x < after.alpha.width; ++x) {
      const bool now = after.textured(x, y) != 0, was = before.textured(x, y) != 0;
      if (!c.erased(x, y)) {
        m.elsewhere += now && !was;
        continue;
      }
      const bool visible = f.validity(c.layer, x, y) == TruthValidity::visible;
      m.visible += visible;
      m.completed += visible && now;
      if (!now) continue;
      for (int k = 0; k < 3; ++k) m.color_diff += std::abs(after.texture(x, y, k) - truth.texture(x, y, k));
      n += 3;
    }
  m.color_diff /= std::max<long>(1, n);
  return m;
}

/// Nothing that was textured before changed, nor any alpha; untouched texels kept their colour.
void check_only_new_texels(const Puppet& before, const Puppet& after) {
  REQUIRE(before.layer_count() == after.layer_count());
  for (int l = 0; l < before.layer_count(); ++l) {
    const Layer& a = before.layers[l];
    const Layer& b = after.layers[l];
    CAPTURE(a.name);
    CHECK(a.alpha.data == b.alpha.data);
    long changed_textured = 0, changed_untouched = 0, lost = 0;
    for (int y = 0; y < a.alpha.height; ++y)
      for (int x = 0; x < a.alpha.width; ++x) {
        bool same = true;
        for (int k = 0; k < 3; ++k) same = same && a.texture(x, y, k) == b.texture(x, y, k);
        if (a.textured(x, y)) {
          changed_textured += !same;
          lost += b.textured(x, y) == 0;
        } else if (!b.textured(x, y)) {
          changed_untouched += !same;
        }
      }
    CHECK(changed_textured == 0);
    CHECK(lost == 0);
    CHECK(changed_untouched == 0);
  }
}

long newly_textured(const Layer& before, const Layer& after) {
  long n = 0;
  for (std::size_t i = 0; i < before.textured.data.size(); ++i) n += !before.textured.data[i] && after.textured.data[i];
  return n;
}

}  // namespace

TEST_CASE("complete_texture at the true pose: the erased pixels the frame shows get the truth's colours") {
  const CutPuppet c = cut_leg(7, 6);
  REQUIRE(c.erased_count > 50);
  std::mt19937_64 rng(3);
  PoseRanges r;
  r.limb = 20.0 * 3.14159265358979 / 180;
  r.body_rotation = 5.0 * 3.14159265358979 / 180;
  r.translation = 10;
  r.scale_min = r.scale_max = 1.0;
  const Pose pose = random_pose(c.gc.truth, rng, r);
  const TruthFrame f = render_truth(c.gc.truth, pose);  // validity about the truth's whole drawing
  const TargetFrame frame = test::target_of(f);
  const CaptureResult fit = known_fit(c.puppet, pose, f);

  Puppet p = c.puppet;
  const std::vector<long> added = complete_texture(p, fit, frame);
  REQUIRE(added.size() == p.layers.size());
  const Completion m = measure(c, p.layers[c.layer], f);
  long others = 0;
  for (int l = 0; l < p.layer_count(); ++l) {
    CHECK(added[l] == newly_textured(c.puppet.layers[l], p.layers[l]));
    if (l != c.layer) others += added[l];
  }
  MESSAGE("erased " << c.erased_count << " px of " << p.layers[c.layer].name << ", " << m.visible
                    << " visible in the frame; completed " << m.completed << " of them (" << added[c.layer]
                    << " texels in all, " << m.elsewhere << " not erased), mean colour difference " << m.color_diff << "; other layers " << others
                    << " texels");
  CHECK(m.visible > 50);
  CHECK(double(m.completed) >= 0.8 * double(m.visible));
  CHECK(m.color_diff < 0.1);
  CHECK(m.elsewhere <= 10);  // next to nothing but the erased pixels is completed
  CHECK(others <= 10);
  check_only_new_texels(c.puppet, p);

  SUBCASE("a second pass adds nothing") {
    Puppet q = p;
    const std::vector<long> again = complete_texture(q, fit, frame);
    for (long n : again) CHECK(n == 0);
    for (int l = 0; l < q.layer_count(); ++l) {
      CHECK(q.layers[l].texture.data == p.layers[l].texture.data);
      CHECK(q.layers[l].textured.data == p.layers[l].textured.data);
    }
  }
  SUBCASE("a result of another size or pose changes nothing") {
    Puppet q = c.puppet;
    CaptureResult bad = fit;
    bad.labels = LabelImage(f.rgb.width - 1, f.rgb.height, 1, -1);
    for (long n : complete_texture(q, bad, frame)) CHECK(n == 0);
    bad = fit;
    bad.pose.layers.pop_back();
    for (long n : complete_texture(q, bad, frame)) CHECK(n == 0);
    check_only_new_texels(c.puppet, q);
    for (int l = 0; l < q.layer_count(); ++l) CHECK(q.layers[l].textured.data == c.puppet.layers[l].textured.data);
  }
}

TEST_CASE("complete_texture after capture_pose of the cut puppet") {
  const CutPuppet c = cut_leg(7, 6);
  std::mt19937_64 rng(3);
  PoseRanges r;
  r.limb = 20.0 * 3.14159265358979 / 180;
  r.body_rotation = 5.0 * 3.14159265358979 / 180;
  r.translation = 10;
  r.scale_min = r.scale_max = 1.0;
  const Pose pose = random_pose(c.gc.truth, rng, r);
  const TruthFrame f = render_truth(c.gc.truth, pose);
  const TargetFrame frame = test::target_of(f);
  const CaptureResult fit = capture_pose(c.puppet, Pose::reference(c.puppet), frame);
  Puppet p = c.puppet;
  const std::vector<long> added = complete_texture(p, fit, frame);
  const Completion m = measure(c, p.layers[c.layer], f);
  long others = 0;
  for (int l = 0; l < p.layer_count(); ++l)
    if (l != c.layer) others += added[l];
  MESSAGE("after capture_pose (confidence " << fit.confidence << "): " << m.completed << " of " << m.visible
                                            << " visible erased px completed, mean colour difference " << m.color_diff
                                            << "; " << added[c.layer] << " texels of the cut layer, " << others
                                            << " of the others");
  CHECK(double(m.completed) >= 0.5 * double(m.visible));
  CHECK(m.color_diff < 0.1);
  check_only_new_texels(c.puppet, p);
  Puppet q = p;
  for (long n : complete_texture(q, fit, frame)) CHECK(n == 0);
}
