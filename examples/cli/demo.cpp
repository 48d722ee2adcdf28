// lpuppet demo --out DIR: the README's main job. Generates a character with a
// short sequence, checks the puppet, fits it to the frames with lpuppet fit and
// measures the fit against the ground truth, then uses the fits as a user would
// (docs/method.md §9): lpuppet animate, propagate and retarget. Writes everything a
// person looks at into one folder, with a report (Markdown and HTML).
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/pose_io.hpp>
#include <lpuppet/io/puppet_io.hpp>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>
#include <sstream>

#include "args.hpp"
#include "commands.hpp"
#include "draw.hpp"
#include "output_folder.hpp"

namespace lpuppet::cli {

void write_generated(const GeneratedCharacter& gc, const std::vector<Pose>& poses, const std::string& dir);

namespace {
const char* kHelp =
    "usage: lpuppet demo [--out DIR] [--kind KIND] [--seed N] [--frames N]\n"
    "\n"
    "Generates a cartoon character and a short sequence of poses, loads the puppet\n"
    "back from its folder (as a user's puppet), checks it, fits it to the frames with\n"
    "lpuppet fit and measures the fit against the ground truth. Then uses the fits as\n"
    "a user would: lpuppet animate (in-betweens through the fitted poses), lpuppet\n"
    "propagate (one layer recoloured once, carried into every frame) and lpuppet\n"
    "retarget (the fitted motion on a second generated character). Writes into DIR\n"
    "(default out/demo; replaced as a whole when everything is written):\n"
    "  report.html  the page to open: every picture below with captions, the error table\n"
    "  report.md    per frame: the fit's error against the ground truth, and the floor's\n"
    "  character/   the generated puppet folder, frames and ground truth\n"
    "  check.png    the puppet's layers, meshes, handles, joints and weights\n"
    "  fitted/      what lpuppet fit wrote: poses.json, STEM.warped/overlay/labels.png, puppet/\n"
    "  rendered/    the puppet rendered at each frame's known pose (the floor of any fit)\n"
    "  sheet.png    frames (top), the fitted puppet over them (middle), the known pose (bottom)\n"
    "  animation/   what lpuppet animate wrote: keys, in-betweens, video, GIF, sheet.png\n"
    "  edit/        the recoloured layer PNG given to lpuppet propagate\n"
    "  propagated/  what lpuppet propagate wrote: each frame with the recoloured layer\n"
    "  character2/  the second character's puppet folder, reference.png and map.json\n"
    "  retargeted/  what lpuppet retarget wrote: the fitted motion on the second character\n"
    "\n"
    "  --kind KIND  articulated | deformable | mixed | occlusion | low-texture (default articulated)\n"
    "  --seed N     (default 1)   --frames N (default 6)\n";

constexpr int kInbetweens = 4;      // frames between fitted keys (animation and retarget)
constexpr double kHueTurn = 240.0;  // degrees the edited layer's hues turn
constexpr int kFps = 12;            // frames per second of the videos and GIFs

struct FrameReport {
  double mean_visible = 0, max_visible = 0;
  int visible = 0;
  double label_agreement = 0;
};

// How far the puppet, posed with the known parameters, puts each visible
// reference pixel from where the generator's model put it.
FrameReport compare_to_truth(const Puppet& puppet, const Pose& pose, const std::string& truth_dir,
                             const std::string& stem, const Rendering& rendered) {
  FrameReport rep;
  double sum = 0;
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[l];
    const ImageF loc = read_pfm(truth_dir + "/" + stem + "." + layer.name + ".location.pfm");
    const MeshLocator locator(layer.mesh);
    for (int y = 0; y < loc.height; ++y)
      for (int x = 0; x < loc.width; ++x) {
        if (loc(x, y, 2) != 2.f) continue;  // visible in the target
        const MeshPoint mp = locator.locate(Vec2d(x, y));
        const Vec2d p = apply_scale<double>(pose.scale, puppet.centroid,
                                            skin_point<double>(layer, pose.layers[l].data(), mp));
        const double e = (p - Vec2d(loc(x, y, 0), loc(x, y, 1))).norm();
        sum += e;
        rep.max_visible = std::max(rep.max_visible, e);
        ++rep.visible;
      }
  }
  rep.mean_visible = rep.visible ? sum / rep.visible : 0;
  const LabelImage truth = read_labels_png(truth_dir + "/" + stem + ".labels.png");
  int agree = 0, total = 0;
  for (std::size_t i = 0; i < truth.data.size(); ++i) {
    if (truth.data[i] < 0 && rendered.layer.data[i] < 0) continue;
    ++total;
    agree += truth.data[i] == rendered.layer.data[i];
  }
  rep.label_agreement = total ? static_cast<double>(agree) / total : 1.0;
  return rep;
}

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// The command as typed in a shell (arguments are plain names here), the
// frames as character/frames/*.png.
std::string shown(const std::vector<std::string>& args, std::size_t frames_from = std::string::npos) {
  std::string s;
  for (std::size_t i = 0; i < args.size() && i < frames_from; ++i) s += (i ? " " : "") + args[i];
  if (frames_from < args.size()) s += " character/frames/*.png";
  return s;
}

// Runs `lpuppet ARGS...` in-process from the folder `cwd`, as a user would type
// it there: the paths the commands record stay right once the folder moves.
void run_command(int (*run)(int, char**), std::vector<std::string> args, const std::string& cwd) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::path back = fs::current_path(ec);
  if (ec) throw Error(".", "cannot find the current folder (" + ec.message() + ")");
  fs::current_path(cwd, ec);
  if (ec) throw Error(cwd, "cannot change into the folder (" + ec.message() + ")");
  struct Restore {
    fs::path to;
    ~Restore() {
      std::error_code ignored;
      fs::current_path(to, ignored);
    }
  } restore{back};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  if (run(static_cast<int>(argv.size()), argv.data()) != 0) throw Error(cwd, "lpuppet " + args[1] + " failed");
}

