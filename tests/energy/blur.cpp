// Tests of energy/blur.hpp: the Gaussian blur of the colour term's pyramid
// against a direct sum of the sampled Gaussian with the border replicated.
#include <doctest/doctest.h>

#include <cmath>
#include <lpuppet/energy/blur.hpp>
#include <random>

using namespace lpuppet;

namespace {

/// The blur at (x, y, c) by the definition: weights exp(−d²/2σ²) over |d| ≤ r
/// per axis, normalised, indices clamped to the image.
double direct(const ImageF& in, double sigma, int x, int y, int c) {
  const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
  double sum = 0, wsum = 0;
  for (int dy = -r; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx) {
      const double w = std::exp(-(dx * dx + dy * dy) / (2 * sigma * sigma));
      const int xx = std::clamp(x + dx, 0, in.width - 1), yy = std::clamp(y + dy, 0, in.height - 1);
      sum += w * in(xx, yy, c);
      wsum += w;
    }
  return sum / wsum;
}

}  // namespace

TEST_CASE("gaussian_blur: equals the direct sum, border replicated, every channel") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (const double sigma : {0.7, 1.5, 3.0}) {
    ImageF img(23, 17, 3);
    for (float& v : img.data) v = u(rng);
    const ImageF b = gaussian_blur(img, sigma);
    REQUIRE(b.width == img.width);
    REQUIRE(b.height == img.height);
    REQUIRE(b.channels == 3);
    double worst = 0;
    for (int y = 0; y < img.height; ++y)
      for (int x = 0; x < img.width; ++x)
        for (int c = 0; c < 3; ++c) worst = std::max(worst, std::abs(b(x, y, c) - direct(img, sigma, x, y, c)));
    INFO("sigma " << sigma);
    CHECK(worst < 1e-5);
  }
}

TEST_CASE("gaussian_blur: a constant image stays constant; sigma <= 0 is a copy") {
  ImageF img(9, 12, 1, 0.25f);
  const ImageF b = gaussian_blur(img, 2.0);
  for (float v : b.data) CHECK(v == doctest::Approx(0.25f).epsilon(1e-6));
  img(4, 4) = 0.9f;
  CHECK(gaussian_blur(img, 0.0).data == img.data);
  CHECK(gaussian_blur(img, -1.0).data == img.data);
  CHECK(gaussian_blur(ImageF(), 1.0).empty());
}
