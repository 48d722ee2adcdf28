#include <doctest/doctest.h>

#include <lpuppet/match/voting.hpp>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <map>
#include <memory>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

using namespace lpuppet;

namespace {

const double kPi = 3.14159265358979323846;

const GeneratedCharacter& generated(CharacterKind kind, std::uint64_t seed) {
  static std::map<std::pair<int, std::uint64_t>, GeneratedCharacter> cache;
  const auto key = std::make_pair(static_cast<int>(kind), seed);
  auto it = cache.find(key);
  if (it == cache.end()) it = cache.emplace(key, make_character(kind, seed)).first;
  return it->second;
}

/// A reference and a target with the true target position of (some)
/// reference pixels.
struct Scene {
  ImageF ref_rgb, tgt_rgb;
  Mask ref_mask, tgt_mask;
  LabelImage ref_layers;  // per reference pixel its layer (−1 none)
  /// Where reference pixel (x, y) is in the target (false: unknown / hidden).
  std::function<bool(int, int, Vec2d&)> truth;
};

/// Rigid: a generated character's reference, warped by a similarity.
Scene rigid_scene(std::uint64_t seed) {
  const GeneratedCharacter& ch = generated(CharacterKind::articulated, seed);
  const Rendering ref = composite_reference(ch.puppet);
  Scene s;
  s.ref_rgb = ref.color;
  s.ref_mask = ref.alpha;
  s.ref_layers = ref.layer;
  const double deg = 20.0 + 35.0 * static_cast<double>(seed), scale = 0.92 + 0.03 * static_cast<double>(seed);
  cv::Mat A = cv::getRotationMatrix2D(cv::Point2f(150, 200), deg, scale);
  A.at<double>(0, 2) += 6;
  A.at<double>(1, 2) -= 9;
  cv::Mat src(ref.color.height, ref.color.width, CV_32FC3, const_cast<float*>(ref.color.data.data()));
  cv::Mat alpha(ref.alpha.height, ref.alpha.width, CV_8U, const_cast<std::uint8_t*>(ref.alpha.data.data()));
  cv::Mat dst, dst_alpha;
  cv::warpAffine(src, dst, A, src.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  cv::warpAffine(alpha, dst_alpha, A, alpha.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  s.tgt_rgb = ImageF(dst.cols, dst.rows, 3);
  std::memcpy(s.tgt_rgb.data.data(), dst.data, sizeof(float) * s.tgt_rgb.data.size());
  s.tgt_mask = Mask(dst.cols, dst.rows, 1);
  std::memcpy(s.tgt_mask.data.data(), dst_alpha.data, s.tgt_mask.data.size());
  const Mask tm = s.tgt_mask;
  s.truth = [A, tm](int x, int y, Vec2d& out) {
    out = Vec2d(A.at<double>(0, 0) * x + A.at<double>(0, 1) * y + A.at<double>(0, 2),
                A.at<double>(1, 0) * x + A.at<double>(1, 1) * y + A.at<double>(1, 2));
    const int ix = static_cast<int>(std::lround(out.x())), iy = static_cast<int>(std::lround(out.y()));
    return tm.contains(ix, iy) && opaque(tm, ix, iy);
  };
  return s;
}

/// A generated character rendered at a random pose: the truth is the
/// generator's location of every visible reference pixel.
Scene posed_scene(CharacterKind kind, std::uint64_t seed) {
  const GeneratedCharacter& ch = generated(kind, seed);
  const Rendering ref = composite_reference(ch.puppet);
  std::mt19937_64 rng(seed + 100);
  const Pose pose = random_pose(ch.truth, rng);
  auto frame = std::make_shared<TruthFrame>(render_truth(ch.truth, pose, &ch.puppet));
  Scene s;
  s.ref_rgb = ref.color;
  s.ref_mask = ref.alpha;
  s.ref_layers = ref.layer;
  s.tgt_rgb = frame->rgb;
  s.tgt_mask = frame->alpha;
  const LabelImage layers = ref.layer;
  s.truth = [frame, layers](int x, int y, Vec2d& out) {
    const int l = layers(x, y);
    if (l < 0 || frame->validity(l, x, y) != TruthValidity::visible) return false;
    out = Vec2d(frame->location[static_cast<std::size_t>(l)](x, y, 0), frame->location[static_cast<std::size_t>(l)](x, y, 1));
    return true;
  };
  return s;
}

/// Precision within 3 px of raw nearest neighbours and of voting.
struct Precision {
  double raw = 0;           ///< nearest neighbour, all keypoints with a known truth
  double raw_top = 0;       ///< nearest neighbour, the half nearest in descriptor space
  double vote_top = 0;      ///< corr(q), the half with the largest ω(q, corr q)
  double vote_quarter = 0;  ///< corr(q), the quarter with the largest ω
  int known = 0;
};

Precision precision(const Scene& s, const ImageMatch& m) {
  std::vector<int> ids;
  std::vector<Vec2d> truth(m.ref.size());
  for (std::size_t i = 0; i < m.ref.size(); ++i) {
    const int x = static_cast<int>(std::lround(m.ref[i].pos.x())), y = static_cast<int>(std::lround(m.ref[i].pos.y()));
    if (s.truth(x, y, truth[i])) ids.push_back(static_cast<int>(i));
  }
  auto ok = [&](int i, int t) { return t >= 0 && (m.tgt[static_cast<std::size_t>(t)].pos - truth[static_cast<std::size_t>(i)]).norm() <= 3.0; };
  const std::vector<int> nn = m.result.nearest();
  Precision p;
  p.known = static_cast<int>(ids.size());
  for (int i : ids) p.raw += ok(i, nn[static_cast<std::size_t>(i)]);
  p.raw /= static_cast<double>(ids.size());
  std::vector<int> by_feature = ids, by_vote = ids;
  std::stable_sort(by_feature.begin(), by_feature.end(),
                   [&](int a, int b) { return m.result.feature_distance(a, 0) < m.result.feature_distance(b, 0); });
  std::stable_sort(by_vote.begin(), by_vote.end(), [&](int a, int b) {
    return m.result.confidence[static_cast<std::size_t>(a)] > m.result.confidence[static_cast<std::size_t>(b)];
  });
  const std::size_t half = ids.size() / 2, quarter = ids.size() / 4;
  for (std::size_t k = 0; k < half; ++k) {
    p.raw_top += ok(by_feature[k], nn[static_cast<std::size_t>(by_feature[k])]);
    p.vote_top += ok(by_vote[k], m.result.corr[static_cast<std::size_t>(by_vote[k])]);
  }
  for (std::size_t k = 0; k < quarter; ++k) p.vote_quarter += ok(by_vote[k], m.result.corr[static_cast<std::size_t>(by_vote[k])]);
  p.raw_top /= static_cast<double>(half);
  p.vote_top /= static_cast<double>(half);
  p.vote_quarter /= static_cast<double>(quarter);
  return p;
}

/// Ground-truth precision over a few scenes, for the default voting and for the paper's literal one.
void check_precision(const std::string& name, const std::vector<Scene>& scenes) {
  Precision d, paper;
  for (const Scene& s : scenes) {
    ImageMatchOptions o;
    const ImageMatch m = match_images(s.ref_rgb, s.ref_mask, s.tgt_rgb, s.tgt_mask, o);
    const Precision a = precision(s, m);
    // The literal algorithm on the same keypoints and descriptors.
    ImageMatch lit = m;
    lit.result = match_keypoints(m.ref, m.ref_desc, m.tgt, m.tgt_desc, m.diagonal, MatchOptions::paper());
    const Precision b = precision(s, lit);
    d.raw += a.raw; d.raw_top += a.raw_top; d.vote_top += a.vote_top; d.vote_quarter += a.vote_quarter;
    paper.vote_top += b.vote_top; paper.vote_quarter += b.vote_quarter;
  }
  const double n = static_cast<double>(scenes.size());
  MESSAGE(name << " targets (" << scenes.size() << " scenes), precision within 3 px: raw nearest neighbour "
               << d.raw / n << " (the half nearest in descriptor space: " << d.raw_top / n << "); after voting, top half by ω "
               << d.vote_top / n << ", top quarter " << d.vote_quarter / n << "; the paper's literal voting (MatchOptions::paper()): top half "
               << paper.vote_top / n << ", top quarter " << paper.vote_quarter / n);
  CHECK(d.vote_top / n >= d.raw / n + 0.20);
  CHECK(d.vote_top / n >= d.raw_top / n + 0.20);
}

/// Keypoints at random positions; the target is a known similarity of the
/// reference; N(q) holds the true partner and K − 1 random decoys.
struct Synthetic {
  std::vector<Vec2d> ref, tgt;
  std::vector<int> partner;  // ref i ↦ target index
  Eigen::MatrixXi compatible;
  Eigen::MatrixXf feature_distance;
  std::vector<std::pair<int, int>> mutual;
};

Synthetic synthetic(int n, int K, double mutual_fraction, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> U(0, 1);
  Synthetic s;
  const double c = std::cos(0.6), sn = std::sin(0.6), scale = 1.1;
  std::vector<int> perm(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) perm[static_cast<std::size_t>(i)] = i;
  std::shuffle(perm.begin(), perm.end(), rng);
  s.tgt.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    const Vec2d q(40 + 220 * U(rng), 40 + 320 * U(rng));
    s.ref.push_back(q);
    const Vec2d p(scale * (c * q.x() - sn * q.y()) + 120, scale * (sn * q.x() + c * q.y()) - 30);
    s.tgt[static_cast<std::size_t>(perm[static_cast<std::size_t>(i)])] = p;
    s.partner.push_back(perm[static_cast<std::size_t>(i)]);
  }
  s.compatible.resize(n, K);
  s.feature_distance.resize(n, K);
  for (int i = 0; i < n; ++i) {
    const int slot = static_cast<int>(rng() % static_cast<std::uint64_t>(K));  // where the partner is
    for (int j = 0; j < K; ++j) {
      if (j == slot) {
        s.compatible(i, j) = s.partner[static_cast<std::size_t>(i)];
        s.feature_distance(i, j) = 3.f;
      } else {
        s.compatible(i, j) = static_cast<int>(rng() % static_cast<std::uint64_t>(n));
        s.feature_distance(i, j) = 3.f;
      }
    }
    if (U(rng) < mutual_fraction) s.mutual.emplace_back(i, s.partner[static_cast<std::size_t>(i)]);
  }
  return s;
}

}  // namespace

TEST_CASE("voting: a known similarity is recovered from mutual pairs among decoys") {
  const Synthetic s = synthetic(300, 5, 0.5, 11);
  const double D = 400;
  for (const MatchOptions& o : {MatchOptions{}, MatchOptions::paper()}) {
    int cast = 0;
    const Eigen::MatrixXd w = vote(s.ref, s.tgt, s.compatible, s.feature_distance, s.mutual, D, 298, o, &cast);
    CHECK(cast == o.rounds);
    int right = 0;
    for (int i = 0; i < 300; ++i) {
      Eigen::Index j;
      w.row(i).maxCoeff(&j);
      right += s.compatible(i, j) == s.partner[static_cast<std::size_t>(i)];
    }
    const std::string name = o.score == VoteScore::paper ? "the paper's literal voting" : "default voting";
    MESSAGE(name << ": corr(q) is the true partner for " << right << " of 300 (half of them drawn as mutual pairs)");
    CHECK(right >= 285);
  }
}

TEST_CASE("voting: corr, confidence and the sparse ω") {
  const Synthetic s = synthetic(200, 5, 0.4, 12);
  std::vector<Keypoint> ref(s.ref.size()), tgt(s.tgt.size());
  for (std::size_t i = 0; i < s.ref.size(); ++i) ref[i].pos = s.ref[i];
  for (std::size_t i = 0; i < s.tgt.size(); ++i) tgt[i].pos = s.tgt[i];
  // Descriptors whose nearest neighbours are exactly the partners.
  Eigen::MatrixXf fr = Eigen::MatrixXf::Random(200, 16), ft(200, 16);
  for (int i = 0; i < 200; ++i) ft.row(s.partner[static_cast<std::size_t>(i)]) = fr.row(i) + 0.01f * Eigen::RowVectorXf::Random(16);
  const MatchResult m = match_keypoints(ref, fr, tgt, ft, 400, MatchOptions{});
  REQUIRE(m.corr.size() == 200);
  REQUIRE(m.compatible.rows() == 200);
  REQUIRE(m.compatible.cols() == 5);
  CHECK(m.mutual.size() == 200);
  double max_conf = 0;
  int right = 0, nearest_wrong = 0, out_of_range = 0, not_argmax = 0;
  for (int i = 0; i < 200; ++i) {
    nearest_wrong += m.compatible(i, 0) != s.partner[static_cast<std::size_t>(i)];  // the nearest in descriptor space
    const double c = m.confidence[static_cast<std::size_t>(i)];
    out_of_range += !(c >= 0 && c <= 1);
    max_conf = std::max(max_conf, c);
    right += m.corr[static_cast<std::size_t>(i)] == s.partner[static_cast<std::size_t>(i)];
    Eigen::Index j;
    m.omega.row(i).maxCoeff(&j);
    not_argmax += m.corr[static_cast<std::size_t>(i)] != m.compatible(i, j);
    if (m.omega(i, j) > 0) CHECK(c == doctest::Approx(m.omega(i, j) / m.omega.maxCoeff()));
  }
  CHECK(nearest_wrong == 0);
  CHECK(out_of_range == 0);
  CHECK(not_argmax == 0);
  CHECK(max_conf == doctest::Approx(1.0));
  CHECK(right == 200);
  CHECK(m.nearest()[5] == m.compatible(5, 0));
  // Errors.
  CHECK_THROWS_AS(match_keypoints(ref, fr.topRows(10), tgt, ft, 400), Error);
  CHECK_THROWS_AS(match_keypoints(ref, fr, tgt, ft, 0), Error);
  // No quadruplet (a single mutual pair): nothing is cast, corr falls back to N(q)_0 with confidence 0.
  Eigen::MatrixXf f1 = fr.topRows(1), g1 = ft.row(s.partner[0]);
  const MatchResult one = match_keypoints({ref[0]}, f1, {tgt[static_cast<std::size_t>(s.partner[0])]}, g1, 400);
  CHECK(one.rounds_cast == 0);
  CHECK(one.corr[0] == 0);
  CHECK(one.confidence[0] == 0);
}

TEST_CASE("voting: deterministic, and the same at any thread count") {
  const Scene s = posed_scene(CharacterKind::articulated, 1);
  ImageMatchOptions o;
  const ImageMatch a = match_images(s.ref_rgb, s.ref_mask, s.tgt_rgb, s.tgt_mask, o);
  const ImageMatch b = match_images(s.ref_rgb, s.ref_mask, s.tgt_rgb, s.tgt_mask, o);
  CHECK(a.result.omega == b.result.omega);
  CHECK(a.result.corr == b.result.corr);
  for (int threads : {2, 3, 8}) {
    MatchOptions t = o.match;
    t.threads = threads;
    const MatchResult c = match_keypoints(a.ref, a.ref_desc, a.tgt, a.tgt_desc, a.diagonal, t);
    CHECK(c.omega == a.result.omega);
    CHECK(c.confidence == a.result.confidence);
  }
  // Another seed draws other quadruplets: ω changes, the answer hardly.
  MatchOptions other = o.match;
  other.seed = 12345;
  const MatchResult c = match_keypoints(a.ref, a.ref_desc, a.tgt, a.tgt_desc, a.diagonal, other);
  CHECK(c.omega != a.result.omega);
  int same = 0, confident = 0;
  for (std::size_t i = 0; i < c.corr.size(); ++i)
    if (a.result.confidence[i] > 0.2) {
      ++confident;
      same += c.corr[i] == a.result.corr[i];
    }
  CHECK(same >= 0.9 * confident);
}

TEST_CASE("voting: restriction to layers") {
  const Scene s = posed_scene(CharacterKind::articulated, 2);
  const GeneratedCharacter& ch = generated(CharacterKind::articulated, 2);
  // Soft masks of the target: per layer, the target pixels showing it, grown a little.
  std::mt19937_64 rng(102);
  const Pose pose = random_pose(ch.truth, rng);
  const Rendering r = render(ch.truth, pose);
  std::vector<Mask> masks;
  for (int l = 0; l < ch.puppet.layer_count(); ++l) {
    cv::Mat m(r.layer.height, r.layer.width, CV_8U, cv::Scalar(0));
    for (int y = 0; y < m.rows; ++y)
      for (int x = 0; x < m.cols; ++x)
        if (r.layer(x, y) == l) m.at<std::uint8_t>(y, x) = 255;
    cv::dilate(m, m, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(7, 7)));
    Mask mk(m.cols, m.rows, 1);
    std::memcpy(mk.data.data(), m.data, mk.data.size());
    masks.push_back(mk);
  }
  ImageMatchOptions o;
  const ImageMatch m = match_images(s.ref_rgb, s.ref_mask, r.color, r.alpha, o, &s.ref_layers, &masks);
  const ImageMatch free = match_images(s.ref_rgb, s.ref_mask, r.color, r.alpha, o);
  int checked = 0, outside = 0, outside_free = 0;
  for (std::size_t i = 0; i < m.ref.size(); ++i) {
    const int x = static_cast<int>(std::lround(m.ref[i].pos.x())), y = static_cast<int>(std::lround(m.ref[i].pos.y()));
    const int l = s.ref_layers(x, y);
    REQUIRE(l >= 0);
    const Mask& mk = masks[static_cast<std::size_t>(l)];
    for (int j = 0; j < m.result.compatible.cols(); ++j) {
      const int t = m.result.compatible(static_cast<Eigen::Index>(i), j);
      if (t < 0) continue;
      const int tx = static_cast<int>(std::lround(m.tgt[static_cast<std::size_t>(t)].pos.x()));
      const int ty = static_cast<int>(std::lround(m.tgt[static_cast<std::size_t>(t)].pos.y()));
      outside += !opaque(mk, tx, ty);
      ++checked;
      const int ft = free.result.compatible(static_cast<Eigen::Index>(i), j);
      const int fx = static_cast<int>(std::lround(free.tgt[static_cast<std::size_t>(ft)].pos.x()));
      const int fy = static_cast<int>(std::lround(free.tgt[static_cast<std::size_t>(ft)].pos.y()));
      outside_free += !opaque(mk, fx, fy);
    }
  }
  CHECK(checked > 500);
  CHECK(outside == 0);
  CHECK(outside_free > 0.2 * checked);  // without the restriction, many compatible targets lie on other layers
  int mutual_outside = 0;
  for (const auto& mu : m.result.mutual) {
    const Keypoint& q = m.ref[static_cast<std::size_t>(mu.first)];
    const int l = s.ref_layers(static_cast<int>(std::lround(q.pos.x())), static_cast<int>(std::lround(q.pos.y())));
    const Keypoint& p = m.tgt[static_cast<std::size_t>(mu.second)];
    mutual_outside +=
        !opaque(masks[static_cast<std::size_t>(l)], static_cast<int>(std::lround(p.pos.x())), static_cast<int>(std::lround(p.pos.y())));
  }
  CHECK(m.result.mutual.size() > 50);
  CHECK(mutual_outside == 0);
  // A keypoint's layer without a mask is an error.
  LayerRestriction bad;
  bad.ref_layer.assign(m.ref.size(), 0);
  CHECK_THROWS_AS(match_keypoints(m.ref, m.ref_desc, m.tgt, m.tgt_desc, m.diagonal, MatchOptions{}, &bad), Error);
}

