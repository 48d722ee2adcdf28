// lpuppet render --puppet DIR --pose POSES.json --out DIR: the puppet at each pose.
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/render/rasterize.hpp>

#include <cstdio>
#include <filesystem>
#include <iostream>
#include <set>

#include "args.hpp"
#include "commands.hpp"
#include "output_folder.hpp"

namespace lpuppet::cli {

namespace {
const char* kHelp =
    "usage: lpuppet render --puppet DIR --pose POSES.json --out DIR [--width W --height H]\n"
    "\n"
    "Renders the puppet at every pose of POSES.json (the poses.json of lpuppet fit, or\n"
    "of lpuppet generate's truth/), back to front with texture and alpha.\n"
    "\n"
    "  --puppet DIR   the puppet folder\n"
    "  --pose FILE    poses: {\"frames\": [{\"image\": ..., \"scale\": s, \"layers\": {...}}]}\n"
    "  --out DIR      writes STEM.png (RGBA) and STEM.labels.png (0 background,\n"
    "                 k = 1 + layer index) per frame, STEM from the frame's image name;\n"
    "                 DIR is new, empty or an earlier output of lpuppet render, replaced\n"
    "                 whole when every frame is rendered\n"
    "  --width W, --height H   output size (default: the puppet's reference size)\n";
}  // namespace

int run_render(int argc, char** argv) {
  const Args args(argc, argv, 2, {"puppet", "pose", "out", "width", "height"}, {});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  if (!args.positional().empty()) throw UsageError(args.positional().front(), "unexpected argument (see --help)");
  const std::string dir = args.required("puppet"), poses_file = args.required("pose"), out = args.required("out");
  RenderOptions ro;
  ro.width = static_cast<int>(args.integer("width", 0, 1, 16384));
  ro.height = static_cast<int>(args.integer("height", 0, 1, 16384));
  const Puppet puppet = load_puppet(dir);
  const std::vector<PoseFrame> frames = read_poses(poses_file, puppet);
  check_output_apart(out, {{dir, "the puppet folder"}});
  OutputFolder folder(out, "lpuppet render");
  std::set<std::string> written;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    std::string stem = std::filesystem::path(frames[i].image).stem().string();
    if (stem.empty()) {
      char buf[32];
      std::snprintf(buf, sizeof buf, "frame_%03d", static_cast<int>(i));
      stem = buf;
    }
    const Rendering r = render(puppet, frames[i].pose, ro);
    if (!written.insert(stem).second)
      throw Error(poses_file, "names frame '" + stem + "' twice: their renderings would overwrite each other");
    write_rgba_png(folder.path() + "/" + stem + ".png", r.color, r.alpha);
    write_labels_png(folder.path() + "/" + stem + ".labels.png", r.layer);
  }
  folder.commit();
  std::printf("%s: rendered %d frame%s\n", out.c_str(), static_cast<int>(frames.size()), frames.size() == 1 ? "" : "s");
  return 0;
}

}  // namespace lpuppet::cli
