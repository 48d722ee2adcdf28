#include <doctest/doctest.h>

#include <lpuppet/core/image.hpp>

using namespace lpuppet;

TEST_CASE("sample_bilinear is exact at pixel centres and linear between them") {
  ImageF img(4, 3, 2);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x) {
      img(x, y, 0) = static_cast<float>(2 * x + 3 * y);  // affine
      img(x, y, 1) = static_cast<float>(x * y);          // bilinear
    }
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x) {
      double v[2];
      sample_bilinear<double>(img, double(x), double(y), v);
      CHECK(v[0] == doctest::Approx(2 * x + 3 * y));
      CHECK(v[1] == doctest::Approx(x * y));
    }
  for (double y : {0.0, 0.25, 1.5, 1.99})
    for (double x : {0.0, 0.3, 1.7, 2.9}) {
      double v[2];
      sample_bilinear<double>(img, x, y, v);
      CHECK(v[0] == doctest::Approx(2 * x + 3 * y).epsilon(1e-12));
      CHECK(v[1] == doctest::Approx(x * y).epsilon(1e-12));
    }
}

TEST_CASE("sample_bilinear clamps to the border and works for float") {
  ImageF img(3, 3, 1);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 3; ++x) img(x, y) = static_cast<float>(x + 10 * y);
  double v;
  sample_bilinear<double>(img, -5.0, 1.0, &v);
  CHECK(v == doctest::Approx(10.0));
  sample_bilinear<double>(img, 7.0, 9.0, &v);
  CHECK(v == doctest::Approx(22.0));
  sample_bilinear<double>(img, 2.0, 2.0, &v);  // last pixel centre, exactly
  CHECK(v == doctest::Approx(22.0));
  float f;
  sample_bilinear<float>(img, 0.5f, 0.5f, &f);
  CHECK(f == doctest::Approx(5.5f));
}

TEST_CASE("Image indexing is row-major with interleaved channels") {
  Image<int> img(5, 2, 3, 7);
  CHECK(img.data.size() == 30);
  img(4, 1, 2) = 42;
  CHECK(img.data.back() == 42);
  CHECK(img.contains(4, 1));
  CHECK_FALSE(img.contains(5, 1));
  CHECK_FALSE(img.contains(0, -1));
  CHECK(Image<int>().empty());
}

TEST_CASE("mask_centroid: the mean of the opaque pixels, with a step and a count") {
  Mask m(10, 8, 1, 0);
  CHECK(mask_centroid(m).isZero());
  CHECK(mask_centroid(m, Vec2d(4.5, 3.5)) == Vec2d(4.5, 3.5));  // none opaque: the fallback
  for (int y = 2; y <= 5; ++y)
    for (int x = 1; x <= 6; ++x) m(x, y) = 200;  // a 6 x 4 block centred on (3.5, 3.5)
  m(9, 0) = 127;                                 // below the opacity threshold
  double n = 0;
  const Vec2d c = mask_centroid(m, Vec2d::Zero(), 1, &n);
  CHECK(n == 24);
  CHECK(c.x() == doctest::Approx(3.5));
  CHECK(c.y() == doctest::Approx(3.5));
  // Every 2nd row and column: x in {2, 4, 6}, y in {2, 4}.
  const Vec2d s = mask_centroid(m, Vec2d::Zero(), 2, &n);
  CHECK(n == 6);
  CHECK(s.x() == doctest::Approx(4.0));
  CHECK(s.y() == doctest::Approx(3.0));
}
