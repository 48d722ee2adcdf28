// lpuppet generate --kind KIND --seed N --out DIR: a cartoon character puppet,
// posed frames and their ground truth, for the demo, tests and benchmarks.
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>

#include <cstdio>
#include <filesystem>
#include <iostream>

#include "args.hpp"
#include "commands.hpp"
#include "output_folder.hpp"

namespace lpuppet::cli {

namespace {
const char* kHelp =
    "usage: lpuppet generate --kind KIND --seed N --out DIR [--frames N] [--width W] [--height H]\n"
    "\n"
    "Makes a cartoon character (flat colours, dark outlines, some texture) as a\n"
    "puppet folder, poses it with known parameters and renders target frames with\n"
    "their ground truth. The frames come from the generator's own finer model, not\n"
    "from the puppet that will be fitted to them.\n"
    "\n"
    "  --kind KIND    articulated | deformable | mixed | occlusion | low-texture\n"
    "  --seed N       the random seed (the same seed gives the same character and poses)\n"
    "  --out DIR      output folder (replaced if it holds an earlier output)\n"
    "  --frames N     number of posed frames (default 6)\n"
    "  --width W      frame width (default 300)\n"
    "  --height H     frame height (default 400)\n"
    "\n"
    "Writes DIR/puppet/ (puppet.json and one RGBA PNG per layer), DIR/frames/frame_NN.png\n"
    "(RGBA, alpha = character) and DIR/truth/: poses.json (the true parameters, docs/method.md §10\n"
    "format), frame_NN.labels.png (0 background, k = 1 + layer index) and, per layer,\n"
    "frame_NN.LAYER.location.pfm: over the reference frame, x and y where each\n"
    "reference pixel lands, and validity (0 not a pixel of the layer, 1 hidden, 2 visible).\n";
}  // namespace

/// Writes a generated character and its frames into `dir` (a fresh folder).
inline void write_generated(const GeneratedCharacter& gc, const std::vector<Pose>& poses, const std::string& dir) {
  namespace fs = std::filesystem;
  save_puppet(gc.puppet, dir + "/puppet");
  fs::create_directories(dir + "/frames");
  fs::create_directories(dir + "/truth");
  std::vector<PoseFrame> truth_frames;
  for (std::size_t i = 0; i < poses.size(); ++i) {
    char stem[32];
    std::snprintf(stem, sizeof stem, "frame_%02d", static_cast<int>(i));
    const TruthFrame t = render_truth(gc.truth, poses[i], &gc.puppet);
    write_rgba_png(dir + "/frames/" + stem + ".png", t.rgb, t.alpha);
    write_labels_png(dir + "/truth/" + stem + ".labels.png", t.labels);
    for (int l = 0; l < gc.puppet.layer_count(); ++l)
      write_pfm(dir + "/truth/" + stem + "." + gc.puppet.layers[l].name + ".location.pfm", t.location[l]);
    PoseFrame f;
    f.image = std::string(stem) + ".png";
    f.pose = poses[i];
    f.confidence = 1.0;
    truth_frames.push_back(f);
  }
  write_poses(dir + "/truth/poses.json", gc.puppet, truth_frames);
}

int run_generate(int argc, char** argv) {
  const Args args(argc, argv, 2, {"kind", "seed", "out", "frames", "width", "height"}, {});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  if (!args.positional().empty()) throw UsageError(args.positional().front(), "unexpected argument (see --help)");
  const CharacterKind kind = [&] {
    try {
      return parse_character_kind(args.required("kind"));
    } catch (const Error& e) {
      throw UsageError("--kind", e.problem());
    }
  }();
  const long seed = args.integer("seed", 1, 0, 2147483647L);
  if (!args.has("seed")) throw UsageError("--seed", "is required (see --help)");
  const std::string out = args.required("out");
  const int frames = static_cast<int>(args.integer("frames", 6, 1, 1000));
  CharacterOptions options;
  options.width = static_cast<int>(args.integer("width", 300, 120, 2048));
  options.height = static_cast<int>(args.integer("height", 400, 160, 2048));  // a puppet is at most 2048 x 2048
  const GeneratedCharacter gc = make_character(kind, static_cast<std::uint64_t>(seed), options);
  const std::vector<Pose> poses = random_sequence(gc.truth, static_cast<std::uint64_t>(seed), frames);
  OutputFolder folder(out, "lpuppet generate");
  write_generated(gc, poses, folder.path());
  folder.commit();
  std::printf("%s: %s character (seed %ld), %s, %s\n", out.c_str(), to_string(kind), seed,
              count_of(gc.puppet.layer_count(), "layer").c_str(), count_of(frames, "frame").c_str());
  return 0;
}

}  // namespace lpuppet::cli
