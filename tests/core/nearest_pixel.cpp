#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/core/nearest_pixel.hpp>
#include <random>

using namespace lpuppet;

namespace {
long long squared_distance(int a, int b, int width) {
  const long long dx = a % width - b % width, dy = a / width - b / width;
  return dx * dx + dy * dy;
}
}  // namespace

TEST_CASE("nearest_marked_pixel against brute force on random images") {
  std::mt19937 rng(7);
  long pixels = 0, farther = 0;
  double worst = 0;
  for (int trial = 0; trial < 120; ++trial) {
    const int W = 1 + static_cast<int>(rng() % 70), H = 1 + static_cast<int>(rng() % 70);
    std::vector<std::uint8_t> marked(static_cast<std::size_t>(W * H), 0);
    // A few isolated points, or a blob and scattered points (trial % 3).
    const int points = 1 + static_cast<int>(rng() % 12);
    for (int k = 0; k < points; ++k) marked[rng() % marked.size()] = 1;
    if (trial % 3 == 0) {
      const int cx = static_cast<int>(rng() % W), cy = static_cast<int>(rng() % H), r = 1 + static_cast<int>(rng() % 9);
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x)
          if ((x - cx) * (x - cx) + (y - cy) * (y - cy) <= r * r) marked[static_cast<std::size_t>(y * W + x)] = 1;
    }
    const std::vector<int> nearest = nearest_marked_pixel(marked, W, H);
    REQUIRE(nearest.size() == marked.size());
    for (int i = 0; i < W * H; ++i) {
      long long best = -1;
      for (int j = 0; j < W * H; ++j)
        if (marked[static_cast<std::size_t>(j)] && (best < 0 || squared_distance(i, j, W) < best))
          best = squared_distance(i, j, W);
      const int s = nearest[static_cast<std::size_t>(i)];
      REQUIRE(s >= 0);
      REQUIRE(marked[static_cast<std::size_t>(s)]);
      if (marked[static_cast<std::size_t>(i)]) CHECK(s == i);  // a marked pixel is its own nearest
      const long long got = squared_distance(i, s, W);
      ++pixels;
      if (got != best) {
        ++farther;
        worst = std::max(worst, std::sqrt(double(got)) - std::sqrt(double(best)));
      }
    }
  }
  MESSAGE(farther << " of " << pixels << " pixels got a farther pixel than the nearest, by at most " << worst
                  << " px");
  CHECK(worst <= 0.15);
  CHECK(farther * 1000 <= pixels);  // the propagation is exact but for rare configurations
}

TEST_CASE("nearest_marked_pixel: nothing marked, one pixel, and bad sizes") {
  const std::vector<int> none = nearest_marked_pixel(std::vector<std::uint8_t>(12, 0), 4, 3);
  for (int s : none) CHECK(s == -1);
  std::vector<std::uint8_t> one(20, 0);
  one[13] = 1;  // (3, 2) of 5 × 4
  for (int s : nearest_marked_pixel(one, 5, 4)) CHECK(s == 13);
  CHECK(nearest_marked_pixel({}, 0, 0).empty());
  CHECK_THROWS_AS(nearest_marked_pixel(std::vector<std::uint8_t>(11, 0), 4, 3), Error);
  CHECK_THROWS_AS(nearest_marked_pixel(std::vector<std::uint8_t>(12, 0), -4, -3), Error);
}
