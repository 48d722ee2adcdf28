#pragma once
// What lpuppet animate and lpuppet retarget write (docs/method.md §9): every frame of
// an animation through key poses as the RGBA image lpuppet render writes, the
// poses of all frames, a video, an animated GIF and a contact sheet, into an
// output folder written whole or not at all.
#include <lpuppet/apps/animate.hpp>
#include <lpuppet/io/gif.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/timing_io.hpp>
#include <lpuppet/io/video_writer.hpp>
#include <lpuppet/render/contact_sheet.hpp>
#include <lpuppet/render/rasterize.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <vector>

#include "args.hpp"
#include "output_folder.hpp"

namespace lpuppet::cli {

/// The options both commands share (their help text: kAnimationOptionsHelp).
struct AnimationSettings {
  InbetweenOptions inbetweens;
  std::string timing_file;  ///< "" for none
  double fps = 12;
  RenderOptions size;
  bool quiet = false;
};

inline const char* kAnimationOptionsHelp =
    "  --inbetweens N       frames between consecutive keys (default 3; 0: the keys alone)\n"
    "  --curve linear|smooth   straight from key to key (default), or a spline\n"
    "                       through the keys with no corner at a key\n"
    "  --timing TIMING.json per key: a hold and an easing (see below)\n"
    "  --fps F              frames per second of the video and the GIF (default 12)\n"
    "  --width W, --height H   output size (default: the puppet's reference size)\n"
    "  --quiet              no progress on stderr, no summary line\n"
    "\n"
    "Between two keys, each handle's angle turns the shorter way round, its\n"
    "translation and the global scale move along the curve, and every layer tied\n"
    "to its parent by a joint is carried by the parent's motion, so hinges hold.\n"
    "\n"
    "Writes into OUT (replaced as a whole, only if it holds an earlier animation):\n"
    "  STEM.png           each key, RGBA, as lpuppet render writes that pose\n"
    "  STEM+KK.png        the in-betweens after key STEM (KK = 01, 02, ...)\n"
    "  poses.json         the pose of every frame in order (lpuppet render reads it)\n"
    "  animation.mp4      H.264 (or MPEG-4 part 2) on white; a held key repeats\n"
    "  animation.gif      looping, on white, one palette of 256 colours, no dithering\n"
    "  sheet.png          every frame in order, the keys framed in orange\n"
    "\n"
    "TIMING.json (every field optional; a key named by its image name or stem):\n"
    "  {\"default\": {\"easing\": \"ease-in-out\"},\n"
    "   \"keys\": {\"walk_03.png\": {\"hold\": 4, \"easing\": \"ease-out\"}, \"walk_07\": {\"inbetweens\": 8}}}\n"
    "  hold        extra frames the key stays on screen (default 0)\n"
    "  easing      the motion from this key to the next: linear (default), ease-in\n"
    "              (starts slowly), ease-out (slows into the next key), ease-in-out\n"
    "  inbetweens  frames between this key and the next (default --inbetweens)\n";

inline const std::set<std::string> kAnimationOptions = {"inbetweens", "curve", "timing", "fps", "width", "height"};

inline AnimationSettings animation_settings(const Args& args) {
  AnimationSettings s;
  s.inbetweens.inbetweens = static_cast<int>(args.integer("inbetweens", 3, 0, KeyTiming::kMaxInbetweens));
  try {
    s.inbetweens.curve = parse_curve(args.get("curve", "linear"));
  } catch (const Error& e) {
    throw UsageError("--curve", e.problem());
  }
  s.timing_file = args.get("timing");
  s.fps = args.number("fps", 12, 0.1, 240);
  s.size.width = static_cast<int>(args.integer("width", 0, 1, 16384));
  s.size.height = static_cast<int>(args.integer("height", 0, 1, 16384));
  s.quiet = args.flag("quiet");
  return s;
}

/// The output names of the frames: STEM.png for a key, STEM+KK.png after it.
/// Throws Error(poses_file, ...) where two frames would share a name.
inline std::vector<std::string> animation_names(const std::vector<std::string>& key_images,
                                                const std::vector<AnimationFrame>& frames, const std::string& poses_file) {
  std::vector<std::string> stems;
  for (std::size_t k = 0; k < key_images.size(); ++k) {
    std::string stem = std::filesystem::path(key_images[k]).stem().string();
    if (stem.empty()) {
      char buf[32];
      std::snprintf(buf, sizeof buf, "frame_%03d", static_cast<int>(k));
      stem = buf;
    }
    stems.push_back(stem);
  }
  std::vector<std::string> names;
  std::map<std::string, std::size_t> seen;
  for (const AnimationFrame& f : frames) {
    const std::string& stem = stems[static_cast<std::size_t>(f.key)];
    std::string name = stem;
    if (f.step > 0) {
      const int digits = std::max(2, static_cast<int>(std::to_string(f.steps).size()));
      char buf[32];
      std::snprintf(buf, sizeof buf, "+%0*d", digits, f.step);
      name += buf;
    }
    name += ".png";
    const auto [it, fresh] = seen.emplace(name, static_cast<std::size_t>(f.key));
    if (!fresh)
      throw Error(poses_file, "frames '" + key_images[it->second] + "' and '" + key_images[static_cast<std::size_t>(f.key)] +
                                  "' would both write " + name + " (rename one)");
    names.push_back(name);
  }
  return names;
}

/// The key timings for the keys (empty without --timing).
inline std::vector<KeyTiming> animation_timing(const AnimationSettings& s, const std::vector<std::string>& key_images) {
  if (s.timing_file.empty()) return {};
  return read_timing(s.timing_file, key_images);
}

/// A frame composited over white and scaled by `scale` (≤ 1), for the contact sheet.
inline ImageF thumbnail_of(const Rendering& r, double scale) {
  cv::Mat full(r.color.height, r.color.width, CV_32FC3);
  for (int y = 0; y < r.color.height; ++y)
    for (int x = 0; x < r.color.width; ++x) {
      const float a = r.alpha(x, y) / 255.f;
      cv::Vec3f& o = full.at<cv::Vec3f>(y, x);
      for (int c = 0; c < 3; ++c) o[c] = a * r.color(x, y, c) + (1 - a);
    }
  cv::Mat small;
  const cv::Size size(std::max(1, static_cast<int>(std::lround(full.cols * scale))),
                      std::max(1, static_cast<int>(std::lround(full.rows * scale))));
  cv::resize(full, small, size, 0, 0, cv::INTER_AREA);
  return from_cv<float>(small);
}

/// Renders and writes every frame (see the file comment) into OUT.
/// @param keys   the key frames as read (image names and confidences)
/// @param frames inbetween_frames of their poses
/// @param kind   the command, "lpuppet animate": an earlier output of another is not replaced
inline void write_animation(const std::string& out, const Puppet& puppet, const std::vector<PoseFrame>& keys,
                            const std::vector<AnimationFrame>& frames, const std::vector<std::string>& names,
                            const AnimationSettings& s, const std::string& kind) {
  namespace fs = std::filesystem;
  const int W = s.size.width > 0 ? s.size.width : puppet.width, H = s.size.height > 0 ? s.size.height : puppet.height;
  OutputFolder folder(out, kind);
  const std::string dir = folder.path();
  VideoWriterOptions vo;
  vo.fps = s.fps;
  std::string video_name = "animation.mp4";
  std::unique_ptr<VideoFileWriter> video;
  try {
    video = std::make_unique<VideoFileWriter>(dir + "/" + video_name, W, H, vo);
  } catch (const Error&) {  // no MP4 encoder in this OpenCV build: Motion JPEG
    video_name = "animation.avi";
    video = std::make_unique<VideoFileWriter>(dir + "/" + video_name, W, H, vo);
  }
  GifWriter gif(dir + "/animation.gif", W, H);
  const int n = static_cast<int>(frames.size());
  const double sheet_size = std::clamp(2400.0 / std::sqrt(static_cast<double>(n)), 64.0, 160.0);
  const double thumb_scale = std::min(1.0, sheet_size / std::max(W, H));
  std::vector<ImageF> thumbs;
  std::vector<PoseFrame> poses;
  Rendering r;
  int shown = 0;
  for (int i = 0; i < n; ++i) {
    const AnimationFrame& f = frames[static_cast<std::size_t>(i)];
    const std::string& name = names[static_cast<std::size_t>(i)];
    render_into(puppet, f.pose, r, RenderOptions{W, H});
    write_rgba_png(dir + "/" + name, r.color, r.alpha);
    video->write(r.color, r.alpha, f.repeat);
    gif.add_frame(r.color, r.alpha, f.repeat / s.fps);
    thumbs.push_back(thumbnail_of(r, thumb_scale));
    PoseFrame p;
    p.image = name;
    p.pose = f.pose;
    const PoseFrame& key = keys[static_cast<std::size_t>(f.key)];
    p.confidence = f.step == 0 ? key.confidence : std::min(key.confidence, keys[static_cast<std::size_t>(f.key) + 1].confidence);
    poses.push_back(std::move(p));
    shown += f.repeat;
    if (!s.quiet) std::fprintf(stderr, "[%d/%d] %s\n", i + 1, n, name.c_str());
  }
  write_poses(dir + "/poses.json", puppet, poses);
  video->close();
  gif.write();
  std::vector<SheetFrame> sheet;
  for (int i = 0; i < n; ++i) {
    const AnimationFrame& f = frames[static_cast<std::size_t>(i)];
    const std::string& name = names[static_cast<std::size_t>(i)];
    sheet.push_back({&thumbs[static_cast<std::size_t>(i)], nullptr, fs::path(name).stem().string(), f.step == 0});
  }
  ContactSheetOptions so;
  so.thumbnail = static_cast<int>(std::lround(sheet_size));
  write_rgb_png(dir + "/sheet.png", contact_sheet(sheet, so));
  const std::string codec = video->codec();
  folder.commit();
  if (!s.quiet) {
    const int key_count = static_cast<int>(keys.size());
    std::printf("%s: %d key%s, %d in-between%s, %s shown (%.2f s at %g fps): %s (%s), animation.gif, sheet.png\n",
                out.c_str(), key_count, key_count == 1 ? "" : "s", n - key_count, n - key_count == 1 ? "" : "s", count_of(shown, "frame").c_str(),
                shown / s.fps, s.fps, video_name.c_str(), codec.c_str());
  }
}

}  // namespace lpuppet::cli
