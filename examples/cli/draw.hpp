#pragma once
// Pictures for a person to look at: the puppet check sheet, label previews,
// legends and captions. A layer has one colour in all of them (layer_colour).
#include <lpuppet/core/error.hpp>
#include <lpuppet/io/file_util.hpp>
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

/// A distinct colour per index (BGR, 0..255): golden-angle hues, odd indices
/// darker, so that the hues that come back close (1 and 6) still differ.
inline cv::Scalar index_colour(int i) {
  const double h = std::fmod(i * 137.50776, 360.0);
  cv::Mat hsv(1, 1, CV_8UC3, cv::Scalar(h / 2, 200, i % 2 ? 175 : 235)), bgr;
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
  std::error_code ec;
  if (p.has_parent_path()) std::filesystem::create_directories(p.parent_path(), ec);
  if (ec) throw Error(p.parent_path().string(), "cannot create the folder (" + ec.message() + ")");
  std::vector<uchar> bytes;
  bool ok = false;
  try {
    ok = cv::imencode(".png", img, bytes);
  } catch (const cv::Exception&) {
    ok = false;
  }
  if (!ok) throw Error(path, "cannot write the image (PNG encoding failed)");
  io_detail::write_file_atomic(path, std::string(bytes.begin(), bytes.end()));
}

/// The colour of layer `l` in every picture lpuppet draws (BGR).
inline cv::Scalar layer_colour(int l) { return index_colour(l); }

/// A label image for a person: background light grey, layer l in layer_colour(l).
/// @param labels  -1 background, else the layer index
inline cv::Mat labels_preview(const LabelImage& labels, int layer_count) {
  cv::Mat out(labels.height, labels.width, CV_8UC3, cv::Scalar(235, 235, 235));
  std::vector<cv::Vec3b> colours;
  for (int l = 0; l < layer_count; ++l) {
    const cv::Scalar c = layer_colour(l);
    colours.emplace_back(cv::saturate_cast<uchar>(c[0]), cv::saturate_cast<uchar>(c[1]), cv::saturate_cast<uchar>(c[2]));
  }
  for (int y = 0; y < labels.height; ++y)
    for (int x = 0; x < labels.width; ++x) {
      const int v = labels(x, y);
      if (v >= 0 && v < layer_count) out.at<cv::Vec3b>(y, x) = colours[static_cast<std::size_t>(v)];
    }
  return out;
}

/// A band of swatches and names, one per entry, wrapped to `width` pixels.
inline cv::Mat legend(const std::vector<std::pair<cv::Scalar, std::string>>& entries, int width, double font = 0.45) {
  int baseline = 0;
  const int th = cv::getTextSize("Ag", cv::FONT_HERSHEY_SIMPLEX, font, 1, &baseline).height + baseline;
  const int row_h = th + 10, pad = 8, swatch = th;
  std::vector<cv::Point> at;
  int x = pad, y = pad;
  for (const auto& [c, name] : entries) {
    const int w = swatch + 6 + cv::getTextSize(name, cv::FONT_HERSHEY_SIMPLEX, font, 1, &baseline).width + 16;
    if (x > pad && x + w > width) x = pad, y += row_h;
    at.emplace_back(x, y);
    x += w;
  }
  cv::Mat out(y + row_h + pad / 2, width, CV_8UC3, cv::Scalar(255, 255, 255));
  for (std::size_t i = 0; i < entries.size(); ++i) {
    const cv::Point p = at[i];
    cv::rectangle(out, cv::Rect(p.x, p.y + 2, swatch, swatch), entries[i].first, cv::FILLED);
    cv::rectangle(out, cv::Rect(p.x, p.y + 2, swatch, swatch), cv::Scalar(60, 60, 60), 1);
    cv::putText(out, entries[i].second, cv::Point(p.x + swatch + 6, p.y + th), cv::FONT_HERSHEY_SIMPLEX, font,
                cv::Scalar(30, 30, 30), 1, cv::LINE_AA);
  }
  return out;
}