TEST_CASE("voting: precision against ground truth, rigid targets") {
  check_precision("rigid (similarity-warped reference)", {rigid_scene(1), rigid_scene(2), rigid_scene(3)});
}

TEST_CASE("voting: precision against ground truth, articulated targets") {
  check_precision("articulated (generated, random pose)",
                  {posed_scene(CharacterKind::articulated, 1), posed_scene(CharacterKind::articulated, 2),
                   posed_scene(CharacterKind::articulated, 3)});
}

TEST_CASE("voting: precision against ground truth, deformed targets") {
  check_precision("deformed (generated worm/ghost, random bend)",
                  {posed_scene(CharacterKind::deformable, 1), posed_scene(CharacterKind::deformable, 2),
                   posed_scene(CharacterKind::deformable, 3)});
}

TEST_CASE("voting: the KD-tree path on real descriptors against brute force") {
  const Scene s = posed_scene(CharacterKind::mixed, 1);
  const ImageMatch m = match_images(s.ref_rgb, s.ref_mask, s.tgt_rgb, s.tgt_mask);
  const NearestSets kd = nearest_sets(m.ref_desc, m.tgt_desc, 5), bf = nearest_sets_brute_force(m.ref_desc, m.tgt_desc, 5);
  int first = 0, all = 0;
  for (Eigen::Index q = 0; q < kd.forward.rows(); ++q) {
    first += std::abs(kd.forward.distance(q, 0) - bf.forward.distance(q, 0)) <= 1e-4f * bf.forward.distance(q, 0);
    bool same = true;
    for (int j = 0; j < 5; ++j) same &= std::abs(kd.forward.distance(q, j) - bf.forward.distance(q, j)) <= 1e-4f * bf.forward.distance(q, j);
    all += same;
  }
  std::set<std::pair<int, int>> bs(bf.mutual.begin(), bf.mutual.end());
  int common = 0;
  for (const auto& p : kd.mutual) common += bs.count(p) > 0 ? 1 : 0;
  const double n = static_cast<double>(kd.forward.rows());
  MESSAGE("real descriptors (" << m.ref.size() << " x " << m.tgt.size() << "): nearest neighbour recall " << first / n
                               << ", all 5 of N(q) " << all / n << ", mutual recall " << double(common) / double(bf.mutual.size())
                               << ", mutual precision " << double(common) / double(kd.mutual.size()));
  CHECK(first / n >= 0.95);
  CHECK(all / n >= 0.6);
  CHECK(double(common) / double(bf.mutual.size()) >= 0.98);
  CHECK(double(common) / double(kd.mutual.size()) >= 0.98);
  (void)kPi;
}

TEST_CASE("voting: match_images errors") {
  const Scene s = rigid_scene(1);
  CHECK_THROWS_AS(match_images(s.ref_rgb, s.ref_mask, s.tgt_rgb, Mask(s.tgt_rgb.width, s.tgt_rgb.height, 1, 0)), Error);
  CHECK_THROWS_AS(match_images(s.ref_rgb, Mask(3, 3, 1, 255), s.tgt_rgb, s.tgt_mask), Error);
}
