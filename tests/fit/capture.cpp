// capture_pose (docs/method.md §7) end to end against ground truth on generated
// characters: pose error of the visible reference pixels, label IoU, the
// confidence, progress and cancelling, determinism, the global scale, frames
// of another size, and bad input.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "../support/fit_truth.hpp"
#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

constexpr std::uint64_t kSeed = 7;  // the articulated character most cases fit

/// Mild poses: limbs ±30°, body ±10°, ±10 px, no scale.
PoseRanges mild() {
  PoseRanges r;
  r.limb = 30.0 * 3.14159265358979 / 180;
  r.body_rotation = 10.0 * 3.14159265358979 / 180;
  r.translation = 10;
  r.scale_min = r.scale_max = 1.0;
  return r;
}

/// Whether the four pixels around a sub-pixel position all show `layer`.
bool same_layer_around(const Rendering& r, const Vec2d& pos, int layer) {
  const int x0 = static_cast<int>(std::floor(pos.x())), y0 = static_cast<int>(std::floor(pos.y()));
  for (int dy = 0; dy <= 1; ++dy)
    for (int dx = 0; dx <= 1; ++dx)
      if (!r.layer.contains(x0 + dx, y0 + dy) || r.layer(x0 + dx, y0 + dy) != layer) return false;
  return true;
}

/// One mild pose of the character's truth, from a seed.
Pose mild_pose(const Puppet& truth, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  return random_pose(truth, rng, mild());
}

/// The weight share of a fit's matches more than 5 px from where the truth
/// puts their reference point: capture_pose from `start` for
/// `iterations` iterations (matching in each, no retries).
double wrong_match_share(const Puppet& puppet, const Pose& start, const TruthFrame& f, int match_posed_from,
                         int iterations) {
  CaptureOptions o;
  o.max_iterations = iterations;
  o.rematch_until_px = 0;  // every iteration matches again
  o.retry_below_confidence = o.restart_below_confidence = 0;
  o.match_posed_from = match_posed_from;
  const CaptureResult r = capture_pose(puppet, start, test::target_of(f), o);
  double wrong = 0, all = 0;
  for (const Correspondence& c : r.matches) {
    const int x = static_cast<int>(std::lround(c.reference.x())), y = static_cast<int>(std::lround(c.reference.y()));
    if (f.validity(c.layer, x, y) == TruthValidity::absent) continue;
    const Vec2d truth(f.location[c.layer](x, y, 0), f.location[c.layer](x, y, 1));
    all += c.weight;
    if ((truth - c.target).norm() > 5) wrong += c.weight;
  }
  REQUIRE(all > 0);
  return wrong / all;
}

}  // namespace

// The end-to-end aim of issue 6: mean error <= 1.5 px on a generated
// articulated character, limbs within ±90° of the reference. (Before the
// robust loss on matches, the joint check of a limb's matches and the retry
// of doubtful fits: 3.35 px, IoU 0.862; after: 1.13 px, IoU 0.903.)
TEST_CASE("capture_pose: an articulated character at random poses (limbs within ±90°) from the reference") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const std::vector<Pose> poses = random_sequence(gc.truth, 31, 3);
  double error_sum = 0, iou_sum = 0;
  int iou_n = 0;
  for (std::size_t i = 0; i < poses.size(); ++i) {
    const TruthFrame f = render_truth(gc.truth, poses[i], &puppet);
    const CaptureResult r = capture_pose(puppet, Pose::reference(puppet), test::target_of(f));
    const test::PixelError start = test::visible_error(puppet, Pose::reference(puppet), f);
    const test::PixelError e = test::visible_error(puppet, r.pose, f);
    std::string ious;
    for (const test::LayerIoU& u : test::label_iou(r.labels, f.labels, puppet.layer_count())) {
      ious += " " + puppet.layers[u.layer].name + "=" + std::to_string(u.iou).substr(0, 5) + "(" +
              std::to_string(u.truth_pixels) + ")";
      if (u.truth_pixels >= 200) iou_sum += u.iou, ++iou_n;
    }
    MESSAGE("frame " << i << ": start " << start.mean << " px, fitted " << e.mean << " px (max " << e.max << ", "
                     << e.count << " px), " << r.iterations << " iterations" << std::string(r.converged ? " (converged)" : "")
                     << ", confidence " << r.confidence << ", " << r.seconds << " s; IoU" << ious);
    CHECK(test::finite_pose(r.pose));
    CHECK(r.iterations >= 1);
    CHECK(r.iterations <= CaptureOptions{}.max_iterations);
    CHECK(!r.cancelled);
    // The outputs have the frame's size and one soft mask per layer.
    CHECK(r.labels.width == f.rgb.width);
    CHECK(r.labels.height == f.rgb.height);
    CHECK(r.correspondence.channels == 2);
    CHECK(r.correspondence.width == f.rgb.width);
    CHECK(r.rendering.alpha.width == f.rgb.width);
    CHECK(r.soft_masks.size() == puppet.layers.size());
    CHECK(r.confidence >= 0.0);
    CHECK(r.confidence <= 1.0);
    CHECK(std::isfinite(r.energy.total()));
    error_sum += e.mean;
  }
  const double mean_error = error_sum / double(poses.size());
  const double mean_iou = iou_sum / std::max(1, iou_n);
  MESSAGE("mean error over " << poses.size() << " frames: " << mean_error << " px; mean label IoU over " << iou_n
                             << " layers of >= 200 px: " << mean_iou);
  CHECK(mean_error <= 1.5);
  CHECK(mean_iou >= 0.9);
}

