#include <doctest/doctest.h>

#include <lpuppet/match/descriptors.hpp>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

using namespace lpuppet;

namespace {

struct Drawn {
  cv::Mat rgb;    // CV_8UC3, straight colour
  cv::Mat alpha;  // CV_8U
};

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

/// Two textured parts joined by a neck: part A (left) red with white
/// stripes, part B (right) blue with white dots, each outlined; on a 400×400
/// canvas with room to rotate.
Drawn draw_two_parts() {
  Drawn d;
  const int S = 400;
  d.rgb = cv::Mat(S, S, CV_8UC3, cv::Scalar(0, 0, 0));
  d.alpha = cv::Mat(S, S, CV_8U, cv::Scalar(0));
  const cv::Scalar ink(30, 25, 35);
  const cv::Point ca(140, 200), cb(270, 200);
  const int r = 62;
  cv::rectangle(d.rgb, cv::Rect(190, 185, 40, 30), cv::Scalar(200, 200, 90), cv::FILLED);
  cv::rectangle(d.alpha, cv::Rect(190, 185, 40, 30), cv::Scalar(255), cv::FILLED);
  cv::circle(d.alpha, ca, r, cv::Scalar(255), cv::FILLED, cv::LINE_AA);
  cv::circle(d.alpha, cb, r, cv::Scalar(255), cv::FILLED, cv::LINE_AA);
  cv::Mat inside_a(S, S, CV_8U, cv::Scalar(0)), inside_b(S, S, CV_8U, cv::Scalar(0));
  cv::circle(inside_a, ca, r, cv::Scalar(255), cv::FILLED, cv::LINE_AA);
  cv::circle(inside_b, cb, r, cv::Scalar(255), cv::FILLED, cv::LINE_AA);
  cv::Mat a(S, S, CV_8UC3, cv::Scalar(215, 60, 60)), b(S, S, CV_8UC3, cv::Scalar(60, 90, 215));
  for (int k = -6; k <= 6; ++k)
    cv::line(a, cv::Point(ca.x - 80, ca.y + 14 * k - 40), cv::Point(ca.x + 80, ca.y + 14 * k + 40), cv::Scalar(250, 240, 230), 4,
             cv::LINE_AA);
  for (int y = -3; y <= 3; ++y)
    for (int x = -3; x <= 3; ++x)
      cv::circle(b, cv::Point(cb.x + 17 * x + (y % 2 ? 8 : 0), cb.y + 17 * y), 4, cv::Scalar(240, 245, 250), cv::FILLED,
                 cv::LINE_AA);
  a.copyTo(d.rgb, inside_a);
  b.copyTo(d.rgb, inside_b);
  cv::circle(d.rgb, ca, r, ink, 3, cv::LINE_AA);
  cv::circle(d.rgb, cb, r, ink, 3, cv::LINE_AA);
  return d;
}

/// The drawing turned about the canvas centre by `deg` degrees
/// (counter-clockwise on screen, OpenCV's sense) and scaled.
Drawn warp(const Drawn& d, const cv::Mat& A) {
  Drawn out;
  cv::warpAffine(d.rgb, out.rgb, A, d.rgb.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  cv::warpAffine(d.alpha, out.alpha, A, d.alpha.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  return out;
}

Vec2d apply(const cv::Mat& A, const Vec2d& p) {
  return Vec2d(A.at<double>(0, 0) * p.x() + A.at<double>(0, 1) * p.y() + A.at<double>(0, 2),
               A.at<double>(1, 0) * p.x() + A.at<double>(1, 1) * p.y() + A.at<double>(1, 2));
}

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

/// Descriptors of the same physical points in a drawing and its rotation:
/// median distance between a point's two descriptors, and median distance to
/// the descriptor of another point (a fixed pseudo-random partner).
struct Invariance {
  double same = 0, other = 0, closer = 0;  // closer: fraction with same < other
};

template <class Describe>
Invariance invariance(const Drawn& d, const Drawn& r, const cv::Mat& A, Describe describe) {
  const ImageF ia = to_image(d.rgb), ib = to_image(r.rgb);
  const Mask ma = to_mask(d.alpha), mb = to_mask(r.alpha);
  KeypointOptions o;
  const CharacterImage ca = prepare_character(ia, ma, o);
  o.diagonal = ca.diagonal;  // the same radii on the rotated copy
  const CharacterImage cb = prepare_character(ib, mb, o);
  const std::vector<Keypoint> k = detect_keypoints(ca, o);
  const OrientationField field = orientation_field(cb, o);
  std::vector<Keypoint> kb = k;
  for (Keypoint& p : kb) {
    p.pos = apply(A, p.pos);
    p.angle = dominant_orientation(field, cb.to_crop(p.pos));
  }
  const Eigen::MatrixXf Fa = describe(ca, k), Fb = describe(cb, kb);
  const int n = static_cast<int>(k.size());
  std::vector<double> same, other;
  double closer = 0;
  for (int i = 0; i < n; ++i) {
    int j = static_cast<int>((static_cast<long>(i) * 7919 + 131) % n);
    if (j == i) j = (i + 1) % n;
    const double s = (Fa.row(i) - Fb.row(i)).norm(), t = (Fa.row(i) - Fb.row(j)).norm();
    same.push_back(s);
    other.push_back(t);
    closer += s < t;
  }
  return {median(same), median(other), closer / n};
}

}  // namespace

TEST_CASE("descriptors: sizes of the parts and of the concatenation") {
  const Drawn d = draw_two_parts();
  const ImageF rgb = to_image(d.rgb);
  const Mask mask = to_mask(d.alpha);
  const CharacterImage ci = prepare_character(rgb, mask);
  const std::vector<Keypoint> k = detect_keypoints(ci);
  REQUIRE(k.size() > 50);
  const Eigen::Index n = static_cast<Eigen::Index>(k.size());
  CHECK(color_histogram_descriptors(ci, k).cols() == 96);
  CHECK(sift_descriptors(ci, k).cols() == 128);
  CHECK(shape_context_descriptors(ci, k).cols() == 72);
  CHECK(offset_descriptors(ci, k).cols() == 2);
  const Eigen::MatrixXf F = describe_keypoints(ci, k);
  CHECK(F.rows() == n);
  CHECK(F.cols() == descriptor_size);
  CHECK(descriptor_size == 298);
  CHECK(F.allFinite());
  // The same through the image overload.
  CHECK((describe_keypoints(rgb, mask, k) - F).cwiseAbs().maxCoeff() == 0.f);
  // Colour histogram: per channel the weighted fraction of the disc on the character (≤ 1).
  const Eigen::MatrixXf C = F.leftCols(96);
  int bad_colour = 0, bad_symmetry = 0, bad_total = 0, bad_offset = 0;
  for (Eigen::Index i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) {
      const float s = C.row(i).segment(32 * c, 32).sum();
      bad_colour += s > 1.0001f || s < 0.05f;
    }
  // Shape context: k = 0 of each ring is the ring's share of the edge points
  // (they sum to 1); |X_k| = |X_{12−k}|.
  const Eigen::MatrixXf SC = F.middleCols(shape_context_column, 72);
  for (Eigen::Index i = 0; i < n; ++i) {
    float total = 0;
    for (int ring = 0; ring < 6; ++ring) {
      total += SC(i, 12 * ring);
      for (int f = 1; f < 6; ++f) bad_symmetry += std::abs(SC(i, 12 * ring + f) - SC(i, 12 * ring + 12 - f)) > 1e-5f;
    }
    bad_total += std::abs(total - 1.f) > 1e-4f;
  }
  // Offsets are in units of D.
  const Eigen::MatrixXf O = F.rightCols(2);
  for (Eigen::Index i = 0; i < n; ++i)
    bad_offset += std::abs(O(i, 0) - (k[static_cast<std::size_t>(i)].pos.x() - ci.centroid.x()) / ci.diagonal) > 1e-6 ||
                  std::abs(O(i, 1) - (k[static_cast<std::size_t>(i)].pos.y() - ci.centroid.y()) / ci.diagonal) > 1e-6;
  CHECK(bad_colour == 0);
  CHECK(bad_symmetry == 0);
  CHECK(bad_total == 0);
  CHECK(bad_offset == 0);
}

TEST_CASE("descriptors: colour histogram and shape context barely change when the image is rotated") {
  const Drawn d = draw_two_parts();
  for (double deg : {37.0, -110.0}) {
    const cv::Mat A = cv::getRotationMatrix2D(cv::Point2f(200, 200), deg, 1.0);
    const Drawn r = warp(d, A);
    const Invariance c = invariance(d, r, A, [](const CharacterImage& ci, const std::vector<Keypoint>& k) {
      return color_histogram_descriptors(ci, k);
    });
    const Invariance s = invariance(d, r, A, [](const CharacterImage& ci, const std::vector<Keypoint>& k) {
      return shape_context_descriptors(ci, k);
    });
    const Invariance t = invariance(d, r, A, [](const CharacterImage& ci, const std::vector<Keypoint>& k) {
      return sift_descriptors(ci, k);
    });
    MESSAGE("rotation by " << deg << "°: median distance same point / other point: colour " << c.same << " / " << c.other
                           << ", shape context " << s.same << " / " << s.other << ", SIFT " << t.same << " / " << t.other);
    CHECK(c.same < 0.25 * c.other);
    CHECK(c.closer > 0.9);
    CHECK(s.same < 0.35 * s.other);
    CHECK(s.closer > 0.9);
    // SIFT, oriented by the keypoint's dominant gradient, is rotation invariant too.
    CHECK(t.same < 0.6 * t.other);
    CHECK(t.closer > 0.8);
  }
}

TEST_CASE("descriptors: the shape context is exactly invariant to a 90° rotation") {
  // A quarter turn shifts every ring's angle bins by 3 (of 12): the DFT
  // magnitudes do not change (to float rounding) when the edges turn exactly.
  // The prepared image is turned directly (Canny's fixed-point blur is not
  // exactly symmetric under a quarter turn).
  const Drawn d = draw_two_parts();
  const CharacterImage ca = prepare_character(to_image(d.rgb), to_mask(d.alpha));
  const int H = d.rgb.rows;
  CharacterImage cb = ca;
  for (cv::Mat* m : {&cb.rgb, &cb.gray, &cb.gray8, &cb.opaque, &cb.edges}) {
    cv::Mat t;
    cv::rotate(*m, t, cv::ROTATE_90_CLOCKWISE);
    *m = t;
  }
  cb.origin = cv::Point(H - ca.origin.y - ca.height(), ca.origin.x);
  cb.edge_points.clear();
  for (int y = 0; y < cb.edges.rows; ++y)
    for (int x = 0; x < cb.edges.cols; ++x)
      if (cb.edges.at<std::uint8_t>(y, x)) cb.edge_points.emplace_back(x, y);
  cb.centroid = Vec2d(H - 1 - ca.centroid.y(), ca.centroid.x());
  const std::vector<Keypoint> k = detect_keypoints(ca);
  std::vector<Keypoint> kb = k;
  for (Keypoint& p : kb) p.pos = Vec2d(H - 1 - p.pos.y(), p.pos.x());
  const Eigen::MatrixXf Sa = shape_context_descriptors(ca, k), Sb = shape_context_descriptors(cb, kb);
  CHECK((Sa - Sb).cwiseAbs().maxCoeff() < 1e-5f);
  const Eigen::MatrixXf Ca = color_histogram_descriptors(ca, k), Cb = color_histogram_descriptors(cb, kb);
  CHECK((Ca - Cb).cwiseAbs().maxCoeff() < 1e-6f);
  // The whole pipeline (Canny included) on a quarter-turned image agrees too.
  Drawn r;
  cv::rotate(d.rgb, r.rgb, cv::ROTATE_90_CLOCKWISE);
  cv::rotate(d.alpha, r.alpha, cv::ROTATE_90_CLOCKWISE);
  const CharacterImage cr = prepare_character(to_image(r.rgb), to_mask(r.alpha));
  const Eigen::MatrixXf Sr = shape_context_descriptors(cr, kb);
  std::vector<double> diff;
  for (Eigen::Index i = 0; i < Sa.rows(); ++i) diff.push_back((Sa.row(i) - Sr.row(i)).norm());
  std::sort(diff.begin(), diff.end());
  MESSAGE("shape context after Canny on a quarter-turned image: median change " << diff[diff.size() / 2] << ", 95th percentile "
                                                                                << diff[diff.size() * 95 / 100]);
  CHECK(diff[diff.size() * 95 / 100] < 1e-3);
}

TEST_CASE("descriptors: SIFT and the colour histogram tell differently coloured parts apart") {
  // Keypoints well inside part A (red, striped) or part B (blue, dotted) of
  // the drawing; their nearest neighbour among the keypoints of a rotated
  // copy, by one descriptor alone, lies in the same part.
  const Drawn d = draw_two_parts();
  const cv::Mat A = cv::getRotationMatrix2D(cv::Point2f(200, 200), 30.0, 1.0);
  const Drawn r = warp(d, A);
  const CharacterImage ca = prepare_character(to_image(d.rgb), to_mask(d.alpha));
  KeypointOptions o;
  o.diagonal = ca.diagonal;
  const CharacterImage cb = prepare_character(to_image(r.rgb), to_mask(r.alpha), o);
  const std::vector<Keypoint> ka = detect_keypoints(ca), kb = detect_keypoints(cb, o);
  const cv::Mat Ainv = [&] {
    cv::Mat inv;
    cv::invertAffineTransform(A, inv);
    return inv;
  }();
  // Part of a point of the original: 0 (A), 1 (B) or −1 (near the outline or the neck).
  auto part = [](const Vec2d& p) {
    if ((p - Vec2d(140, 200)).norm() < 50) return 0;
    if ((p - Vec2d(270, 200)).norm() < 50) return 1;
    return -1;
  };
  const Eigen::MatrixXf Ha = color_histogram_descriptors(ca, ka), Hb = color_histogram_descriptors(cb, kb);
  const Eigen::MatrixXf Sa = sift_descriptors(ca, ka), Sb = sift_descriptors(cb, kb);
  int tried = 0, same_h = 0, same_s = 0;
  for (std::size_t i = 0; i < ka.size(); ++i) {
    const int pa = part(ka[i].pos);
    if (pa < 0) continue;
    ++tried;
    Eigen::Index jh, js;
    (Hb.rowwise() - Ha.row(static_cast<Eigen::Index>(i))).rowwise().squaredNorm().minCoeff(&jh);
    (Sb.rowwise() - Sa.row(static_cast<Eigen::Index>(i))).rowwise().squaredNorm().minCoeff(&js);
    const double inside_a_h = (apply(Ainv, kb[static_cast<std::size_t>(jh)].pos) - Vec2d(140, 200)).norm();
    const double inside_a_s = (apply(Ainv, kb[static_cast<std::size_t>(js)].pos) - Vec2d(140, 200)).norm();
    same_h += (pa == 0) == (inside_a_h < 75);
    same_s += (pa == 0) == (inside_a_s < 75);
  }
  MESSAGE("nearest neighbour in the same part: colour histogram " << same_h << ", SIFT " << same_s << " of " << tried);
  REQUIRE(tried > 20);
  CHECK(same_h >= 0.97 * tried);
  CHECK(same_s >= 0.85 * tried);
}

TEST_CASE("descriptors: joint normalisation to zero mean and unit variance") {
  Eigen::MatrixXf a(3, 3), b(2, 3);
  a << 1, 5, 2,  //
      2, 5, 4,   //
      3, 5, 6;
  b << 4, 5, 8,  //
      5, 5, 10;
  const Eigen::MatrixXf a0 = a, b0 = b;
  const DescriptorNormalization s = normalize_jointly({&a, &b});
  Eigen::MatrixXf all(5, 3);
  all << a, b;
  for (int j = 0; j < 3; ++j) {
    CHECK(all.col(j).mean() == doctest::Approx(0.0).epsilon(1e-6));
    if (j == 1) {
      CHECK(all.col(j).cwiseAbs().maxCoeff() == 0.f);  // a constant column becomes zero
      CHECK(s.stddev(j) == 1.f);
    } else {
      CHECK(all.col(j).squaredNorm() / 5 == doctest::Approx(1.0).epsilon(1e-5));
    }
  }
  CHECK(s.mean(0) == doctest::Approx(3.0));
  CHECK(s.stddev(0) == doctest::Approx(std::sqrt(2.0)));
  // Normalising further sets the same way.
  Eigen::MatrixXf c = a0;
  s.apply(c);
  CHECK((c - a).cwiseAbs().maxCoeff() < 1e-6f);
  Eigen::MatrixXf wrong(1, 4);
  CHECK_THROWS_AS(s.apply(wrong), Error);
  Eigen::MatrixXf x(1, 3), y(1, 4);
  CHECK_THROWS_AS(normalize_jointly({&x, &y}), Error);
  (void)b0;
}

TEST_CASE("descriptors: SIFT windows of a tiny character are floored (cv::SIFT corrupts the heap below a pixel)") {
  // D = 20 px would give SIFT windows of 0.15 px; a puppet fitted far off can
  // shrink that far (capture_pose matches the posed puppet). With the floor
  // of 1.5 every descriptor is computed, finite, the same each time.
  const Drawn d = draw_two_parts();
  KeypointOptions o;
  o.diagonal = 20;
  const CharacterImage ci = prepare_character(to_image(d.rgb), to_mask(d.alpha), o);
  const std::vector<Keypoint> k = detect_keypoints(ci, o);
  REQUIRE(k.size() > 20);
  const Eigen::MatrixXf first = sift_descriptors(ci, k);
  for (int rep = 0; rep < 20; ++rep) {
    const Eigen::MatrixXf again = sift_descriptors(ci, k);
    REQUIRE(again.allFinite());
    CHECK((again - first).cwiseAbs().maxCoeff() == 0.f);
  }
  CHECK(first.rows() == static_cast<Eigen::Index>(k.size()));
}

TEST_CASE("descriptors: a character of a few pixels (a crop smaller than SIFT's window) is described, finite") {
  // cv::SIFT corrupts the heap on images of a few pixels; the crop is padded
  // first (the sanitizer build checks that no memory is touched out of bounds).
  for (int side : {1, 2, 3, 5, 8, 20}) {
    const int W = side + 4, H = side + 4;
    ImageF rgb(W, H, 3, 0.8f);
    Mask mask(W, H, 1, 0);
    for (int y = 2; y < 2 + side; ++y)
      for (int x = 2; x < 2 + side; ++x) {
        mask(x, y) = 255;
        rgb(x, y, 0) = 0.2f + 0.6f * static_cast<float>((x + y) % 2);
      }
    const CharacterImage ci = prepare_character(rgb, mask);
    std::vector<Keypoint> k(1);
    k[0].pos = Vec2d(2 + 0.5 * side, 2 + 0.5 * side);
    k[0].angle = 0.3;
    const Eigen::MatrixXf F = describe_keypoints(ci, k);
    INFO("side " << side);
    CHECK(F.rows() == 1);
    CHECK(F.allFinite());
  }
}
