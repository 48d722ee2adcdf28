// lpuppet fit --puppet DIR --out OUT FRAME.png...: the pose of every frame (docs/method.md §10).
#include <lpuppet/fit/baselines.hpp>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/fit/sequence.hpp>
#include <lpuppet/io/frame_io.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/io/video_frames.hpp>

#include <atomic>
#include <chrono>
#include <unistd.h>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <map>
#include <memory>
#include <sstream>

#include "args.hpp"
#include "commands.hpp"
#include "draw.hpp"
#include "output_folder.hpp"

namespace lpuppet::cli {

namespace {
const char* kHelp =
    "usage: lpuppet fit --puppet DIR --out OUT [options] FRAME.png|VIDEO...\n"
    "\n"
    "Fits the puppet to every frame as one job (docs/method.md §7, §8): the frames are\n"
    "fitted in the order of the minimum spanning tree of their image distances,\n"
    "rooted at the reference, each from its tree parent's fit and seeing the\n"
    "texture completed by the frames of the tree's earlier levels. Writes into OUT:\n"
    "  poses.json         per frame, in command-line order: parent (the frame it\n"
    "                     started from, \"\" the reference pose), scale, handle\n"
    "                     parameters per layer, energy, confidence in [0, 1], seconds\n"
    "  STEM.labels.png    0 background, k = 1 + the layer's index in puppet.json\n"
    "  STEM.labels.preview.png  the labels in the layer colours of lpuppet check\n"
    "  STEM.warped.png    the puppet at the fitted pose (RGBA, frame size)\n"
    "  STEM.overlay.png   the warped puppet blended over the frame\n"
    "  tracks.json        with --track: where each point landed in each frame\n"
    "  puppet/            the puppet after texture completion by every frame\n"
    "  .lpuppet-output    the files lpuppet wrote into OUT: OUT must be new, empty or\n"
    "                     an earlier output of lpuppet fit, and a file not listed there\n"
    "                     is never written over; OUT may not be, hold or lie inside\n"
    "                     the puppet folder\n"
    "Every file is written whole (through a temporary file); poses.json and\n"
    "tracks.json are rewritten after each frame, so a failure leaves the outputs\n"
    "of the frames already fitted intact; puppet/ is written when the job ends.\n"
    "Every frame is read before the first is fitted: a bad one stops the job\n"
    "before anything is written. A video file (.mp4, .avi, .mkv, ...) stands for\n"
    "its frames, named STEM_000123.png after the video and the frame number.\n"
    "\n"
    "  --puppet DIR          the puppet folder (puppet.json + layer PNGs)\n"
    "  --out OUT             the output folder (created if missing)\n"
    "  --track POINTS.json   {\"points\": [{\"layer\": \"head\", \"at\": [x, y]}, ...]}\n"
    "  --background R,G,B    frames are RGB on this background colour (0-255 each);\n"
    "                        enclosed pixels of that colour stay character; a frame\n"
    "                        with transparent pixels keeps its alpha\n"
    "  --masks DIR           a mask per frame, DIR/<frame file name> (alpha, or grey >= 128)\n"
    "  --every K             of a video, every K-th frame (default 1)\n"
    "  --order tree|given    the fitting order: the spanning tree (default), or the\n"
    "                        command-line order, each frame after the previous one\n"
    "  --from parent|reference   where each frame starts: its parent's fit (default;\n"
    "                        'previous' is the same) or the reference pose\n"
    "  --start POSES.json    start the frames named there from the poses given\n"
    "                        (a correction made by hand)\n"
    "  --only STEM,...       fit again just these frames into an existing OUT (the\n"
    "                        same frames on the command line): their entries and\n"
    "                        files are rewritten, the others' left as they are,\n"
    "                        puppet/ too\n"
    "  --cycle-consistency   the first iteration of each frame matches the drawing\n"
    "                        with matches made consistent over all the frames\n"
    "                        (docs/method.md §8; every pair of frames up to 12, beyond\n"
    "                        each frame with its parent and 4 nearest)\n"
    "  --first-match start|drawing\n"
    "                        what the first iteration of a frame matches: the puppet\n"
    "                        posed as the frame starts (default; frames of one\n"
    "                        animation) or the drawing (unrelated poses)\n"
    "  --model layered|single-layer|layered-rigid   lpuppet, or a baseline (docs/method.md §11)\n"
    "  --grid N              single-layer: handles on an N-cell grid (default 4)\n"
    "  --iterations N        at most N iterations per frame (default 12)\n"
    "  --bare-weight W       tau_bare: how hard the character pixels the puppet leaves\n"
    "                        bare pull its bendable layers (default 0.3; 0: off)\n"
    "  --pair-weight W       w_pair of the layer segmentation (default 7, docs/method.md §6.4;\n"
    "                        1 keeps the thin slivers a layer behind shows)\n"
    "  --threads N           threads (default 1): frames of different subtrees at\n"
    "                        once; the results do not depend on it\n"
    "  --seed N              seed of the random sampling (default 0)\n"
    "  --no-texture          skip texture completion\n"
    "  --texture-from levels|ancestors\n"
    "                        whose texture completion a frame sees: every frame of\n"
    "                        the tree's earlier levels (default; the frames of a\n"
    "                        level are fitted at once) or its tree ancestors only\n"
    "                        (every subtree at once)\n"
    "  --quiet               no progress on stderr, no summary line\n"
    "\n"
    "The summary line names the doubtful frames: confidence below 0.88 after the\n"
    "retries (docs/method.md §7.5-7.6); look at their overlays first. A frame must be\n"
    "at least 8 px a side and at most 4.2 million pixels, and its character may not\n"
    "be (almost) the whole frame. Usage errors exit with 2, other errors with 1.\n";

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

/// One frame of the command line: a PNG file, or frame k of a video.
struct FrameEntry {
  std::string path;             ///< the PNG, or the video
  const VideoFrames* video = nullptr;
  int k = -1;                   ///< in the video
  std::string name;             ///< file name in the outputs
};

}  // namespace

int run_fit(int argc, char** argv) {
  const Args args(argc, argv, 2,
                  {"puppet", "out", "track", "background", "masks", "from", "model", "grid", "iterations", "threads",
                   "seed", "pair-weight", "bare-weight", "first-match", "order", "start", "only", "every", "texture-from"},
                  {"quiet", "no-texture", "cycle-consistency"});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  const std::string dir = args.required("puppet"), out = args.required("out");
  if (args.positional().empty()) throw UsageError("", "no frames given (see --help)");
  std::string from = args.get("from", "parent");
  if (from == "previous") from = "parent";
  if (from != "parent" && from != "reference")
    throw UsageError("--from", "expects parent or reference, got '" + from + "'");
  const std::string order = args.get("order", "tree"), model_name = args.get("model", "layered");
  if (order != "tree" && order != "given") throw UsageError("--order", "expects tree or given, got '" + order + "'");
  const std::string first_match = args.get("first-match", "start");
  if (first_match != "start" && first_match != "drawing")
    throw UsageError("--first-match", "expects start or drawing, got '" + first_match + "'");
  if (model_name != "layered" && model_name != "single-layer" && model_name != "layered-rigid")
    throw UsageError("--model", "expects layered, single-layer or layered-rigid, got '" + model_name + "'");
  const bool quiet = args.flag("quiet");
  FrameSource source;
  if (args.has("background")) source.background = parse_colour(args.get("background"));
  const std::string masks = args.get("masks");
  if (!masks.empty() && !std::filesystem::is_directory(masks)) throw Error(masks, "is not a folder");
  SequenceOptions job;
  job.order = order == "given" ? FittingOrder::given : FittingOrder::tree;
  job.start = from == "reference" ? FrameStart::reference : FrameStart::parent;
  job.threads = static_cast<int>(args.integer("threads", 1, 1, 256));
  job.complete_texture = !args.flag("no-texture");
  job.cycle_consistency = args.flag("cycle-consistency");
  const std::string texture_from = args.get("texture-from", "levels");
  if (texture_from != "levels" && texture_from != "ancestors")
    throw UsageError("--texture-from", "expects levels or ancestors, got '" + texture_from + "'");
  job.texture_sharing = texture_from == "ancestors" ? TextureSharing::ancestors : TextureSharing::earlier_levels;
  CaptureOptions& options = job.capture;
  options.max_iterations = static_cast<int>(args.integer("iterations", 12, 1, 100));
  options.tau_bare = args.number("bare-weight", options.tau_bare, 0.0, 1000.0);
  options.match_posed_from = first_match == "drawing" ? 2 : 1;  // CaptureOptions::match_posed_from
  options.segmentation.w_pair = args.number("pair-weight", options.segmentation.w_pair, 0.0, 1000.0);
  options.matching.match.seed = static_cast<std::uint64_t>(args.integer("seed", 0, 0, 2147483647L));
  const int grid = static_cast<int>(args.integer("grid", 4, 1, 64));
  VideoFrameOptions video_options;
  video_options.every = static_cast<int>(args.integer("every", 1, 1, 1000000));
  video_options.source = source;
  video_options.masks_dir = masks;
  check_output_apart(out, {{dir, "the puppet folder"}});  // the masks are protected by the manifest: fit writes no name of theirs

  // Everything that can be checked before the first frame is checked here.
  const Puppet puppet = load_puppet(dir);
  std::vector<TrackPoint> points;
  if (args.has("track")) points = read_track_points(args.get("track"), puppet);
  ModelPuppet model = model_name == "single-layer"    ? single_layer_model(puppet, grid)
                      : model_name == "layered-rigid" ? layered_rigid_model(puppet)
                                                      : layered_model(puppet);
  const Rendering puppet_reference = composite_reference(puppet);

  // The frames: PNG files, and the frames of each video.
  std::vector<std::unique_ptr<VideoFrames>> videos;
  std::vector<FrameEntry> entries;
  for (const std::string& path : args.positional()) {
    if (is_video_path(path)) {
      videos.push_back(std::make_unique<VideoFrames>(read_video_frames(path, video_options)));
      for (int k = 0; k < videos.back()->size(); ++k)
        entries.push_back({path, videos.back().get(), k, videos.back()->name(k)});
    } else {
      entries.push_back({path, nullptr, -1, std::filesystem::path(path).filename().string()});
    }
  }
  const int N = static_cast<int>(entries.size());
  std::map<std::string, int> by_name, by_stem;
  for (int i = 0; i < N; ++i) {
    const FrameEntry& e = entries[static_cast<std::size_t>(i)];
    const auto [it, fresh] = by_stem.emplace(stem_of(e.name), i);
    if (!fresh)
      throw Error(e.path, "has the same file name stem as " + entries[static_cast<std::size_t>(it->second)].path +
                              ": their outputs would overwrite each other (rename one)");
    by_name[e.name] = i;
  }
  SequenceInput input;
  for (const FrameEntry& e : entries) input.names.push_back(e.name);
  std::atomic<bool> told_alpha{false};
  input.load = [&entries, &told_alpha, source, masks, quiet](int i) {
    const FrameEntry& e = entries[static_cast<std::size_t>(i)];
    if (e.video) return e.video->load(e.k);
    FrameSource fs = source;
    if (!masks.empty()) fs.mask_path = (std::filesystem::path(masks) / e.name).string();
    MaskOrigin origin = MaskOrigin::alpha;
    TargetFrame f = read_frame(e.path, fs, &origin);
    if (source.background && origin == MaskOrigin::alpha && !quiet && !told_alpha.exchange(true))
      std::fprintf(stderr, "note: %s has transparent pixels: its alpha is the character, --background is used for frames without\n",
                   e.path.c_str());
    return f;
  };
  if (args.has("start")) {
    const std::string path = args.get("start");
    input.start.resize(static_cast<std::size_t>(N));
    for (const PoseFrame& f : read_poses(path, model.puppet)) {
      const auto it = by_name.find(f.image);
      if (it == by_name.end()) throw Error(path, "frame '" + f.image + "' is not on the command line");
      input.start[static_cast<std::size_t>(it->second)] = f.pose;
    }
  }
  // --only: the others keep what an earlier run wrote into OUT.
  std::vector<PoseFrame> written(static_cast<std::size_t>(N));
  std::vector<char> have(static_cast<std::size_t>(N), 0);
  std::vector<TrackFrame> tracks_written(static_cast<std::size_t>(N));
  const bool only = args.has("only");
  if (only) {
    const std::string poses_path = (std::filesystem::path(out) / "poses.json").string();
    if (!std::filesystem::exists(poses_path))
      throw Error(poses_path, "not found: --only fits frames again into an earlier output folder");
    std::vector<char> refit(static_cast<std::size_t>(N), 0);
    for (const std::string& stem : split_list(args.get("only"))) {
      const auto it = by_stem.find(stem);
      if (it == by_stem.end()) throw UsageError("--only", "frame '" + stem + "' is not on the command line");
      refit[static_cast<std::size_t>(it->second)] = 1;
    }
    if (std::find(refit.begin(), refit.end(), 1) == refit.end()) throw UsageError("--only", "names no frame");
    for (const PoseFrame& f : read_poses(poses_path, model.puppet)) {
      const auto it = by_name.find(f.image);
      if (it == by_name.end()) continue;  // a frame of the earlier run not given now: left as it is
      written[static_cast<std::size_t>(it->second)] = f;
      have[static_cast<std::size_t>(it->second)] = 1;
    }
    input.fitted.resize(static_cast<std::size_t>(N));
    for (int i = 0; i < N; ++i) {
      const std::size_t k = static_cast<std::size_t>(i);
      if (!have[k] && refit[k]) throw UsageError("--only", "frame '" + stem_of(entries[k].name) + "' is not in " + poses_path);
      if (!have[k]) throw Error(entries[k].path, "is not in " + poses_path + " (--only needs the frames of that run)");
      if (!refit[k]) input.fitted[k] = written[k].pose;
    }
    if (!points.empty()) {
      const std::string tracks_path = (std::filesystem::path(out) / "tracks.json").string();
      if (!std::filesystem::exists(tracks_path)) throw Error(tracks_path, "not found (--track with --only)");
      for (TrackFrame& t : read_tracks(tracks_path)) {
        const auto it = by_name.find(t.image);
        if (it != by_name.end()) tracks_written[static_cast<std::size_t>(it->second)] = std::move(t);
      }
    }
  }

  // OUT is new, empty, or an earlier output of lpuppet fit: what the run will
  // write there must be absent or written by lpuppet (its manifest).
  FolderManifest manifest(out, "lpuppet fit");
  {
    std::vector<std::string> planned = {"poses.json"};
    if (!points.empty()) planned.push_back("tracks.json");
    for (int i = 0; i < N; ++i)
      if (!only || !input.fitted[static_cast<std::size_t>(i)])
        for (const char* suffix : {".labels.png", ".labels.preview.png", ".warped.png", ".overlay.png"})
          planned.push_back(stem_of(entries[static_cast<std::size_t>(i)].name) + suffix);
    manifest.check(planned, only ? "" : "puppet");
  }
  bool out_ready = false;
  auto ensure_out = [&] {
    if (out_ready) return;
    std::error_code ec;
    std::filesystem::create_directories(out, ec);
    if (ec || !std::filesystem::is_directory(out)) throw Error(out, "cannot create the output folder");
    out_ready = true;
  };
  // poses.json and tracks.json: every frame written so far, in command-line order.
  auto write_lists = [&] {
    std::vector<PoseFrame> poses;
    std::vector<TrackFrame> tracks;
    for (int i = 0; i < N; ++i)
      if (have[static_cast<std::size_t>(i)]) {
        poses.push_back(written[static_cast<std::size_t>(i)]);
        if (!points.empty()) tracks.push_back(tracks_written[static_cast<std::size_t>(i)]);
      }
    write_poses(out + "/poses.json", model.puppet, poses);
    if (!points.empty()) write_tracks(out + "/tracks.json", tracks);
  };
  const int to_fit = only ? static_cast<int>(std::count(input.fitted.begin(), input.fitted.end(), std::nullopt)) : N;
  if (!quiet) std::fprintf(stderr, "reading %d frame%s...\n", N, N == 1 ? "" : "s");
  SequenceCallbacks callbacks;
  // Progress on stderr: a line per fitted frame; on a terminal also the
  // iteration under way, on one line that each update rewrites.
  const bool tty = isatty(fileno(stderr)) != 0;
  callbacks.progress = [&](const SequenceProgress& p) {
    if (!quiet && tty)
      std::fprintf(stderr, "\r\033[K[%d/%d done] %s: iteration %d/%d, energy %.4g, moved %.3g px, %.2f s", p.done, p.total,
                   input.names[static_cast<std::size_t>(p.frame)].c_str(), p.capture.iteration, p.capture.max_iterations,
                   p.capture.energy, p.capture.moved_px, p.capture.seconds);
    return true;
  };
  int finished = 0;
  std::vector<int> doubtful;  // frame indices, confidence below CaptureOptions::restart_below_confidence
  callbacks.frame_done = [&](const FrameFit& f) {
    ensure_out();
    const std::size_t k = static_cast<std::size_t>(f.index);
    const std::string& name = input.names[k];
    const std::string stem = stem_of(name);
    const CaptureResult& r = *f.fit;
    const std::vector<std::string> files = {stem + ".labels.png", stem + ".labels.preview.png", stem + ".warped.png",
                                            stem + ".overlay.png", "poses.json", points.empty() ? "" : "tracks.json"};
    manifest.add(files);
    const LabelImage labels = puppet_labels(model, r.labels, r.correspondence, puppet_reference);
    write_labels_png(out + "/" + stem + ".labels.png", labels);
    write_image_atomically(out + "/" + stem + ".labels.preview.png", labels_preview(labels, puppet.layer_count()));
    write_rgba_png(out + "/" + stem + ".warped.png", r.rendering.color, r.rendering.alpha);
    write_image_atomically(out + "/" + stem + ".overlay.png", overlay(*f.frame, r.rendering));
    PoseFrame& pf = written[k];
    pf.image = name;
    pf.parent = f.parent >= 0 ? input.names[static_cast<std::size_t>(f.parent)] : "";
    pf.pose = r.pose;
    pf.energy = r.energy.total();
    pf.confidence = r.confidence;
    pf.seconds = f.seconds;
    have[k] = 1;
    if (!points.empty()) {
      TrackFrame& tf = tracks_written[k];
      tf.image = name;
      tf.points.clear();
      for (const TrackPoint& t : points) tf.points.push_back(model_point(model, r.pose, t.layer, t.at));
    }
    write_lists();
    ++finished;
    if (r.confidence < options.restart_below_confidence) doubtful.push_back(f.index);
    if (!quiet)
      std::fprintf(stderr, "%s[%d/%d done] %s: from %s, %d iteration%s%s, confidence %.2f, %.2f s\n", tty ? "\r\033[K" : "", finished, to_fit,
                   name.c_str(), pf.parent.empty() ? "the reference" : pf.parent.c_str(), r.iterations,
                   r.iterations == 1 ? "" : "s", r.converged ? " (converged)" : "", r.confidence, f.seconds);
  };
  SequenceResult result;
  try {
    result = fit_sequence(model.puppet, input, job, callbacks);
  } catch (...) {
    if (!quiet && tty) std::fputc('\n', stderr);  // end the progress line before the error
    throw;
  }
  if (!quiet && N > 1) {
    std::fprintf(stderr, "fitting order (%.2f s):", result.order_seconds);
    for (int i : result.breadth_first) {
      const int p = result.tree_parent[static_cast<std::size_t>(i)];
      std::fprintf(stderr, " %s<-%s", stem_of(input.names[static_cast<std::size_t>(i)]).c_str(),
                   p < 0 ? "reference" : stem_of(input.names[static_cast<std::size_t>(p)]).c_str());
    }
    std::fprintf(stderr, "\n");
  }
  ensure_out();
  if (!only) {
    std::vector<std::string> files = {"puppet/puppet.json"};
    for (const Layer& l : result.puppet.layers) files.push_back("puppet/" + l.image);
    manifest.add(files);
    save_puppet(result.puppet, out + "/puppet");
  }
  if (!quiet) {
    std::printf("%s: fitted %d frame%s", out.c_str(), to_fit, to_fit == 1 ? "" : "s");
    if (doubtful.empty()) {
      std::printf(", none doubtful\n");
    } else {
      std::printf(", %d doubtful (confidence below %.2f, docs/method.md §7):", static_cast<int>(doubtful.size()),
                  options.restart_below_confidence);
      std::sort(doubtful.begin(), doubtful.end());
      for (int d : doubtful) std::printf(" %s", stem_of(input.names[static_cast<std::size_t>(d)]).c_str());
      std::printf("\n");
    }
  }
  return 0;
}

}  // namespace lpuppet::cli