/// A band with one line of text (a caption above a row of pictures).
inline cv::Mat caption_band(const std::string& text, int width, double font = 0.5) {
  int baseline = 0;
  const int th = cv::getTextSize("Ag", cv::FONT_HERSHEY_SIMPLEX, font, 1, &baseline).height + baseline;
  cv::Mat out(th + 12, width, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::putText(out, text, cv::Point(8, th + 4), cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(30, 30, 30), 1, cv::LINE_AA);
  return out;
}

/// The check sheet: the layers with their meshes, handles and joints (left),
/// the skinning weights (right), a legend of the layers under both. Layer l
/// has layer_colour(l) in both panels: its mesh lines on the left; on the
/// right its pixels, each handle a shade of that colour, blended by weight.
inline cv::Mat draw_puppet_check(const Puppet& puppet) {
  const int W = puppet.width, H = puppet.height;
  const int zoom = std::max(1, std::min(3, 800 / std::max(W, H)));
  const Rendering ref = composite_reference(puppet);
  cv::Mat left = to_bgr_over_checker(ref.color, ref.alpha);
  cv::resize(left, left, cv::Size(W * zoom, H * zoom), 0, 0, cv::INTER_NEAREST);

  // Handle h of a layer with n handles: the layer colour from dark to light.
  auto handle_colour = [&](int l, int h) {
    const int n = puppet.layers[static_cast<std::size_t>(l)].handle_count();
    const double f = n <= 1 ? 1.0 : 0.55 + 0.75 * h / (n - 1);
    const cv::Scalar c = layer_colour(l);
    return cv::Scalar(std::min(255.0, c[0] * f), std::min(255.0, c[1] * f), std::min(255.0, c[2] * f));
  };
  cv::Mat right(H * zoom, W * zoom, CV_8UC3, cv::Scalar(40, 40, 40));
  for (int l : puppet.back_to_front()) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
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
                                     col += handle_colour(l, h) * w;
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
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    const cv::Scalar col = layer_colour(l);
    for (int f = 0; f < layer.mesh.face_count(); ++f) {
      const cv::Point a = px(layer.mesh.vertex(layer.mesh.F(f, 0))), b = px(layer.mesh.vertex(layer.mesh.F(f, 1))),
                      c = px(layer.mesh.vertex(layer.mesh.F(f, 2)));
      cv::line(left, a, b, col, 1, cv::LINE_AA);
      cv::line(left, b, c, col, 1, cv::LINE_AA);
      cv::line(left, c, a, col, 1, cv::LINE_AA);
    }
  }
  std::vector<cv::Rect> placed;  // name labels, so that none overlaps another
  const double font = 0.35 * zoom;
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    for (int h = 0; h < layer.handle_count(); ++h)
      for (cv::Mat* m : {&left, &right}) {
        cv::circle(*m, px(layer.handles[h]), 3 + zoom, cv::Scalar(0, 0, 0), cv::FILLED, cv::LINE_AA);
        cv::circle(*m, px(layer.handles[h]), 1 + zoom, handle_colour(l, h), cv::FILLED, cv::LINE_AA);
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
    // The layer's name at its opaque centroid, where it overlaps no other name
    // (the legend names every layer).
    Vec2d sum = Vec2d::Zero();
    int n = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        if (opaque(layer.alpha, x, y)) sum += Vec2d(x, y), ++n;
    if (n == 0) continue;
    int baseline = 0;
    const cv::Size ts = cv::getTextSize(layer.name, cv::FONT_HERSHEY_SIMPLEX, font, 3, &baseline);
    const cv::Point c = px(sum / n) - cv::Point(ts.width / 2, -ts.height / 2);
    const cv::Rect box(c.x - 1, c.y - ts.height - 1, ts.width + 2, ts.height + baseline + 2);
    bool free = true;
    for (const cv::Rect& r : placed) free = free && (r & box).area() == 0;
    if (!free) continue;
    placed.push_back(box);
    cv::putText(left, layer.name, c, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
    cv::putText(left, layer.name, c, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
  }
  cv::Mat panels, sheet;
  cv::hconcat(left, right, panels);
  std::vector<std::pair<cv::Scalar, std::string>> entries;
  for (int l = 0; l < puppet.layer_count(); ++l)
    entries.emplace_back(layer_colour(l), std::to_string(l + 1) + " " + puppet.layers[static_cast<std::size_t>(l)].name);
  cv::vconcat(std::vector<cv::Mat>{panels, legend(entries, panels.cols)}, sheet);
  return sheet;
}

}  // namespace lpuppet::cli