TEST_CASE("capture_pose: the rotation search's runners-up, solved, find a mostly hidden leg its best loses") {
  // bench_accuracy's occlusion seed 4, frame 0, from the reference (no
  // retries): the right leg shows 606 px. The coarse search's best angle for
  // it lost it ~100 px away; among the search_candidates (solved coarse to
  // fine, scored on the finest level) the true one wins.
  const GeneratedCharacter& gc = test::character(CharacterKind::occlusion, 4);
  const Puppet& puppet = test::built(CharacterKind::occlusion, 4);
  const TruthFrame f = render_truth(gc.truth, random_sequence(gc.truth, 1004, 1)[0], &puppet);
  int leg = -1;
  for (int l = 0; l < puppet.layer_count(); ++l)
    if (puppet.layers[l].name == "leg_r") leg = l;
  REQUIRE(leg >= 0);
  const std::vector<int> only = {leg};
  auto leg_error = [&](int candidates) {
    CaptureOptions o;
    o.retry_below_confidence = o.restart_below_confidence = 0;
    o.dense.search_candidates = candidates;
    const CaptureResult r = capture_pose(puppet, Pose::reference(puppet), test::target_of(f), o);
    return std::pair(test::visible_error(puppet, r.pose, f, Vec2d::Zero(), &only).mean,
                     test::visible_error(puppet, r.pose, f).mean);
  };
  const auto [one_leg, one_all] = leg_error(1);
  const auto [three_leg, three_all] = leg_error(3);
  MESSAGE("leg_r error (px) with the best only: " << one_leg << " (all layers " << one_all << "); with 3 candidates: "
                                                  << three_leg << " (all layers " << three_all << ")");
  // Measured: 97.7 (4.68) and 0.28 (0.32).
  CHECK(one_leg > 20.0);
  CHECK(three_leg < 2.0);
  CHECK(three_all < 1.0);
}

TEST_CASE("capture_pose: a doubtful fit is retried by colour alone, which wins where the matches mislead") {
  // bench_accuracy's low-texture seed 3, frame 0, from the reference: flat
  // limbs give matches that point anywhere, and the fit with them loses a
  // limb. The retry without them is more confident and right.
  const GeneratedCharacter& gc = test::character(CharacterKind::low_texture, 3);
  const Puppet& puppet = test::built(CharacterKind::low_texture, 3);
  const TruthFrame f = render_truth(gc.truth, random_sequence(gc.truth, 1003, 1)[0], &puppet);
  auto fit = [&](bool colour_retry) {
    CaptureOptions o;
    o.retry_without_correspondences = colour_retry;
    return capture_pose(puppet, Pose::reference(puppet), test::target_of(f), o);
  };
  const CaptureResult without = fit(false), with = fit(true);
  const double e_without = test::visible_error(puppet, without.pose, f).mean;
  const double e_with = test::visible_error(puppet, with.pose, f).mean;
  MESSAGE("error (px) without the colour-alone retry " << e_without << " (confidence " << without.confidence << ", "
          << without.attempts << " attempts); with it " << e_with << " (confidence " << with.confidence << ", "
          << with.attempts << " attempts)");
  // Measured: 15.3 px (confidence 0.66, 2 attempts) and 2.4 px (0.78, 2 attempts).
  CHECK(e_without > 8.0);
  CHECK(e_with < 4.0);
  CHECK(with.attempts >= 2);
  CHECK(with.confidence > without.confidence);
}

