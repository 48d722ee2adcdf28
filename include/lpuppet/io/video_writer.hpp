#pragma once
/// @file video_writer.hpp
/// Frames to a video file that common players open, with OpenCV's
/// cv::VideoWriter: `.mp4` is H.264 (avc1) where the OpenCV build can encode
/// it, else MPEG-4 part 2 (mp4v); `.avi` is Motion JPEG. A video has no
/// alpha, so frames are composited over a background colour (white by
/// default); an odd width or height is padded by one pixel of background
/// (H.264 wants even sizes). The file is written to a temporary sibling and
/// renamed into place by close() (docs/method.md §10: nothing half-written). With
/// video_frames.hpp, the only lpuppet headers that include <opencv2/videoio.hpp>.
/// Every failure throws lpuppet::Error(path, problem).
#include <array>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>
#include <string>
#include <system_error>
#include <utility>

#include "../core/error.hpp"
#include "../core/image.hpp"
#include "file_util.hpp"

namespace lpuppet {

struct VideoWriterOptions {
  double fps = 12;                                           ///< frames per second
  std::array<std::uint8_t, 3> background = {255, 255, 255};  ///< RGB under transparent pixels

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (!(std::isfinite(fps) && fps >= 0.1 && fps <= 240)) throw Error("fps", "must be from 0.1 to 240");
  }
};

/// Writes frames one at a time into a video file (see the file comment).
class VideoFileWriter {
 public:
  /// @param path           ends in .mp4 or .avi
  /// @param width, height  the size of every frame
  VideoFileWriter(std::string path, int width, int height, const VideoWriterOptions& options = {})
      : path_(std::move(path)), width_(width), height_(height), options_(options) {
    namespace fs = std::filesystem;
    options.validate();
    if (width <= 0 || height <= 0 || width > 16384 || height > 16384)
      throw Error(path_, "cannot write a video of " + std::to_string(width) + "x" + std::to_string(height) + " pixels");
    std::string ext = fs::path(path_).extension().string();
    for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (ext != ".mp4" && ext != ".avi") throw Error(path_, "cannot write a video of this type (use .mp4 or .avi)");
    std::error_code ec;
    if (fs::is_directory(path_, ec)) throw Error(path_, "cannot write (a folder of that name exists)");
    const fs::path target(path_);
    tmp_ = (target.parent_path() / ("." + target.stem().string() + ".tmp-" + io_detail::unique_suffix() + ext)).string();
    const cv::Size size(width + (width & 1), height + (height & 1));
    const char* tags[2][2] = {{"avc1", "H.264"}, {"mp4v", "MPEG-4 part 2"}};
    const char* avi[1][2] = {{"MJPG", "Motion JPEG"}};
    const int n = ext == ".mp4" ? 2 : 1;
    for (int i = 0; i < n && !writer_.isOpened(); ++i) {
      const char* const* t = ext == ".mp4" ? tags[i] : avi[i];
      try {
        writer_.open(tmp_, cv::CAP_FFMPEG, cv::VideoWriter::fourcc(t[0][0], t[0][1], t[0][2], t[0][3]), options.fps, size);
      } catch (const cv::Exception&) {
      }
      if (writer_.isOpened()) codec_ = t[1];
    }
    if (!writer_.isOpened()) {
      fs::remove(tmp_, ec);
      throw Error(path_, "cannot write (OpenCV cannot encode " + ext + " video here)");
    }
    frame_ = cv::Mat(size, CV_8UC3);
  }
  ~VideoFileWriter() {
    if (!closed_) {
      writer_.release();
      std::error_code ec;
      std::filesystem::remove(tmp_, ec);
    }
  }
  VideoFileWriter(const VideoFileWriter&) = delete;
  VideoFileWriter& operator=(const VideoFileWriter&) = delete;

  /// The codec in use ("H.264", "MPEG-4 part 2" or "Motion JPEG").
  const std::string& codec() const { return codec_; }
  int frames_written() const { return frames_; }

  /// Appends a frame `repeat` times.
  /// @param rgb    W by H by 3, RGB in [0, 1]
  /// @param alpha  W by H, or empty for an opaque frame
  void write(const ImageF& rgb, const Mask& alpha, int repeat = 1) {
    if (closed_) throw Error(path_, "cannot write: the video is closed");
    if (rgb.width != width_ || rgb.height != height_ || rgb.channels != 3)
      throw Error(path_, "frame " + std::to_string(frames_) + " is " + std::to_string(rgb.width) + "x" +
                             std::to_string(rgb.height) + ", the video " + std::to_string(width_) + "x" +
                             std::to_string(height_));
    if (!alpha.empty() && (alpha.width != width_ || alpha.height != height_))
      throw Error(path_, "the alpha of frame " + std::to_string(frames_) + " is not the video's size");
    const auto& bg = options_.background;
    frame_.setTo(cv::Scalar(bg[2], bg[1], bg[0]));
    for (int y = 0; y < height_; ++y) {
      cv::Vec3b* row = frame_.ptr<cv::Vec3b>(y);
      for (int x = 0; x < width_; ++x) {
        const float a = alpha.empty() ? 1.f : alpha(x, y) / 255.f;
        const float* p = rgb.pixel(x, y);
        for (int c = 0; c < 3; ++c) {
          const float v = std::min(1.f, std::max(0.f, p[c]));
          row[x][2 - c] = cv::saturate_cast<std::uint8_t>(a * 255.f * v + (1.f - a) * bg[static_cast<std::size_t>(c)]);
        }
      }
    }
    for (int r = 0; r < repeat; ++r) {
      writer_.write(frame_);
      ++frames_;
    }
  }

  /// Finishes the file and puts it in place.
  void close() {
    namespace fs = std::filesystem;
    if (closed_) return;
    if (frames_ == 0) throw Error(path_, "cannot write a video without frames");
    writer_.release();
    std::error_code ec;
    if (!fs::exists(tmp_, ec) || fs::file_size(tmp_, ec) == 0) throw Error(path_, "cannot write (the encoder wrote nothing)");
    fs::rename(tmp_, path_, ec);
    if (ec) throw Error(path_, "cannot write (" + ec.message() + ")");
    closed_ = true;
  }

 private:
  std::string path_, tmp_, codec_;
  int width_, height_;
  VideoWriterOptions options_;
  cv::VideoWriter writer_;
  cv::Mat frame_;
  int frames_ = 0;
  bool closed_ = false;
};

}  // namespace lpuppet