void write_text(const std::string& path, const std::string& text) {
  std::ofstream f(path, std::ios::binary);
  f << text;
  if (!f) throw Error(path, "cannot write");
}

std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

// The layer to recolour: the one with the most opaque, clearly coloured pixels
// (a hue turn shows on those), the largest layer if none is coloured.
int colourful_layer(const Puppet& puppet) {
  int best = 0;
  long best_score = -1;
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[l];
    long coloured = 0, opaque_px = 0;
    for (int y = 0; y < layer.alpha.height; ++y)
      for (int x = 0; x < layer.alpha.width; ++x) {
        if (!opaque(layer.alpha, x, y)) continue;
        ++opaque_px;
        const float r = layer.texture(x, y, 0), g = layer.texture(x, y, 1), b = layer.texture(x, y, 2);
        const float hi = std::max({r, g, b}), lo = std::min({r, g, b});
        coloured += hi > 0.2f && hi - lo > 0.3f * hi;
      }
    const long score = coloured * 1000000L + opaque_px / 1000;  // coloured first, then size
    if (score > best_score) best = l, best_score = score;
  }
  return best;
}

// A copy of a layer PNG with every hue turned by `degrees` (saturation, value
// and alpha kept), made with OpenCV as any image editor would.
void write_recoloured(const std::string& from, const std::string& to, double degrees) {
  cv::Mat img = cv::imread(from, cv::IMREAD_UNCHANGED);
  if (img.empty()) throw Error(from, "cannot read the image");
  if (img.channels() < 3) throw Error(from, "is not a colour image");
  if (img.depth() == CV_16U) img.convertTo(img, CV_8U, 1.0 / 257);
  if (img.depth() != CV_8U) throw Error(from, "is neither 8 nor 16 bits per channel");
  std::vector<cv::Mat> ch;
  cv::split(img, ch);
  cv::Mat bgr, f, hsv;
  cv::merge(std::vector<cv::Mat>(ch.begin(), ch.begin() + 3), bgr);
  bgr.convertTo(f, CV_32F, 1.0 / 255);
  cv::cvtColor(f, hsv, cv::COLOR_BGR2HSV);  // float: hue in degrees
  for (int y = 0; y < hsv.rows; ++y)
    for (int x = 0; x < hsv.cols; ++x) {
      float& h = hsv.at<cv::Vec3f>(y, x)[0];
      h = static_cast<float>(std::fmod(h + degrees, 360.0));
    }
  cv::cvtColor(hsv, f, cv::COLOR_HSV2BGR);
  f.convertTo(bgr, CV_8U, 255);
  std::vector<cv::Mat> out;
  cv::split(bgr, out);
  if (ch.size() > 3) out.push_back(ch[3]);
  cv::Mat merged;
  cv::merge(out, merged);
  write_image_atomically(to, merged);
}