TEST_CASE("capture_pose: the labelled correspondence sends each labelled pixel to its reference point") {
  // At the true pose of a rigid character the puppet's own P⁻¹ is exact: the
  // correspondence of a labelled pixel agrees with the truth's reference point.
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const Pose pose = mild_pose(gc.truth, 5);
  const TruthFrame f = render_truth(gc.truth, pose, &puppet);
  const ImageF corr = labelled_correspondence(puppet, pose, f.labels);
  long n = 0, far = 0, background_set = 0;
  for (int y = 0; y < f.labels.height; ++y)
    for (int x = 0; x < f.labels.width; ++x) {
      if (f.labels(x, y) < 0) {
        background_set += !std::isnan(corr(x, y, 0)) || !std::isnan(corr(x, y, 1));
        continue;
      }
      if (std::isnan(corr(x, y, 0)) || std::isnan(f.reference(x, y, 0))) continue;
      ++n;
      far += std::hypot(corr(x, y, 0) - f.reference(x, y, 0), corr(x, y, 1) - f.reference(x, y, 1)) > 1e-3;
    }
  CHECK(corr.width == f.labels.width);
  CHECK(corr.height == f.labels.height);
  CHECK(corr.channels == 2);
  CHECK(background_set == 0);  // NaN off the character
  CHECK(n > 5000);
  CHECK(far == 0);
}

TEST_CASE("reference_point_at: the reference point under a keypoint of a posed rendering") {
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  // On the reference drawing the inverse map is the identity.
  const Rendering drawing = composite_reference(puppet);
  // The whole puppet moved by a sub-pixel offset: every handle of every layer.
  const Vec2d t(7.25, -3.5);
  Pose moved = Pose::reference(puppet);
  for (int l = 0; l < puppet.layer_count(); ++l)
    for (int h = 0; h < puppet.layers[static_cast<std::size_t>(l)].handle_count(); ++h) {
      moved.layers[static_cast<std::size_t>(l)][3 * h + 1] += t.x();
      moved.layers[static_cast<std::size_t>(l)][3 * h + 2] += t.y();
    }
  const Rendering posed = render(puppet, moved);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> ux(0, puppet.width - 1), uy(0, puppet.height - 1);
  int on_drawing = 0, on_posed = 0, off = 0;
  for (int k = 0; k < 4000; ++k) {
    const Vec2d pos(ux(rng), uy(rng));
    int layer = -2;
    const Vec2d q = detail::capture::reference_point_at(drawing, pos, &layer);
    const int x = static_cast<int>(std::lround(pos.x())), y = static_cast<int>(std::lround(pos.y()));
    REQUIRE(layer == drawing.layer(x, y));
    if (layer < 0) {
      CHECK(std::isnan(q.x()));
      ++off;
    } else {
      ++on_drawing;
      // Exactly `pos` inside a layer; the nearest pixel where layers meet.
      CHECK((q - pos).norm() < 0.71);
      if (same_layer_around(drawing, pos, layer)) CHECK((q - pos).norm() < 1e-9);
    }
    // A point of the moved rendering comes back to where it was drawn: exactly
    // (the map is affine inside a face), or to within the rounding at a
    // layer's edge.
    const Vec2d q2 = detail::capture::reference_point_at(posed, pos, &layer);
    if (layer < 0) continue;
    ++on_posed;
    CHECK((q2 - (pos - t)).norm() < 0.71);
    if (same_layer_around(posed, pos, layer))
      CHECK((q2 - (pos - t)).norm() < 1e-3);
  }
  CHECK(on_drawing > 500);
  CHECK(on_posed > 500);
  CHECK(off > 500);
}

