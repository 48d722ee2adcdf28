// The accuracy benchmark: lpuppet against the baselines of docs/method.md §11,
// the ablations of the paper's Figure 8 and the model's floor, on generated
// characters with ground truth. Every (method, kind, seed) runs in a child
// process, so that its peak memory is its own (wait4's ru_maxrss).
//
//   bench_accuracy [--kinds a,b] [--seeds N] [--frames N] [--methods m1,m2]
//                  [--out FILE.md] [--threads N] [--key-spacing N] [--shuffle 1]
//                  [--order tree|given]
//
// Methods: lpuppet, order-given, order-reference, cycle (SequenceOptions::cycle_consistency;
// cycle-all-N: every pair of images up to N frames), texture-ancestors (each frame sees the
// texture completion of its tree ancestors only, SequenceOptions::texture_sharing), single-layer-3, single-layer-6, layered-rigid, floor,
// no-corrs, no-color, no-arap, no-joints, one-pass, iterations-N (lpuppet with
// at most N iterations a frame), w-pair-X (lpuppet with the pairwise weight of
// Eq. 13 set to X instead of docs/method.md §6's 7), match-posed-from-N (the sparse
// step matches the puppet posed by the last fit from iteration N on, 0: the
// reference drawing always), restart-X (a confident fit whose confidence is
// below X is tried again: with plain squares, from the reference pose when it
// started elsewhere, and by colour alone; 0: never), tau-bare-X (lpuppet with
// E_bare's weight X, 0: off), bare-all-layers-X (E_bare at weight X pulling
// rigid layers too), without-bare-pull (no E_bare, tau_bare 0; the restart
// below 0.86; the first iteration matches the drawing, match_posed_from 2),
// first-match-drawing (the first iteration matches the reference drawing, not
// the start posed: match_posed_from 2), bare-beside-rigid (E_bare also pulls from the bare
// pixels nearer to a rigid layer than to a bendable one), retry-iterations-N (each retry and restart runs N
// iterations before the most confident is run on), floor-segmented (the
// floor's pose, labelled by the graph cut of docs/method.md §6 instead of its render:
// the label IoU that segmentation reaches at the best pose the model allows;
// floor-segmented-X: with the pairwise weight X), from-floor (lpuppet started
// at the floor's pose: a diagnosis of what the energy, not the search, loses) (default: lpuppet,
// layered-rigid, floor; the single-layer models take ~25 s a frame). Frames: random poses of
// the generator (limbs uniformly within ±90°, body ±15°, scale 0.9–1.1; with
// --key-spacing N such poses every N frames and the frames between
// interpolated), fitted as one job by fit_sequence, as `lpuppet fit` does: in the
// order of the spanning tree of image distances, each frame from its tree
// parent's fit (--order given: each from the previous frame's; methods
// order-given and order-reference: the given order, and every frame from the
// reference pose, in the same run); --shuffle 1 hands the job the frames in a
// seeded random order (the paper's Figure 6). With the
// environment variable BENCH_VERBOSE set, every frame's error, iterations,
// attempts, confidence and seconds go to stderr.
#include <lpuppet/fit/baselines.hpp>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/fit/sequence.hpp>
#include <lpuppet/segment/layers.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>

#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

using namespace lpuppet;

namespace {

struct JobResult {
  std::vector<float> visible, all;  // per reference pixel: |fitted − true| in px
  std::vector<double> iou;          // per (frame, layer with ≥ 100 true pixels)
  std::vector<double> seconds;      // per frame
  double job_seconds = 0;           // the whole job (fit_sequence), order included
  // Method cycle: the first matches within 3 px of the truth, and all of
  // them, as voted and made cycle consistent; the seconds that took.
  std::vector<double> cycle{0, 0, 0, 0, 0};  // hits voted, total voted, hits improved, total improved, seconds
  long peak_kb = 0;
};

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string part;
  while (std::getline(ss, part, ','))
    if (!part.empty()) out.push_back(part);
  return out;
}

