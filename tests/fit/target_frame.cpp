// Tests of fit/target_frame.hpp: the character mask from a background colour
// (within 12/255 per channel and 4-connected to the border is background),
// character_pixel_count and check_target_frame.
#include <doctest/doctest.h>

#include <array>
#include <lpuppet/fit/target_frame.hpp>
#include <string>
#include <utility>
#include <vector>

using namespace lpuppet;

namespace {

float byte(int k) { return static_cast<float>(k) / 255.0f; }

ImageF plain(int W, int H, std::array<float, 3> c) {
  ImageF img(W, H, 3);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int k = 0; k < 3; ++k) img(x, y, k) = c[static_cast<std::size_t>(k)];
  return img;
}

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  FAIL_CHECK("no lpuppet::Error thrown");
  return "";
}

bool has(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

}  // namespace

TEST_CASE("mask_from_background: 12/255 off in a channel is background, 13/255 is character") {
  // A 5×5 frame of the background colour with one pixel in the middle changed:
  // its neighbours are background, so only its own colour decides.
  const std::array<int, 3> bg8 = {200, 120, 40};
  const std::array<float, 3> bg = {byte(bg8[0]), byte(bg8[1]), byte(bg8[2])};
  for (int channel = 0; channel < 3; ++channel)
    for (int sign : {-1, +1})
      for (int off : {0, 1, 11, 12, 13, 14, 40}) {
        ImageF rgb = plain(5, 5, bg);
        rgb(2, 2, channel) = byte(bg8[static_cast<std::size_t>(channel)] + sign * off);
        const Mask m = mask_from_background(rgb, bg);
        CAPTURE(channel);
        CAPTURE(sign);
        CAPTURE(off);
        CHECK(m(2, 2) == (off <= 12 ? 0 : 255));
        CHECK(character_pixel_count(m) == (off <= 12 ? 0 : 1));
      }
  SUBCASE("at the ends of the range: white and black backgrounds") {
    ImageF rgb = plain(3, 1, {1.f, 1.f, 1.f});
    rgb(1, 0, 1) = byte(243);  // 12 below white
    rgb(2, 0, 2) = byte(242);  // 13 below white
    Mask m = mask_from_background(rgb, {1.f, 1.f, 1.f});
    CHECK(m(0, 0) == 0);
    CHECK(m(1, 0) == 0);
    CHECK(m(2, 0) == 255);
    rgb = plain(3, 1, {0.f, 0.f, 0.f});
    rgb(1, 0, 0) = byte(12);
    rgb(2, 0, 0) = byte(13);
    m = mask_from_background(rgb, {0.f, 0.f, 0.f});
    CHECK(m(1, 0) == 0);
    CHECK(m(2, 0) == 255);
  }
  SUBCASE("another tolerance") {
    ImageF rgb = plain(3, 1, {0.f, 0.f, 0.f});
    rgb(1, 0, 0) = byte(30);
    rgb(2, 0, 0) = byte(31);
    const Mask m = mask_from_background(rgb, {0.f, 0.f, 0.f}, 30.0 / 255.0);
    CHECK(m(1, 0) == 0);
    CHECK(m(2, 0) == 255);
  }
}