TEST_CASE("capture_pose: matching the puppet posed by the last fit (paper §4.1) leaves fewer wrong matches") {
  // Frames of the benchmark's sequences with large motions, each fitted from
  // the true pose of the frame before; the matches of the second iteration,
  // against the reference drawing and against the puppet as the first
  // iteration posed it.
  struct Frame {
    CharacterKind kind;
    std::uint64_t seed;
    int index;
  };
  for (const Frame& fr : {Frame{CharacterKind::articulated, 4, 1}, Frame{CharacterKind::mixed, 1, 2}}) {
    const GeneratedCharacter& gc = test::character(fr.kind, fr.seed);
    const Puppet& puppet = test::built(fr.kind, fr.seed);
    const std::vector<Pose> poses = random_sequence(gc.truth, 1000 + fr.seed, fr.index + 1);
    const TruthFrame before = render_truth(gc.truth, poses[static_cast<std::size_t>(fr.index - 1)], &puppet);
    const TruthFrame f = render_truth(gc.truth, poses[static_cast<std::size_t>(fr.index)], &puppet);
    // The second iteration's matches (the first one's fit posed, or the drawing in both).
    const double drawing = wrong_match_share(puppet, before.pose, f, 0, 2),
                 posed = wrong_match_share(puppet, before.pose, f, 2, 2);
    MESSAGE(std::string(to_string(fr.kind)) << " seed " << fr.seed << " frame " << fr.index << ": wrong matches (by weight) "
                               << drawing << " against the drawing, " << posed << " against the posed puppet");
    CHECK(posed < 0.6 * drawing);
  }
}

TEST_CASE("capture_pose: in the first iteration, the start posed is matched (match_posed_from = 1)") {
  // A smooth walk (key poses 3 frames apart, the frames between interpolated),
  // each frame fitted from the true pose of the frame before: the first
  // iteration's matches against the start posed, against the drawing's.
  struct Frame {
    CharacterKind kind;
    std::uint64_t seed;
    int index;
  };
  for (const Frame& fr : {Frame{CharacterKind::articulated, kSeed, 2}, Frame{CharacterKind::mixed, 1, 1}}) {
    const GeneratedCharacter& gc = test::character(fr.kind, fr.seed);
    const Puppet& puppet = test::built(fr.kind, fr.seed);
    const std::vector<Pose> poses = random_sequence(gc.truth, 1000 + fr.seed, fr.index + 1, PoseRanges{}, 3);
    const TruthFrame before = render_truth(gc.truth, poses[static_cast<std::size_t>(fr.index - 1)], &puppet);
    const TruthFrame f = render_truth(gc.truth, poses[static_cast<std::size_t>(fr.index)], &puppet);
    const double drawing = wrong_match_share(puppet, before.pose, f, 2, 1),
                 posed = wrong_match_share(puppet, before.pose, f, 1, 1);
    MESSAGE(std::string(to_string(fr.kind)) << " seed " << fr.seed << " frame " << fr.index
                                            << ": wrong matches of the first iteration (by weight) " << drawing
                                            << " against the drawing, " << posed << " against the start posed");
    // Measured: 0.063 against 0.045 (articulated), 0.134 against 0.101 (mixed).
    CHECK(posed < 0.85 * drawing);
  }
}

