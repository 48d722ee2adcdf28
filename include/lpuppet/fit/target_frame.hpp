#pragma once
/// @file target_frame.hpp
/// A target frame f_i (docs/method.md §7): RGB and the character mask. The mask comes
/// from the frame's alpha, from a known background colour (every pixel within
/// 12/255 per channel of it that is connected to the image border is
/// background, so that white eyes and buttons inside outlines stay character),
/// or from a mask image given with the frame.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <array>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/image.hpp"

namespace lpuppet {

/// Frames smaller than this on a side are refused (check_target_frame): too
/// few pixels to match and segment.
constexpr int kMinFrameSide = 8;

struct TargetFrame {
  ImageF rgb;  ///< W by H by 3, colours in [0, 1]
  Mask mask;   ///< W by H, the character where >= 128 (soft edges kept for the colour term)
  int width() const { return rgb.width; }
  int height() const { return rgb.height; }
};

/// The number of character pixels (mask >= 128).
template <class Deferred = void>
inline long character_pixel_count(const Mask& mask) {
  long n = 0;
  for (std::uint8_t v : mask.data) n += v >= 128;
  return n;
}

/// The character mask of an RGB frame on a background colour (docs/method.md §7):
/// background = the pixels within `tolerance` (per channel, colours in [0, 1])
/// of `background` that are 4-connected to the image border; everything else
/// is character (255).
/// @param rgb         W by H by 3
/// @param background  the background colour, [0, 1] per channel
template <class Deferred = void>
inline Mask mask_from_background(const ImageF& rgb, const std::array<float, 3>& background,
                                 double tolerance = 12.0 / 255.0) {
  const int W = rgb.width, H = rgb.height;
  Mask mask(W, H, 1, 255);
  if (W <= 0 || H <= 0) return mask;
  const float tol = static_cast<float>(tolerance) + 1e-6f;
  auto near_bg = [&](int x, int y) {
    const float* p = rgb.pixel(x, y);
    for (int c = 0; c < 3; ++c)
      if (std::fabs(p[c] - background[c]) > tol) return false;
    return true;
  };
  std::vector<int> stack;
  auto push = [&](int x, int y) {
    if (mask(x, y) == 255 && near_bg(x, y)) {
      mask(x, y) = 0;
      stack.push_back(y * W + x);
    }
  };
  for (int x = 0; x < W; ++x) push(x, 0), push(x, H - 1);
  for (int y = 0; y < H; ++y) push(0, y), push(W - 1, y);
  while (!stack.empty()) {
    const int i = stack.back();
    stack.pop_back();
    const int x = i % W, y = i / W;
    if (x > 0) push(x - 1, y);
    if (x + 1 < W) push(x + 1, y);
    if (y > 0) push(x, y - 1);
    if (y + 1 < H) push(x, y + 1);
  }
  return mask;
}

/// Checks a frame before it is fitted: sizes agree, and it shows a character.
/// @param file  named in the error
template <class Deferred = void>
inline void check_target_frame(const TargetFrame& f, const std::string& file) {
  if (f.rgb.empty() || f.rgb.channels != 3) throw Error(file, "the frame has no RGB pixels");
  if (f.rgb.width < kMinFrameSide || f.rgb.height < kMinFrameSide)
    throw Error(file, "the frame is " + std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height) +
                          " px, too small to fit: frames must be at least " + std::to_string(kMinFrameSide) + " px on a side");
  if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height || f.mask.channels != 1)
    throw Error(file, "the mask is " + std::to_string(f.mask.width) + "x" + std::to_string(f.mask.height) +
                          ", the frame " + std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
  if (character_pixel_count(f.mask) == 0) throw Error(file, "empty frame: no character pixels");
}

}  // namespace lpuppet