/// Errors of every opaque reference pixel of the puppet, through the model's fit.
void add_errors(const ModelPuppet& model, const std::vector<MeshLocator>& locators, const Pose& pose,
                const Puppet& puppet, const TruthFrame& f, JobResult& out) {
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const int m = model.layer_of[static_cast<std::size_t>(l)];
    const Layer& ml = model.puppet.layers[static_cast<std::size_t>(m)];
    for (int y = 0; y < puppet.height; ++y)
      for (int x = 0; x < puppet.width; ++x) {
        const TruthValidity v = f.validity(l, x, y);
        if (v == TruthValidity::absent) continue;
        const Vec2d q = apply_scale<double>(
            pose.scale, model.puppet.centroid,
            skin_point<double>(ml, pose.layers[static_cast<std::size_t>(m)].data(), locators[m].locate(Vec2d(x, y))));
        const float d = static_cast<float>((q - Vec2d(f.location[l](x, y, 0), f.location[l](x, y, 1))).norm());
        out.all.push_back(d);
        if (v == TruthValidity::visible) out.visible.push_back(d);
      }
  }
}

void add_iou(const LabelImage& labels, const LabelImage& truth, int layers, JobResult& out) {
  for (int l = 0; l < layers; ++l) {
    long inter = 0, uni = 0, t = 0;
    for (std::size_t i = 0; i < truth.data.size(); ++i) {
      const bool a = labels.data[i] == l, b = truth.data[i] == l;
      inter += a && b;
      uni += a || b;
      t += b;
    }
    if (t >= 100) out.iou.push_back(double(inter) / double(uni));
  }
}

/// The model's floor: the puppet fitted with true correspondences (every 3rd
/// visible pixel of each layer) and its ARAP and joint terms, no colour.
Pose floor_fit(const Puppet& puppet, const Pose& start, const TruthFrame& f) {
  std::vector<Correspondence> corrs;
  for (int l = 0; l < puppet.layer_count(); ++l)
    for (int y = 0; y < puppet.height; y += 3)
      for (int x = 0; x < puppet.width; x += 3)
        if (f.validity(l, x, y) == TruthValidity::visible)
          corrs.push_back({l, Vec2d(x, y), Vec2d(f.location[l](x, y, 0), f.location[l](x, y, 1)), 1.0});
  DenseRegistrationOptions o;
  o.tau_color = 0;
  const ColorTarget t = make_color_target(f.rgb, f.alpha, 1);
  return register_dense(puppet, start, t, corrs, o);
}

/// --key-spacing: 1, independent random poses a frame (the default); n > 1,
/// random key poses every n frames and the frames between interpolated (a
/// smooth walk, as an animation's frames are drawn).
int key_spacing = 1;
/// --shuffle: the frames handed to the job in a seeded random order.
bool shuffle = false;
/// --order tree|given: the fitting order of every method (SequenceOptions::order).
std::string order = "tree";