TEST_CASE("capture_pose: confidence is higher for a frame of the puppet's own character than of another") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const TruthFrame own = render_truth(gc.truth, mild_pose(gc.truth, 11));
  const GeneratedCharacter& other = test::character(CharacterKind::deformable, 3);
  const TruthFrame foreign = render_truth(other.truth, mild_pose(other.truth, 11));
  CaptureOptions options;
  options.max_iterations = 4;
  const CaptureResult a = capture_pose(puppet, Pose::reference(puppet), test::target_of(own), options);
  const CaptureResult b = capture_pose(puppet, Pose::reference(puppet), test::target_of(foreign), options);
  MESSAGE("own character: confidence " << a.confidence << " (colour " << a.color_agreement << " x overlap "
                                       << a.overlap << "); another (deformable) character: " << b.confidence
                                       << " (colour " << b.color_agreement << " x overlap " << b.overlap << ")");
  CHECK(a.confidence >= 0.7);
  CHECK(a.confidence > b.confidence);
  CHECK(b.confidence >= 0.0);
  CHECK(a.confidence <= 1.0);
  CHECK(a.confidence == doctest::Approx(a.color_agreement * a.overlap));
  // The doubtful fit was retried (CaptureOptions::retry_below_confidence), the confident one not.
  CHECK(a.attempts == 1);
  CHECK(b.attempts > 1);
}

TEST_CASE("judged_pixels: bare pixels where a layer shows a part the drawing hid behind a nearer layer are left out") {
  // The occlusion characters hide large parts of their layers behind nearer
  // ones in the reference drawing: the layers' PNGs are transparent there.
  const GeneratedCharacter& gc = test::character(CharacterKind::occlusion, 3);
  const Puppet& puppet = test::built(CharacterKind::occlusion, 3);
  const Rendering reference = composite_reference(puppet);
  SUBCASE("at the reference pose nothing is bare: every character pixel is judged") {
    const Mask j = detail::capture::judged_pixels(puppet, posed_vertices(puppet, Pose::reference(puppet)), reference,
                                                  reference, reference.alpha);
    for (std::size_t i = 0; i < j.data.size(); ++i) REQUIRE((j.data[i] != 0) == (reference.alpha.data[i] >= 128));
  }
  SUBCASE("at other poses: only bare character pixels, mostly of the parts the drawing hid") {
    long unjudged = 0, hidden_in_drawing = 0, bare = 0;
    for (std::uint64_t seed : {1u, 2u, 3u}) {
      const TruthFrame f = render_truth(gc.truth, random_sequence(gc.truth, 1000 + seed, 1)[0], &puppet);
      const Rendering r = render(puppet, f.pose, RenderOptions{f.alpha.width, f.alpha.height});
      const Mask j = detail::capture::judged_pixels(puppet, posed_vertices(puppet, f.pose), r, reference, f.alpha);
      for (int y = 0; y < j.height; ++y)
        for (int x = 0; x < j.width; ++x) {
          const bool character = f.alpha(x, y) >= 128, drawn = r.alpha(x, y) >= 128;
          if (character && !drawn) ++bare;
          if (j(x, y)) {
            REQUIRE(character);
            continue;
          }
          if (!character) continue;
          REQUIRE(!drawn);  // a pixel the puppet draws is always judged
          ++unjudged;
          // What the truth shows there: a layer's point that the drawing hid behind a nearer layer.
          const int l = f.labels(x, y);
          const int qx = static_cast<int>(std::lround(f.reference(x, y, 0)));
          const int qy = static_cast<int>(std::lround(f.reference(x, y, 1)));
          if (l < 0 || !reference.layer.contains(qx, qy)) continue;
          const int front = reference.layer(qx, qy);
          hidden_in_drawing += puppet.layers[l].alpha(qx, qy) < 128 && front >= 0 &&
                               puppet.layers[front].depth < puppet.layers[l].depth;
        }
    }
    MESSAGE("3 poses of an occlusion character: " << bare << " character pixels the puppet leaves bare, " << unjudged
                                                  << " of them not judged, " << hidden_in_drawing
                                                  << " of those hidden in the drawing by the truth");
    CHECK(unjudged > 200);
    CHECK(unjudged < bare);
    CHECK(hidden_in_drawing > 0.9 * unjudged);
  }
}

