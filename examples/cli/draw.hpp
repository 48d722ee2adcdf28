#pragma once
// Pictures for a person to look at: the puppet check sheet, side-by-side strips.
#include <lpuppet/core/error.hpp>
#include <lpuppet/model/puppet.hpp>
#include <lpuppet/render/rasterize.hpp>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

namespace lpuppet::cli {

/// A distinct colour per index (BGR, 0..255), golden-angle hues.
inline cv::Scalar index_colour(int i) {
  const double h = std::fmod(i * 137.50776, 360.0);
  cv::Mat hsv(1, 1, CV_8UC3, cv::Scalar(h / 2, 200, 230)), bgr;
  cv::cvtColor(hsv, bgr, cv::COLOR_HSV2BGR);
  const cv::Vec3b c = bgr.at<cv::Vec3b>(0, 0);
  return cv::Scalar(c[0], c[1], c[2]);
}

/// RGB float [0,1] with alpha over a light checkerboard, as BGR 8-bit.
inline cv::Mat to_bgr_over_checker(const ImageF& rgb, const Mask& alpha) {
  cv::Mat out(rgb.height, rgb.width, CV_8UC3);
  for (int y = 0; y < rgb.height; ++y)
    for (int x = 0; x < rgb.width; ++x) {
      const float bg = ((x / 8 + y / 8) % 2) ? 0.93f : 0.83f;
      const float a = alpha.empty() ? 1.f : alpha(x, y) / 255.f;
      cv::Vec3b& o = out.at<cv::Vec3b>(y, x);
      for (int c = 0; c < 3; ++c)
        o[2 - c] = cv::saturate_cast<uchar>(255.f * (a * rgb(x, y, c) + (1 - a) * bg));
    }
  return out;
}

/// Writes an image through a temporary file, so no half-written file is left.
inline void write_image_atomically(const std::string& path, const cv::Mat& img) {
  const std::filesystem::path p(path);
  if (p.has_parent_path()) std::filesystem::create_directories(p.parent_path());
  const std::string tmp = path + ".tmp.png";
  bool ok = false;
  try {
    ok = cv::imwrite(tmp, img);
  } catch (const cv::Exception&) {
    ok = false;
  }
  if (!ok) {
    std::remove(tmp.c_str());
    throw Error(path, "cannot write the image");
  }
  std::filesystem::rename(tmp, path);
}

/// The check sheet: layers + meshes + handles + joints | skinning weights.
inline cv::Mat draw_puppet_check(const Puppet& puppet) {
  const int W = puppet.width, H = puppet.height;
  const int zoom = std::max(1, std::min(3, 800 / std::max(W, H)));
  const Rendering ref = composite_reference(puppet);
  cv::Mat left = to_bgr_over_checker(ref.color, ref.alpha);
  cv::resize(left, left, cv::Size(W * zoom, H * zoom), 0, 0, cv::INTER_NEAREST);

  // Weights: per layer, back to front, each pixel the weight-blended handle colours.
  cv::Mat right(H * zoom, W * zoom, CV_8UC3, cv::Scalar(40, 40, 40));
  int handle_base = 0;
  std::vector<int> first_handle(puppet.layers.size());
  for (int l = 0; l < puppet.layer_count(); ++l) {
    first_handle[l] = handle_base;
    handle_base += puppet.layers[l].handle_count();
  }
  for (int l : puppet.back_to_front()) {
    const Layer& layer = puppet.layers[l];
    Eigen::MatrixX2d V = layer.mesh.V * zoom;
    V.array() += 0.5 * (zoom - 1);
    for (int f = 0; f < layer.mesh.face_count(); ++f) {
      const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
      detail::rasterize_triangle(V.row(i).transpose(), V.row(j).transpose(), V.row(k).transpose(), right.cols,
                                 right.rows, [&](int x, int y, double a, double b, double c) {
                                   cv::Scalar col(0, 0, 0);
                                   for (int h = 0; h < layer.handle_count(); ++h) {
                                     const double w = a * layer.weights(i, h) + b * layer.weights(j, h) +
                                                      c * layer.weights(k, h);
                                     col += index_colour(first_handle[l] + h) * w;
                                   }
                                   const int rx = std::clamp(x / zoom, 0, W - 1), ry = std::clamp(y / zoom, 0, H - 1);
                                   const double shade = layer.alpha(rx, ry) >= 128 ? 1.0 : 0.45;  // margin darker
                                   right.at<cv::Vec3b>(y, x) = cv::Vec3b(cv::saturate_cast<uchar>(col[0] * shade),
                                                                         cv::saturate_cast<uchar>(col[1] * shade),
                                                                         cv::saturate_cast<uchar>(col[2] * shade));
                                 });
    }
  }
  auto px = [&](const Vec2d& p) {
    return cv::Point(static_cast<int>(std::lround(p.x() * zoom + 0.5 * (zoom - 1))),
                     static_cast<int>(std::lround(p.y() * zoom + 0.5 * (zoom - 1))));
  };
  for (int l : puppet.back_to_front()) {
    const Layer& layer = puppet.layers[l];
    const cv::Scalar col = index_colour(100 + l);
    for (int f = 0; f < layer.mesh.face_count(); ++f) {
      const cv::Point a = px(layer.mesh.vertex(layer.mesh.F(f, 0))), b = px(layer.mesh.vertex(layer.mesh.F(f, 1))),
                      c = px(layer.mesh.vertex(layer.mesh.F(f, 2)));
      cv::line(left, a, b, col, 1, cv::LINE_AA);
      cv::line(left, b, c, col, 1, cv::LINE_AA);
      cv::line(left, c, a, col, 1, cv::LINE_AA);
    }
  }
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[l];
    for (int h = 0; h < layer.handle_count(); ++h)
      for (cv::Mat* m : {&left, &right}) {
        cv::circle(*m, px(layer.handles[h]), 3 + zoom, cv::Scalar(0, 0, 0), cv::FILLED, cv::LINE_AA);
        cv::circle(*m, px(layer.handles[h]), 1 + zoom, index_colour(first_handle[l] + h), cv::FILLED, cv::LINE_AA);
      }
    for (const Joint& j : layer.joints) {
      const cv::Point c = px(j.at);
      const int r = 4 + 2 * zoom;
      const cv::Scalar jc = j.type == JointType::hinge ? cv::Scalar(255, 255, 255) : cv::Scalar(0, 220, 255);
      for (cv::Mat* m : {&left, &right}) {
        cv::line(*m, c - cv::Point(r, r), c + cv::Point(r, r), cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
        cv::line(*m, c - cv::Point(r, -r), c + cv::Point(r, -r), cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
        cv::line(*m, c - cv::Point(r, r), c + cv::Point(r, r), jc, 1, cv::LINE_AA);
        cv::line(*m, c - cv::Point(r, -r), c + cv::Point(r, -r), jc, 1, cv::LINE_AA);
      }
    }
    // Layer name at its opaque centroid.
    Vec2d sum = Vec2d::Zero();
    int n = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        if (opaque(layer.alpha, x, y)) sum += Vec2d(x, y), ++n;
    if (n > 0) {
      const cv::Point c = px(sum / n);
      cv::putText(left, layer.name, c, cv::FONT_HERSHEY_SIMPLEX, 0.35 * zoom, cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
      cv::putText(left, layer.name, c, cv::FONT_HERSHEY_SIMPLEX, 0.35 * zoom, cv::Scalar(255, 255, 255), 1,
                  cv::LINE_AA);
    }
  }
  cv::Mat sheet;
  cv::hconcat(left, right, sheet);
  return sheet;
}

}  // namespace lpuppet::cli
