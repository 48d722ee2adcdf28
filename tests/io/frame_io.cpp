// Tests of io/frame_io.hpp: a target frame read as an RGBA PNG, as RGB on a
// background colour (flood fill from the border: enclosed background-coloured
// pixels stay character) and as RGB + a mask file, and the errors, each
// naming the file (docs/method.md §10: one line `file: problem`).
#include <doctest/doctest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <lpuppet/io/frame_io.hpp>
#include <lpuppet/io/image_io.hpp>
#include <random>
#include <string>

namespace fs = std::filesystem;
using namespace lpuppet;

namespace {

fs::path frame_tmp() {
  static const fs::path dir = [] {
    const fs::path d = fs::path(LPUPPET_TEST_TMP) / "frame_io";
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

std::string path_of(const std::string& name) { return (frame_tmp() / name).string(); }

/// The message of the lpuppet::Error that f throws ("" and a failed check if none).
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  } catch (const std::exception& e) {
    FAIL_CHECK("another exception than lpuppet::Error: " << e.what());
    return "";
  }
  FAIL_CHECK("no lpuppet::Error thrown");
  return "";
}

bool has(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

float byte(int k) { return static_cast<float>(k) / 255.0f; }

/// W×H RGB of one colour.
ImageF plain(int W, int H, std::array<float, 3> c) {
  ImageF img(W, H, 3);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int k = 0; k < 3; ++k) img(x, y, k) = c[static_cast<std::size_t>(k)];
  return img;
}

void set(ImageF& img, int x, int y, std::array<float, 3> c) {
  for (int k = 0; k < 3; ++k) img(x, y, k) = c[static_cast<std::size_t>(k)];
}

const std::array<float, 3> kWhite = {1.f, 1.f, 1.f};
const std::array<float, 3> kInk = {byte(30), byte(20), byte(60)};

}  // namespace

TEST_CASE("read_frame: an RGBA PNG gives its colours and its alpha as the mask") {
  const int W = 21, H = 17;
  std::mt19937 rng(3);
  ImageF rgb(W, H, 3);
  for (float& v : rgb.data) v = byte(static_cast<int>(rng() % 256));
  Mask alpha(W, H, 1, 0);
  for (int y = 4; y < 12; ++y)
    for (int x = 5; x < 15; ++x) alpha(x, y) = 255;
  alpha(4, 6) = 127;  // soft edges are kept as they are
  alpha(15, 6) = 128;
  alpha(10, 3) = 60;
  const std::string p = path_of("rgba.png");
  write_rgba_png(p, rgb, alpha);

  const TargetFrame f = read_frame(p);
  CHECK(f.width() == W);
  CHECK(f.height() == H);
  CHECK(f.rgb.channels == 3);
  CHECK(f.mask.channels == 1);
  CHECK(f.rgb.data == rgb.data);
  CHECK(f.mask.data == alpha.data);
  CHECK(character_pixel_count(f.mask) == 8 * 10 + 1);  // 128 counts, 127 and 60 do not
}

TEST_CASE("read_frame: RGB on a background colour, flood-filled from the border") {
  // White background; a dark closed ring around white pixels (an eye: it
  // stays character) and a dark open ring, a "C", whose white inside is
  // connected to the border through its gap (background). Off-white pixels
  // within 12/255 are background too.
  const int W = 60, H = 30;
  ImageF rgb = plain(W, H, kWhite);
  const int cy = 15, cx_closed = 15, cx_open = 45;
  auto ring = [](int x, int y, int cx, int cy2) {
    const double r = std::hypot(x - cx, y - cy2);
    return r >= 6.0 && r <= 8.5;
  };
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (ring(x, y, cx_closed, cy)) set(rgb, x, y, kInk);
      // The open ring: the same, but with a gap to its right.
      if (ring(x, y, cx_open, cy) && !(x > cx_open && std::abs(y - cy) <= 2)) set(rgb, x, y, kInk);
    }
  set(rgb, 2, 2, {byte(250), byte(243), byte(255)});  // within 12/255 of white: background
  const std::string p = path_of("on_white.png");
  write_rgb_png(p, rgb);

  FrameSource src;
  src.background = kWhite;
  const TargetFrame f = read_frame(p, src);
  REQUIRE(f.width() == W);
  REQUIRE(f.height() == H);
  CHECK(f.rgb.data == rgb.data);
  long ring_px = 0, enclosed_px = 0, outside_px = 0, open_inside_px = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const bool inked = rgb(x, y, 0) < 0.5f;
      const bool in_closed = std::hypot(x - cx_closed, y - cy) < 6.0;
      const bool in_open = std::hypot(x - cx_open, y - cy) < 6.0;
      if (inked) {
        ++ring_px;
        CHECK(f.mask(x, y) == 255);
      } else if (in_closed) {
        ++enclosed_px;
        CHECK(f.mask(x, y) == 255);  // white enclosed by the ring: character
      } else {
        if (in_open) ++open_inside_px;
        ++outside_px;
        CHECK(f.mask(x, y) == 0);  // white connected to the border: background
      }
    }
  CHECK(f.mask(2, 2) == 0);
  CHECK(enclosed_px > 80);
  CHECK(open_inside_px > 80);
  CHECK(character_pixel_count(f.mask) == ring_px + enclosed_px);

  SUBCASE("a background colour the border does not have: refused, naming the border's colour") {
    FrameSource black;
    black.background = std::array<float, 3>{0.f, 0.f, 0.f};
    const std::string what = error_of([&] { read_frame(p, black); });
    INFO(what);
    CHECK(has(what, p));
    CHECK(has(what, "100% of the frame"));
    CHECK(has(what, "background colour 0,0,0"));
    CHECK(has(what, "mostly 255,255,255"));
    CHECK(has(what, "--background"));
  }
}