TEST_CASE("capture_pose: a fit below restart_below_confidence is tried again, from its start and from the reference") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const std::vector<Pose> poses = random_sequence(gc.truth, 1007, 2);
  const TruthFrame f = render_truth(gc.truth, poses[1], &puppet);
  CaptureOptions o;
  o.max_iterations = o.retry_iterations;  // no run-on of a winning try: the attempts count the tries alone
  o.retry_below_confidence = 0;           // only the restart
  o.restart_below_confidence = 0;
  const CaptureResult plain = capture_pose(puppet, poses[0], test::target_of(f), o);
  o.restart_below_confidence = 1.01;  // every fit is below it
  const CaptureResult restarted = capture_pose(puppet, poses[0], test::target_of(f), o);
  const CaptureResult from_reference = capture_pose(puppet, Pose::reference(puppet), test::target_of(f), o);
  o.restart_below_confidence = 0;
  const CaptureResult plain_from_reference = capture_pose(puppet, Pose::reference(puppet), test::target_of(f), o);
  MESSAGE("confidence from the previous pose " << plain.confidence << ", with the restart " << restarted.confidence
                                               << " (" << restarted.attempts << " attempts); from the reference "
                                               << plain_from_reference.confidence << ", with the restart "
                                               << from_reference.confidence << " (" << from_reference.attempts
                                               << " attempts)");
  CHECK(plain.attempts == 1);
  CHECK(restarted.attempts == 4);  // no fit reaches 1.01: plain squares and colour alone from the start, the reference
  CHECK(restarted.confidence >= plain.confidence);
  CHECK(plain_from_reference.attempts == 1);
  CHECK(from_reference.attempts == 3);  // from the reference: plain squares and colour alone, not the reference again
  CHECK(from_reference.confidence >= plain_from_reference.confidence);
}

TEST_CASE("max_vertex_motion and mean_vertex_motion: with a label image, only the vertices the frame shows count") {
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const Pose a = Pose::reference(puppet);
  Pose b = a;
  const Rendering r0 = render(puppet, a);
  int l = 0;
  for (int k = 0; k < puppet.layer_count(); ++k)
    if (std::count(r0.layer.data.begin(), r0.layer.data.end(), k) > 500) l = k;  // a layer the frame shows
  for (int i = 0; i < puppet.layers[l].handle_count(); ++i) b.layers[l][3 * i + 1] += 2.0;  // 2 px to the right
  const Rendering r = render(puppet, b);
  CHECK(detail::capture::max_vertex_motion(puppet, a, b) == doctest::Approx(2.0));
  CHECK(detail::capture::max_vertex_motion(puppet, a, b, &r.layer) == doctest::Approx(2.0));
  LabelImage hidden = r.layer;
  for (int& v : hidden.data)
    if (v == l) v = 0;  // another layer in front of all of it
  CHECK(detail::capture::max_vertex_motion(puppet, a, b, &hidden) == 0.0);

  // The mean: 2 px for each vertex of layer l, 0 for the others.
  const std::vector<Eigen::MatrixX2d> v = posed_vertices(puppet, a);
  long all = 0;
  for (const Eigen::MatrixX2d& m : v) all += static_cast<long>(m.rows());
  CHECK(detail::capture::mean_vertex_motion(puppet, a, b) ==
        doctest::Approx(2.0 * static_cast<double>(v[static_cast<std::size_t>(l)].rows()) / static_cast<double>(all)));
  const double shown = detail::capture::mean_vertex_motion(puppet, a, b, &r.layer);
  CHECK(shown > 0.0);
  CHECK(shown < 2.0);
  CHECK(detail::capture::mean_vertex_motion(puppet, a, b, &hidden) == 0.0);
  CHECK(detail::capture::mean_vertex_motion(puppet, a, a) == 0.0);
}

