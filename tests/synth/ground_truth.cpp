#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>

#include "cache.hpp"

using namespace lpuppet;
using test::character;

namespace {

std::string temp_path(const std::string& name) {
#ifdef LPUPPET_TEST_TMP
  std::filesystem::create_directories(LPUPPET_TEST_TMP);
  return std::string(LPUPPET_TEST_TMP) + "/synth_" + name;
#else
  return "/tmp/lpuppet_synth_" + name;
#endif
}

}  // namespace

TEST_CASE("ground truth: reference pixels land where the target shows them") {
  for (CharacterKind kind : all_character_kinds()) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const GeneratedCharacter& ch = character(kind, 0);
    const Puppet& t = ch.truth;
    const std::vector<Pose> poses = random_sequence(t, 3, 2);
    for (const Pose& pose : poses) {
      const TruthFrame f = render_truth(t, pose, &ch.puppet);
      REQUIRE(f.location.size() == t.layers.size());
      CHECK(f.rgb.width == 300);
      CHECK(f.labels.height == 400);
      long visible = 0, far = 0, off_colour = 0, inside = 0, opaque_px = 0;
      long bad_absent = 0;  // broken invariants
      long hidden = 0, wrongly_hidden = 0;
      double sum = 0;
      for (int l = 0; l < t.layer_count(); ++l) {
        const ImageF& loc = f.location[l];
        const Layer& P = ch.puppet.layers[l];
        for (int y = 0; y < loc.height; ++y)
          for (int x = 0; x < loc.width; ++x) {
            const TruthValidity v = f.validity(l, x, y);
            // Validity 0 exactly off the fitted puppet's opaque pixels.
            if (!opaque(P.alpha, x, y)) {
              bad_absent += v != TruthValidity::absent;
              continue;
            }
            ++opaque_px;
            const double px = loc(x, y, 0), py = loc(x, y, 1);
            if (!std::isfinite(px)) {
              ++bad_absent;
              continue;
            }
            inside += px > -0.5 && py > -0.5 && px < 299.5 && py < 399.5;
            if (v == TruthValidity::hidden) {
              // Hidden: off the frame, or the target shows a nearer layer (or
              // this one folded over itself) there, up to edge rounding.
              const int ix = static_cast<int>(std::lround(px)), iy = static_cast<int>(std::lround(py));
              if (!f.labels.contains(ix, iy)) continue;
              ++hidden;
              const int shown = f.labels(ix, iy);
              wrongly_hidden += !(shown == l || (shown >= 0 && t.layers[shown].depth < t.layers[l].depth));
              continue;
            }
            if (v != TruthValidity::visible) continue;
            ++visible;
            const int ix = static_cast<int>(std::lround(px)), iy = static_cast<int>(std::lround(py));
            bad_absent += f.labels(ix, iy) != l;
            const double d = std::hypot(f.reference(ix, iy, 0) - x, f.reference(ix, iy, 1) - y);
            sum += d;
            far += d > 1.0;
            double cd = 0;
            for (int c = 0; c < 3; ++c) cd = std::max(cd, double(std::abs(f.rgb(ix, iy, c) - P.texture(x, y, c))));
            off_colour += cd > 0.25;
          }
      }
      CHECK(bad_absent == 0);
      REQUIRE(visible > 3000);
      CHECK(sum / visible < 0.5);
      CHECK(far < 0.01 * visible);
      CHECK(off_colour < 0.05 * visible);
      CHECK(inside > 0.97 * opaque_px);
      CHECK(wrongly_hidden <= 0.05 * hidden + 20);  // the character stays (mostly) in the frame
      // Conversely, a target pixel showing layer l maps back to a visible reference pixel.
      long shown = 0, unmatched = 0;
      for (int y = 0; y < 400; ++y)
        for (int x = 0; x < 300; ++x) {
          const int l = f.labels(x, y);
          if (l < 0) continue;
          const int rx = static_cast<int>(std::lround(f.reference(x, y, 0))),
                    ry = static_cast<int>(std::lround(f.reference(x, y, 1)));
          if (!opaque(ch.puppet.layers[l].alpha, rx, ry)) continue;  // revealed, or an antialiased edge
          ++shown;
          unmatched += f.validity(l, rx, ry) != TruthValidity::visible;
        }
      CHECK(unmatched < 0.05 * shown);
      CHECK(f.alpha.data.size() == 300u * 400u);
      CHECK(f.pose.layers.size() == pose.layers.size());
    }
  }
}