TEST_CASE("mask_from_background: only background connected to the border is background") {
  // A one-pixel wall around a 3×3 room of the background colour, in a 9×9 frame.
  const std::array<float, 3> bg = {byte(255), byte(255), byte(255)};
  auto frame_with_wall = [&](int wall_off) {
    ImageF rgb = plain(9, 9, bg);
    for (int y = 2; y <= 6; ++y)
      for (int x = 2; x <= 6; ++x)
        if (x == 2 || x == 6 || y == 2 || y == 6) rgb(x, y, 0) = byte(255 - wall_off);
    return rgb;
  };
  SUBCASE("a wall 13/255 off: wall and room are character") {
    const Mask m = mask_from_background(frame_with_wall(13), bg);
    for (int y = 0; y < 9; ++y)
      for (int x = 0; x < 9; ++x) {
        const bool inside = x >= 2 && x <= 6 && y >= 2 && y <= 6;
        CHECK(m(x, y) == (inside ? 255 : 0));
      }
    CHECK(character_pixel_count(m) == 25);
  }
  SUBCASE("a wall 12/255 off: the fill passes it, everything is background") {
    CHECK(character_pixel_count(mask_from_background(frame_with_wall(12), bg)) == 0);
  }
  SUBCASE("a diagonal gap does not connect (4-connectivity)") {
    ImageF rgb = frame_with_wall(60);
    // The wall's corner (6, 6) opened: it is background (connected to the
    // outside), but the room's corner (5, 5) touches it only across a diagonal.
    rgb(6, 6, 0) = 1.f;
    const Mask m = mask_from_background(rgb, bg);
    CHECK(m(6, 6) == 0);
    CHECK(m(5, 5) == 255);
    CHECK(m(4, 4) == 255);
    CHECK(character_pixel_count(m) == 24);
  }
  SUBCASE("a gap in the wall lets the fill in") {
    ImageF rgb = frame_with_wall(60);
    rgb(6, 4, 0) = 1.f;  // the wall's right side opened
    const Mask m = mask_from_background(rgb, bg);
    CHECK(m(4, 4) == 0);
    CHECK(character_pixel_count(m) == 15);  // the wall without the gap
  }
}

TEST_CASE("mask_from_background: a character touching the border, and an empty image") {
  ImageF rgb = plain(6, 4, {0.f, 0.f, 1.f});
  for (int y = 0; y < 4; ++y) rgb(0, y, 0) = 1.f;  // the left column differs
  const Mask m = mask_from_background(rgb, {0.f, 0.f, 1.f});
  for (int y = 0; y < 4; ++y)
    for (int x = 0; x < 6; ++x) CHECK(m(x, y) == (x == 0 ? 255 : 0));
  const Mask e = mask_from_background(ImageF(), {0.f, 0.f, 0.f});
  CHECK(character_pixel_count(e) == 0);
}

TEST_CASE("check_target_frame: sizes, channels and an empty mask, naming the file") {
  TargetFrame f;
  f.rgb = plain(8, 8, {0.5f, 0.5f, 0.5f});
  f.mask = Mask(8, 8, 1, 0);
  f.mask(3, 3) = 128;
  CHECK_NOTHROW(check_target_frame(f, "f.png"));
  CHECK(character_pixel_count(f.mask) == 1);

  TargetFrame g = f;
  g.mask(3, 3) = 127;
  std::string what = error_of([&] { check_target_frame(g, "g.png"); });
  CHECK(has(what, "g.png"));
  CHECK(has(what, "empty"));

  g = f;
  g.mask = Mask(8, 5, 1, 255);
  what = error_of([&] { check_target_frame(g, "h.png"); });
  CHECK(has(what, "h.png"));
  CHECK(has(what, "8x5"));
  CHECK(has(what, "8x8"));

  g = f;
  g.rgb = ImageF();
  what = error_of([&] { check_target_frame(g, "i.png"); });
  CHECK(has(what, "i.png"));

  g = f;
  g.rgb = ImageF(8, 8, 1, 0.5f);
  what = error_of([&] { check_target_frame(g, "j.png"); });
  CHECK(has(what, "j.png"));
}

TEST_CASE("check_target_frame: a frame smaller than kMinFrameSide on a side is refused, at any scale") {
  for (const auto& [w, h] : std::vector<std::pair<int, int>>{{1, 1}, {3, 3}, {kMinFrameSide - 1, 40}, {40, kMinFrameSide - 1}}) {
    TargetFrame f;
    f.rgb = plain(w, h, {0.5f, 0.5f, 0.5f});
    f.mask = Mask(w, h, 1, 255);
    const std::string what = error_of([&] { check_target_frame(f, "s.png"); });
    INFO(what);
    CHECK(has(what, "s.png"));
    CHECK(has(what, std::to_string(w) + "x" + std::to_string(h) + " px, too small"));
  }
}
