// Tests of io/gif.hpp: animated GIFs written with one palette and read back
// as a viewer shows them — exact for few colours, close for many, the same
// bytes for the same frames, delays, loops, transparency and bad input.
#include <doctest/doctest.h>

#include <cmath>
#include <filesystem>
#include <lpuppet/io/file_util.hpp>
#include <lpuppet/io/gif.hpp>
#include <lpuppet/io/image_io.hpp>
#include <string>
#include <vector>

#include "../support/scratch_dir.hpp"

namespace fs = std::filesystem;
using namespace lpuppet;

namespace {

fs::path gif_tmp() { return test::scratch_dir("gif"); }

/// A frame of flat colours: a background and a square that moves with `k`.
ImageF flat_frame(int w, int h, int k) {
  ImageF img(w, h, 3);
  const float colours[5][3] = {{1, 1, 1}, {0.8f, 0.2f, 0.1f}, {0.1f, 0.3f, 0.9f}, {0.2f, 0.2f, 0.2f}, {1, 0.85f, 0.3f}};
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      int c = (x / 7 + y / 5) % 2 == 0 ? 0 : 1;
      if (x >= 5 + 3 * k && x < 15 + 3 * k && y >= 8 && y < 18) c = 2 + (x + y) % 3;
      for (int ch = 0; ch < 3; ++ch) img(x, y, ch) = colours[c][ch];
    }
  return img;
}

int byte(float v) { return io_detail::to_byte(v); }  // as the PNG writer rounds

}  // namespace

TEST_CASE("few colours come back exactly, with their delays and looping forever") {
  const std::string path = (gif_tmp() / "flat.gif").string();
  std::vector<ImageF> frames = {flat_frame(40, 30, 0), flat_frame(40, 30, 1), flat_frame(40, 30, 2)};
  write_gif(path, frames, {}, {0.1, 0.25, 1.0 / 12});
  const GifAnimation a = read_gif(path);
  REQUIRE(a.frames.size() == 3u);
  CHECK(a.width == 40);
  CHECK(a.height == 30);
  CHECK(a.loops == 0);
  CHECK(a.seconds[0] == doctest::Approx(0.10));
  CHECK(a.seconds[1] == doctest::Approx(0.25));
  CHECK(a.seconds[2] == doctest::Approx(0.08));  // 0.4333 s in all: 43 hundredths
  for (std::size_t f = 0; f < frames.size(); ++f)
    for (std::size_t i = 0; i < frames[f].data.size(); ++i) REQUIRE(byte(a.frames[f].data[i]) == byte(frames[f].data[i]));
  for (const Mask& m : a.alpha)
    for (std::uint8_t v : m.data) REQUIRE(v == 255);
}

TEST_CASE("many colours: one palette of 256, close, and the same frames give the same bytes") {
  ImageF ramp(64, 64, 3);
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      ramp(x, y, 0) = x / 63.f;
      ramp(x, y, 1) = y / 63.f;
      ramp(x, y, 2) = (x + y) / 126.f;
    }
  Mask alpha(64, 64, 1, 255);
  for (int x = 0; x < 64; ++x) alpha(x, 0) = 0;  // over the white background
  const std::string a = (gif_tmp() / "ramp_a.gif").string(), b = (gif_tmp() / "ramp_b.gif").string();
  write_gif(a, {ramp, ramp}, {alpha, alpha}, {0.5, 0.5});
  write_gif(b, {ramp, ramp}, {alpha, alpha}, {0.5, 0.5});
  CHECK(io_detail::read_file(a) == io_detail::read_file(b));
  const GifAnimation g = read_gif(a);
  REQUIRE(g.frames.size() == 1u);  // two identical frames: one of a second
  CHECK(g.seconds[0] == doctest::Approx(1.0));
  double err = 0, worst = 0;
  for (int y = 1; y < 64; ++y)
    for (int x = 0; x < 64; ++x)
      for (int c = 0; c < 3; ++c) {
        const double d = std::abs(g.frames[0](x, y, c) - ramp(x, y, c)) * 255;
        err += d;
        worst = std::max(worst, d);
      }
  err /= 63 * 64 * 3;
  MESSAGE("mean error " << err << " levels, largest " << worst);
  CHECK(err < 4);
  CHECK(worst < 24);
  for (int x = 0; x < 64; ++x)
    for (int c = 0; c < 3; ++c) CHECK(byte(g.frames[0](x, 0, c)) >= 250);  // transparent pixels: the white background
}