// MAP.json for lpuppet retarget: the layers of the same name, an arm in one
// piece and a split arm's upper arm on the same side (its forearm, or the
// bendy arm's other handles, follow), the roots if still unmapped.
// `shown`: the pairs, for a person.
nlohmann::json retarget_map(const Puppet& source, const Puppet& target, std::vector<std::string>& shown) {
  std::set<int> used_source, used_target;
  nlohmann::json layers = nlohmann::json::object();
  auto add = [&](int s, int t) {
    if (s < 0 || t < 0 || used_source.count(s) || used_target.count(t)) return;
    used_source.insert(s);
    used_target.insert(t);
    const std::string &from = source.layers[s].name, &to = target.layers[t].name;
    layers[from] = to;
    shown.push_back(from == to ? from : from + "->" + to);
  };
  for (int t = 0; t < target.layer_count(); ++t) add(source.find_layer(target.layers[t].name), t);
  for (const char* side : {"_l", "_r"}) {
    const std::string arm = std::string("arm") + side, upper = std::string("upper_arm") + side;
    add(source.find_layer(upper), target.find_layer(arm));
    add(source.find_layer(arm), target.find_layer(upper));
  }
  auto root = [](const Puppet& p) {
    for (int l = 0; l < p.layer_count(); ++l)
      if (p.layers[l].parent < 0) return l;
    return -1;
  };
  add(root(source), root(target));
  return nlohmann::json{{"layers", layers}};
}

std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&#39;"; break;
      default: out += c;
    }
  }
  return out;
}

// A relative path as an attribute value: percent-encoded, then escaped.
std::string href(const std::string& rel) {
  static const char* hex = "0123456789ABCDEF";
  std::string out;
  for (unsigned char c : rel) {
    if (std::isalnum(c) || c == '/' || c == '.' || c == '-' || c == '_' || c == '~' || c == '+') {
      out += static_cast<char>(c);
    } else {
      out += '%';
      out += hex[c >> 4];
      out += hex[c & 15];
    }
  }
  return html_escape(out);
}

// A picture with a caption, linked to the full-size file.
std::string figure(const std::string& src, const std::string& caption, const std::string& cls = "") {
  return "<figure" + (cls.empty() ? std::string() : " class=\"" + cls + "\"") + "><a href=\"" + href(src) +
         "\"><img src=\"" + href(src) + "\" alt=\"" + html_escape(caption) + "\"></a><figcaption>" +
         html_escape(caption) + "</figcaption></figure>\n";
}

// The video lpuppet animate wrote into `folder` (animation.mp4, else .avi), relative to DIR.
std::string video_of(const std::string& dir, const std::string& folder) {
  const std::string mp4 = folder + "/animation.mp4";
  return std::filesystem::exists(dir + "/" + mp4) ? mp4 : folder + "/animation.avi";
}

std::string video_tag(const std::string& src) {
  const bool mp4 = std::filesystem::path(src).extension() == ".mp4";
  return "<video controls loop muted preload=\"metadata\"><source src=\"" + href(src) + "\" type=\"" +
         (mp4 ? "video/mp4" : "video/x-msvideo") + "\">Your browser cannot play this video: <a href=\"" + href(src) +
         "\">" + html_escape(src) + "</a></video>\n";
}

int count_png(const std::string& folder) {
  int n = 0;
  for (const auto& e : std::filesystem::directory_iterator(folder))
    n += e.path().extension() == ".png" && e.path().filename() != "sheet.png";
  return n;
}

struct Row {
  std::string stem, from;
  FrameReport fit, known;
  double confidence = 0, seconds = 0;
};
}  // namespace

