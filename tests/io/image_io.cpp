// Tests of io/image_io.hpp: PNG reading (alpha, grey, 16-bit), writing
// (atomic), masks, lossless PFM, and the errors (docs/method.md §10: one line naming the file).
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <lpuppet/io/image_io.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>

namespace fs = std::filesystem;
using namespace lpuppet;

namespace {

fs::path image_tmp() {
  static const fs::path dir = [] {
    const fs::path d = fs::path(LPUPPET_TEST_TMP) / "image_io";
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

std::string path_of(const std::string& name) { return (image_tmp() / name).string(); }

void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

/// The message of the lpuppet::Error that f throws ("" and a failed check if none).
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  FAIL_CHECK("no lpuppet::Error thrown");
  return "";
}

bool has(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

/// No temporary file left in the test folder.
bool no_temporaries() {
  for (const auto& e : fs::directory_iterator(image_tmp()))
    if (has(e.path().filename().string(), ".tmp-")) return false;
  return true;
}

}  // namespace

TEST_CASE("image_io: RGBA PNG round trip is exact on 8-bit values") {
  std::mt19937 rng(7);
  ImageF rgb(13, 7, 3);
  Mask alpha(13, 7, 1);
  for (float& v : rgb.data) v = static_cast<float>(rng() % 256) / 255.0f;
  for (auto& a : alpha.data) a = static_cast<std::uint8_t>(rng() % 256);
  const std::string p = path_of("rgba.png");
  write_rgba_png(p, rgb, alpha);
  ImageF rgb2;
  Mask alpha2;
  read_rgba(p, rgb2, alpha2);
  CHECK(rgb2.width == 13);
  CHECK(rgb2.height == 7);
  CHECK(rgb2.channels == 3);
  CHECK(alpha2.channels == 1);
  CHECK(rgb2.data == rgb.data);
  CHECK(alpha2.data == alpha.data);
  CHECK(read_mask(p).data == alpha.data);  // the alpha of an RGBA file
  CHECK(read_rgb(p).data == rgb.data);
  CHECK(no_temporaries());
}

TEST_CASE("image_io: channel order, no alpha, grey, 16-bit") {
  SUBCASE("BGR file without alpha: RGB order, alpha 255") {
    cv::Mat m(4, 5, CV_8UC3, cv::Scalar(0, 0, 255));  // red in OpenCV's BGR
    m.at<cv::Vec3b>(1, 2) = cv::Vec3b(255, 0, 0);      // blue at x = 2, y = 1
    const std::string p = path_of("bgr.png");
    REQUIRE(cv::imwrite(p, m));
    ImageF rgb;
    Mask alpha;
    read_rgba(p, rgb, alpha);
    CHECK(rgb(0, 0, 0) == 1.0f);
    CHECK(rgb(0, 0, 2) == 0.0f);
    CHECK(rgb(2, 1, 0) == 0.0f);
    CHECK(rgb(2, 1, 2) == 1.0f);
    for (auto a : alpha.data) CHECK(a == 255);
  }
  SUBCASE("grey file: expanded to RGB; as a mask thresholded at 128") {
    cv::Mat m(3, 3, CV_8UC1, cv::Scalar(127));
    m.at<std::uint8_t>(1, 1) = 128;
    m.at<std::uint8_t>(2, 0) = 40;
    const std::string p = path_of("grey.png");
    REQUIRE(cv::imwrite(p, m));
    const ImageF rgb = read_rgb(p);
    CHECK(rgb.channels == 3);
    CHECK(rgb(0, 2, 0) == doctest::Approx(40.0 / 255));
    CHECK(rgb(0, 2, 1) == rgb(0, 2, 0));
    CHECK(rgb(0, 2, 2) == rgb(0, 2, 0));
    const Mask mask = read_mask(p);
    CHECK(mask.channels == 1);
    CHECK(mask(1, 1) == 255);
    CHECK(mask(0, 0) == 0);
    CHECK(mask(0, 2) == 0);
  }
  SUBCASE("16-bit RGBA: scaled to [0, 1] and alpha to 8 bits") {
    cv::Mat m(2, 2, CV_16UC4, cv::Scalar(65535, 32768, 0, 65535));
    m.at<cv::Vec<std::uint16_t, 4>>(0, 1) = cv::Vec<std::uint16_t, 4>(0, 0, 0, 32896);  // 128 * 257
    const std::string p = path_of("deep.png");
    REQUIRE(cv::imwrite(p, m));
    ImageF rgb;
    Mask alpha;
    read_rgba(p, rgb, alpha);
    CHECK(rgb(0, 0, 0) == 0.0f);
    CHECK(rgb(0, 0, 1) == doctest::Approx(32768.0 / 65535));
    CHECK(rgb(0, 0, 2) == 1.0f);
    CHECK(alpha(0, 0) == 255);
    CHECK(alpha(1, 0) == 128);
  }
}

TEST_CASE("image_io: RGB and mask PNGs") {
  ImageF rgb(6, 4, 3, 0.0f);
  rgb(5, 3, 1) = 1.0f;
  rgb(0, 0, 0) = 2.0f;                                       // clamped
  rgb(1, 0, 0) = std::numeric_limits<float>::quiet_NaN();  // NaN written as 0
  const std::string p = path_of("rgb.png");
  write_rgb_png(p, rgb);
  const cv::Mat back = cv::imread(p, cv::IMREAD_UNCHANGED);
  REQUIRE(back.type() == CV_8UC3);
  CHECK(back.at<cv::Vec3b>(3, 5) == cv::Vec3b(0, 255, 0));
  CHECK(back.at<cv::Vec3b>(0, 0) == cv::Vec3b(0, 0, 255));
  CHECK(back.at<cv::Vec3b>(0, 1) == cv::Vec3b(0, 0, 0));

  Mask mask(6, 4, 1, 0);
  mask(2, 1) = 255;
  mask(3, 1) = 200;
  const std::string pm = path_of("mask.png");
  write_mask_png(pm, mask);
  const cv::Mat mb = cv::imread(pm, cv::IMREAD_UNCHANGED);
  REQUIRE(mb.type() == CV_8UC1);
  CHECK(mb.at<std::uint8_t>(1, 3) == 200);
  const Mask m2 = read_mask(pm);
  CHECK(m2(2, 1) == 255);
  CHECK(m2(3, 1) == 255);  // a grey mask is thresholded
  CHECK(m2(0, 0) == 0);
}

TEST_CASE("image_io: to_cv / from_cv keep values and channel order") {
  ImageF img(3, 2, 3);
  for (std::size_t i = 0; i < img.data.size(); ++i) img.data[i] = static_cast<float>(i);
  const cv::Mat m = to_cv(img);
  CHECK(m.type() == CV_32FC3);
  CHECK(m.at<cv::Vec3f>(1, 2)[0] == img(2, 1, 0));
  CHECK(from_cv<float>(m).data == img.data);
  Mask mask(2, 2, 1, 9);
  CHECK(to_cv(mask).type() == CV_8UC1);
  CHECK(from_cv<std::uint8_t>(to_cv(mask)).data == mask.data);
  CHECK(from_cv<float>(to_cv(mask)).data[0] == 9.0f);
}

TEST_CASE("image_io: PFM is lossless, bottom-to-top, little-endian") {
  SUBCASE("3 channels with special values") {
    ImageF img(5, 3, 3);
    std::mt19937 rng(3);
    std::uniform_real_distribution<float> u(-1e6f, 1e6f);
    for (float& v : img.data) v = u(rng);
    img.data[0] = std::numeric_limits<float>::infinity();
    img.data[1] = -std::numeric_limits<float>::infinity();
    img.data[2] = std::numeric_limits<float>::quiet_NaN();
    img.data[3] = std::numeric_limits<float>::denorm_min();
    img.data[4] = -0.0f;
    const std::string p = path_of("c3.pfm");
    write_pfm(p, img);
    const ImageF back = read_pfm(p);
    REQUIRE(back.width == 5);
    REQUIRE(back.height == 3);
    REQUIRE(back.channels == 3);
    CHECK(std::memcmp(back.data.data(), img.data.data(), img.data.size() * sizeof(float)) == 0);
    CHECK(no_temporaries());
  }
  SUBCASE("1 channel: header and row order") {
    ImageF img(2, 2, 1);
    img(0, 0) = 1.0f;  // top left
    img(1, 0) = 2.0f;
    img(0, 1) = 3.0f;  // bottom left: first in the file
    img(1, 1) = 4.0f;
    const std::string p = path_of("c1.pfm");
    write_pfm(p, img);
    const std::string bytes = read_bytes(p);
    REQUIRE(bytes.size() == std::string("Pf\n2 2\n-1\n").size() + 16);
    CHECK(bytes.compare(0, 10, "Pf\n2 2\n-1\n") == 0);
    float first;
    std::memcpy(&first, bytes.data() + 10, 4);  // test machines are little-endian
    CHECK(first == 3.0f);
    CHECK(read_pfm(p).data == img.data);
  }
  SUBCASE("big-endian file") {
    std::string bytes = "Pf\n1 1\n1.0\n";
    const float v = 0.25f;
    char b[4];
    std::memcpy(b, &v, 4);
    bytes += std::string{b[3], b[2], b[1], b[0]};
    const std::string p = path_of("be.pfm");
    write_bytes(p, bytes);
    CHECK(read_pfm(p)(0, 0) == 0.25f);
  }
}

TEST_CASE("image_io: errors name the file and the problem") {
  SUBCASE("file not found") {
    const std::string p = path_of("missing.png");
    const std::string m = error_of([&] { read_rgb(p); });
    CHECK(has(m, p));
    CHECK(has(m, "file not found"));
    CHECK(has(error_of([&] { read_pfm(p); }), "file not found"));
    CHECK(has(error_of([&] { read_mask(p); }), "file not found"));
  }
  SUBCASE("a folder is not a file") {
    CHECK(has(error_of([&] { read_rgb(image_tmp().string()); }), "is a folder"));
  }
  SUBCASE("not an image") {
    const std::string p = path_of("text.png");
    write_bytes(p, "hello, I am not a PNG\n");
    const std::string m = error_of([&] { read_rgb(p); });
    CHECK(has(m, p));
    CHECK(has(m, "not an image (cannot be decoded)"));
    const std::string e = path_of("empty.png");
    write_bytes(e, "");
    CHECK(has(error_of([&] { read_rgb(e); }), "not an image"));
  }
  SUBCASE("truncated PNG") {
    ImageF rgb(64, 64, 3, 0.5f);
    Mask a(64, 64, 1, 255);
    const std::string good = path_of("whole.png");
    write_rgba_png(good, rgb, a);
    const std::string bytes = read_bytes(good);
    const std::string p = path_of("half.png");
    write_bytes(p, bytes.substr(0, 40));
    const std::string m = error_of([&] { read_rgb(p); });
    CHECK(has(m, p));
    CHECK(has(m, "not an image"));
  }
  SUBCASE("PNG header with an absurd size") {
    ImageF rgb(4, 4, 3, 0.5f);
    Mask a(4, 4, 1, 255);
    const std::string good = path_of("small.png");
    write_rgba_png(good, rgb, a);
    std::string bytes = read_bytes(good);
    bytes[16] = bytes[20] = '\x7f';  // IHDR width and height about 2^31
    const std::string p = path_of("huge.png");
    write_bytes(p, bytes);
    CHECK(has(error_of([&] { read_rgb(p); }), "image too large"));
  }
  SUBCASE("truncated or malformed PFM") {
    ImageF img(4, 4, 3, 1.0f);
    const std::string good = path_of("good.pfm");
    write_pfm(good, img);
    const std::string bytes = read_bytes(good);
    const std::string p = path_of("trunc.pfm");
    write_bytes(p, bytes.substr(0, bytes.size() - 5));
    std::string m = error_of([&] { read_pfm(p); });
    CHECK(has(m, p));
    CHECK(has(m, "truncated PFM"));
    write_bytes(p, "PF\n4 ");
    CHECK(has(error_of([&] { read_pfm(p); }), "truncated PFM"));
    write_bytes(p, "P6\n4 4\n255\n");
    CHECK(has(error_of([&] { read_pfm(p); }), "not a PFM file"));
    write_bytes(p, "PF\n-4 4\n-1\n");
    CHECK(has(error_of([&] { read_pfm(p); }), "bad width"));
    write_bytes(p, "PF\n4 4\nabc\n");
    CHECK(has(error_of([&] { read_pfm(p); }), "bad scale"));
    write_bytes(p, "PF\n99999 99999\n-1\n");
    CHECK(has(error_of([&] { read_pfm(p); }), "image too large"));
  }
  SUBCASE("cannot write; nothing left behind") {
    const std::string p = (image_tmp() / "no_such_folder" / "x.png").string();
    ImageF rgb(2, 2, 3, 0.0f);
    Mask a(2, 2, 1, 0);
    const std::string m = error_of([&] { write_rgba_png(p, rgb, a); });
    CHECK(has(m, p));
    CHECK(has(m, "cannot write"));
    CHECK(has(error_of([&] { write_pfm(p, rgb); }), "cannot write"));
    CHECK(has(error_of([&] { write_rgba_png(path_of("x.png"), rgb, Mask(3, 2, 1)); }), "cannot write"));
    CHECK(has(error_of([&] { write_rgb_png(path_of("x.png"), ImageF()); }), "cannot write an empty image"));
    CHECK(has(error_of([&] { write_pfm(path_of("x.pfm"), ImageF(2, 2, 2)); }), "2 channels"));
    CHECK(has(error_of([&] { write_mask_png(image_tmp().string(), a); }), "cannot write"));
    CHECK(!fs::exists(path_of("x.png")));
    CHECK(no_temporaries());
  }
  SUBCASE("writing replaces an existing file") {
    const std::string p = path_of("replace.png");
    write_bytes(p, "old");
    write_mask_png(p, Mask(3, 3, 1, 255));
    CHECK(read_mask(p)(2, 2) == 255);
    CHECK(no_temporaries());
  }
}
