#pragma once
/// @file image_io.hpp
/// Images to and from files: PNG (or anything OpenCV decodes) as RGB floats in
/// [0, 1] plus 8-bit alpha (opaque where alpha >= 128, docs/method.md §2), 8-bit masks,
/// and lossless float PFM. Writes are atomic (temporary sibling + rename,
/// docs/method.md §10). Every failure throws lpuppet::Error(path, problem).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/image.hpp"
#include "file_util.hpp"

namespace lpuppet {

// ---- conversions to and from OpenCV -----------------------------------------

namespace io_detail {
template <class P>
struct CvDepth;
template <>
struct CvDepth<float> { static constexpr int value = CV_32F; };
template <>
struct CvDepth<double> { static constexpr int value = CV_64F; };
template <>
struct CvDepth<std::uint8_t> { static constexpr int value = CV_8U; };
template <>
struct CvDepth<std::uint16_t> { static constexpr int value = CV_16U; };
template <>
struct CvDepth<int> { static constexpr int value = CV_32S; };

/// 8-bit value of a colour in [0, 1]: rounded, clamped; NaN gives 0.
inline std::uint8_t to_byte(float v) {
  if (!(v > 0.0f)) return 0;
  if (v >= 1.0f) return 255;
  return static_cast<std::uint8_t>(std::lround(static_cast<double>(v) * 255.0));
}
}  // namespace io_detail

/// A copy of `img` as a cv::Mat of the same depth and channel count.
/// The channel order is kept as it is (RGB stays RGB; OpenCV's imgcodecs want BGR).
template <class P>
cv::Mat to_cv(const Image<P>& img) {
  if (img.empty()) return cv::Mat();
  cv::Mat m(img.height, img.width, CV_MAKETYPE(io_detail::CvDepth<P>::value, img.channels));
  for (int y = 0; y < img.height; ++y)
    std::memcpy(m.ptr(y), img.pixel(0, y), sizeof(P) * static_cast<std::size_t>(img.width) * img.channels);
  return m;
}

/// A copy of a cv::Mat as an Image<P>; values are converted without scaling
/// when the depth differs. The channel order is kept as it is.
template <class P>
Image<P> from_cv(const cv::Mat& mat) {
  if (mat.empty()) return Image<P>();
  cv::Mat m = mat;
  if (m.depth() != io_detail::CvDepth<P>::value) mat.convertTo(m, io_detail::CvDepth<P>::value);
  Image<P> img(m.cols, m.rows, m.channels());
  for (int y = 0; y < img.height; ++y)
    std::memcpy(img.pixel(0, y), m.ptr(y), sizeof(P) * static_cast<std::size_t>(img.width) * img.channels);
  return img;
}

// ---- decoding ----------------------------------------------------------------

namespace io_detail {

constexpr std::uintmax_t kMaxImageFileBytes = std::uintmax_t(1) << 30;  ///< 1 GiB
constexpr std::uint64_t kMaxImagePixels = std::uint64_t(1) << 28;      ///< 16384 x 16384

/// The width and height a PNG's header gives (0, 0 when `bytes` does not start as a PNG).
inline std::pair<std::uint64_t, std::uint64_t> png_header_size(const std::string& bytes) {
  static const unsigned char sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (bytes.size() < 24 || std::memcmp(bytes.data(), sig, 8) != 0) return {0, 0};
  auto be32 = [&](std::size_t at) {
    return (std::uint32_t(static_cast<unsigned char>(bytes[at])) << 24) |
           (std::uint32_t(static_cast<unsigned char>(bytes[at + 1])) << 16) |
           (std::uint32_t(static_cast<unsigned char>(bytes[at + 2])) << 8) |
           std::uint32_t(static_cast<unsigned char>(bytes[at + 3]));
  };
  return {be32(16), be32(20)};
}

/// For a PNG, refuse absurd sizes from the header before decoding.
inline void check_png_header(const std::string& bytes, const std::string& path) {
  const auto [w, h] = png_header_size(bytes);
  if (w * h > kMaxImagePixels)
    throw Error(path, "image too large (" + std::to_string(w) + "x" + std::to_string(h) + " pixels)");
}

/// The decoded image as OpenCV gives it (IMREAD_UNCHANGED: BGR(A) or grey, 8/16-bit or float).
inline cv::Mat decode_image(const std::string& path) {
  const std::string bytes = read_file(path, kMaxImageFileBytes);
  if (bytes.empty()) throw Error(path, "not an image (empty file)");
  check_png_header(bytes, path);
  cv::Mat m;
  try {
    const cv::Mat buf(1, static_cast<int>(bytes.size()), CV_8U, const_cast<char*>(bytes.data()));
    m = cv::imdecode(buf, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception&) {
    m = cv::Mat();
  }
  if (m.empty() || m.dims != 2) throw Error(path, "not an image (cannot be decoded)");
  if (static_cast<std::uint64_t>(m.cols) * static_cast<std::uint64_t>(m.rows) > kMaxImagePixels)
    throw Error(path, "image too large (" + std::to_string(m.cols) + "x" + std::to_string(m.rows) + " pixels)");
  return m;
}

/// What an image file holds, as floats in [0, 1]: RGB, and alpha when the file has one.
struct Decoded {
  ImageF rgb;       ///< 3 channels
  ImageF alpha;     ///< 1 channel, empty when the file has no alpha
};

inline Decoded decode_rgba(const std::string& path) {
  const cv::Mat m = decode_image(path);
  const int nc = m.channels();
  if (nc < 1 || nc > 4) throw Error(path, "not an image (" + std::to_string(nc) + " channels)");
  // Sample k of an 8-bit image is k / 255.0f exactly (and v / 65535.0f for
  // 16-bit), so that writing 8 bits and reading back is lossless.
  float lut[256];
  for (int k = 0; k < 256; ++k) lut[k] = static_cast<float>(k) / 255.0f;
  const int depth = m.depth();
  if (depth != CV_8U && depth != CV_16U && depth != CV_32F && depth != CV_64F)
    throw Error(path, "not an image (unsupported pixel format)");
  auto value = [&](const cv::Mat& mat, int y, int i) -> float {
    switch (depth) {
      case CV_8U: return lut[mat.ptr<std::uint8_t>(y)[i]];
      case CV_16U: return static_cast<float>(mat.ptr<std::uint16_t>(y)[i]) / 65535.0f;
      default: {  // float images: clamped to [0, 1], NaN to 0
        const double v = depth == CV_32F ? static_cast<double>(mat.ptr<float>(y)[i]) : mat.ptr<double>(y)[i];
        return v > 0.0 ? static_cast<float>(std::min(v, 1.0)) : 0.0f;
      }
    }
  };
  Decoded out;
  out.rgb = ImageF(m.cols, m.rows, 3);
  const bool has_alpha = nc == 2 || nc == 4;
  if (has_alpha) out.alpha = ImageF(m.cols, m.rows, 1);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x) {
      const int i = x * nc;
      float* q = out.rgb.pixel(x, y);
      if (nc <= 2) {
        q[0] = q[1] = q[2] = value(m, y, i);  // grey expanded to RGB
      } else {
        q[0] = value(m, y, i + 2);  // OpenCV decodes BGR(A)
        q[1] = value(m, y, i + 1);
        q[2] = value(m, y, i);
      }
      if (has_alpha) out.alpha(x, y) = value(m, y, i + nc - 1);
    }
  return out;
}

inline Mask alpha_to_mask(const ImageF& a) {
  Mask m(a.width, a.height, 1);
  for (std::size_t i = 0; i < a.data.size(); ++i) m.data[i] = to_byte(a.data[i]);
  return m;
}

}  // namespace io_detail

/// The size a PNG file's header claims, read without decoding (0, 0 for a
/// file that is not a PNG). Throws Error when the file cannot be read.
inline std::pair<std::uint64_t, std::uint64_t> png_file_size(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return {0, 0};  // read_rgba names the problem
  std::string head(24, '\0');
  in.read(&head[0], 24);
  head.resize(static_cast<std::size_t>(std::max<std::streamsize>(0, in.gcount())));
  return io_detail::png_header_size(head);
}

/// Reads an image file as RGB in [0, 1] (3 channels) and 8-bit alpha.
/// An image without alpha gets alpha 255; grey is expanded to RGB; 16-bit is scaled.
inline void read_rgba(const std::string& path, ImageF& rgb, Mask& alpha) {
  io_detail::Decoded d = io_detail::decode_rgba(path);
  alpha = d.alpha.empty() ? Mask(d.rgb.width, d.rgb.height, 1, 255) : io_detail::alpha_to_mask(d.alpha);
  rgb = std::move(d.rgb);
}

/// Reads an image file as RGB in [0, 1] (3 channels); alpha is ignored.
inline ImageF read_rgb(const std::string& path) { return io_detail::decode_rgba(path).rgb; }

/// Reads a mask (1 channel, 0..255): the alpha channel if the file has one,
/// otherwise 255 where the grey value (luma of RGB) is at least 128, else 0.
inline Mask read_mask(const std::string& path) {
  const io_detail::Decoded d = io_detail::decode_rgba(path);
  if (!d.alpha.empty()) return io_detail::alpha_to_mask(d.alpha);
  Mask m(d.rgb.width, d.rgb.height, 1, 0);
  for (int y = 0; y < m.height; ++y)
    for (int x = 0; x < m.width; ++x) {
      const float* p = d.rgb.pixel(x, y);
      const float grey = 0.299f * p[0] + 0.587f * p[1] + 0.114f * p[2];
      m(x, y) = io_detail::to_byte(grey) >= 128 ? 255 : 0;
    }
  return m;
}

// ---- encoding ----------------------------------------------------------------

namespace io_detail {

inline void check_writable_image(const std::string& path, int w, int h, int c, std::initializer_list<int> ok) {
  if (w <= 0 || h <= 0) throw Error(path, "cannot write an empty image");
  if (std::find(ok.begin(), ok.end(), c) == ok.end())
    throw Error(path, "cannot write an image with " + std::to_string(c) + " channels");
}

/// PNG bytes of an 8-bit BGR(A)/grey Mat. Errors name `path`.
inline std::string encode_png(const cv::Mat& m, const std::string& path) {
  std::vector<unsigned char> buf;
  bool ok = false;
  try {
    ok = cv::imencode(".png", m, buf);
  } catch (const cv::Exception&) {
    ok = false;
  }
  if (!ok) throw Error(path, "cannot write (PNG encoding failed)");
  return std::string(buf.begin(), buf.end());
}

/// 8-bit BGR (alpha == nullptr) or BGRA Mat of an RGB (or grey) image.
inline cv::Mat rgb_to_mat8(const ImageF& rgb, const Mask* alpha) {
  const int nc = alpha ? 4 : 3;
  cv::Mat m(rgb.height, rgb.width, CV_MAKETYPE(CV_8U, nc));
  for (int y = 0; y < rgb.height; ++y) {
    std::uint8_t* row = m.ptr<std::uint8_t>(y);
    for (int x = 0; x < rgb.width; ++x) {
      const float* p = rgb.pixel(x, y);
      std::uint8_t* q = row + static_cast<std::size_t>(x) * nc;
      if (rgb.channels == 1) {
        q[0] = q[1] = q[2] = to_byte(p[0]);
      } else {
        q[0] = to_byte(p[2]);
        q[1] = to_byte(p[1]);
        q[2] = to_byte(p[0]);
      }
      if (alpha) q[3] = (*alpha)(x, y);
    }
  }
  return m;
}

/// PNG bytes of RGB + alpha (the layer format of docs/method.md §10).
inline std::string encode_rgba_png(const std::string& path, const ImageF& rgb, const Mask& alpha) {
  check_writable_image(path, rgb.width, rgb.height, rgb.channels, {1, 3});
  if (alpha.width != rgb.width || alpha.height != rgb.height || alpha.channels != 1)
    throw Error(path, "cannot write: alpha is " + std::to_string(alpha.width) + "x" + std::to_string(alpha.height) +
                          "x" + std::to_string(alpha.channels) + " but the image is " + std::to_string(rgb.width) +
                          "x" + std::to_string(rgb.height) + "x1");
  return encode_png(rgb_to_mat8(rgb, &alpha), path);
}

}  // namespace io_detail

/// Writes an RGBA PNG: colours in [0, 1] rounded to 8 bits, alpha as given.
inline void write_rgba_png(const std::string& path, const ImageF& rgb, const Mask& alpha) {
  io_detail::write_file_atomic(path, io_detail::encode_rgba_png(path, rgb, alpha));
}

/// Writes an RGB PNG (a 1-channel image is written as grey RGB).
inline void write_rgb_png(const std::string& path, const ImageF& rgb) {
  io_detail::check_writable_image(path, rgb.width, rgb.height, rgb.channels, {1, 3});
  io_detail::write_file_atomic(path, io_detail::encode_png(io_detail::rgb_to_mat8(rgb, nullptr), path));
}

/// Writes a 1-channel 8-bit mask as a grey PNG.
inline void write_mask_png(const std::string& path, const Mask& mask) {
  io_detail::check_writable_image(path, mask.width, mask.height, mask.channels, {1});
  io_detail::write_file_atomic(path, io_detail::encode_png(to_cv(mask), path));
}

/// A label image as docs/method.md §10's STEM.labels.png: 8-bit, 0 background, k = 1 + the layer's index.
inline void write_labels_png(const std::string& path, const LabelImage& labels) {
  Mask m(labels.width, labels.height, 1, 0);
  for (std::size_t i = 0; i < labels.data.size(); ++i) {
    const int v = labels.data[i];
    if (v > 254) throw Error(path, "cannot write a label image with more than 255 layers");
    m.data[i] = static_cast<std::uint8_t>(v < 0 ? 0 : v + 1);
  }
  write_mask_png(path, m);
}

/// Reads a label image of docs/method.md §10 back: −1 background, else the layer index.
inline LabelImage read_labels_png(const std::string& path) {
  const cv::Mat raw = io_detail::decode_image(path);
  if (raw.channels() != 1 || raw.depth() != CV_8U) throw Error(path, "not an 8-bit single-channel label image");
  LabelImage out(raw.cols, raw.rows, 1, -1);
  for (int y = 0; y < raw.rows; ++y)
    for (int x = 0; x < raw.cols; ++x) out(x, y) = static_cast<int>(raw.at<std::uint8_t>(y, x)) - 1;
  return out;
}

// ---- PFM ---------------------------------------------------------------------

namespace io_detail {
inline bool host_little_endian() {
  const std::uint32_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}
inline bool pfm_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }
}  // namespace io_detail

