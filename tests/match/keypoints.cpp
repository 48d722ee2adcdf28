#include <doctest/doctest.h>

#include <lpuppet/match/keypoints.hpp>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

using namespace lpuppet;

namespace {

const double kPi = 3.14159265358979323846;

/// A drawn test character: coloured shapes with dark outlines, RGB over a
/// transparent background (straight colour, alpha = the shapes).
struct Drawn {
  cv::Mat rgb;    // CV_8UC3
  cv::Mat alpha;  // CV_8U
};

Drawn draw_figure(int W = 300, int H = 400) {
  Drawn d;
  d.rgb = cv::Mat(H, W, CV_8UC3, cv::Scalar(0, 0, 0));
  d.alpha = cv::Mat(H, W, CV_8U, cv::Scalar(0));
  const cv::Scalar ink(30, 25, 35);
  auto fill_ellipse = [&](cv::Point c, cv::Size ax, double ang, cv::Scalar col) {
    cv::ellipse(d.rgb, c, ax, ang, 0, 360, col, cv::FILLED, cv::LINE_AA);
    cv::ellipse(d.alpha, c, ax, ang, 0, 360, cv::Scalar(255), cv::FILLED, cv::LINE_AA);
    cv::ellipse(d.rgb, c, ax, ang, 0, 360, ink, 3, cv::LINE_AA);
  };
  auto fill_rect = [&](cv::Rect r, cv::Scalar col) {
    cv::rectangle(d.rgb, r, col, cv::FILLED);
    cv::rectangle(d.alpha, r, cv::Scalar(255), cv::FILLED);
    cv::rectangle(d.rgb, r, ink, 3);
  };
  fill_rect(cv::Rect(115, 300, 28, 70), cv::Scalar(60, 160, 120));   // legs
  fill_rect(cv::Rect(158, 300, 28, 70), cv::Scalar(60, 160, 120));
  fill_ellipse(cv::Point(150, 230), cv::Size(55, 80), 0, cv::Scalar(210, 90, 90));  // body
  {
    // Stripes clipped to the body, then its outline again.
    cv::Mat body(H, W, CV_8U, cv::Scalar(0)), stripes = d.rgb.clone();
    cv::ellipse(body, cv::Point(150, 230), cv::Size(52, 77), 0, 0, 360, cv::Scalar(255), cv::FILLED);
    for (int k = -3; k <= 3; ++k)
      cv::line(stripes, cv::Point(95, 200 + 22 * k), cv::Point(205, 235 + 22 * k), cv::Scalar(245, 220, 200), 5, cv::LINE_AA);
    stripes.copyTo(d.rgb, body);
    cv::ellipse(d.rgb, cv::Point(150, 230), cv::Size(55, 80), 0, 0, 360, ink, 3, cv::LINE_AA);
  }
  fill_ellipse(cv::Point(150, 110), cv::Size(45, 45), 0, cv::Scalar(240, 200, 160));  // head
  cv::circle(d.rgb, cv::Point(133, 105), 8, cv::Scalar(255, 255, 255), cv::FILLED, cv::LINE_AA);  // eyes
  cv::circle(d.rgb, cv::Point(167, 105), 8, cv::Scalar(255, 255, 255), cv::FILLED, cv::LINE_AA);
  cv::circle(d.rgb, cv::Point(135, 107), 4, ink, cv::FILLED, cv::LINE_AA);
  cv::circle(d.rgb, cv::Point(169, 107), 4, ink, cv::FILLED, cv::LINE_AA);
  cv::ellipse(d.rgb, cv::Point(150, 128), cv::Size(14, 7), 0, 0, 180, ink, 2, cv::LINE_AA);  // mouth
  fill_rect(cv::Rect(70, 180, 25, 90), cv::Scalar(90, 110, 220));  // arms
  fill_rect(cv::Rect(205, 180, 25, 90), cv::Scalar(90, 110, 220));
  cv::circle(d.rgb, cv::Point(150, 250), 6, cv::Scalar(250, 230, 60), cv::FILLED, cv::LINE_AA);  // button
  return d;
}

ImageF to_image(const cv::Mat& rgb8) {
  ImageF img(rgb8.cols, rgb8.rows, 3);
  for (int y = 0; y < rgb8.rows; ++y)
    for (int x = 0; x < rgb8.cols; ++x)
      for (int c = 0; c < 3; ++c) img(x, y, c) = rgb8.at<cv::Vec3b>(y, x)[c] / 255.f;
  return img;
}

Mask to_mask(const cv::Mat& a8) {
  Mask m(a8.cols, a8.rows, 1);
  std::memcpy(m.data.data(), a8.data, m.data.size());
  return m;
}

}  // namespace