TEST_CASE("read_frame: RGB with a mask file (grey thresholded at 128, or the mask's alpha)") {
  const int W = 16, H = 12;
  ImageF rgb = plain(W, H, {byte(10), byte(200), byte(90)});
  Mask grey(W, H, 1, 0);
  for (int y = 3; y < 9; ++y)
    for (int x = 2; x < 10; ++x) grey(x, y) = 200;
  grey(12, 5) = 128;  // the threshold: character
  grey(13, 5) = 127;  // just below: background
  const std::string frame = path_of("mask_frame.png"), mask = path_of("mask_frame.mask.png");
  write_rgb_png(frame, rgb);
  write_mask_png(mask, grey);

  FrameSource src;
  src.mask_path = mask;
  TargetFrame f = read_frame(frame, src);
  CHECK(f.rgb.data == rgb.data);
  REQUIRE(f.mask.width == W);
  REQUIRE(f.mask.height == H);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const bool in = grey(x, y) >= 128;
      CHECK(f.mask(x, y) == (in ? 255 : 0));
    }
  CHECK(character_pixel_count(f.mask) == 6 * 8 + 1);

  SUBCASE("the mask file wins over a background colour") {
    src.background = std::array<float, 3>{1.f, 1.f, 1.f};
    f = read_frame(frame, src);
    CHECK(character_pixel_count(f.mask) == 6 * 8 + 1);
  }
  SUBCASE("an RGBA mask file: its alpha, soft values kept") {
    Mask a(W, H, 1, 0);
    a(4, 4) = 255;
    a(5, 4) = 140;
    a(6, 4) = 90;
    const std::string rgba_mask = path_of("mask_frame.alpha.png");
    write_rgba_png(rgba_mask, plain(W, H, {0.f, 0.f, 0.f}), a);
    src.mask_path = rgba_mask;
    f = read_frame(frame, src);
    CHECK(f.mask.data == a.data);
    CHECK(character_pixel_count(f.mask) == 2);
  }
}

TEST_CASE("read_frame: bad input throws lpuppet::Error naming the file") {
  const int W = 12, H = 10;
  ImageF rgb = plain(W, H, {byte(100), byte(50), byte(25)});
  const std::string frame = path_of("bad_frame.png");
  write_rgb_png(frame, rgb);

  SUBCASE("missing frame file") {
    const std::string missing = path_of("no_such_frame.png");
    const std::string what = error_of([&] { read_frame(missing); });
    INFO(what);
    CHECK(has(what, missing));
  }
  SUBCASE("a file that is not an image") {
    const std::string junk = path_of("junk.png");
    std::ofstream(junk, std::ios::binary) << "not a PNG at all";
    const std::string what = error_of([&] { read_frame(junk); });
    INFO(what);
    CHECK(has(what, junk));
  }
  SUBCASE("missing mask file") {
    FrameSource src;
    src.mask_path = path_of("no_such_mask.png");
    const std::string what = error_of([&] { read_frame(frame, src); });
    INFO(what);
    CHECK(has(what, src.mask_path));
  }
  SUBCASE("a mask of another size: names the mask and the frame, and both sizes") {
    const std::string mask = path_of("small.mask.png");
    write_mask_png(mask, Mask(W - 1, H, 1, 255));
    FrameSource src;
    src.mask_path = mask;
    const std::string what = error_of([&] { read_frame(frame, src); });
    INFO(what);
    CHECK(has(what, mask));
    CHECK(has(what, frame));
    CHECK(has(what, "11x10"));
    CHECK(has(what, "12x10"));
  }
  SUBCASE("a mask with no character pixel") {
    const std::string mask = path_of("empty.mask.png");
    write_mask_png(mask, Mask(W, H, 1, 127));  // all just below the threshold
    FrameSource src;
    src.mask_path = mask;
    const std::string what = error_of([&] { read_frame(frame, src); });
    INFO(what);
    CHECK(has(what, mask));
    CHECK(has(what, "empty"));
  }
  SUBCASE("an all-transparent RGBA frame") {
    const std::string clear = path_of("transparent.png");
    Mask alpha(W, H, 1, 0);
    alpha(3, 3) = 127;  // soft, but not character
    write_rgba_png(clear, rgb, alpha);
    const std::string what = error_of([&] { read_frame(clear); });
    INFO(what);
    CHECK(has(what, clear));
    CHECK(has(what, "empty"));
  }
  SUBCASE("RGB that is all background colour") {
    const std::string bg = path_of("all_background.png");
    write_rgb_png(bg, plain(W, H, {byte(240), byte(240), byte(240)}));
    FrameSource src;
    src.background = std::array<float, 3>{byte(245), byte(235), byte(250)};  // within 12/255 everywhere
    const std::string what = error_of([&] { read_frame(bg, src); });
    INFO(what);
    CHECK(has(what, bg));
    CHECK(has(what, "empty"));
  }
}

