// fit_sequence (docs/method.md §8): the fitting order against a brute-force spanning
// tree, the thumbnails' invariances, the job's outputs at 1, 2 and 4 threads,
// the given order against a loop of capture_pose, corrections (start and
// known poses), cancelling, bad input, and a video as the frames.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <lpuppet/fit/sequence.hpp>
#include <lpuppet/io/frame_io.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/io/video_frames.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <mutex>
#include <random>
#include <string>
#include <vector>

#include "../support/scratch_dir.hpp"
#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

/// Sum of the edge weights of a tree given by parents over nodes 1..n−1 (node 0 the root).
double tree_weight(const Eigen::MatrixXd& d, const std::vector<int>& parent) {
  double w = 0;
  for (std::size_t v = 1; v < parent.size(); ++v) w += d(static_cast<Eigen::Index>(v), parent[v]);
  return w;
}

/// Every tree on n nodes rooted at 0 (each node 1..n−1 picks a parent, kept
/// where every node reaches the root): the lightest one's weight.
double brute_force_tree_weight(const Eigen::MatrixXd& d) {
  const int n = static_cast<int>(d.rows());
  std::vector<int> parent(static_cast<std::size_t>(n), 0);
  parent[0] = -1;
  double best = std::numeric_limits<double>::infinity();
  long total = 1;
  for (int i = 1; i < n; ++i) total *= n;
  for (long code = 0; code < total; ++code) {
    long c = code;
    for (int v = 1; v < n; ++v) parent[static_cast<std::size_t>(v)] = static_cast<int>(c % n), c /= n;
    bool tree = true;
    for (int v = 1; v < n && tree; ++v) {
      int u = v, steps = 0;
      while (u != 0 && steps <= n) u = parent[static_cast<std::size_t>(u)], ++steps;
      tree = u == 0;
    }
    if (tree) best = std::min(best, tree_weight(d, parent));
  }
  return best;
}

struct Job {
  const Puppet* puppet = nullptr;
  std::vector<TargetFrame> frames;
  SequenceInput input;
};

/// Frames of a generated character: key poses every second frame, interpolated between.
Job make_job(CharacterKind kind, std::uint64_t seed, int frames) {
  Job job;
  const GeneratedCharacter& gc = test::character(kind, seed);
  job.puppet = &test::built(kind, seed);
  const std::vector<Pose> poses = random_sequence(gc.truth, 100 + seed, frames, PoseRanges{}, 2);
  for (int i = 0; i < frames; ++i) {
    const TruthFrame f = render_truth(gc.truth, poses[static_cast<std::size_t>(i)], job.puppet);
    job.frames.push_back(TargetFrame{f.rgb, f.alpha});
    job.input.names.push_back("frame_" + std::to_string(i) + ".png");
  }
  job.input.load = [frames = &job.frames](int i) { return (*frames)[static_cast<std::size_t>(i)]; };
  return job;
}

SequenceOptions quick() {
  SequenceOptions o;
  o.capture.max_iterations = 3;
  o.capture.retry_below_confidence = o.capture.restart_below_confidence = 0;
  return o;
}

bool same_pose(const Pose& a, const Pose& b) {
  if (a.scale != b.scale || a.layers.size() != b.layers.size()) return false;
  for (std::size_t l = 0; l < a.layers.size(); ++l)
    if (a.layers[l] != b.layers[l]) return false;
  return true;
}

bool same_textures(const Puppet& a, const Puppet& b) {
  for (std::size_t l = 0; l < a.layers.size(); ++l)
    if (a.layers[l].texture.data != b.layers[l].texture.data || a.layers[l].textured.data != b.layers[l].textured.data)
      return false;
  return true;
}

}  // namespace