TEST_CASE("capture_pose: the progress callback, once per iteration, and cancelling") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const TargetFrame frame = test::target_of(render_truth(gc.truth, mild_pose(gc.truth, 13)));
  CaptureOptions options;
  options.max_iterations = 5;

  SUBCASE("called after every iteration, numbered 1, 2, ...") {
    std::vector<CaptureProgress> calls;
    const CaptureResult r = capture_pose(puppet, Pose::reference(puppet), frame, options, [&](const CaptureProgress& p) {
      calls.push_back(p);
      return true;
    });
    MESSAGE(r.iterations << " iterations" << std::string(r.converged ? " (converged)" : "") << ", last moved "
                         << (calls.empty() ? -1.0 : calls.back().moved_px) << " px");
    CHECK(!r.cancelled);
    REQUIRE(calls.size() == static_cast<std::size_t>(r.iterations));
    REQUIRE(r.iterations >= 2);
    for (std::size_t i = 0; i < calls.size(); ++i) {
      CHECK(calls[i].iteration == static_cast<int>(i) + 1);
      CHECK(calls[i].max_iterations == options.max_iterations);
      CHECK(std::isfinite(calls[i].energy));
      CHECK(calls[i].moved_px >= 0);
      if (i > 0) CHECK(calls[i].seconds >= calls[i - 1].seconds);
    }
    // Converged: the last iteration moved no visible vertex more than
    // convergence_px, or (matches held) settled_px; otherwise all iterations ran.
    if (r.converged)
      CHECK(calls.back().moved_px < std::max(options.convergence_px, options.settled_px));
    else
      CHECK(r.iterations == options.max_iterations);
  }
  SUBCASE("returning false cancels after the first iteration") {
    int n = 0;
    const CaptureResult r = capture_pose(puppet, Pose::reference(puppet), frame, options, [&](const CaptureProgress&) {
      ++n;
      return false;
    });
    CHECK(n == 1);
    CHECK(r.cancelled);
    CHECK(r.iterations == 1);
    CHECK(!r.converged);
    // The result so far is still a whole result.
    CHECK(test::finite_pose(r.pose));
    CHECK(r.labels.width == frame.width());
    CHECK(r.soft_masks.size() == puppet.layers.size());
  }
}

TEST_CASE("capture_pose: deterministic, and independent of the number of threads") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const TargetFrame frame = test::target_of(render_truth(gc.truth, random_sequence(gc.truth, 17, 1)[0]));
  CaptureOptions options;
  options.max_iterations = 3;
  const CaptureResult a = capture_pose(puppet, Pose::reference(puppet), frame, options);
  const CaptureResult b = capture_pose(puppet, Pose::reference(puppet), frame, options);
  options.threads = 2;
  const CaptureResult c = capture_pose(puppet, Pose::reference(puppet), frame, options);
  CHECK(test::same_pose(a.pose, b.pose));
  CHECK(a.labels.data == b.labels.data);
  CHECK(a.iterations == b.iterations);
  CHECK(test::same_pose(a.pose, c.pose));
  CHECK(a.labels.data == c.labels.data);
  CHECK(a.matches.size() == c.matches.size());
  CHECK(a.confidence == c.confidence);
}

TEST_CASE("capture_pose: the global scale of a frame drawn 10 % larger is recovered") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  PoseRanges r = mild();
  r.scale_min = r.scale_max = 1.1;
  std::mt19937_64 rng(19);
  const Pose truth = random_pose(gc.truth, rng, r);
  REQUIRE(truth.scale == doctest::Approx(1.1));
  const TruthFrame f = render_truth(gc.truth, truth, &puppet);
  const CaptureResult fit = capture_pose(puppet, Pose::reference(puppet), test::target_of(f));
  const test::PixelError e = test::visible_error(puppet, fit.pose, f);
  MESSAGE("scale 1.1: fitted s = " << fit.pose.scale << ", error " << e.mean << " px (max " << e.max << ")");
  CHECK(std::abs(fit.pose.scale - 1.1) < 0.02);
  CHECK(e.mean <= 1.5);
}

TEST_CASE("capture_pose: a frame of another size, the character away from where it was drawn") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const TruthFrame f = render_truth(gc.truth, mild_pose(gc.truth, 23), &puppet);
  const int W = 500, H = 500, ox = 120, oy = 40;
  REQUIRE(f.rgb.width + ox <= W);
  REQUIRE(f.rgb.height + oy <= H);
  TargetFrame frame;
  frame.rgb = ImageF(W, H, 3, 0.f);
  frame.mask = Mask(W, H, 1, 0);
  for (int y = 0; y < f.rgb.height; ++y)
    for (int x = 0; x < f.rgb.width; ++x) {
      for (int c = 0; c < 3; ++c) frame.rgb(x + ox, y + oy, c) = f.rgb(x, y, c);
      frame.mask(x + ox, y + oy) = f.alpha(x, y);
    }
  const Vec2d offset(ox, oy);
  const CaptureResult r = capture_pose(puppet, Pose::reference(puppet), frame);
  const test::PixelError start = test::visible_error(puppet, Pose::reference(puppet), f, offset);
  const test::PixelError e = test::visible_error(puppet, r.pose, f, offset);
  MESSAGE("500x500 frame, offset (120, 40): start " << start.mean << " px, fitted " << e.mean << " px (max " << e.max
                                                    << "), confidence " << r.confidence);
  CHECK(start.mean > 100);
  CHECK(e.mean <= 2.0);
  CHECK(r.labels.width == W);
  CHECK(r.labels.height == H);
  CHECK(r.rendering.alpha.width == W);
}