TEST_CASE("keypoints: on the character, at most the limit, all kinds, spread evenly, deterministic") {
  const Drawn d = draw_figure();
  const ImageF rgb = to_image(d.rgb);
  const Mask mask = to_mask(d.alpha);
  KeypointOptions o;
  const std::vector<Keypoint> k = detect_keypoints(rgb, mask, o);
  const double D = bounding_box_diagonal(mask);
  REQUIRE(k.size() > 100);
  CHECK(k.size() <= 500);
  int kinds[3] = {0, 0, 0}, off_character = 0, bad_angle = 0, bad_scale = 0;
  double min_gap = 1e9;
  for (std::size_t i = 0; i < k.size(); ++i) {
    const int x = static_cast<int>(std::lround(k[i].pos.x())), y = static_cast<int>(std::lround(k[i].pos.y()));
    REQUIRE(mask.contains(x, y));
    off_character += !opaque(mask, x, y);
    REQUIRE(k[i].kind >= 0);
    REQUIRE(k[i].kind <= 2);
    ++kinds[k[i].kind];
    bad_angle += !(k[i].angle > -kPi - 1e-9 && k[i].angle <= kPi + 1e-9);
    bad_scale += !(k[i].scale > 0);
    for (std::size_t j = 0; j < i; ++j) min_gap = std::min(min_gap, (k[i].pos - k[j].pos).norm());
  }
  CHECK(off_character == 0);
  CHECK(bad_angle == 0);
  CHECK(bad_scale == 0);
  CHECK(kinds[keypoint_corner] > 10);
  CHECK(kinds[keypoint_blob] > 3);
  CHECK(kinds[keypoint_edge] > 50);
  CHECK(min_gap >= o.min_spacing * D - 1e-9);

  // Spread: every opaque pixel is near some keypoint (no large empty region
  // on the outline or inside textured parts), measured on the edge pixels.
  const CharacterImage ci = prepare_character(rgb, mask, o);
  int far = 0, total = 0;
  for (const cv::Point& p : ci.edge_points) {
    const Vec2d q = ci.to_frame(p.x, p.y);
    if (!opaque(mask, static_cast<int>(q.x()), static_cast<int>(q.y()))) continue;
    double best = 1e9;
    for (const Keypoint& kp : k) best = std::min(best, (kp.pos - q).norm());
    ++total;
    far += best > 0.04 * D;
  }
  CHECK(far < 0.02 * total);

  const std::vector<Keypoint> again = detect_keypoints(rgb, mask, o);
  REQUIRE(again.size() == k.size());
  int differ = 0;
  for (std::size_t i = 0; i < k.size(); ++i)
    differ += again[i].pos != k[i].pos || again[i].angle != k[i].angle || again[i].kind != k[i].kind || again[i].scale != k[i].scale;
  CHECK(differ == 0);

  // A smaller limit is respected, and the points are then farther apart.
  o.max_keypoints = 120;
  const std::vector<Keypoint> few = detect_keypoints(rgb, mask, o);
  CHECK(few.size() <= 120);
  CHECK(few.size() >= 90);
  double few_gap = 1e9;
  for (std::size_t i = 0; i < few.size(); ++i)
    for (std::size_t j = 0; j < i; ++j) few_gap = std::min(few_gap, (few[i].pos - few[j].pos).norm());
  CHECK(few_gap > min_gap);
}

