// lpuppet fit --puppet DIR --out OUT FRAME.png...: the pose of every frame (SPEC §7).
#include <lpuppet/fit/baselines.hpp>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/fit/texture_completion.hpp>
#include <lpuppet/io/frame_io.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <sstream>

#include "args.hpp"
#include "commands.hpp"
#include "draw.hpp"

namespace lpuppet::cli {

namespace {
const char* kHelp =
    "usage: lpuppet fit --puppet DIR --out OUT [options] FRAME.png...\n"
    "\n"
    "Fits the puppet to every frame, in the order given, each frame starting from\n"
    "the previous frame's fit (SPEC.md §2), and writes into OUT:\n"
    "  poses.json         per frame: parent, scale, handle parameters per layer,\n"
    "                     energy, confidence in [0, 1], seconds\n"
    "  STEM.labels.png    0 background, k = 1 + the layer's index in puppet.json\n"
    "  STEM.warped.png    the puppet at the fitted pose (RGBA, frame size)\n"
    "  STEM.overlay.png   the warped puppet blended over the frame\n"
    "  tracks.json        with --track: where each point landed in each frame\n"
    "  puppet/            the puppet after texture completion\n"
    "Every file is written whole (through a temporary file); poses.json, tracks.json\n"
    "and puppet/ are rewritten after each frame, so a failure at frame k leaves the\n"
    "outputs of frames 1..k-1 intact.\n"
    "\n"
    "  --puppet DIR          the puppet folder (puppet.json + layer PNGs)\n"
    "  --out OUT             the output folder (created if missing)\n"
    "  --track POINTS.json   {\"points\": [{\"layer\": \"head\", \"at\": [x, y]}, ...]}\n"
    "  --background R,G,B    frames are RGB on this background colour (0-255 each);\n"
    "                        enclosed pixels of that colour stay character\n"
    "  --masks DIR           a mask per frame, DIR/<frame file name> (alpha, or grey >= 128)\n"
    "  --from previous|reference   where each frame starts (default previous)\n"
    "  --first-match start|drawing\n"
    "                        what the first iteration of a frame matches: the puppet\n"
    "                        posed as the frame starts (default; frames of one\n"
    "                        animation) or the drawing (unrelated poses)\n"
    "  --model layered|single-layer|layered-rigid   lpuppet, or a baseline (SPEC.md §5)\n"
    "  --grid N              single-layer: handles on an N-cell grid (default 4)\n"
    "  --iterations N        at most N iterations per frame (default 12)\n"
    "  --bare-weight W       tau_bare: how hard the character pixels the puppet leaves\n"
    "                        bare pull its bendable layers (default 0.3; 0: off)\n"
    "  --pair-weight W       w_pair of the layer segmentation (default 7, SPEC.md;\n"
    "                        1 keeps the thin slivers a layer behind shows)\n"
    "  --threads N           threads (default 1; results do not depend on it)\n"
    "  --seed N              seed of the random sampling (default 0)\n"
    "  --no-texture          skip texture completion\n"
    "  --quiet               no progress on stderr, no summary line\n";

std::array<float, 3> parse_colour(const std::string& s) {
  std::array<float, 3> c{};
  std::stringstream ss(s);
  std::string part;
  int k = 0;
  while (std::getline(ss, part, ',')) {
    char* end = nullptr;
    const long v = std::strtol(part.c_str(), &end, 10);
    if (k >= 3 || part.empty() || *end != '\0' || v < 0 || v > 255)
      throw Error("--background", "expects R,G,B with each from 0 to 255, got '" + s + "'");
    c[static_cast<std::size_t>(k++)] = static_cast<float>(v) / 255.f;
  }
  if (k != 3) throw Error("--background", "expects R,G,B with each from 0 to 255, got '" + s + "'");
  return c;
}

/// The frame composited over white, the warped puppet at half opacity on top.
cv::Mat overlay(const TargetFrame& f, const Rendering& r) {
  cv::Mat out(f.height(), f.width(), CV_8UC3);
  for (int y = 0; y < f.height(); ++y)
    for (int x = 0; x < f.width(); ++x) {
      const float a = f.mask(x, y) / 255.f, w = 0.5f * r.alpha(x, y) / 255.f;
      cv::Vec3b& o = out.at<cv::Vec3b>(y, x);
      for (int c = 0; c < 3; ++c) {
        const float frame = a * f.rgb(x, y, c) + (1 - a);
        o[2 - c] = cv::saturate_cast<uchar>(255.f * ((1 - w) * frame + w * r.color(x, y, c)));
      }
    }
  return out;
}

std::string stem_of(const std::string& path) { return std::filesystem::path(path).stem().string(); }
}  // namespace

int run_fit(int argc, char** argv) {
  const Args args(argc, argv, 2,
                  {"puppet", "out", "track", "background", "masks", "from", "model", "grid", "iterations", "threads",
                   "seed", "pair-weight", "bare-weight", "first-match"},
                  {"quiet", "no-texture"});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  const std::string dir = args.required("puppet"), out = args.required("out");
  const std::vector<std::string>& frames = args.positional();
  if (frames.empty()) throw Error("lpuppet fit", "no frames given (see --help)");
  const std::string from = args.get("from", "previous"), model_name = args.get("model", "layered");
  if (from != "previous" && from != "reference") throw Error("--from", "expects previous or reference, got '" + from + "'");
  const std::string first_match = args.get("first-match", "start");
  if (first_match != "start" && first_match != "drawing")
    throw Error("--first-match", "expects start or drawing, got '" + first_match + "'");
  if (model_name != "layered" && model_name != "single-layer" && model_name != "layered-rigid")
    throw Error("--model", "expects layered, single-layer or layered-rigid, got '" + model_name + "'");
  const bool quiet = args.flag("quiet");
  FrameSource source;
  if (args.has("background")) source.background = parse_colour(args.get("background"));
  const std::string masks = args.get("masks");
  if (!masks.empty() && !std::filesystem::is_directory(masks)) throw Error(masks, "is not a folder");
  CaptureOptions options;
  options.max_iterations = static_cast<int>(args.integer("iterations", 12, 1, 100));
  options.threads = static_cast<int>(args.integer("threads", 1, 1, 256));
  options.tau_bare = args.number("bare-weight", options.tau_bare, 0.0, 1000.0);
  options.match_posed_from = first_match == "drawing" ? 2 : 1;  // CaptureOptions::match_posed_from
  options.segmentation.w_pair = args.number("pair-weight", options.segmentation.w_pair, 0.0, 1000.0);
  options.matching.match.seed = static_cast<std::uint64_t>(args.integer("seed", 0, 0, 2147483647L));
  const int grid = static_cast<int>(args.integer("grid", 4, 1, 64));
  if (out == dir) throw Error(out, "the output folder must not be the puppet folder");

  // Everything that can be checked before the first frame is checked here.
  const Puppet puppet = load_puppet(dir);
  std::vector<TrackPoint> points;
  if (args.has("track")) points = read_track_points(args.get("track"), puppet);
  ModelPuppet model = model_name == "single-layer"    ? single_layer_model(puppet, grid)
                      : model_name == "layered-rigid" ? layered_rigid_model(puppet)
                                                      : layered_model(puppet);
  const Rendering puppet_reference = composite_reference(puppet);
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec || !std::filesystem::is_directory(out)) throw Error(out, "cannot create the output folder");