TEST_CASE("transparent GIFs keep the opaque test (alpha >= 128), and only changed rectangles differ") {
  const std::string path = (gif_tmp() / "clear.gif").string();
  GifOptions o;
  o.transparent = true;
  o.loops = 3;
  GifWriter w(path, 20, 10, o);
  for (int k = 0; k < 3; ++k) {
    ImageF rgb(20, 10, 3, 0.f);
    Mask alpha(20, 10, 1, 0);
    for (int y = 2; y < 8; ++y)
      for (int x = 2 + 4 * k; x < 8 + 4 * k; ++x) {
        alpha(x, y) = x == 2 + 4 * k ? 100 : 255;  // the left column below the opaque threshold
        rgb(x, y, 0) = 1.f;
      }
    w.add_frame(rgb, alpha, 0.2);
  }
  w.write();
  const GifAnimation a = read_gif(path);
  REQUIRE(a.frames.size() == 3u);
  CHECK(a.loops == 3);
  for (int k = 0; k < 3; ++k)
    for (int y = 0; y < 10; ++y)
      for (int x = 0; x < 20; ++x) {
        const bool on = y >= 2 && y < 8 && x > 2 + 4 * k && x < 8 + 4 * k;
        REQUIRE(a.alpha[static_cast<std::size_t>(k)](x, y) == (on ? 255 : 0));
        if (on) CHECK(byte(a.frames[static_cast<std::size_t>(k)](x, y, 0)) == 255);
      }
  // An opaque animation of a moving square stores less than whole frames.
  const std::string moving = (gif_tmp() / "moving.gif").string(), still = (gif_tmp() / "one.gif").string();
  std::vector<ImageF> frames;
  for (int k = 0; k < 6; ++k) frames.push_back(flat_frame(40, 30, k));
  write_gif(moving, frames, {}, std::vector<double>(6, 0.1));
  write_gif(still, {frames[0]}, {}, {0.1});
  CHECK(fs::file_size(moving) < 6 * fs::file_size(still));
}

TEST_CASE("bad frames, options and files are refused naming the file") {
  const std::string path = (gif_tmp() / "bad.gif").string();
  GifWriter w(path, 10, 10);
  CHECK_THROWS_WITH_AS(w.write(), doctest::Contains("without frames"), Error);
  CHECK_THROWS_WITH_AS(w.add_frame(ImageF(9, 10, 3), Mask(), 0.1), doctest::Contains("bad.gif: frame 0 is 9x10x3"), Error);
  CHECK_THROWS_WITH_AS(w.add_frame(ImageF(10, 10, 3), Mask(3, 3, 1), 0.1), doctest::Contains("alpha of frame 0"), Error);
  CHECK_THROWS_WITH_AS(w.add_frame(ImageF(10, 10, 3), Mask(), 0.0), doctest::Contains("positive number of seconds"), Error);
  CHECK_THROWS_AS(GifWriter(path, 0, 10), Error);
  GifOptions o;
  o.colours = 1;
  CHECK_THROWS_AS(o.validate(), Error);
  CHECK_THROWS_AS(GifWriter(path, 10, 10, o), Error);
  CHECK_FALSE(fs::exists(path));
  const std::string nowhere = (gif_tmp() / "no_such_folder" / "a.gif").string();
  CHECK_THROWS_WITH_AS(write_gif(nowhere, {ImageF(4, 4, 3)}, {}, {0.1}), doctest::Contains("no_such_folder/a.gif: cannot write"), Error);
  const std::string text = (gif_tmp() / "text.gif").string();
  io_detail::write_file_atomic(text, "not a gif");
  CHECK_THROWS_WITH_AS(read_gif(text), doctest::Contains("text.gif: not a GIF file"), Error);
  io_detail::write_file_atomic(text, "GIF89a\x10");
  CHECK_THROWS_WITH_AS(read_gif(text), doctest::Contains("text.gif"), Error);
  CHECK_THROWS_WITH_AS(read_gif((gif_tmp() / "missing.gif").string()), doctest::Contains("file not found"), Error);
}