TEST_CASE("minimum_spanning_tree: the lightest tree, against every tree of up to 7 nodes") {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0.1, 10.0);
  for (int n = 1; n <= 7; ++n)
    for (int rep = 0; rep < (n <= 5 ? 20 : 3); ++rep) {
      Eigen::MatrixXd d = Eigen::MatrixXd::Zero(n, n);
      for (int a = 0; a < n; ++a)
        for (int b = a + 1; b < n; ++b) d(a, b) = d(b, a) = u(rng);
      const std::vector<int> parent = minimum_spanning_tree(d);
      REQUIRE(parent.size() == static_cast<std::size_t>(n));
      CHECK(parent[0] == -1);
      for (int v = 1; v < n; ++v) {
        int w = v, steps = 0;
        while (w != 0 && steps <= n) w = parent[static_cast<std::size_t>(w)], ++steps;
        CHECK(w == 0);  // every node reaches the root
      }
      CHECK(tree_weight(d, parent) == doctest::Approx(brute_force_tree_weight(d)).epsilon(1e-12));
    }
}

TEST_CASE("fitting_tree on a hand-made distance: frames ordered along a walk and one far pose") {
  // The reference (0) is nearest frame 2; frames 1..4 lie along a line, frame 5 near frame 1.
  // Thumbnails as points on a line: x = 0 (ref), frames at 3, 1, 2, 4, and 3.2.
  std::vector<Eigen::VectorXf> t;
  for (float x : {0.f, 3.f, 1.f, 2.f, 4.f, 3.2f}) t.push_back(Eigen::VectorXf::Constant(1, x));
  const std::vector<int> tree = fitting_tree(thumbnail_distances(t), FittingOrder::tree);
  // frame indices: 0 → x 3, 1 → x 1, 2 → x 2, 3 → x 4, 4 → x 3.2
  CHECK(tree == std::vector<int>{2, -1, 1, 4, 0});
  CHECK(fitting_tree(thumbnail_distances(t), FittingOrder::given) == std::vector<int>{-1, 0, 1, 2, 3});
  CHECK(breadth_first_order(tree) == std::vector<int>{1, 2, 0, 4, 3});
  CHECK(fitting_tree(thumbnail_distances({Eigen::VectorXf::Zero(4)}), FittingOrder::tree).empty());
}

TEST_CASE("order_thumbnail: the same character elsewhere in a larger frame gives the same thumbnail") {
  const Puppet& p = test::built(CharacterKind::articulated, 7);
  const Rendering r = composite_reference(p);
  ImageF big(r.color.width + 60, r.color.height + 40, 3, 1.f);
  Mask big_mask(big.width, big.height, 1, 0);
  for (int y = 0; y < r.color.height; ++y)
    for (int x = 0; x < r.color.width; ++x) {
      for (int c = 0; c < 3; ++c) big(x + 37, y + 21, c) = r.color(x, y, c);
      big_mask(x + 37, y + 21) = r.alpha(x, y);
    }
  const Eigen::VectorXf a = order_thumbnail(r.color, r.alpha, 48), b = order_thumbnail(big, big_mask, 48);
  REQUIRE(a.size() == 48 * 48 * 4);
  CHECK(a.norm() > 10);
  CHECK((a - b).norm() < 1e-5 * a.norm());
  CHECK(order_thumbnail(r.color, Mask(r.alpha.width, r.alpha.height, 1, 0), 16).isZero());
}