TEST_CASE("capture_pose: a character partly outside the frame (its lower quarter cut off)") {
  const GeneratedCharacter& gc = test::character(CharacterKind::articulated, kSeed);
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  const TruthFrame f = render_truth(gc.truth, mild_pose(gc.truth, 29), &puppet);
  // The frame keeps the rows above `cut`: everything below is off the frame.
  int top = f.rgb.height, bottom = 0;
  for (int y = 0; y < f.rgb.height; ++y)
    for (int x = 0; x < f.rgb.width; ++x)
      if (f.alpha(x, y) >= 128) top = std::min(top, y), bottom = std::max(bottom, y);
  const int cut = bottom - (bottom - top) / 4;
  TargetFrame frame;
  frame.rgb = ImageF(f.rgb.width, cut, 3, 0.f);
  frame.mask = Mask(f.rgb.width, cut, 1, 0);
  for (int y = 0; y < cut; ++y)
    for (int x = 0; x < f.rgb.width; ++x) {
      for (int c = 0; c < 3; ++c) frame.rgb(x, y, c) = f.rgb(x, y, c);
      frame.mask(x, y) = f.alpha(x, y);
    }
  const CaptureResult r = capture_pose(puppet, Pose::reference(puppet), frame);
  // Error over the reference pixels that land inside the cropped frame.
  double sum = 0;
  long n = 0;
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const MeshLocator loc(puppet.layers[l].mesh);
    for (int y = 0; y < puppet.height; ++y)
      for (int x = 0; x < puppet.width; ++x) {
        if (f.validity(l, x, y) != TruthValidity::visible || f.location[l](x, y, 1) > cut - 1) continue;
        const Vec2d q = apply_scale<double>(r.pose.scale, puppet.centroid,
                                            skin_point<double>(puppet.layers[l], r.pose.layers[l].data(),
                                                               loc.locate(Vec2d(x, y))));
        sum += (q - Vec2d(f.location[l](x, y, 0), f.location[l](x, y, 1))).norm();
        ++n;
      }
  }
  const double mean = sum / std::max<long>(1, n);
  MESSAGE("frame cut at row " << cut << " of " << f.rgb.height << ": fitted " << mean << " px over " << n
                              << " visible pixels inside, confidence " << r.confidence);
  CHECK(n > 5000);
  CHECK(mean <= 1.5);
  CHECK(r.labels.height == cut);
}

TEST_CASE("capture_pose: bad input throws lpuppet::Error") {
  const Puppet& puppet = test::built(CharacterKind::articulated, kSeed);
  TargetFrame frame;
  frame.rgb = ImageF(puppet.width, puppet.height, 3, 0.5f);
  frame.mask = Mask(puppet.width, puppet.height, 1, 0);
  CHECK_THROWS_AS(capture_pose(puppet, Pose::reference(puppet), frame), Error);  // empty frame
  frame.mask = Mask(puppet.width, puppet.height - 1, 1, 255);
  CHECK_THROWS_AS(capture_pose(puppet, Pose::reference(puppet), frame), Error);  // mask of another size
  frame.mask = Mask(puppet.width, puppet.height, 1, 255);
  Pose bad = Pose::reference(puppet);
  bad.layers.pop_back();
  CHECK_THROWS_AS(capture_pose(puppet, bad, frame), Error);  // a pose of another puppet
  CHECK_THROWS_AS(capture_pose(puppet, Pose::reference(puppet), TargetFrame{}), Error);
}
