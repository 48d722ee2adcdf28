// segment_frame PUPPET_DIR POSES.json FRAME.png OUT.png
//
// The hard layer segmentation of one frame (docs/method.md §6) from a puppet
// registered at a known pose: OUT.png holds the frame (over white) with the
// colour-coded labels beside it, one colour per layer (white: background).
// The pose is the frame of POSES.json whose "image" is FRAME.png's file name
// (or the only frame there is). The character mask is the frame's alpha; a
// frame without alpha is taken to be on the colour of its border: every pixel
// within 12/255 (per channel) of it and connected to the border is background
// (docs/method.md §7). Prints a legend (layer, colour, pixels) and the time taken.
#include <lpuppet/core/error.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/segment/layers.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

using namespace lpuppet;

namespace {

/// The character mask of a frame without alpha: not the border's colour, or
/// not connected to the border through it.
Mask mask_from_border_colour(const ImageF& rgb) {
  const int W = rgb.width, H = rgb.height;
  // The border colour: the per-channel median of the border pixels.
  std::array<float, 3> bg{};
  for (int c = 0; c < 3; ++c) {
    std::vector<float> v;
    for (int x = 0; x < W; ++x) v.push_back(rgb(x, 0, c)), v.push_back(rgb(x, H - 1, c));
    for (int y = 0; y < H; ++y) v.push_back(rgb(0, y, c)), v.push_back(rgb(W - 1, y, c));
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
    bg[static_cast<std::size_t>(c)] = v[v.size() / 2];
  }
  auto is_bg = [&](int x, int y) {
    for (int c = 0; c < 3; ++c)
      if (std::abs(rgb(x, y, c) - bg[static_cast<std::size_t>(c)]) > 12.f / 255.f + 1e-6f) return false;
    return true;
  };
  Mask mask(W, H, 1, 255);
  std::vector<int> queue;
  auto seed = [&](int x, int y) {
    if (mask(x, y) && is_bg(x, y)) {
      mask(x, y) = 0;
      queue.push_back(y * W + x);
    }
  };
  for (int x = 0; x < W; ++x) seed(x, 0), seed(x, H - 1);
  for (int y = 0; y < H; ++y) seed(0, y), seed(W - 1, y);
  for (std::size_t k = 0; k < queue.size(); ++k) {
    const int x = queue[k] % W, y = queue[k] / W;
    if (x > 0) seed(x - 1, y);
    if (x + 1 < W) seed(x + 1, y);
    if (y > 0) seed(x, y - 1);
    if (y + 1 < H) seed(x, y + 1);
  }
  return mask;
}

int run(int argc, char** argv) {
  if (argc != 5) {
    std::cerr << "usage: segment_frame PUPPET_DIR POSES.json FRAME.png OUT.png\n";
    return 2;
  }
  const std::string puppet_dir = argv[1], poses_file = argv[2], frame_file = argv[3], out_file = argv[4];
  const Puppet puppet = load_puppet(puppet_dir);
  ImageF rgb;
  Mask alpha;
  read_rgba(frame_file, rgb, alpha);
  const std::vector<PoseFrame> poses = read_poses(poses_file, puppet);
  const std::string name = std::filesystem::path(frame_file).filename().string();
  const PoseFrame* pose = nullptr;
  for (const PoseFrame& f : poses)
    if (f.image == name) pose = &f;
  if (!pose && poses.size() == 1) pose = &poses.front();
  if (!pose) throw Error(poses_file, "no frame with \"image\": \"" + name + "\"");

  const bool has_alpha = std::any_of(alpha.data.begin(), alpha.data.end(), [](std::uint8_t a) { return a < 255; });
  const Mask mask = has_alpha ? alpha : mask_from_border_colour(rgb);
  if (std::none_of(mask.data.begin(), mask.data.end(), [](std::uint8_t a) { return a >= 128; }))
    throw Error(frame_file, "no character pixel (the alpha, or the colours off the border's colour)");

  const LayerSegmentation seg = segment_layers(puppet, pose->pose, rgb, mask);

  // The frame over white | the labels (white background).
  const int W = rgb.width, H = rgb.height;
  const ImageF labels = colorize_labels(seg.labels, {1.f, 1.f, 1.f});
  ImageF out(2 * W, H, 3, 1.f);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < 3; ++c) {
        const float a = has_alpha ? alpha(x, y) / 255.f : 1.f;
        out(x, y, c) = a * rgb(x, y, c) + (1.f - a);
        out(W + x, y, c) = labels(x, y, c);
      }
  write_rgb_png(out_file, out);

  std::vector<long> count(puppet.layers.size(), 0);
  for (int l : seg.labels.data)
    if (l >= 0) ++count[static_cast<std::size_t>(l)];
  std::printf("%s: %d character pixels, %d layers, %.1f ms (%d free pixels, %d expansion moves)\n", name.c_str(),
              seg.character_pixels, puppet.layer_count(), seg.seconds * 1e3, seg.free_pixels, seg.moves);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const std::array<float, 3> c = layer_color(l);
    std::printf("  #%02x%02x%02x  %-16s %7ld px\n", static_cast<int>(std::lround(c[0] * 255)),
                static_cast<int>(std::lround(c[1] * 255)), static_cast<int>(std::lround(c[2] * 255)),
                puppet.layers[static_cast<std::size_t>(l)].name.c_str(), count[static_cast<std::size_t>(l)]);
  }
  std::printf("wrote %s\n", out_file.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const Error& e) {
    std::cerr << e.what() << "\n";
  } catch (const std::exception& e) {
    std::cerr << "segment_frame: " << e.what() << "\n";
  }
  return 1;
}
