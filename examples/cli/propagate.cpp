// lpuppet propagate --fitted OUT --edit LAYER=NEW.png --out OUT2 FRAME.png...:
// a layer edited once, carried into every fitted frame (docs/method.md §9, the paper's
// Figures 1 and 17).
#include <lpuppet/apps/propagate.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "args.hpp"
#include "commands.hpp"
#include "output_folder.hpp"

namespace lpuppet::cli {

namespace {
const char* kHelp =
    "usage: lpuppet propagate --fitted OUT --edit LAYER=NEW.png [--edit ...] --out OUT2 [options] FRAME.png...\n"
    "\n"
    "Carries a layer's new drawing into every fitted frame (docs/method.md §9, the paper's\n"
    "Figures 1 and 17): draw the change once, on the layer's reference image, and\n"
    "each OUT2/STEM.png is the original drawing FRAME.png with the edited layer's\n"
    "new texture carried there through the fitted deformation, where the fit\n"
    "labels that layer; the rest of the drawing is left as it is.\n"
    "\n"
    "The layer's shape may change too. Where it grew, the new drawing covers what\n"
    "lies behind it (not a nearer layer); where it shrank, the puppet's layers\n"
    "behind it show (their completed texture), or the background. The pixels the\n"
    "fit gives the layer that its warp does not reach, and the gaps that open in a\n"
    "frame between a part the edit added and a layer that part touched in the\n"
    "reference (the paper's pairs of neighbours of different layers that the pose\n"
    "pulls apart), are filled from the edited layer: each takes the colour of the\n"
    "nearest pixel of the warped new drawing.\n"
    "\n"
    "  --fitted OUT         what lpuppet fit wrote for these frames: poses.json,\n"
    "                       STEM.labels.png and puppet/ (frames matched by file name)\n"
    "  --edit LAYER=NEW.png the layer's new drawing, an RGBA PNG of the puppet's\n"
    "                       reference size (its layer PNG, changed): its alpha is the\n"
    "                       new shape; a PNG without alpha keeps the layer's shape.\n"
    "                       Repeat for several layers\n"
    "  --out OUT2           the output folder (replaced as a whole, only if it holds\n"
    "                       an earlier propagation): STEM.png per frame (RGBA if the\n"
    "                       frame has alpha, else RGB), edits.txt (what was done)\n"
    "  --puppet DIR         the puppet the poses fit (default OUT/puppet; give the one\n"
    "                       lpuppet fit was given to reproduce multi-handle layers\n"
    "                       exactly: OUT/puppet is meshed again from its grown texture)\n"
    "  --background R,G,B   for frames without alpha: what shows where an edit leaves\n"
    "                       nothing (0-255 each, default 255,255,255)\n"
    "  --quiet              no progress on stderr, no summary line\n";

/// LAYER=NEW.png: the layer (the first '=' whose left side names a layer) and the file.
std::pair<int, std::string> parse_edit(const std::string& s, const Puppet& puppet, const std::string& puppet_dir) {
  for (std::size_t eq = s.find('='); eq != std::string::npos; eq = s.find('=', eq + 1)) {
    const int l = puppet.find_layer(s.substr(0, eq));
    if (l >= 0) {
      if (eq + 1 >= s.size()) throw UsageError("--edit", "'" + s + "' names no image (expects LAYER=NEW.png)");
      return {l, s.substr(eq + 1)};
    }
  }
  const std::size_t eq = s.find('=');
  if (eq == std::string::npos) throw UsageError("--edit", "expects LAYER=NEW.png, got '" + s + "'");
  std::string names;
  for (int l = 0; l < puppet.layer_count() && l < 12; ++l) names += (l ? ", " : "") + puppet.layers[l].name;
  throw UsageError("--edit", "no layer '" + s.substr(0, eq) + "' in " + puppet_dir + " (its layers: " + names + ")");
}

std::string stem_of(const std::string& path) { return std::filesystem::path(path).stem().string(); }
}  // namespace

int run_propagate(int argc, char** argv) {
  // --edit may be given several times: take those out before the usual parsing.
  std::vector<std::string> edit_args;
  std::vector<char*> rest;
  for (int i = 0; i < argc; ++i) {
    if (i >= 2 && !std::strcmp(argv[i], "--edit")) {
      if (i + 1 >= argc) throw UsageError("--edit", "needs a value");
      edit_args.push_back(argv[++i]);
    } else if (i >= 2 && !std::strncmp(argv[i], "--edit=", 7)) {
      edit_args.push_back(argv[i] + 7);
    } else {
      rest.push_back(argv[i]);
    }
  }
  const Args args(static_cast<int>(rest.size()), rest.data(), 2, {"fitted", "out", "puppet", "background"}, {"quiet"});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  namespace fs = std::filesystem;
  const std::string fitted = args.required("fitted"), out = args.required("out");
  if (edit_args.empty()) throw UsageError("--edit", "is required (see --help)");
  if (args.positional().empty()) throw UsageError("", "no frames given (see --help)");
  const bool quiet = args.flag("quiet");
  PropagateOptions options;
  if (args.has("background")) options.background = parse_colour(args.get("background"));
  std::error_code ec;
  if (!fs::is_directory(fitted, ec)) throw Error(fitted, "not found (expects the output folder of lpuppet fit)");
  const std::string puppet_dir = args.get("puppet", (fs::path(fitted) / "puppet").string());
  check_output_apart(out, {{fitted, "the fitted folder"}, {puppet_dir, "the puppet folder"}});

  // Everything that can be checked before the first frame is checked here.
  const Puppet puppet = load_puppet(puppet_dir);
  const std::string poses_file = (fs::path(fitted) / "poses.json").string();
  const std::vector<PoseFrame> fitted_frames = read_poses(poses_file, puppet);
  std::map<std::string, std::size_t> entry;
  for (std::size_t i = 0; i < fitted_frames.size(); ++i) entry.emplace(fitted_frames[i].image, i);
  std::vector<LayerEdit> edits;
  std::vector<std::string> edit_files;
  for (const std::string& e : edit_args) {
    const auto [layer, file] = parse_edit(e, puppet, puppet_dir);
    for (const LayerEdit& other : edits)
      if (other.layer == layer) throw UsageError("--edit", "layer '" + puppet.layers[layer].name + "' is edited twice");
    io_detail::Decoded d = io_detail::decode_rgba(file);
    if (d.rgb.width != puppet.width || d.rgb.height != puppet.height)
      throw Error(file, "is " + std::to_string(d.rgb.width) + "x" + std::to_string(d.rgb.height) +
                            "; the layers of " + puppet_dir + " are " + std::to_string(puppet.width) + "x" +
                            std::to_string(puppet.height));
    LayerEdit edit;
    edit.layer = layer;
    edit.texture = std::move(d.rgb);
    edit.alpha = d.alpha.empty() ? puppet.layers[layer].alpha : io_detail::alpha_to_mask(d.alpha);
    edits.push_back(std::move(edit));
    edit_files.push_back(file);
  }
  struct Job {
    std::string path, labels;
    std::size_t entry;
  };
  std::vector<Job> jobs;
  std::map<std::string, std::string> stems;
  for (const std::string& path : args.positional()) {
    const std::string name = fs::path(path).filename().string();
    const auto it = entry.find(name);
    if (it == entry.end()) throw Error(path, "has no entry in " + poses_file + " (was it fitted into " + fitted + "?)");
    const auto [prev, fresh] = stems.emplace(stem_of(name), path);
    if (!fresh) throw Error(path, "has the same file name stem as " + prev->second + ": their outputs would overwrite each other");
    const std::string labels = (fs::path(fitted) / (stem_of(name) + ".labels.png")).string();
    if (!fs::is_regular_file(labels, ec)) throw Error(labels, "not found (lpuppet fit writes it for each frame)");
    jobs.push_back({path, labels, it->second});
  }
  const EditPropagator propagate(puppet, edits, options);

  OutputFolder folder(out, "lpuppet propagate");
  std::string record = "lpuppet propagate\nfitted: " + fitted + "\npuppet: " + puppet_dir + "\n";
  for (std::size_t i = 0; i < edits.size(); ++i)
    record += "edit: " + puppet.layers[edits[i].layer].name + " = " + edit_files[i] + "\n";
  PropagationCounts total;
  for (std::size_t j = 0; j < jobs.size(); ++j) {
    const Job& job = jobs[j];
    io_detail::Decoded drawing = io_detail::decode_rgba(job.path);
    const LabelImage labels = read_labels_png(job.labels);
    if (labels.width != drawing.rgb.width || labels.height != drawing.rgb.height)
      throw Error(job.labels, "is " + std::to_string(labels.width) + "x" + std::to_string(labels.height) + ", the frame " +
                                  job.path + " is " + std::to_string(drawing.rgb.width) + "x" +
                                  std::to_string(drawing.rgb.height));
    for (int v : labels.data)
      if (v >= puppet.layer_count())
        throw Error(job.labels, "labels layer " + std::to_string(v) + "; the puppet has " +
                                    std::to_string(puppet.layer_count()) + " layers");
    const Mask alpha = drawing.alpha.empty() ? Mask() : io_detail::alpha_to_mask(drawing.alpha);
    const PropagatedFrame result = propagate(fitted_frames[job.entry].pose, labels, drawing.rgb,
                                             drawing.alpha.empty() ? nullptr : &alpha);
    const std::string name = stem_of(job.path) + ".png";
    if (drawing.alpha.empty())
      write_rgb_png(folder.path() + "/" + name, result.rgb);
    else
      write_rgba_png(folder.path() + "/" + name, result.rgb, result.alpha);
    const PropagationCounts& c = result.counts;
    total.recoloured += c.recoloured;
    total.uncovered += c.uncovered;
    total.grown += c.grown;
    total.filled += c.filled;
    char line[256];
    std::snprintf(line, sizeof line, "%s: %ld recoloured, %ld uncovered, %ld grown, %ld filled\n", name.c_str(),
                  c.recoloured, c.uncovered, c.grown, c.filled);
    record += line;
    if (!quiet) std::fprintf(stderr, "[%d/%d] %s", static_cast<int>(j + 1), static_cast<int>(jobs.size()), line);
  }
  io_detail::write_file_atomic(folder.path() + "/edits.txt", record);
  folder.commit();
  if (!quiet)
    std::printf("%s: %d frame%s, %d edited layer%s (pixels: %ld recoloured, %ld uncovered, %ld grown, %ld filled)\n",
                out.c_str(), static_cast<int>(jobs.size()), jobs.size() == 1 ? "" : "s", static_cast<int>(edits.size()),
                edits.size() == 1 ? "" : "s", total.recoloured, total.uncovered, total.grown, total.filled);
  return 0;
}

}  // namespace lpuppet::cli