JobResult run_job(const std::string& method, CharacterKind kind, int seed, int frames, int threads) {
  JobResult out;
  const GeneratedCharacter gc = make_character(kind, static_cast<std::uint64_t>(seed));
  const Puppet puppet = gc.built_puppet();
  const std::vector<Pose> poses = random_sequence(gc.truth, 1000 + static_cast<std::uint64_t>(seed), frames, PoseRanges{}, key_spacing);
  ModelPuppet model = method == "single-layer-3"  ? single_layer_model(puppet, 3)
                      : method == "single-layer-6" ? single_layer_model(puppet, 6)
                      : method == "layered-rigid"  ? layered_rigid_model(puppet)
                                                   : layered_model(puppet);
  std::vector<MeshLocator> locators;
  for (const Layer& l : model.puppet.layers) locators.emplace_back(l.mesh);
  const Rendering reference = composite_reference(puppet);
  CaptureOptions o;
  o.threads = threads;
  if (method == "no-corrs") o.use_correspondences = false;
  if (method == "no-color") o.use_color = false;
  if (method == "no-arap") o.use_arap = false;
  if (method == "no-joints") o.use_joints = false;
  if (method == "one-pass") o.max_iterations = 1;
  if (method.rfind("iterations-", 0) == 0) o.max_iterations = std::atoi(method.c_str() + 11);
  if (method.rfind("match-posed-from-", 0) == 0) o.match_posed_from = std::atoi(method.c_str() + 17);
  if (method.rfind("rematch-", 0) == 0) o.rematch_iterations = std::atoi(method.c_str() + 8);
  if (method.rfind("w-pair-", 0) == 0) o.segmentation.w_pair = std::atof(method.c_str() + 7);
  if (method == "without-bare-pull") o.tau_bare = 0, o.restart_below_confidence = 0.86, o.match_posed_from = 2;  // no E_bare, the restart below 0.86, the first iteration matching the drawing
  if (method == "first-match-drawing") o.match_posed_from = 2;  // the first iteration matches the drawing
  if (method == "bare-beside-rigid") o.bare.skip_beside_rigid_layers = false;
  if (method.rfind("retry-iterations-", 0) == 0) o.retry_iterations = std::atoi(method.c_str() + 17);
  if (method.rfind("tau-bare-", 0) == 0) o.tau_bare = std::atof(method.c_str() + 9);
  if (method.rfind("bare-all-layers-", 0) == 0) o.tau_bare = std::atof(method.c_str() + 16), o.bare.bendable_layers_only = false;
  if (method.rfind("floor-segmented-", 0) == 0) o.segmentation.w_pair = std::atof(method.c_str() + 16);
  if (method.rfind("restart-", 0) == 0) o.restart_below_confidence = std::atof(method.c_str() + 8);
  const bool floor_segmented = method.rfind("floor-segmented", 0) == 0;
  // The frames in the order the job is given them (--shuffle: a seeded
  // permutation of the sequence), fitted as lpuppet fit does: fit_sequence.
  std::vector<int> shown(static_cast<std::size_t>(frames));
  for (int i = 0; i < frames; ++i) shown[static_cast<std::size_t>(i)] = i;
  if (shuffle) std::shuffle(shown.begin(), shown.end(), std::mt19937_64(77 + static_cast<std::uint64_t>(seed)));
  std::vector<TruthFrame> truth;
  SequenceInput input;
  for (int i = 0; i < frames; ++i) {
    truth.push_back(render_truth(gc.truth, poses[static_cast<std::size_t>(shown[static_cast<std::size_t>(i)])], &puppet));
    input.names.push_back("frame_" + std::to_string(shown[static_cast<std::size_t>(i)]) + ".png");
  }
  input.load = [&truth](int i) {
    const TruthFrame& f = truth[static_cast<std::size_t>(i)];
    return TargetFrame{f.rgb, f.alpha};
  };
  SequenceOptions job;
  job.capture = o;
  job.threads = threads;
  job.order = order == "given" || method == "order-given" ? FittingOrder::given : FittingOrder::tree;
  job.start = method == "order-reference" ? FrameStart::reference : FrameStart::parent;
  job.cycle_consistency = method == "cycle" || method.rfind("cycle-", 0) == 0;
  if (method == "texture-ancestors") job.texture_sharing = TextureSharing::ancestors;
  if (method.rfind("cycle-all-", 0) == 0) job.cycle.all_pairs_up_to = std::atoi(method.c_str() + 10);
  // The floor and the diagnoses fit each frame their own way, in the same job.
  FrameFitter fitter;
  if (method == "floor" || floor_segmented || method == "from-floor")
    fitter = [&](int i, const Puppet& p, const Pose& start, const TargetFrame& frame, const CaptureOptions& co,
                 const CaptureCallback& cb, const std::vector<Correspondence>*) {
      const TruthFrame& f = truth[static_cast<std::size_t>(i)];
      if (method == "from-floor") return capture_pose(p, floor_fit(p, start, f), frame, co, cb);
      CaptureResult r;
      r.pose = floor_fit(p, start, f);
      r.labels = !floor_segmented ? render(p, r.pose, RenderOptions{f.alpha.width, f.alpha.height}).layer
                                  : segment_layers(p, r.pose, f.rgb, f.alpha, co.segmentation).labels;
      r.confidence = 1;
      return r;
    };
  SequenceCallbacks callbacks;
  std::vector<LabelImage> labels(static_cast<std::size_t>(frames));
  std::vector<int> iterations(static_cast<std::size_t>(frames)), attempts(static_cast<std::size_t>(frames));
  callbacks.frame_done = [&](const FrameFit& ff) {
    const std::size_t k = static_cast<std::size_t>(ff.index);
    const CaptureResult& r = *ff.fit;
    labels[k] = r.correspondence.empty() ? r.labels : puppet_labels(model, r.labels, r.correspondence, reference);
    iterations[k] = r.iterations;
    attempts[k] = r.attempts;
  };
  const SequenceResult result = fit_sequence(model.puppet, input, job, callbacks, fitter);
  for (int i = 0; i < frames; ++i) {
    const std::size_t k = static_cast<std::size_t>(i);
    const TruthFrame& f = truth[k];
    out.seconds.push_back(result.frames[k].seconds);
    const std::size_t first = out.visible.size();
    add_errors(model, locators, result.frames[k].pose, puppet, f, out);
    add_iou(labels[k], f.labels, puppet.layer_count(), out);
    if (std::getenv("BENCH_VERBOSE")) {
      double e = 0;
      for (std::size_t j = first; j < out.visible.size(); ++j) e += out.visible[j];
      const int parent = result.tree_parent[k];
      std::fprintf(stderr, "  %s %s seed %d %s (from %s): %.2f px, %d iterations, %d attempts, confidence %.2f, %.2f s\n",
                   method.c_str(), to_string(kind), seed, input.names[k].c_str(),
                   parent < 0 ? "reference" : input.names[static_cast<std::size_t>(parent)].c_str(),
                   e / std::max<std::size_t>(1, out.visible.size() - first), iterations[k], attempts[k],
                   result.frames[k].confidence, result.frames[k].seconds);
    }
  }
  out.job_seconds = result.seconds;
  if (job.cycle_consistency) {
    // Precision of the first matches against the truth: within 3 px of
    // where the truth puts their reference point, over the visible ones.
    auto count = [&](const std::vector<Correspondence>& corrs, const TruthFrame& f, double& hits, double& total) {
      for (const Correspondence& c : corrs) {
        const int m = c.layer, x = static_cast<int>(std::lround(c.reference.x())), y = static_cast<int>(std::lround(c.reference.y()));
        if (m < 0 || m >= puppet.layer_count() || f.validity(m, x, y) != TruthValidity::visible) continue;
        const Vec2d t(f.location[static_cast<std::size_t>(m)](x, y, 0), f.location[static_cast<std::size_t>(m)](x, y, 1));
        hits += (t - c.target).norm() <= 3.0;
        total += 1;
      }
    };
    for (int i = 0; i < frames; ++i) {
      const std::size_t k = static_cast<std::size_t>(i);
      count(result.cycle.voted[k], truth[k], out.cycle[0], out.cycle[1]);
      count(result.cycle.improved[k], truth[k], out.cycle[2], out.cycle[3]);
    }
    out.cycle[4] = result.cycle.seconds;
    if (std::getenv("BENCH_VERBOSE"))
      std::fprintf(stderr, "  %s %s seed %d: first matches within 3 px %.3f voted, %.3f cycle consistent; %d pairs, %.2f s (factorising %.2f s) of the job's %.2f s\n",
                   method.c_str(), to_string(kind), seed, out.cycle[0] / std::max(1.0, out.cycle[1]),
                   out.cycle[2] / std::max(1.0, out.cycle[3]), result.cycle.pairs, result.cycle.seconds,
                   result.cycle.factor_seconds, result.seconds);
  }
  return out;
}

