#pragma once
/// @file blur.hpp
/// Gaussian blur of an image (all channels), border clamped: the levels of
/// the colour term's coarse-to-fine pyramid (color.hpp, docs/method.md §3.2).
/// The only OpenCV image processing the energies use.
#include <algorithm>
#include <cmath>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "../core/image.hpp"

namespace lpuppet {

/// @param sigma  standard deviation in pixels (≤ 0: a copy)
inline ImageF gaussian_blur(const ImageF& in, double sigma) {
  if (sigma <= 0 || in.empty()) return in;
  ImageF out(in.width, in.height, in.channels);
  // OpenCV's separable filter on headers over our buffers (no copies); border replicated.
  const cv::Mat src(in.height, in.width, CV_32FC(in.channels), const_cast<float*>(in.data.data()));
  cv::Mat dst(out.height, out.width, CV_32FC(out.channels), out.data.data());
  const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
  cv::GaussianBlur(src, dst, cv::Size(2 * r + 1, 2 * r + 1), sigma, sigma, cv::BORDER_REPLICATE);
  return out;
}

}  // namespace lpuppet