  std::vector<PoseFrame> fitted;
  std::vector<TrackFrame> tracks;
  Pose previous = Pose::reference(model.puppet);
  std::string previous_name;
  const int N = static_cast<int>(frames.size());
  for (int i = 0; i < N; ++i) {
    const std::string& path = frames[static_cast<std::size_t>(i)];
    const std::string name = std::filesystem::path(path).filename().string(), stem = stem_of(path);
    FrameSource fs = source;
    if (!masks.empty()) fs.mask_path = (std::filesystem::path(masks) / name).string();
    const TargetFrame frame = read_frame(path, fs);
    const bool from_previous = from == "previous" && !fitted.empty();
    const Pose start = from_previous ? previous : Pose::reference(model.puppet);
    const auto t0 = std::chrono::steady_clock::now();
    const CaptureResult r = capture_pose(model.puppet, start, frame, options, [&](const CaptureProgress& p) {
      if (!quiet)
        std::fprintf(stderr, "frame %d/%d %s: iteration %d/%d, energy %.4g, moved %.3g px, %.2f s\n", i + 1, N,
                     name.c_str(), p.iteration, p.max_iterations, p.energy, p.moved_px, p.seconds);
      return true;
    });
    if (!args.flag("no-texture")) complete_texture(model.puppet, r, frame);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

    write_labels_png(out + "/" + stem + ".labels.png",
                     puppet_labels(model, r.labels, r.correspondence, puppet_reference));
    write_rgba_png(out + "/" + stem + ".warped.png", r.rendering.color, r.rendering.alpha);
    write_image_atomically(out + "/" + stem + ".overlay.png", overlay(frame, r.rendering));
    PoseFrame pf;
    pf.image = name;
    pf.parent = from_previous ? previous_name : "";
    pf.pose = r.pose;
    pf.energy = r.energy.total();
    pf.confidence = r.confidence;
    pf.seconds = seconds;
    fitted.push_back(pf);
    write_poses(out + "/poses.json", model.puppet, fitted);
    if (!points.empty()) {
      TrackFrame tf;
      tf.image = name;
      for (const TrackPoint& t : points) tf.points.push_back(model_point(model, r.pose, t.layer, t.at));
      tracks.push_back(tf);
      write_tracks(out + "/tracks.json", tracks);
    }
    save_puppet(model.puppet, out + "/puppet");
    if (!quiet)
      std::fprintf(stderr, "frame %d/%d %s: done, %d iterations%s, confidence %.2f, %.2f s\n", i + 1, N, name.c_str(),
                   r.iterations, r.converged ? " (converged)" : "", r.confidence, seconds);
    previous = r.pose;
    previous_name = name;
  }
  if (!quiet) std::printf("%s: fitted %d frame%s\n", out.c_str(), N, N == 1 ? "" : "s");
  return 0;
}

}  // namespace lpuppet::cli