TEST_CASE("keypoints: parameters scale with the character's size") {
  // The same drawing at twice the size gives about as many keypoints, at
  // about twice the positions.
  const Drawn d = draw_figure();
  cv::Mat big_rgb, big_alpha;
  cv::resize(d.rgb, big_rgb, cv::Size(), 2, 2, cv::INTER_LINEAR);
  cv::resize(d.alpha, big_alpha, cv::Size(), 2, 2, cv::INTER_LINEAR);
  const ImageF small = to_image(d.rgb), big = to_image(big_rgb);
  const Mask small_mask = to_mask(d.alpha), big_mask = to_mask(big_alpha);
  CHECK(bounding_box_diagonal(big_mask) == doctest::Approx(2 * bounding_box_diagonal(small_mask)).epsilon(0.02));
  const std::vector<Keypoint> ks = detect_keypoints(small, small_mask), kb = detect_keypoints(big, big_mask);
  MESSAGE("keypoints at 1x: " << ks.size() << ", at 2x: " << kb.size());
  CHECK(static_cast<double>(kb.size()) > 0.75 * static_cast<double>(ks.size()));
  CHECK(static_cast<double>(kb.size()) < 1.35 * static_cast<double>(ks.size()));
  // Corners and blobs found at 1x are found at 2x (within 2 % of D at 2x).
  const double D = bounding_box_diagonal(small_mask);
  int found = 0, tried = 0;
  for (const Keypoint& k : ks) {
    if (k.kind == keypoint_edge) continue;
    ++tried;
    double best = 1e9;
    for (const Keypoint& b : kb) best = std::min(best, (b.pos - 2 * k.pos - Vec2d(0.5, 0.5)).norm());
    found += best < 0.02 * 2 * D;
  }
  MESSAGE("corners and blobs found again at 2x: " << found << " of " << tried);
  CHECK(found > 0.7 * tried);
}

TEST_CASE("keypoints: the orientation turns with the image (90° rotations, exact resampling)") {
  const Drawn d = draw_figure();
  cv::Mat rot_rgb, rot_alpha;
  cv::rotate(d.rgb, rot_rgb, cv::ROTATE_90_CLOCKWISE);
  cv::rotate(d.alpha, rot_alpha, cv::ROTATE_90_CLOCKWISE);
  const ImageF a = to_image(d.rgb), b = to_image(rot_rgb);
  const Mask am = to_mask(d.alpha), bm = to_mask(rot_alpha);
  KeypointOptions o;
  const CharacterImage ca = prepare_character(a, am, o), cb = prepare_character(b, bm, o);
  CHECK(ca.diagonal == doctest::Approx(cb.diagonal));
  const OrientationField fa = orientation_field(ca, o), fb = orientation_field(cb, o);
  const std::vector<Keypoint> k = detect_keypoints(ca, o);
  // Clockwise on screen by 90°: (x, y) ↦ (H − 1 − y, x), and θ ↦ θ + π/2 (docs/method.md §2).
  const int H = d.rgb.rows;
  int close = 0;
  for (const Keypoint& kp : k) {
    const Vec2d p(H - 1 - kp.pos.y(), kp.pos.x());
    const double t = dominant_orientation(fb, cb.to_crop(p));
    close += std::abs(wrap_angle(t - kp.angle - kPi / 2)) < 0.1;
  }
  MESSAGE("orientations turned by 90° ± 6°: " << close << " of " << k.size());
  CHECK(close > 0.95 * static_cast<double>(k.size()));
  // And detection itself is (nearly) covariant.
  const std::vector<Keypoint> kr = detect_keypoints(cb, o);
  int again = 0;
  for (const Keypoint& kp : k) {
    const Vec2d p(H - 1 - kp.pos.y(), kp.pos.x());
    double best = 1e9;
    for (const Keypoint& r : kr) best = std::min(best, (r.pos - p).norm());
    again += best <= 1.5;
  }
  MESSAGE("keypoints found again after a 90° rotation (within 1.5 px): " << again << " of " << k.size());
  CHECK(again > 0.6 * static_cast<double>(k.size()));
}

TEST_CASE("keypoints: bad input is an lpuppet::Error") {
  const Drawn d = draw_figure();
  const ImageF rgb = to_image(d.rgb);
  CHECK_THROWS_AS(detect_keypoints(rgb, Mask(10, 10, 1, 255)), Error);
  CHECK_THROWS_AS(detect_keypoints(rgb, Mask(rgb.width, rgb.height, 1, 0)), Error);
  CHECK_THROWS_AS(detect_keypoints(ImageF(rgb.width, rgb.height, 1), Mask(rgb.width, rgb.height, 1, 255)), Error);
  CHECK(bounding_box_diagonal(Mask(5, 5, 1, 0)) == 0);
  Mask one(5, 5, 1, 0);
  one(2, 3) = 200;
  CHECK(bounding_box_diagonal(one) == doctest::Approx(std::sqrt(2.0)));
}