TEST_CASE("read_frame: a frame that cannot be fitted is refused before the fit, saying why") {
  SUBCASE("smaller than kMinFrameSide on a side") {
    const std::string p = path_of("tiny.png");
    write_rgba_png(p, plain(3, 3, kInk), Mask(3, 3, 1, 255));
    const std::string what = error_of([&] { read_frame(p); });
    INFO(what);
    CHECK(has(what, p));
    CHECK(has(what, "3x3 px, too small"));
    Mask a(kMinFrameSide, kMinFrameSide, 1, 0);
    a(3, 3) = 255;
    write_rgba_png(p, plain(kMinFrameSide, kMinFrameSide, kInk), a);
    CHECK(character_pixel_count(read_frame(p).mask) == 1);
  }
  SUBCASE("an RGB frame read without a background colour or mask: the whole rectangle") {
    const std::string p = path_of("opaque.png");
    write_rgb_png(p, plain(40, 30, kWhite));
    const std::string what = error_of([&] { read_frame(p); });
    INFO(what);
    CHECK(has(what, p));
    CHECK(has(what, "its alpha is missing or opaque"));
    CHECK(has(what, "--background R,G,B"));
    CHECK(has(what, "--masks DIR"));
  }
  SUBCASE("a mask file that covers the frame is taken as given (a close-up)") {
    const std::string p = path_of("covered.png"), m = path_of("covered.mask.png");
    write_rgb_png(p, plain(40, 30, kWhite));
    Mask all(40, 30, 1, 255);
    all(0, 0) = 0;
    write_mask_png(m, all);
    FrameSource src;
    src.mask_path = m;
    CHECK(character_pixel_count(read_frame(p, src).mask) == 40 * 30 - 1);
  }
  SUBCASE("a frame whose alpha leaves part of it transparent keeps its alpha when given a background colour") {
    const std::string p = path_of("alpha_and_background.png");
    Mask a(20, 20, 1, 0);
    for (int y = 5; y < 10; ++y)
      for (int x = 5; x < 15; ++x) a(x, y) = 255;
    write_rgba_png(p, plain(20, 20, kWhite), a);  // white, so the background colour would find nothing
    FrameSource src;
    src.background = kWhite;
    MaskOrigin origin = MaskOrigin::background;
    const TargetFrame f = read_frame(p, src, &origin);
    CHECK(origin == MaskOrigin::alpha);
    CHECK(f.mask.data == a.data);
    Mask nearly(20, 20, 1, 255);
    nearly(3, 3) = 254;  // an opaque export with one soft pixel: the colour is used
    write_rgba_png(p, plain(20, 20, kWhite), nearly);
    const std::string what = error_of([&] { read_frame(p, src); });
    CHECK(has(what, "empty frame"));
  }
  SUBCASE("larger than kMaxFramePixels: refused from the PNG header, before decoding") {
    // A header that claims 8000 x 8000 (and no pixel data): refused by size,
    // not as a broken file, so the claim was read before any decoding.
    const std::string p = path_of("huge.png");
    const unsigned char head[] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n', 0, 0, 0, 13, 'I', 'H', 'D', 'R',
                                  0, 0, 0x1f, 0x40, 0, 0, 0x1f, 0x40, 8, 6, 0, 0, 0};
    std::ofstream(p, std::ios::binary).write(reinterpret_cast<const char*>(head), sizeof head);
    const std::string what = error_of([&] { read_frame(p); });
    INFO(what);
    CHECK(has(what, p));
    CHECK(has(what, "8000x8000 px"));
    CHECK(has(what, "at most 4.2 million pixels"));
  }
}