TEST_CASE("fit_sequence: the same poses, parents and completed puppet at 1, 2 and 4 threads") {
  Job job = make_job(CharacterKind::articulated, 7, 5);
  for (TextureSharing sharing : {TextureSharing::earlier_levels, TextureSharing::ancestors}) {
    CAPTURE(static_cast<int>(sharing));
    SequenceOptions o = quick();
    o.texture_sharing = sharing;
    std::vector<SequenceResult> results;
    // Per frame, the texels its puppet had when it was fitted.
    std::vector<std::vector<long>> seen;
    for (int threads : {1, 2, 4}) {
      o.threads = threads;
      std::mutex m;
      std::vector<int> reported;
      std::vector<long> textured(5, 0);
      SequenceCallbacks cb;
      cb.frame_done = [&](const FrameFit& f) {
        std::lock_guard<std::mutex> lock(m);
        reported.push_back(f.index);
        CHECK(f.fit != nullptr);
        CHECK(f.frame != nullptr);
      };
      const FrameFitter counting = [&](int i, const Puppet& p, const Pose& start, const TargetFrame& f,
                                       const CaptureOptions& co, const CaptureCallback& c,
                                       const std::vector<Correspondence>* first) {
        long t = 0;
        for (const Layer& l : p.layers)
          for (std::uint8_t v : l.textured.data) t += v != 0;
        {
          std::lock_guard<std::mutex> lock(m);
          textured[static_cast<std::size_t>(i)] = t;
        }
        return capture_pose(p, start, f, co, c, first);
      };
      results.push_back(fit_sequence(*job.puppet, job.input, o, cb, counting));
      seen.push_back(textured);
      std::sort(reported.begin(), reported.end());
      CHECK(reported == std::vector<int>{0, 1, 2, 3, 4});
    }
    const SequenceResult& a = results[0];
    REQUIRE(a.frames.size() == 5);
    long base = 0;
    for (const Layer& l : job.puppet->layers)
      for (std::uint8_t v : l.textured.data) base += v != 0;
    for (std::size_t i = 0; i < a.frames.size(); ++i) {
      CHECK(a.frames[i].fitted);
      CHECK(a.frames[i].iterations >= 1);
      // A frame sees the completions of the frames it depends on, no others.
      long expected = base;
      std::vector<int> depth(5, 0);
      for (int j : a.breadth_first) {
        const int p = a.tree_parent[static_cast<std::size_t>(j)];
        depth[static_cast<std::size_t>(j)] = p < 0 ? 0 : depth[static_cast<std::size_t>(p)] + 1;
      }
      // (The union of completed sets: at most their sum, at least the largest.)
      long largest = 0;
      if (sharing == TextureSharing::ancestors) {
        for (int p = a.tree_parent[i]; p >= 0; p = a.tree_parent[static_cast<std::size_t>(p)]) {
          expected += a.frames[static_cast<std::size_t>(p)].texels_completed;
          largest = std::max(largest, a.frames[static_cast<std::size_t>(p)].texels_completed);
        }
      } else {
        for (std::size_t j = 0; j < 5; ++j)
          if (depth[j] < depth[i]) {
            expected += a.frames[j].texels_completed;
            largest = std::max(largest, a.frames[j].texels_completed);
          }
      }
      CHECK(seen[0][i] <= expected);
      CHECK(seen[0][i] >= base + largest);
      if (a.tree_parent[i] < 0) CHECK(seen[0][i] == base);
    }
    for (std::size_t k = 1; k < results.size(); ++k) {
      const SequenceResult& b = results[k];
      CHECK(seen[k] == seen[0]);
      CHECK(b.tree_parent == a.tree_parent);
      CHECK(b.breadth_first == a.breadth_first);
      for (std::size_t i = 0; i < a.frames.size(); ++i) {
        CHECK(same_pose(a.frames[i].pose, b.frames[i].pose));
        CHECK(a.frames[i].parent == b.frames[i].parent);
        CHECK(a.frames[i].texels_completed == b.frames[i].texels_completed);
      }
      CHECK(same_textures(a.puppet, b.puppet));
    }
    // Each frame started from its tree parent; the tree reaches the reference.
    for (std::size_t i = 0; i < a.frames.size(); ++i) CHECK(a.frames[i].parent == a.tree_parent[i]);
    CHECK(std::count(a.tree_parent.begin(), a.tree_parent.end(), -1) >= 1);
    long deepest = 0;
    for (std::size_t i = 0; i < 5; ++i) deepest = std::max(deepest, seen[0][i] - base);
    MESSAGE("texels seen by the most informed frame: " << deepest);
  }
}

