#pragma once
/// @file nearest_pixel.hpp
/// The nearest marked pixel of every pixel of an image: a vector distance
/// transform by two raster passes over the 8 neighbours (Danielsson's
/// propagation), which keeps the source pixel and not only the distance.
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include "error.hpp"

namespace lpuppet {

/// Per pixel, the index (y·width + x) of a nearest marked pixel, −1 where no
/// pixel is marked. The propagation is exact but for rare configurations
/// where it settles on a pixel a few hundredths of a pixel farther than the
/// nearest (tests/core/nearest_pixel.cpp: none in 140,000 random pixels;
/// elsewhere 1 in 1.5 million, 0.04 px farther).
/// @param marked  width·height flags, row by row (non-zero: marked)
/// @return        width·height indices
inline std::vector<int> nearest_marked_pixel(const std::vector<std::uint8_t>& marked, int width, int height) {
  if (width < 0 || height < 0 || static_cast<std::size_t>(width) * static_cast<std::size_t>(height) != marked.size())
    throw Error("", "nearest_marked_pixel: the flags are not width by height");
  if (static_cast<long long>(width) * height > std::numeric_limits<int>::max())
    throw Error("", "nearest_marked_pixel: the image has too many pixels for int indices");
  const std::size_t n = marked.size();
  std::vector<int> source(n, -1);
  std::vector<long long> d2(n, std::numeric_limits<long long>::max());
  for (std::size_t i = 0; i < n; ++i)
    if (marked[i]) source[i] = static_cast<int>(i), d2[i] = 0;
  // Takes the neighbour j's source for pixel (x, y) where it is nearer.
  auto relax = [&](int x, int y, int j) {
    const int s = source[static_cast<std::size_t>(j)];
    if (s < 0) return;
    const long long dx = s % width - x, dy = s / width - y, d = dx * dx + dy * dy;
    const std::size_t i = static_cast<std::size_t>(y) * width + x;
    if (d < d2[i]) d2[i] = d, source[i] = s;
  };
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const int i = y * width + x;
      if (y > 0) {
        if (x > 0) relax(x, y, i - width - 1);
        relax(x, y, i - width);
        if (x + 1 < width) relax(x, y, i - width + 1);
      }
      if (x > 0) relax(x, y, i - 1);
    }
    for (int x = width - 2; x >= 0; --x) relax(x, y, y * width + x + 1);
  }
  for (int y = height - 1; y >= 0; --y) {
    for (int x = width - 1; x >= 0; --x) {
      const int i = y * width + x;
      if (y + 1 < height) {
        if (x + 1 < width) relax(x, y, i + width + 1);
        relax(x, y, i + width);
        if (x > 0) relax(x, y, i + width - 1);
      }
      if (x + 1 < width) relax(x, y, i + 1);
    }
    for (int x = 1; x < width; ++x) relax(x, y, y * width + x - 1);
  }
  return source;
}

}  // namespace lpuppet