TEST_CASE("ground truth: rigid layers of the puppet move exactly as the truth says") {
  const GeneratedCharacter& ch = character(CharacterKind::articulated, 0);
  const Puppet& p = test::built(CharacterKind::articulated, 0);
  std::mt19937_64 rng(3);
  const Pose pose = random_pose(ch.truth, rng);
  const TruthFrame f = render_truth(ch.truth, pose, &ch.puppet);
  for (int l = 0; l < p.layer_count(); ++l) {
    const Layer& L = p.layers[l];
    int checked = 0;
    for (int y = 0; y < 400 && checked < 20; y += 7)
      for (int x = 0; x < 300 && checked < 20; x += 7)
        if (opaque(L.alpha, x, y)) {
          const Vec2d q = test::skin_reference(p, pose, l, Vec2d(x, y));
          CHECK((q - Vec2d(f.location[l](x, y, 0), f.location[l](x, y, 1))).norm() < 1e-3);
          ++checked;
        }
    CHECK(checked > 0);
  }
}

TEST_CASE("occlusion: parts hidden in the reference show in posed frames") {
  for (std::uint64_t seed : {0u, 1u}) {
    CAPTURE(seed);
    const GeneratedCharacter& ch = character(CharacterKind::occlusion, seed);
    const std::vector<Pose> poses = random_sequence(ch.truth, 17, 4);
    long revealed = 0, revealed_arm = 0;
    const int arm = ch.puppet.find_layer("arm_r");
    for (const Pose& pose : poses) {
      const TruthFrame f = render_truth(ch.truth, pose, &ch.puppet);
      for (int y = 0; y < 400; ++y)
        for (int x = 0; x < 300; ++x) {
          const int l = f.labels(x, y);
          if (l < 0) continue;
          const int rx = static_cast<int>(std::lround(f.reference(x, y, 0))),
                    ry = static_cast<int>(std::lround(f.reference(x, y, 1)));
          // Shown in the target, opaque in the truth, absent from the puppet (and not just an edge).
          if (opaque(ch.truth.layers[l].alpha, rx, ry) && f.validity(l, rx, ry) == TruthValidity::absent &&
              !opaque(ch.puppet.layers[l].alpha, rx, ry)) {
            ++revealed;
            revealed_arm += l == arm;
          }
        }
    }
    CHECK(revealed > 200);
    CHECK(revealed_arm > 100);
  }
}

TEST_CASE("PFM stores ground truth losslessly") {
  const GeneratedCharacter& ch = character(CharacterKind::low_texture, 0);
  std::mt19937_64 rng(1);
  const TruthFrame f = render_truth(ch.truth, random_pose(ch.truth, rng), &ch.puppet);
  const std::string path3 = temp_path("location.pfm"), path1 = temp_path("gray.pfm");
  write_pfm(path3, f.location[0]);
  const ImageF back = read_pfm(path3);
  CHECK(back.width == f.location[0].width);
  CHECK(back.height == f.location[0].height);
  CHECK(back.channels == 3);
  REQUIRE(back.data.size() == f.location[0].data.size());
  CHECK(std::memcmp(back.data.data(), f.location[0].data.data(), back.data.size() * sizeof(float)) == 0);  // NaNs too
  ImageF gray(5, 3, 1);
  for (std::size_t i = 0; i < gray.data.size(); ++i) gray.data[i] = 0.1f * float(i) - 0.7f;
  write_pfm(path1, gray);
  const ImageF g = read_pfm(path1);
  CHECK(g.channels == 1);
  CHECK(g.data == gray.data);
  CHECK(g(4, 0) == gray(4, 0));
  std::remove(path3.c_str());
  std::remove(path1.c_str());
  CHECK_THROWS_AS(read_pfm(temp_path("does_not_exist.pfm")), Error);
  CHECK_THROWS_AS(write_pfm(path1, ImageF(2, 2, 2)), Error);
}

TEST_CASE("frames composite over a background colour") {
  TruthFrame f;
  f.rgb = ImageF(2, 1, 3, 0.5f);
  f.alpha = Mask(2, 1, 1, 0);
  f.alpha(1, 0) = 255;
  const ImageF out = over_background(f, 1.f, 0.f, 0.f);
  CHECK(out(0, 0, 0) == 1.f);
  CHECK(out(0, 0, 1) == 0.f);
  CHECK(out(1, 0, 0) == 0.5f);
}