/// Writes a 1- or 3-channel float image as little-endian PFM ("Pf"/"PF", scale
/// -1, rows bottom to top as the format wants): lossless, NaN and inf included.
inline void write_pfm(const std::string& path, const ImageF& img) {
  io_detail::check_writable_image(path, img.width, img.height, img.channels, {1, 3});
  std::string bytes = std::string(img.channels == 3 ? "PF" : "Pf") + "\n" + std::to_string(img.width) + " " +
                      std::to_string(img.height) + "\n-1\n";
  const std::size_t header = bytes.size();
  const std::size_t row = static_cast<std::size_t>(img.width) * img.channels;
  bytes.resize(header + row * img.height * 4);
  const bool swap = !io_detail::host_little_endian();
  char* out = &bytes[header];
  for (int y = img.height - 1; y >= 0; --y) {
    const float* p = img.pixel(0, y);
    for (std::size_t i = 0; i < row; ++i, out += 4) {
      std::memcpy(out, p + i, 4);
      if (swap) {
        std::swap(out[0], out[3]);
        std::swap(out[1], out[2]);
      }
    }
  }
  io_detail::write_file_atomic(path, bytes);
}

/// Reads a 1- or 3-channel PFM (either byte order; rows bottom to top).
inline ImageF read_pfm(const std::string& path) {
  const std::string bytes = io_detail::read_file(path, io_detail::kMaxImageFileBytes + 4096);
  std::size_t pos = 0;
  auto bad = [&](const std::string& what) { return Error(path, "not a PFM file (" + what + ")"); };
  // Tokens: "PF"/"Pf", width, height, scale, each separated by whitespace;
  // exactly one whitespace byte ends the header.
  auto token = [&](std::size_t max_len) {
    while (pos < bytes.size() && io_detail::pfm_space(bytes[pos])) ++pos;
    if (pos >= bytes.size()) throw Error(path, "truncated PFM (incomplete header)");
    const std::size_t start = pos;
    while (pos < bytes.size() && !io_detail::pfm_space(bytes[pos]) && pos - start <= max_len) ++pos;
    if (pos == start || pos - start > max_len) throw bad("bad header");
    return bytes.substr(start, pos - start);
  };
  if (bytes.size() < 2 || bytes[0] != 'P' || (bytes[1] != 'F' && bytes[1] != 'f')) throw bad("no PF/Pf signature");
  const int channels = bytes[1] == 'F' ? 3 : 1;
  pos = 2;
  if (pos >= bytes.size() || !io_detail::pfm_space(bytes[pos])) throw bad("bad header");
  auto dimension = [&](const char* what) {
    const std::string t = token(9);
    for (char c : t)
      if (c < '0' || c > '9') throw bad(std::string("bad ") + what);
    const long v = std::stol(t);
    if (v <= 0) throw bad(std::string("bad ") + what);
    return static_cast<int>(v);
  };
  const int w = dimension("width");
  const int h = dimension("height");
  const std::string st = token(64);
  char* end = nullptr;
  const double scale = std::strtod(st.c_str(), &end);
  if (end != st.c_str() + st.size() || !std::isfinite(scale) || scale == 0.0) throw bad("bad scale");
  if (pos >= bytes.size()) throw Error(path, "truncated PFM (no pixel data)");
  ++pos;  // the single whitespace byte after the scale
  const std::uint64_t need = static_cast<std::uint64_t>(w) * static_cast<std::uint64_t>(h) * channels * 4;
  if (static_cast<std::uint64_t>(w) * static_cast<std::uint64_t>(h) > io_detail::kMaxImagePixels)
    throw Error(path, "image too large (" + std::to_string(w) + "x" + std::to_string(h) + " pixels)");
  const std::uint64_t have = bytes.size() - pos;
  if (have < need)
    throw Error(path, "truncated PFM (" + std::to_string(w) + "x" + std::to_string(h) + "x" +
                          std::to_string(channels) + " needs " + std::to_string(need) + " bytes of pixel data, found " +
                          std::to_string(have) + ")");
  const bool file_little = scale < 0;
  const bool swap = file_little != io_detail::host_little_endian();
  ImageF img(w, h, channels);
  const std::size_t row = static_cast<std::size_t>(w) * channels;
  const char* in = bytes.data() + pos;
  for (int y = h - 1; y >= 0; --y) {
    float* p = img.pixel(0, y);
    for (std::size_t i = 0; i < row; ++i, in += 4) {
      char b[4] = {in[0], in[1], in[2], in[3]};
      if (swap) {
        std::swap(b[0], b[3]);
        std::swap(b[1], b[2]);
      }
      std::memcpy(p + i, b, 4);
    }
  }
  return img;
}

}  // namespace lpuppet
