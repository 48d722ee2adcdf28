#pragma once
/// @file frame_io.hpp
/// Reading a target frame (SPEC §6): an RGBA PNG (alpha = character), RGB on
/// a background colour, or RGB with a mask image of the same size.
#include <array>
#include <optional>
#include <string>

#include "../fit/target_frame.hpp"
#include "image_io.hpp"

namespace lpuppet {

/// How a frame's character mask is found.
struct FrameSource {
  /// RGB on this background colour ([0, 1] per channel); unset: the file's alpha.
  std::optional<std::array<float, 3>> background;
  /// A mask image given with the frame ("" for none): its alpha if it has one, else grey >= 128.
  std::string mask_path;
  double background_tolerance = 12.0 / 255.0;  ///< SPEC §2: within 12/255 per channel
};

/// Reads a frame and its character mask; throws Error naming the file on a
/// frame that cannot be read, a mask of another size, or an empty frame.
inline TargetFrame read_frame(const std::string& path, const FrameSource& source = {}) {
  TargetFrame f;
  Mask alpha;
  read_rgba(path, f.rgb, alpha);
  if (!source.mask_path.empty()) {
    f.mask = read_mask(source.mask_path);
    if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height)
      throw Error(source.mask_path, "the mask is " + std::to_string(f.mask.width) + "x" +
                                        std::to_string(f.mask.height) + ", its frame " + path + " is " +
                                        std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
    if (character_pixel_count(f.mask) == 0) throw Error(source.mask_path, "empty mask: no character pixels");
  } else if (source.background) {
    f.mask = mask_from_background(f.rgb, *source.background, source.background_tolerance);
  } else {
    f.mask = std::move(alpha);
  }
  check_target_frame(f, path);
  return f;
}

}  // namespace lpuppet
