#pragma once
/// @file video_frames.hpp
/// A video file as a source of target frames (docs/method.md §10): the video is decoded
/// once, front to back (no seeking, which is unreliable across codecs), and
/// every kept frame is held as lossless PNG bytes; load() decodes one frame
/// with its character mask. A video has no alpha, so the mask comes from a
/// background colour or from a mask image per frame, DIR/<frame name>.
/// With video_writer.hpp, the only lpuppet headers that include <opencv2/videoio.hpp>.
/// Every failure throws lpuppet::Error(path, problem).
#include <algorithm>
#include <cctype>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <opencv2/videoio/registry.hpp>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../fit/target_frame.hpp"
#include "frame_io.hpp"
#include "image_io.hpp"

namespace lpuppet {

/// Which frames of a video are kept, and how their masks are found.
struct VideoFrameOptions {
  int every = 1;           ///< keep every K-th frame (0, K, 2K, ...), K >= 1
  FrameSource source;      ///< the background colour (and tolerance), as for RGB frames; mask_path must be ""
  std::string masks_dir;   ///< "" or a folder with one mask per kept frame, DIR/<frame name>

  /// Throws Error naming the option: every < 1, no way to find the masks
  /// (neither a background colour nor masks_dir), or a single mask_path.
  void validate() const {
    if (every < 1) throw Error("--every", "must be at least 1, got " + std::to_string(every));
    if (!source.mask_path.empty())
      throw Error(source.mask_path, "one mask file cannot serve a whole video: give --masks DIR");
    if (masks_dir.empty() && !source.background)
      throw Error("", "a video has no alpha: give --background R,G,B or --masks DIR");
  }
};

/// The kept frames of one video, decoded once and held as PNG bytes.
class VideoFrames {
 public:
  VideoFrames() = default;

  /// The video file.
  const std::string& path() const { return path_; }
  /// The number of kept frames.
  int size() const { return static_cast<int>(frames_.size()); }
  /// The name of kept frame k: "<video stem>_<index in the video, 6 digits>.png".
  /// @param k  0 <= k < size()
  const std::string& name(int k) const { return frames_[check(k)].name; }
  /// The index in the video (0 for its first frame) of kept frame k.
  /// @param k  0 <= k < size()
  int video_index(int k) const { return frames_[check(k)].index; }

  /// Kept frame k as RGB in [0, 1] with its character mask: the mask file
  /// DIR/<name(k)> when masks_dir is set, else from the background colour.
  /// Throws Error naming the mask file (unreadable, another size, empty) or
  /// "<path> frame N" (no character pixels).
  /// @param k  0 <= k < size()
  TargetFrame load(int k) const {
    const Kept& kept = frames_[check(k)];
    const std::string shown = path_ + " frame " + std::to_string(kept.index);
    cv::Mat bgr;
    try {
      bgr = cv::imdecode(kept.png, cv::IMREAD_COLOR);
    } catch (const cv::Exception&) {
      bgr = cv::Mat();
    }
    if (bgr.empty() || bgr.type() != CV_8UC3) throw Error(shown, "cannot decode the stored frame");
    TargetFrame f;
    f.rgb = ImageF(bgr.cols, bgr.rows, 3);
    float lut[256];
    for (int v = 0; v < 256; ++v) lut[v] = static_cast<float>(v) / 255.0f;  // as read_rgba
    for (int y = 0; y < bgr.rows; ++y) {
      const std::uint8_t* row = bgr.ptr<std::uint8_t>(y);
      for (int x = 0; x < bgr.cols; ++x, row += 3) {
        float* q = f.rgb.pixel(x, y);
        q[0] = lut[row[2]];
        q[1] = lut[row[1]];
        q[2] = lut[row[0]];
      }
    }
    if (!masks_dir_.empty()) {
      const std::string mask_path = mask_path_of(kept.name);
      f.mask = read_mask(mask_path);
      if (f.mask.width != f.rgb.width || f.mask.height != f.rgb.height)
        throw Error(mask_path, "the mask is " + std::to_string(f.mask.width) + "x" +
                                   std::to_string(f.mask.height) + ", its frame " + shown + " is " +
                                   std::to_string(f.rgb.width) + "x" + std::to_string(f.rgb.height));
      if (character_pixel_count(f.mask) == 0) throw Error(mask_path, "empty mask: no character pixels");
      check_target_frame(f, shown);
      check_character_extent(f, mask_path, MaskOrigin::mask_file);
    } else {
      f.mask = mask_from_background(f.rgb, *source_.background, source_.background_tolerance);
      check_target_frame(f, shown);
      check_character_extent(f, shown, MaskOrigin::background, source_.background);
    }
    return f;
  }

 private:
  struct Kept {
    std::string name;
    int index = 0;
    std::vector<std::uint8_t> png;  ///< the frame, 8-bit BGR, PNG-compressed
  };

  std::size_t check(int k) const {
    if (k < 0 || k >= size())
      throw Error(path_, "no kept frame " + std::to_string(k) + " (" + std::to_string(size()) + " kept)");
    return static_cast<std::size_t>(k);
  }
  std::string mask_path_of(const std::string& name) const {
    return (std::filesystem::path(masks_dir_) / name).string();
  }

