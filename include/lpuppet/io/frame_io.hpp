#pragma once
/// @file frame_io.hpp
/// Reading a target frame (docs/method.md §10): an RGBA PNG (alpha = character), RGB on
/// a background colour, or RGB with a mask image of the same size.
///
/// What a frame must be, checked before anything is fitted: at least
/// kMinFrameSide px on a side, at most kMaxFramePixels (the fit's memory grows
/// with the frame's area), with a character that neither is empty nor covers
/// (almost) the whole frame: an RGB frame read without a background colour or
/// mask, or given a background colour its border does not have, would make the
/// whole rectangle the character and a meaningless fit.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "../fit/target_frame.hpp"
#include "image_io.hpp"

namespace lpuppet {

/// How a frame's character mask is found.
struct FrameSource {
  /// RGB on this background colour ([0, 1] per channel), for frames whose
  /// alpha would make (almost) the whole frame the character (no alpha, or
  /// an opaque one); unset: the file's alpha. A frame whose alpha leaves more
  /// than 2 % of it transparent keeps its alpha even when a colour is given.
  std::optional<std::array<float, 3>> background;
  /// A mask image given with the frame ("" for none): its alpha if it has one, else grey >= 128.
  std::string mask_path;
  double background_tolerance = 12.0 / 255.0;  ///< docs/method.md §7: within 12/255 per channel
};

/// Where a frame's character mask came from.
enum class MaskOrigin { alpha, background, mask_file };

/// [choice] The largest frame fitted: 2048 x 2048 pixels (4.2 million). The
/// fit's peak memory grows with the frame: 0.97 GB measured for one frame of a
/// generated character at 1000 x 1000, so some 4 GB at this size.
constexpr std::uint64_t kMaxFramePixels = std::uint64_t(2048) * 2048;
/// [choice] A character covering more of the frame than this is refused
/// (check_character_extent).
constexpr double kMaxCharacterCover = 0.98;

namespace io_detail {
inline std::string colour_text(const std::array<float, 3>& c) {
  auto v = [](float x) { return std::to_string(static_cast<int>(std::lround(255.0 * x))); };
  return v(c[0]) + "," + v(c[1]) + "," + v(c[2]);
}

/// The commonest colour of the frame's border (8-bit per channel), for a message.
inline std::array<float, 3> border_colour(const ImageF& rgb) {
  std::vector<std::uint32_t> keys;
  auto add = [&](int x, int y) {
    std::uint32_t k = 0;
    for (int c = 0; c < 3; ++c) k = (k << 8) | to_byte(rgb(x, y, c));
    keys.push_back(k);
  };
  for (int x = 0; x < rgb.width; ++x) add(x, 0), add(x, rgb.height - 1);
  for (int y = 1; y + 1 < rgb.height; ++y) add(0, y), add(rgb.width - 1, y);
  std::sort(keys.begin(), keys.end());
  std::uint32_t best = keys.empty() ? 0 : keys[0];
  std::size_t best_n = 0;
  for (std::size_t i = 0; i < keys.size();) {
    std::size_t j = i;
    while (j < keys.size() && keys[j] == keys[i]) ++j;
    if (j - i > best_n) best_n = j - i, best = keys[i];
    i = j;
  }
  return {((best >> 16) & 255) / 255.f, ((best >> 8) & 255) / 255.f, (best & 255) / 255.f};
}
}  // namespace io_detail

/// Refuses a frame whose character is (almost) the whole frame, saying which
/// way of giving the mask to use instead. A mask file is taken as given (a
/// close-up may fill the frame): only masks found from alpha or a colour are refused.
/// @param background  the colour the mask was made from (origin background)
inline void check_character_extent(const TargetFrame& f, const std::string& file, MaskOrigin origin,
                                   const std::optional<std::array<float, 3>>& background = std::nullopt) {
  const double area = static_cast<double>(f.rgb.width) * f.rgb.height;
  const double cover = static_cast<double>(character_pixel_count(f.mask)) / std::max(1.0, area);
  if (cover <= kMaxCharacterCover || origin == MaskOrigin::mask_file) return;
  const std::string pct = std::to_string(static_cast<int>(std::floor(100 * cover))) + "%";
  switch (origin) {
    case MaskOrigin::alpha:
      throw Error(file, "the character would be " + pct + " of the frame (its alpha is missing or opaque): give the background colour (--background R,G,B) or masks (--masks DIR)");
    case MaskOrigin::background:
      throw Error(file, "the character would be " + pct + " of the frame: almost none of its border has the background colour " +
                            io_detail::colour_text(*background) + " (the border is mostly " +
                            io_detail::colour_text(io_detail::border_colour(f.rgb)) + "); give that colour to --background, or masks (--masks DIR)");
    case MaskOrigin::mask_file:
      return;
  }
}

/// Reads a frame and its character mask; throws Error naming the file on a
/// frame that cannot be read, is too small or too large, has a mask of
/// another size, an empty character, or a character that is the whole frame.
/// @param origin  if given, set to where the mask came from
inline TargetFrame read_frame(const std::string& path, const FrameSource& source = {}, MaskOrigin* origin = nullptr) {
  const auto [hw, hh] = png_file_size(path);
  auto too_large = [&](std::uint64_t w, std::uint64_t h) {
    return Error(path, "the frame is " + std::to_string(w) + "x" + std::to_string(h) +
                           " px; lpuppet fits frames of at most 4.2 million pixels (2048x2048): scale it down");
  };
  if (hw * hh > kMaxFramePixels) throw too_large(hw, hh);
  TargetFrame f;
  Mask alpha;
  read_rgba(path, f.rgb, alpha);
  if (static_cast<std::uint64_t>(f.rgb.width) * static_cast<std::uint64_t>(f.rgb.height) > kMaxFramePixels)
    throw too_large(static_cast<std::uint64_t>(f.rgb.width), static_cast<std::uint64_t>(f.rgb.height));
  MaskOrigin from = MaskOrigin::alpha;
  // The alpha says where the character is when it leaves some of the frame
  // transparent; an RGB file reads as opaque alpha.
  const double area = static_cast<double>(f.rgb.width) * f.rgb.height;
  const bool transparent = static_cast<double>(character_pixel_count(alpha)) <= kMaxCharacterCover * area;
  if (!source.mask_path.empty()) {
    from = MaskOrigin::mask_file;
    f.mask = read_mask(source.mask_path);
    if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height)
      throw Error(source.mask_path, "the mask is " + std::to_string(f.mask.width) + "x" +
                                        std::to_string(f.mask.height) + ", its frame " + path + " is " +
                                        std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
    if (character_pixel_count(f.mask) == 0) throw Error(source.mask_path, "empty mask: no character pixels");
  } else if (source.background && !transparent) {
    from = MaskOrigin::background;
    f.mask = mask_from_background(f.rgb, *source.background, source.background_tolerance);
  } else {
    f.mask = std::move(alpha);
  }
  check_target_frame(f, path);
  check_character_extent(f, from == MaskOrigin::mask_file ? source.mask_path : path, from, source.background);
  if (origin) *origin = from;
  return f;
}

}  // namespace lpuppet