TEST_CASE("fit_sequence in the given order is the loop of capture_pose and complete_texture") {
  Job job = make_job(CharacterKind::articulated, 7, 3);
  SequenceOptions o = quick();
  o.order = FittingOrder::given;
  const SequenceResult r = fit_sequence(*job.puppet, job.input, o);
  Puppet p = *job.puppet;
  Pose previous = Pose::reference(p);
  for (std::size_t i = 0; i < job.frames.size(); ++i) {
    CHECK(r.tree_parent[i] == static_cast<int>(i) - 1);
    CHECK(r.frames[i].parent == static_cast<int>(i) - 1);
    CaptureOptions co = o.capture;
    const CaptureResult c = capture_pose(p, previous, job.frames[i], co);
    complete_texture(p, c, job.frames[i]);
    CHECK(same_pose(c.pose, r.frames[i].pose));
    previous = c.pose;
  }
  CHECK(same_textures(p, r.puppet));
}

TEST_CASE("fit_sequence: starts given and known fits, the reference start, and the fitter's view") {
  Job job = make_job(CharacterKind::articulated, 7, 4);
  SequenceOptions o = quick();
  o.order = FittingOrder::given;
  std::mutex m;
  std::vector<std::pair<int, Pose>> starts;
  const FrameFitter recorder = [&](int i, const Puppet& p, const Pose& start, const TargetFrame& f,
                                   const CaptureOptions& co, const CaptureCallback& cb,
                                   const std::vector<Correspondence>*) {
    {
      std::lock_guard<std::mutex> lock(m);
      starts.emplace_back(i, start);
    }
    CaptureOptions one = co;
    one.max_iterations = 1;
    return capture_pose(p, start, f, one, cb);
  };
  Pose marked = Pose::reference(*job.puppet);
  marked.layers[0][1] = 3.5;
  job.input.start.assign(4, std::nullopt);
  job.input.start[2] = marked;
  Pose known = Pose::reference(*job.puppet);
  known.layers[0][2] = -2.25;
  job.input.fitted.assign(4, std::nullopt);
  job.input.fitted[0] = known;
  const SequenceResult r = fit_sequence(*job.puppet, job.input, o, {}, recorder);
  std::sort(starts.begin(), starts.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  REQUIRE(starts.size() == 3);  // frame 0 is known: not fitted
  CHECK(!r.frames[0].fitted);
  CHECK(same_pose(r.frames[0].pose, known));
  CHECK(starts[0].first == 1);
  CHECK(same_pose(starts[0].second, known));  // from the known fit of its parent
  CHECK(r.frames[1].parent == 0);
  CHECK(starts[1].first == 2);
  CHECK(same_pose(starts[1].second, marked));        // the start given
  CHECK(r.frames[2].parent == -1);
  CHECK(same_pose(starts[2].second, r.frames[2].pose));  // frame 3 from frame 2's fit
  CHECK(r.frames[3].parent == 2);

  // --from reference: every frame from the reference pose, a star.
  job.input.start.clear();
  job.input.fitted.clear();
  starts.clear();
  o.start = FrameStart::reference;
  o.threads = 2;
  const SequenceResult star = fit_sequence(*job.puppet, job.input, o, {}, recorder);
  CHECK(star.tree_parent == std::vector<int>(4, -1));
  for (const auto& [i, s] : starts) CHECK(same_pose(s, Pose::reference(*job.puppet)));
  for (const SequenceFrame& f : star.frames) CHECK(f.parent == -1);
}

TEST_CASE("fit_sequence: cancelling stops the job; a frame that cannot be read stops it before any fit") {
  Job job = make_job(CharacterKind::articulated, 7, 3);
  SequenceOptions o = quick();
  o.order = FittingOrder::given;
  SequenceCallbacks cb;
  int calls = 0;
  cb.progress = [&](const SequenceProgress& p) {
    CHECK(p.total == 3);
    CHECK(p.frame >= 0);
    return ++calls < 2;
  };
  const SequenceResult r = fit_sequence(*job.puppet, job.input, o, cb);
  CHECK(r.cancelled);
  CHECK(calls == 2);
  CHECK(!r.frames[2].fitted);

  std::atomic<int> fits{0};
  const FrameFitter counter = [&](int, const Puppet& p, const Pose& s, const TargetFrame& f, const CaptureOptions& co,
                                  const CaptureCallback& c, const std::vector<Correspondence>*) {
    ++fits;
    return capture_pose(p, s, f, co, c);
  };
  SequenceInput bad = job.input;
  bad.load = [&](int i) -> TargetFrame {
    if (i == 2) throw Error("frame_2.png", "cannot be read");
    return job.frames[static_cast<std::size_t>(i)];
  };
  CHECK_THROWS_WITH_AS(fit_sequence(*job.puppet, bad, o, {}, counter), "frame_2.png: cannot be read", Error);
  CHECK(fits == 0);

  SequenceInput wrong = job.input;
  wrong.start.resize(2);
  CHECK_THROWS_AS(fit_sequence(*job.puppet, wrong, o), Error);
  SequenceInput misfit = job.input;
  misfit.fitted.assign(3, std::nullopt);
  misfit.fitted[1] = Pose();
  CHECK_THROWS_WITH_AS(fit_sequence(*job.puppet, misfit, o), "frame_1.png: the pose given for this frame does not fit the puppet", Error);
  SequenceOptions zero = o;
  zero.threads = 0;
  CHECK_THROWS_AS(zero.validate(), Error);
}

TEST_CASE("fit_sequence: a video of generated frames fits as the same frames in PNG files do") {
  Job job = make_job(CharacterKind::articulated, 7, 2);
  const std::string dir = test::scratch_dir("sequence_video").string();
  const std::string video = dir + "/walk.avi";
  std::vector<std::string> pngs;
  {
    const int W = job.frames[0].width(), H = job.frames[0].height();
    cv::VideoWriter w(video, cv::CAP_FFMPEG, cv::VideoWriter::fourcc('F', 'F', 'V', '1'), 12.0, cv::Size(W, H), true);
    REQUIRE_MESSAGE(w.isOpened(), "OpenCV cannot write FFV1 video here");
    for (std::size_t i = 0; i < job.frames.size(); ++i) {
      // The frame over white, 8 bits a channel, as a drawing on paper.
      const TargetFrame& f = job.frames[i];
      ImageF on_white(W, H, 3);
      cv::Mat bgr(H, W, CV_8UC3);
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          const float a = f.mask(x, y) / 255.f;
          for (int c = 0; c < 3; ++c) {
            const int v = static_cast<int>(std::lround(255.f * (a * f.rgb(x, y, c) + 1 - a)));
            on_white(x, y, c) = static_cast<float>(v) / 255.f;
            bgr.at<cv::Vec3b>(y, x)[2 - c] = static_cast<unsigned char>(v);
          }
        }
      w.write(bgr);
      pngs.push_back(dir + "/walk_" + std::to_string(100000 + i).substr(1) + ".png");
      write_rgb_png(pngs.back(), on_white);
    }
  }
  VideoFrameOptions vo;
  vo.source.background = std::array<float, 3>{1.f, 1.f, 1.f};
  const VideoFrames frames = read_video_frames(video, vo);
  REQUIRE(frames.size() == 2);
  CHECK(frames.name(1) == "walk_000001.png");
  SequenceInput from_video, from_png;
  for (int i = 0; i < 2; ++i) {
    from_video.names.push_back(frames.name(i));
    from_png.names.push_back(std::filesystem::path(pngs[static_cast<std::size_t>(i)]).filename().string());
  }
  from_video.load = [&](int i) { return frames.load(i); };
  from_png.load = [&](int i) { return read_frame(pngs[static_cast<std::size_t>(i)], vo.source); };
  const SequenceOptions o = quick();
  const SequenceResult a = fit_sequence(*job.puppet, from_video, o), b = fit_sequence(*job.puppet, from_png, o);
  CHECK(a.tree_parent == b.tree_parent);
  for (std::size_t i = 0; i < 2; ++i) {
    CHECK(a.frames[i].fitted);
    CHECK(same_pose(a.frames[i].pose, b.frames[i].pose));
  }
  CHECK(same_textures(a.puppet, b.puppet));
}
