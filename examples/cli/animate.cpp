// lpuppet animate --puppet DIR --poses POSES.json --out OUT: in-betweens
// through key poses, as images, a video, a GIF and a contact sheet (docs/method.md §9).
#include <lpuppet/apps/animate.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>

#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "animation_output.hpp"
#include "args.hpp"
#include "commands.hpp"

namespace lpuppet::cli {

namespace {
const std::string kHelp = std::string(
    "usage: lpuppet animate --puppet DIR --poses POSES.json --out OUT [options]\n"
    "\n"
    "Animates the puppet through key poses (docs/method.md §9, the paper's Figure 15): the\n"
    "keys are the frames of POSES.json in their order (the poses.json of lpuppet fit,\n"
    "keeping the frames you want as keys, or one written by hand), and between each\n"
    "pair of keys it renders in-between poses.\n"
    "\n"
    "  --puppet DIR         the puppet folder the poses are for (for a fit, the one it\n"
    "                       was given, or its completed OUT/puppet)\n"
    "  --poses FILE         the keys: {\"frames\": [{\"image\": ..., \"scale\": s, \"layers\": {...}}]}\n"
    "  --out OUT            the output folder\n") + kAnimationOptionsHelp;
}  // namespace

int run_animate(int argc, char** argv) {
  std::set<std::string> valued = kAnimationOptions;
  valued.insert({"puppet", "poses", "out"});
  const Args args(argc, argv, 2, valued, {"quiet"});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  if (!args.positional().empty()) throw UsageError(args.positional().front(), "unexpected argument (see --help)");
  const std::string dir = args.required("puppet"), poses_file = args.required("poses"), out = args.required("out");
  const AnimationSettings settings = animation_settings(args);
  check_output_apart(out, {{dir, "the puppet folder"}});

  const Puppet puppet = load_puppet(dir);
  const std::vector<PoseFrame> keys = read_poses(poses_file, puppet);
  if (keys.empty()) throw Error(poses_file, "no frames: an animation needs at least one key");
  std::vector<std::string> images;
  std::vector<Pose> key_poses;
  for (const PoseFrame& k : keys) {
    images.push_back(k.image);
    key_poses.push_back(k.pose);
  }
  const std::vector<KeyTiming> timing = animation_timing(settings, images);
  const std::vector<AnimationFrame> frames = inbetween_frames(puppet, key_poses, timing, settings.inbetweens);
  const std::vector<std::string> names = animation_names(images, frames, poses_file);
  write_animation(out, puppet, keys, frames, names, settings, "lpuppet animate");
  return 0;
}

}  // namespace lpuppet::cli