int run_demo(int argc, char** argv) {
  const Args args(argc, argv, 2, {"out", "kind", "seed", "frames"}, {});
  if (args.help()) {
    std::cout << kHelp;
    return 0;
  }
  if (!args.positional().empty()) throw UsageError(args.positional().front(), "unexpected argument (see --help)");
  const std::string out = args.get("out", "out/demo");
  const CharacterKind kind = [&] {
    try {
      return parse_character_kind(args.get("kind", "articulated"));
    } catch (const Error& e) {
      throw UsageError("--kind", e.problem());
    }
  }();
  const long seed = args.integer("seed", 1, 0, 2147483647L);
  const int frames = static_cast<int>(args.integer("frames", 6, 1, 100));
  const auto t0 = Clock::now();

  OutputFolder folder(out, "lpuppet demo");
  const std::string dir = folder.path();
  const GeneratedCharacter gc = make_character(kind, static_cast<std::uint64_t>(seed));
  const std::vector<Pose> poses = random_sequence(gc.truth, static_cast<std::uint64_t>(seed), frames);
  write_generated(gc, poses, dir + "/character");
  std::printf("generated %s %s character (seed %ld): %s, %s -> character/\n",
              kind == CharacterKind::articulated ? "an" : "a", to_string(kind), seed,
              count_of(gc.puppet.layer_count(), "layer").c_str(), count_of(frames, "frame").c_str());

  // From here on the puppet is a user's: loaded and validated from its folder.
  const Puppet puppet = load_puppet(dir + "/character/puppet");
  write_image_atomically(dir + "/check.png", draw_puppet_check(puppet));
  std::printf("checked the puppet -> check.png\n");
  const std::vector<PoseFrame> truth = read_poses(dir + "/character/truth/poses.json", puppet);
  std::vector<std::string> frame_files;  // relative to DIR, where the commands run
  for (const PoseFrame& f : truth) frame_files.push_back("character/frames/" + f.image);
  std::printf("the commands below run in %s/ as a user would run them there\n", out.c_str());

  // Fit the frames exactly as a user would: lpuppet fit on the frame files.
  std::vector<std::string> fit_args = {"lpuppet", "fit", "--puppet", "character/puppet", "--out", "fitted"};  // progress a frame on stderr
  fit_args.insert(fit_args.end(), frame_files.begin(), frame_files.end());
  std::printf("fit: %s\n", shown(fit_args, 6).c_str());
  std::fflush(stdout);
  auto t = Clock::now();
  run_command(run_fit, fit_args, dir);
  const double fit_seconds = seconds_since(t);
  const std::vector<PoseFrame> fitted = read_poses(dir + "/fitted/poses.json", puppet);

  std::filesystem::create_directories(dir + "/rendered");
  std::vector<cv::Mat> top, middle, bottom;
  std::vector<Row> rows;
  double fit_sum = 0, floor_sum = 0, sec_sum = 0;
  for (std::size_t i = 0; i < truth.size(); ++i) {
    const PoseFrame& f = truth[i];
    Row row;
    row.stem = std::filesystem::path(f.image).stem().string();
    const std::string& stem = row.stem;
    const Rendering r = render(puppet, f.pose);
    write_rgba_png(dir + "/rendered/" + stem + ".png", r.color, r.alpha);
    row.known = compare_to_truth(puppet, f.pose, dir + "/character/truth", stem, r);
    Rendering fit_render;
    fit_render.layer = read_labels_png(dir + "/fitted/" + stem + ".labels.png");
    row.fit = compare_to_truth(puppet, fitted[i].pose, dir + "/character/truth", stem, fit_render);
    row.from = fitted[i].parent.empty() ? "reference" : std::filesystem::path(fitted[i].parent).stem().string();
    row.confidence = fitted[i].confidence;
    row.seconds = fitted[i].seconds;
    fit_sum += row.fit.mean_visible;
    floor_sum += row.known.mean_visible;
    sec_sum += row.seconds;
    rows.push_back(row);
    ImageF frame_rgb;
    Mask frame_alpha;
    read_rgba(dir + "/character/frames/" + f.image, frame_rgb, frame_alpha);
    cv::Mat a = to_bgr_over_checker(frame_rgb, frame_alpha), b = a.clone(), c = a.clone();
    cv::addWeighted(b, 0.5, to_bgr_over_checker(r.color, r.alpha), 0.5, 0, b);
    ImageF warped;
    Mask warped_alpha;
    read_rgba(dir + "/fitted/" + stem + ".warped.png", warped, warped_alpha);
    cv::addWeighted(c, 0.5, to_bgr_over_checker(warped, warped_alpha), 0.5, 0, c);
    top.push_back(a);
    middle.push_back(c);
    bottom.push_back(b);
  }
  std::vector<cv::Mat> names;
  for (std::size_t i = 0; i < rows.size(); ++i)
    names.push_back(caption_band(rows[i].stem + ": " + fmt("%.2f", rows[i].fit.mean_visible) + " px", top[i].cols, 0.4));
  cv::Mat row0, row1, row2, row3, sheet;
  cv::hconcat(names, row0);
  cv::hconcat(top, row1);
  cv::hconcat(middle, row2);
  cv::hconcat(bottom, row3);
  cv::vconcat(std::vector<cv::Mat>{caption_band("the frames (each with the fit's mean track error)", row1.cols), row0, row1,
                                   caption_band("the fitted puppet over each frame (lpuppet fit)", row1.cols), row2,
                                   caption_band("the known pose over each frame (the ground truth)", row1.cols), row3},
              sheet);
  write_image_atomically(dir + "/sheet.png", sheet);
  const double n = static_cast<double>(std::max<std::size_t>(1, truth.size()));
  std::printf("  %d frames in %.1f s, mean error %.3f px (floor %.3f px) -> fitted/, rendered/, sheet.png\n", frames,
              fit_seconds, fit_sum / n, floor_sum / n);

  // In-betweens through the fitted keys: lpuppet animate.
  const std::vector<std::string> animate_args = {
      "lpuppet", "animate", "--puppet", "fitted/puppet", "--poses", "fitted/poses.json", "--out", "animation",
      "--inbetweens", std::to_string(kInbetweens), "--curve", "smooth", "--fps", std::to_string(kFps), "--quiet"};
  std::printf("in-betweens: %s\n", shown(animate_args).c_str());
  std::fflush(stdout);
  t = Clock::now();
  run_command(run_animate, animate_args, dir);
  const double animate_seconds = seconds_since(t);
  const std::string animation_video = video_of(dir, "animation");
  const int animation_frames = count_png(dir + "/animation");
  std::printf("  %d frames in %.1f s -> animation/ (%s, animation.gif, sheet.png)\n", animation_frames, animate_seconds,
              std::filesystem::path(animation_video).filename().string().c_str());

  // An edit drawn once and carried into every frame: lpuppet propagate with a
  // recoloured copy of one layer of the puppet the fit completed (the one
  // propagate reads by default).
  const Puppet completed = read_puppet(dir + "/fitted/puppet");
  const int edited = colourful_layer(completed);
  const std::string edited_name = completed.layers[edited].name;
  const std::string edit_png = "edit/" + std::filesystem::path(completed.layers[edited].image).filename().string();
  write_recoloured(dir + "/fitted/puppet/" + completed.layers[edited].image, dir + "/" + edit_png, kHueTurn);
  std::printf("edit: layer %s recoloured, its hues turned %g degrees -> %s\n", edited_name.c_str(), kHueTurn,
              edit_png.c_str());
  std::vector<std::string> propagate_args = {"lpuppet",  "propagate",  "--fitted", "fitted",    "--edit",
                                             edited_name + "=" + edit_png, "--out",   "propagated", "--quiet"};
  propagate_args.insert(propagate_args.end(), frame_files.begin(), frame_files.end());
  std::printf("propagation: %s\n", shown(propagate_args, 9).c_str());
  std::fflush(stdout);
  t = Clock::now();
  run_command(run_propagate, propagate_args, dir);
  const double propagate_seconds = seconds_since(t);
  std::printf("  %d frames in %.1f s -> propagated/\n", frames, propagate_seconds);

  // The fitted motion on another character: lpuppet retarget.
  const CharacterKind kind2 = kind == CharacterKind::mixed ? CharacterKind::articulated : CharacterKind::mixed;
  const long seed2 = seed < 2147483647L ? seed + 1 : seed - 1;
  const GeneratedCharacter gc2 = make_character(kind2, static_cast<std::uint64_t>(seed2));
  save_puppet(gc2.puppet, dir + "/character2/puppet");
  {
    const Rendering ref = composite_reference(gc2.puppet);
    write_rgba_png(dir + "/character2/reference.png", ref.color, ref.alpha);
  }
  std::vector<std::string> mapped;
  write_text(dir + "/character2/map.json", retarget_map(puppet, gc2.puppet, mapped).dump(2) + "\n");
  std::string map_text;
  for (const std::string& m : mapped) map_text += (map_text.empty() ? "" : ", ") + m;
  std::printf("second character: %s %s character (seed %ld), %s -> character2/puppet/, reference.png; map "
              "by layer names -> character2/map.json (%s)\n",
              kind2 == CharacterKind::articulated ? "an" : "a", to_string(kind2), seed2, count_of(gc2.puppet.layer_count(), "layer").c_str(),
              map_text.c_str());
  const std::vector<std::string> retarget_args = {
      "lpuppet", "retarget", "--from", "fitted/poses.json", "--source", "character/puppet", "--target",
      "character2/puppet", "--map", "character2/map.json", "--out", "retargeted", "--inbetweens",
      std::to_string(kInbetweens), "--curve", "smooth", "--fps", std::to_string(kFps), "--quiet"};
  std::printf("retarget: %s\n", shown(retarget_args).c_str());
  std::fflush(stdout);
  t = Clock::now();
  run_command(run_retarget, retarget_args, dir);
  const double retarget_seconds = seconds_since(t);
  const std::string retarget_video = video_of(dir, "retargeted");
  std::printf("  %d frames in %.1f s -> retargeted/ (%s, animation.gif, sheet.png)\n", count_png(dir + "/retargeted"),
              retarget_seconds, std::filesystem::path(retarget_video).filename().string().c_str());

  // The reports.
  const double seconds = seconds_since(t0);
  std::ostringstream md;
  md << "# lpuppet demo\n\nA generated " << to_string(kind) << " character (seed " << seed << "), "
     << puppet.layer_count() << " layers, " << frames
     << " frames, fitted with `lpuppet fit` as one job: in the order of the minimum spanning tree of the "
        "image distances, each frame from its tree parent's fit (column *from*). The frames come from the "
        "generator's finer model. Error: where the fit puts each visible reference pixel, against the truth, in "
        "px; floor: the same for the puppet at the known pose (what the puppet's model itself allows). Labels: "
        "pixels whose layer label (fitted labels, or the known pose's render) agrees with the truth.\n\n"
     << "| frame | from | visible pixels | fit mean (px) | fit max (px) | floor mean (px) | labels | confidence | seconds |\n"
     << "|---|---|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const Row& row : rows) {
    char line[320];
    std::snprintf(line, sizeof line, "| %s | %s | %d | %.3f | %.2f | %.3f | %.4f | %.2f | %.2f |\n", row.stem.c_str(),
                  row.from.c_str(), row.fit.visible, row.fit.mean_visible, row.fit.max_visible,
                  row.known.mean_visible, row.fit.label_agreement, row.confidence, row.seconds);
    md << line;
  }
  md << "\nMean over frames: fit " << fit_sum / n << " px (floor " << floor_sum / n << " px), " << sec_sum / n
     << " s per frame.\n\n"
     << "What the fits are for (docs/method.md §9), each made by the lpuppet command a user would run, run in this folder:\n\n"
     << "- `animation/`: `" << shown(animate_args) << "`: in-betweens through the fitted poses (" << animation_frames
     << " frames: " << std::filesystem::path(animation_video).filename().string() << ", animation.gif, sheet.png);\n"
     << "- `propagated/`: `" << shown(propagate_args, 9) << "`: `" << edit_png << "`, the layer " << edited_name
     << " with its hues turned " << kHueTurn << " degrees, carried into every frame;\n"
     << "- `retargeted/`: `" << shown(retarget_args) << "`: the fitted poses on a " << to_string(kind2)
     << " character (seed " << seed2 << ", `character2/`); the map pairs " << map_text << ".\n\n"
     << "The demo took " << seconds << " s (fit " << fit_seconds << " s, animate " << animate_seconds
     << " s, propagate " << propagate_seconds << " s, retarget " << retarget_seconds << " s). "
     << "Open report.html to see it all.\n";
  write_text(dir + "/report.md", md.str());

  std::ostringstream h;
  h << "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>lpuppet demo</title>\n<style>\n"
       "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}\n"
       "h1,h2{font-weight:600}h2{margin-top:2em;border-bottom:1px solid #ddd}\n"
       "figure{display:inline-block;margin:.5em 1em .5em 0;vertical-align:top}\n"
       "figure img,video{max-width:100%;border:1px solid #ccc;background:#fff}\n"
       "figure.frame img{width:150px}figcaption{font-size:.9em;color:#555;max-width:1100px}\n"
       ".strip{overflow-x:auto}.strip img{width:130px;display:block}.strip td{padding:2px}p.caption{font-size:.9em;color:#555}\n"
       "table{border-collapse:collapse;font-size:.9em}th,td{border:1px solid #ccc;padding:.25em .6em}\n"
       "td.n{text-align:right;font-variant-numeric:tabular-nums}th{background:#f3f3f3}code{background:#f3f3f3;padding:0 .2em}\n"
       "</style>\n</head>\n<body>\n<h1>lpuppet demo</h1>\n";
  h << "<p>" << html_escape(std::string("A generated ") + to_string(kind) + " character (seed " + std::to_string(seed) +
                            ", " + std::to_string(puppet.layer_count()) + " layers) in " + std::to_string(frames) +
                            " poses, fitted with ")
    << "<code>lpuppet fit</code>, then put to use with <code>lpuppet animate</code>, <code>lpuppet propagate</code> and "
       "<code>lpuppet retarget</code>. "
    << html_escape("The commands shown below ran in this folder. The demo took " + fmt("%.1f", seconds) + " s.")
    << "</p>\n";

  h << "<h2>The puppet</h2>\n"
    << figure("check.png",
              "The puppet as lpuppet sees it: its layers with their meshes, handles (dots) and joints (crosses), left; "
              "the skinning weights, each handle's colour blended, right.");

  h << "<h2>The fit</h2>\n<p><code>" << html_escape(shown(fit_args, 6)) << "</code></p>\n"
    << figure("sheet.png",
              "Top: the frames. Middle: the fitted puppet (the frame warped back by the fit) over each frame. "
              "Bottom: the puppet at the known pose over each frame (the best any fit can do).")
    << "<p>" << html_escape(
           "Per frame: where the fit puts each visible reference pixel, against the ground truth (px); the floor: "
           "the same for the puppet at the known pose; labels: the share of pixels whose fitted layer label agrees "
           "with the truth; from: the frame whose fit this one started from.")
    << "</p>\n<table>\n<tr><th>frame</th><th>from</th><th>visible pixels</th><th>fit mean (px)</th><th>fit max (px)</th>"
       "<th>floor mean (px)</th><th>labels</th><th>confidence</th><th>seconds</th></tr>\n";
  for (const Row& row : rows)
    h << "<tr><td><a href=\"" << href("fitted/" + row.stem + ".overlay.png") << "\">" << html_escape(row.stem)
      << "</a></td><td>" << html_escape(row.from) << "</td><td class=\"n\">" << row.fit.visible << "</td><td class=\"n\">"
      << fmt("%.3f", row.fit.mean_visible) << "</td><td class=\"n\">" << fmt("%.2f", row.fit.max_visible)
      << "</td><td class=\"n\">" << fmt("%.3f", row.known.mean_visible) << "</td><td class=\"n\">"
      << fmt("%.4f", row.fit.label_agreement) << "</td><td class=\"n\">" << fmt("%.2f", row.confidence)
      << "</td><td class=\"n\">" << fmt("%.2f", row.seconds) << "</td></tr>\n";
  h << "<tr><th>mean</th><td></td><td></td><td class=\"n\">" << fmt("%.3f", fit_sum / n)
    << "</td><td></td><td class=\"n\">" << fmt("%.3f", floor_sum / n) << "</td><td></td><td></td><td class=\"n\">"
    << fmt("%.2f", sec_sum / n) << "</td></tr>\n</table>\n"
    << "<p>The frame names link to each fit's overlay; <a href=\"fitted/poses.json\">fitted/poses.json</a> holds the "
       "fitted poses.</p>\n";

  h << "<h2>In-betweens</h2>\n<p><code>" << html_escape(shown(animate_args)) << "</code></p>\n<p>"
    << html_escape("The fitted poses are the keys; " + std::to_string(kInbetweens) +
                   " poses between each pair of keys are interpolated along a spline through them (" +
                   std::to_string(animation_frames) + " frames in all).")
    << "</p>\n"
    << figure("animation/animation.gif", "The animation as a looping GIF, " + std::to_string(kFps) + " frames per second.")
    << "<figure>" << video_tag(animation_video)
    << "<figcaption>" << html_escape("The same animation as a video (" + animation_video + ").") << "</figcaption></figure>\n"
    << figure("animation/sheet.png", "Every frame of the animation in order; the keys (the fitted poses) framed in orange.");

  h << "<h2>An edit propagated</h2>\n<p><code>" << html_escape(shown(propagate_args, 9)) << "</code></p>\n<p>"
    << html_escape("The layer " + edited_name + " recoloured once (its hues turned " + fmt("%g", kHueTurn) +
                   " degrees, " + edit_png + "), then carried into every frame by lpuppet propagate through the fitted "
                   "deformations, where the fit labels that layer.")
    << "</p>\n"
    << figure(edit_png, "The edited layer " + edited_name + ", as given to --edit.", "frame");
  // Each frame above what propagate made of it.
  h << "<div class=\"strip\"><table>\n<tr><th></th>";
  for (const Row& row : rows) h << "<th>" << html_escape(row.stem) << "</th>";
  for (const auto& [folder_name, what] : std::vector<std::pair<std::string, std::string>>{
           {"character/frames", "the frame"}, {"propagated", "propagated"}}) {
    h << "</tr>\n<tr><th>" << html_escape(what) << "</th>";
    for (const Row& row : rows) {
      const std::string src = folder_name + "/" + row.stem + ".png";
      h << "<td><a href=\"" << href(src) << "\"><img src=\"" << href(src) << "\" alt=\"" << html_escape(row.stem + ": " + what)
        << "\"></a></td>";
    }
  }
  h << "</tr>\n</table></div>\n<p class=\"caption\">"
    << html_escape("Top: each frame as drawn. Bottom: the same frame from lpuppet propagate, the " + edited_name +
                   " in its new colours where the fit labels it " + edited_name + ".")
    << "</p>\n";

  h << "<h2>The motion on another character</h2>\n<p><code>" << html_escape(shown(retarget_args))
    << "</code></p>\n<p>"
    << html_escape("lpuppet retarget carries the fitted poses onto a second generated character, a " +
                   std::string(to_string(kind2)) + " one (seed " + std::to_string(seed2) +
                   "): each mapped handle's motion relative to the reference pose, translations scaled by the "
                   "characters' sizes; target layers the map leaves out follow their parent. The map (character2/map.json) "
                   "pairs the layers by name, and an upper arm with an arm in one piece: " + map_text + ".")
    << "</p>\n"
    << figure("character2/reference.png", "The second character at its reference pose.", "frame")
    << figure("retargeted/animation.gif", "The fitted motion on the second character, with in-betweens (GIF).")
    << "<figure>" << video_tag(retarget_video)
    << "<figcaption>" << html_escape("The same as a video (" + retarget_video + ").") << "</figcaption></figure>\n"
    << figure("retargeted/sheet.png", "Every frame of the retargeted animation; the keys framed in orange.");

  h << "<h2>Files</h2>\n<ul>\n";
  const std::vector<std::pair<std::string, std::string>> files = {
      {"report.md", "this report in Markdown"},
      {"check.png", "the puppet check"},
      {"sheet.png", "frames, fits, known poses"},
      {"character/", "the generated puppet folder, frames and ground truth"},
      {"fitted/", "what lpuppet fit wrote"},
      {"rendered/", "the puppet at each known pose"},
      {"animation/", "what lpuppet animate wrote"},
      {"edit/", "the recoloured layer"},
      {"propagated/", "what lpuppet propagate wrote"},
      {"character2/", "the second character, its reference picture and the retarget map"},
      {"retargeted/", "what lpuppet retarget wrote"}};
  for (const auto& [file, what] : files)
    h << "<li><a href=\"" << href(file) << "\">" << html_escape(file) << "</a>: " << html_escape(what) << "</li>\n";
  h << "</ul>\n</body>\n</html>\n";
  write_text(dir + "/report.html", h.str());

  folder.commit();
  std::cout << "\n" << md.str() << "\nwrote " << out << "/:\n"
            << "  report.html  the page to open (every picture, the error table)\n"
            << "  report.md    the error per frame against the ground truth\n"
            << "  check.png    the puppet's layers, meshes, handles, joints and weights\n"
            << "  sheet.png    frames, fitted puppet over them, known pose\n"
            << "  character/   the generated puppet, frames and ground truth\n"
            << "  fitted/      lpuppet fit: poses.json, STEM.warped/overlay/labels.png, puppet/\n"
            << "  rendered/    the puppet at each known pose\n"
            << "  animation/   lpuppet animate: " << animation_frames << " frames, "
            << std::filesystem::path(animation_video).filename().string() << ", animation.gif, sheet.png\n"
            << "  edit/        " << std::filesystem::path(edit_png).filename().string() << ", the recoloured " << edited_name
            << " layer\n"
            << "  propagated/  lpuppet propagate: each frame with the recoloured " << edited_name << "\n"
            << "  character2/  the second character: puppet/, reference.png, map.json\n"
            << "  retargeted/  lpuppet retarget: the fitted motion on the second character, video, GIF, sheet.png\n";
  return 0;
}

}  // namespace lpuppet::cli
