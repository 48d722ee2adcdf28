// lpuppet retarget --from POSES.json --source DIR --target DIR --out OUT:
// motion transfer onto another puppet (docs/method.md §9, the paper's Figure 16).
#include <lpuppet/apps/animate.hpp>
#include <lpuppet/apps/retarget.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/io/retarget_map_io.hpp>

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
    "usage: lpuppet retarget --from POSES.json --source DIR --target DIR --out OUT [--map MAP.json] [options]\n"
    "\n"
    "Carries the motion of the source puppet's poses to the target puppet (docs/method.md\n"
    "§9, the paper's Figure 16): each mapped handle's motion relative to the\n"
    "reference pose goes to its target handle, the translations scaled by the\n"
    "ratio of the puppets' sizes (the diagonals of their opaque bounding boxes).\n"
    "Target handles the map leaves out follow the nearest mapped handle of their\n"
    "layer; layers with none follow their parent at their joint. Every mapped\n"
    "layer stays joined to its parent. The result is written as lpuppet animate\n"
    "writes it, in-betweens included.\n"
    "\n"
    "  --from FILE          the source's poses (the poses.json of lpuppet fit); the keys\n"
    "  --source DIR         the puppet folder the poses are for\n"
    "  --target DIR         the puppet folder to animate\n"
    "  --map MAP.json       which source layers and handles drive which target ones\n"
    "                       (default: the layers of the same name, handles in order):\n"
    "                       {\"layers\": {\"SOURCE_LAYER\": \"TARGET_LAYER\", ...},\n"
    "                        \"handles\": [[\"SOURCE_LAYER\", i, \"TARGET_LAYER\", j], ...]}\n"
    "                       mapped layers pair their handles in puppet.json order;\n"
    "                       a \"handles\" entry pairs two handles explicitly\n"
    "  --translation-scale R   multiply translations by R (default: the size ratio)\n"
    "  --out OUT            the output folder\n") + kAnimationOptionsHelp;
}  // namespace

int run_retarget(int argc, char** argv) {
  std::set<std::string> valued = kAnimationOptions;
  valued.insert({"from", "source", "target", "map", "out", "translation-scale"});
  const Args args(argc, argv, 2, valued, {"quiet"});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  if (!args.positional().empty()) throw UsageError(args.positional().front(), "unexpected argument (see --help)");
  const std::string poses_file = args.required("from"), source_dir = args.required("source"),
                    target_dir = args.required("target"), out = args.required("out");
  const AnimationSettings settings = animation_settings(args);
  RetargetOptions options;
  options.translation_scale = args.number("translation-scale", 0, 1e-3, 1e3);
  check_output_apart(out, {{source_dir, "the source puppet folder"}, {target_dir, "the target puppet folder"}});

  const Puppet source = load_puppet(source_dir);
  const Puppet target = load_puppet(target_dir);
  const std::vector<PoseFrame> keys = read_poses(poses_file, source);
  if (keys.empty()) throw Error(poses_file, "no frames: an animation needs at least one key");
  RetargetMap map;
  if (args.has("map")) {
    map = read_retarget_map(args.get("map"), source, target);
  } else {
    try {
      map = map_layers_by_name(source, target);
    } catch (const Error& e) {
      throw Error(target_dir, e.problem());
    }
  }
  std::vector<std::string> images;
  std::vector<Pose> source_poses;
  for (const PoseFrame& k : keys) {
    images.push_back(k.image);
    source_poses.push_back(k.pose);
  }
  const std::vector<Pose> carried = retarget_poses(source, target, map, source_poses, options);
  std::vector<PoseFrame> target_keys = keys;
  for (std::size_t i = 0; i < keys.size(); ++i) target_keys[i].pose = carried[i];
  const std::vector<KeyTiming> timing = animation_timing(settings, images);
  const std::vector<AnimationFrame> frames = inbetween_frames(target, carried, timing, settings.inbetweens);
  const std::vector<std::string> names = animation_names(images, frames, poses_file);
  write_animation(out, target, target_keys, frames, names, settings, "lpuppet retarget");
  return 0;
}

}  // namespace lpuppet::cli