// ---- child processes ------------------------------------------------------

void write_all(int fd, const void* data, std::size_t n) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    const ssize_t w = ::write(fd, p, n);
    if (w <= 0) _exit(3);
    p += w;
    n -= static_cast<std::size_t>(w);
  }
}
bool read_all(int fd, void* data, std::size_t n) {
  char* p = static_cast<char*>(data);
  while (n > 0) {
    const ssize_t r = ::read(fd, p, n);
    if (r <= 0) return false;
    p += r;
    n -= static_cast<std::size_t>(r);
  }
  return true;
}
template <class T>
void send(int fd, const std::vector<T>& v) {
  const std::uint64_t n = v.size();
  write_all(fd, &n, sizeof n);
  write_all(fd, v.data(), n * sizeof(T));
}
template <class T>
bool receive(int fd, std::vector<T>& v) {
  std::uint64_t n = 0;
  if (!read_all(fd, &n, sizeof n)) return false;
  v.resize(n);
  return read_all(fd, v.data(), n * sizeof(T));
}

bool run_in_child(const std::string& method, CharacterKind kind, int seed, int frames, int threads, JobResult& out) {
  int fds[2];
  if (pipe(fds) != 0) return false;
  const pid_t pid = fork();
  if (pid == 0) {
    close(fds[0]);
    try {
      const JobResult r = run_job(method, kind, seed, frames, threads);
      send(fds[1], r.visible);
      send(fds[1], r.all);
      send(fds[1], r.iou);
      send(fds[1], r.seconds);
      send(fds[1], std::vector<double>{r.job_seconds});
      send(fds[1], r.cycle);
    } catch (const std::exception& e) {
      std::fprintf(stderr, "%s %s %d: %s\n", method.c_str(), to_string(kind), seed, e.what());
      _exit(2);
    }
    close(fds[1]);
    _exit(0);
  }
  close(fds[1]);
  // Read before waiting: the child blocks on a full pipe otherwise.
  std::vector<double> job_seconds;
  const bool ok = receive(fds[0], out.visible) && receive(fds[0], out.all) && receive(fds[0], out.iou) &&
                  receive(fds[0], out.seconds) && receive(fds[0], job_seconds) && job_seconds.size() == 1 &&
                  receive(fds[0], out.cycle) && out.cycle.size() == 5;
  if (ok) out.job_seconds = job_seconds[0];
  close(fds[0]);
  int status = 0;
  struct rusage ru {};
  wait4(pid, &status, 0, &ru);
  out.peak_kb = ru.ru_maxrss;
  return ok && WIFEXITED(status) && WEXITSTATUS(status) == 0;
}