  std::string path_;
  FrameSource source_;
  std::string masks_dir_;
  std::vector<Kept> frames_;

  friend VideoFrames read_video_frames(const std::string& path, const VideoFrameOptions& options);
};

namespace io_detail {

/// A decoded video frame as 8-bit BGR; empty if it has an unusable layout.
inline cv::Mat video_frame_bgr8(const cv::Mat& m) {
  if (m.empty() || m.dims != 2) return cv::Mat();
  cv::Mat m8 = m;
  if (m.depth() == CV_16U) m.convertTo(m8, CV_8U, 1.0 / 257.0);
  else if (m.depth() != CV_8U) return cv::Mat();
  cv::Mat bgr;
  switch (m8.channels()) {
    case 1: cv::cvtColor(m8, bgr, cv::COLOR_GRAY2BGR); break;
    case 3: bgr = m8; break;
    case 4: cv::cvtColor(m8, bgr, cv::COLOR_BGRA2BGR); break;
    default: return cv::Mat();
  }
  return bgr;
}

}  // namespace io_detail

/// Reads a video: decodes it once, front to back, and keeps frames 0, K, 2K, ...
/// as PNG bytes. Throws Error naming the file: missing, bad options, not a
/// video OpenCV can open, no frames (see VideoFrameOptions::validate), a missing
/// masks folder or a missing mask file for a kept frame.
/// @param path     the video file
/// @param options  every K-th frame, and how the masks are found
inline VideoFrames read_video_frames(const std::string& path, const VideoFrameOptions& options = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw Error(path, "file not found");
  if (fs::is_directory(st)) throw Error(path, "is a folder, not a video file");
  try {
    options.validate();
  } catch (const Error& e) {
    throw Error(path, e.what());
  }
  if (!options.masks_dir.empty() && !fs::is_directory(options.masks_dir, ec))
    throw Error(options.masks_dir, "masks folder not found (for the video " + path + ")");

  VideoFrames out;
  out.path_ = path;
  out.source_ = options.source;
  out.masks_dir_ = options.masks_dir;
  const std::string stem = fs::path(path).stem().string();

  // FFmpeg's own messages (a broken file's "moov atom not found") would
  // stand beside the one-line error below: quiet unless the caller set a
  // level (OpenCV reads the variable when it first opens a video).
  ::setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);
  cv::VideoCapture cap;
  try {
    // FFmpeg when OpenCV has it: other backends may take a file name for an image sequence pattern.
    const int api = cv::videoio_registry::hasBackend(cv::CAP_FFMPEG) ? cv::CAP_FFMPEG : cv::CAP_ANY;
    cap.open(path, api);
  } catch (const cv::Exception&) {
    throw Error(path, "not a video (OpenCV cannot open it)");
  }
  if (!cap.isOpened()) throw Error(path, "not a video (OpenCV cannot open it)");

  int index = 0;
  for (;; ++index) {
    cv::Mat raw;
    bool got = false;
    const bool keep = index % options.every == 0;
    try {
      got = cap.grab() && (!keep || cap.retrieve(raw));
    } catch (const cv::Exception&) {
      got = false;
    }
    if (!got) break;
    if (!keep) continue;
    const std::string shown = path + " frame " + std::to_string(index);
    const cv::Mat bgr = io_detail::video_frame_bgr8(raw);
    if (bgr.empty()) throw Error(shown, "unsupported pixel format");
    if (static_cast<std::uint64_t>(bgr.cols) * static_cast<std::uint64_t>(bgr.rows) > kMaxFramePixels)
      throw Error(shown, "the frame is " + std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows) + " px; lpuppet fits frames of at most 4.2 million pixels (2048x2048): scale the video down");
    VideoFrames::Kept kept;
    char digits[16];
    std::snprintf(digits, sizeof digits, "%06d", index);
    kept.name = stem + "_" + digits + ".png";
    kept.index = index;
    bool ok = false;
    try {
      ok = cv::imencode(".png", bgr, kept.png);
    } catch (const cv::Exception&) {
      ok = false;
    }
    if (!ok) throw Error(shown, "cannot store the frame (PNG encoding failed)");
    out.frames_.push_back(std::move(kept));
  }
  if (out.frames_.empty()) throw Error(path, "no frames (the video is empty or cannot be decoded)");

  // Missing masks are found now, not at frame 800 of a long run.
  if (!out.masks_dir_.empty())
    for (const VideoFrames::Kept& kept : out.frames_)
      if (!fs::is_regular_file(out.mask_path_of(kept.name), ec))
        throw Error(out.mask_path_of(kept.name), "mask not found (for " + path + " frame " +
                                                   std::to_string(kept.index) + ")");
  return out;
}

/// Whether a file name is taken as a video, by its extension (any case):
/// .mp4 .m4v .mov .avi .mkv .webm .mpg .mpeg .wmv .ogv, and .gif (the OpenCV
/// image codecs do not read GIF; FFmpeg does, as a video without alpha).
/// @param path  a file name or path; a .png or other image is never a video
inline bool is_video_path(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  static const char* const kVideo[] = {".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm",
                                       ".mpg", ".mpeg", ".wmv", ".ogv", ".gif"};
  for (const char* v : kVideo)
    if (ext == v) return true;
  return false;
}

}  // namespace lpuppet
