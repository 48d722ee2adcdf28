#pragma once
/// @file filter.hpp
/// Separable Gaussian blur of an image (all channels), border clamped.
#include <algorithm>
#include <cmath>
#include <vector>

#include "image.hpp"

namespace lpuppet {

/// @param sigma  standard deviation in pixels (≤ 0: a copy)
inline ImageF gaussian_blur(const ImageF& in, double sigma) {
  if (sigma <= 0 || in.empty()) return in;
  const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
  std::vector<float> k(2 * r + 1);
  double sum = 0;
  for (int i = -r; i <= r; ++i) sum += k[i + r] = static_cast<float>(std::exp(-0.5 * i * i / (sigma * sigma)));
  for (float& v : k) v = static_cast<float>(v / sum);
  ImageF tmp(in.width, in.height, in.channels), out(in.width, in.height, in.channels);
  for (int y = 0; y < in.height; ++y)
    for (int x = 0; x < in.width; ++x)
      for (int c = 0; c < in.channels; ++c) {
        float s = 0;
        for (int i = -r; i <= r; ++i) s += k[i + r] * in(std::clamp(x + i, 0, in.width - 1), y, c);
        tmp(x, y, c) = s;
      }
  for (int y = 0; y < in.height; ++y)
    for (int x = 0; x < in.width; ++x)
      for (int c = 0; c < in.channels; ++c) {
        float s = 0;
        for (int i = -r; i <= r; ++i) s += k[i + r] * tmp(x, std::clamp(y + i, 0, in.height - 1), c);
        out(x, y, c) = s;
      }
  return out;
}

}  // namespace lpuppet