// ---- statistics ------------------------------------------------------------

double mean(const std::vector<float>& v) {
  double s = 0;
  for (float x : v) s += x;
  return v.empty() ? 0 : s / v.size();
}
double mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0 : s / v.size();
}
double quantile(std::vector<float> v, double q) {
  if (v.empty()) return 0;
  const std::size_t k = static_cast<std::size_t>(q * (v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> kinds = {"articulated", "deformable", "mixed", "occlusion", "low-texture"};
  // The baselines on a grid and the ablations take much longer: ask for them with --methods.
  std::vector<std::string> methods = {"lpuppet", "layered-rigid", "floor"};
  int seeds = 5, frames = 6, threads = 1;
  std::string out_path = "bench/results/accuracy.md";
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i], v = argv[i + 1];
    if (a == "--kinds") kinds = split(v);
    else if (a == "--methods") methods = split(v);
    else if (a == "--seeds") seeds = std::atoi(v.c_str());
    else if (a == "--frames") frames = std::atoi(v.c_str());
    else if (a == "--threads") threads = std::atoi(v.c_str());
    else if (a == "--out") out_path = v;
    else if (a == "--key-spacing") key_spacing = std::max(1, std::atoi(v.c_str()));
    else if (a == "--shuffle") shuffle = v == "1" || v == "yes";
    else if (a == "--order") order = v;
    else {
      std::fprintf(stderr, "bench_accuracy: unknown option %s\n", a.c_str());
      return 2;
    }
  }
  std::map<std::pair<std::string, std::string>, JobResult> results;  // (method, kind)
  const auto t0 = std::chrono::steady_clock::now();
  for (const std::string& kn : kinds) {
    const CharacterKind kind = parse_character_kind(kn);
    std::map<int, JobResult> lpuppet_runs;  // by seed
    for (const std::string& m : methods)
      for (int s = 1; s <= seeds; ++s) {
        JobResult r;
        // On a character whose layers all have one handle the layered rigid
        // model is the puppet itself: the same fit, not run twice.
        bool rigid_already = false;
        if (m == "layered-rigid" && lpuppet_runs.count(s)) {
          const GeneratedCharacter gc = make_character(kind, static_cast<std::uint64_t>(s));
          rigid_already = std::all_of(gc.puppet.layers.begin(), gc.puppet.layers.end(),
                                      [](const Layer& l) { return l.handle_count() == 1; });
        }
        if (rigid_already) {
          r = lpuppet_runs[s];
        } else if (!run_in_child(m, kind, s, frames, threads, r)) {
          std::fprintf(stderr, "bench_accuracy: %s on %s seed %d failed\n", m.c_str(), kn.c_str(), s);
          return 1;
        }
        if (m == "lpuppet") lpuppet_runs[s] = r;
        JobResult& acc = results[{m, kn}];
        acc.visible.insert(acc.visible.end(), r.visible.begin(), r.visible.end());
        acc.all.insert(acc.all.end(), r.all.begin(), r.all.end());
        acc.iou.insert(acc.iou.end(), r.iou.begin(), r.iou.end());
        acc.seconds.insert(acc.seconds.end(), r.seconds.begin(), r.seconds.end());
        acc.job_seconds += r.job_seconds;
        for (std::size_t c = 0; c < 5; ++c) acc.cycle[c] += r.cycle[c];
        acc.peak_kb = std::max(acc.peak_kb, r.peak_kb);
        std::fprintf(stderr, "%-15s %-12s seed %d: visible mean %.2f px, %.2f s/frame (%.0f s so far)\n", m.c_str(),
                     kn.c_str(), s, mean(r.visible), mean(r.seconds),
                     std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      }
  }
  std::ostringstream md;
  md << "# Accuracy on generated characters\n\n"
     << "`bench_accuracy --kinds " << [&] {
          std::string s;
          for (const auto& k : kinds) s += (s.empty() ? "" : ",") + k;
          return s;
        }() << " --seeds " << seeds << " --frames " << frames << " --methods " << [&] {
          std::string s;
          for (const auto& k : methods) s += (s.empty() ? "" : ",") + k;
          return s;
        }() << " --threads " << threads << (key_spacing > 1 ? " --key-spacing " + std::to_string(key_spacing) : "")
     << (shuffle ? " --shuffle 1" : "") << (order != "tree" ? " --order " + order : "") << "`\n\n"
     << seeds << " seeds × " << frames
     << " frames per kind, 300×400; limbs uniformly within ±90°, body ±15°, scale 0.9–1.1"
     << (key_spacing > 1 ? " at every " + std::to_string(key_spacing) + "th frame (a key pose), the frames between interpolated"
                         : "")
     << (shuffle ? "; handed to the job shuffled" : "")
     << "; fitted as one job (fit_sequence, " << (order == "given" ? "the given order, each frame from the previous fit" : "the spanning-tree order, each frame from its parent's fit")
     << "). Error: distance in px between where the fit and the generator's (finer, differently "
        "weighted) model put each opaque reference pixel; *visible*: pixels visible in the frame, *all*: hidden ones "
        "too. IoU: per layer with at least 100 true pixels. s/frame: the mean of the frames' own seconds; "
        "job s/frame: the whole job (reading, order, fits) over the frames. Peak memory: the largest resident set of one "
        "(method, seed) process. The floor: the puppet fitted to true correspondences of every 3rd visible pixel "
        "(ARAP and joints, no colour), what the model itself allows. Where every layer of a character has one "
        "handle, layered-rigid is the puppet itself and its row repeats lpuppet's.\n\n"
     << "| kind | method | mean | median | p95 | mean (all) | IoU | s/frame | job s/frame | peak MB |\n"
     << "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  char buf[512];
  for (const std::string& kn : kinds)
    for (const std::string& m : methods) {
      const JobResult& r = results[{m, kn}];
      std::snprintf(buf, sizeof buf, "| %s | %s | %.2f | %.2f | %.2f | %.2f | %.3f | %.2f | %.2f | %.0f |\n", kn.c_str(),
                    m.c_str(), mean(r.visible), quantile(r.visible, 0.5), quantile(r.visible, 0.95), mean(r.all),
                    mean(r.iou), mean(r.seconds), r.job_seconds / std::max<std::size_t>(1, r.seconds.size()),
                    r.peak_kb / 1024.0);
      md << buf;
    }
  bool any_cycle = false;
  for (const auto& [key, r] : results) any_cycle = any_cycle || r.cycle[1] > 0;
  if (any_cycle) {
    md << "\nCycle consistency (docs/method.md §8): the share of the first iteration's matches within 3 px of the truth, "
          "as voted and made cycle consistent, and the seconds it took against the whole job's.\n\n"
       << "| kind | method | voted | cycle consistent | matches | cycle s | job s |\n|---|---|---:|---:|---:|---:|---:|\n";
    for (const std::string& kn : kinds)
      for (const std::string& m : methods) {
        const JobResult& r = results[{m, kn}];
        if (r.cycle[1] <= 0) continue;
        std::snprintf(buf, sizeof buf, "| %s | %s | %.3f | %.3f | %.0f | %.1f | %.1f |\n", kn.c_str(), m.c_str(),
                      r.cycle[0] / r.cycle[1], r.cycle[2] / std::max(1.0, r.cycle[3]), r.cycle[3], r.cycle[4],
                      r.job_seconds);
        md << buf;
      }
  }
  std::ofstream f(out_path);
  f << md.str();
  std::printf("%s", md.str().c_str());
  if (!f) {
    std::fprintf(stderr, "bench_accuracy: cannot write %s\n", out_path.c_str());
    return 1;
  }
  return 0;
}
