// lpuppet check --puppet DIR [--out FILE.png]: validate a puppet folder and draw
// what lpuppet sees: layers, meshes, handles, joints and skinning weights.
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/model/triangulate.hpp>
#include <lpuppet/render/rasterize.hpp>

#include <cmath>
#include <cstdio>
#include <iostream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "args.hpp"
#include "commands.hpp"
#include "draw.hpp"

namespace lpuppet::cli {

namespace {
const char* kHelp =
    "usage: lpuppet check --puppet DIR [--out FILE.png]\n"
    "\n"
    "Loads and validates a puppet folder (puppet.json and one RGBA PNG per layer),\n"
    "meshes its layers and computes their skinning weights, prints a line per layer\n"
    "and writes a picture: left, the layers with their meshes, handles (dots) and\n"
    "joints (crosses); right, the skinning weights, each handle its own colour.\n"
    "\n"
    "  --puppet DIR   the puppet folder\n"
    "  --out FILE     the picture (default: DIR/check.png)\n";
}  // namespace

int run_check(int argc, char** argv) {
  const Args args(argc, argv, 2, {"puppet", "out"}, {});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  if (!args.positional().empty()) throw UsageError(args.positional().front(), "unexpected argument (see --help)");
  const std::string dir = args.required("puppet");
  const std::string out = args.get("out", dir + "/check.png");
  const Puppet puppet = load_puppet(dir);

  std::printf("%s: %s, %dx%d, centroid (%.1f, %.1f)\n", dir.c_str(), count_of(puppet.layer_count(), "layer").c_str(), puppet.width,
              puppet.height, puppet.centroid.x(), puppet.centroid.y());
  for (const Layer& l : puppet.layers) {
    const MeshQuality q = mesh_quality(l.mesh);
    int opaque_pixels = 0;
    for (std::uint8_t a : l.alpha.data) opaque_pixels += a >= 128;
    std::printf("  %-12s depth %3d  parent %-12s %6d px  %5d vertices %5d faces  min angle %4.1f deg  "
                "max edge %4.1f px  %d handles  %d joints\n",
                l.name.c_str(), l.depth, l.parent >= 0 ? puppet.layers[l.parent].name.c_str() : "-", opaque_pixels,
                l.mesh.vertex_count(), l.mesh.face_count(), q.min_angle, q.max_edge, l.handle_count(),
                static_cast<int>(l.joints.size()));
  }
  const cv::Mat picture = draw_puppet_check(puppet);
  write_image_atomically(out, picture);
  std::printf("wrote %s\n", out.c_str());
  return 0;
}

}  // namespace lpuppet::cli
