#pragma once
/// @file gif.hpp
/// Animated GIFs for a web page, with giflib (Debian libgif-dev; this is the
/// only lpuppet header that includes <gif_lib.h>, and it needs -lgif).
///
/// Writing. The frames are composited over a background colour (white by
/// default: antialiased outlines look right on a light page, where GIF's
/// one-bit transparency would leave a jagged fringe); optionally the pixels
/// with alpha < 128 stay transparent instead (docs/method.md §2's opaque test) and the
/// rest are composited over the background. All frames share one palette of
/// at most 256 colours, found by median cut over a 5-5-5-bit histogram of
/// every frame (weighted means, ties broken by order: the same frames give
/// the same bytes), without dithering: flat cartoon colours stay flat, and a
/// drawing of at most 255 colours in distinct 5-bit cells comes back exact.
/// Identical consecutive frames become one longer frame; an opaque GIF stores
/// each frame as the rectangle that changed. Delays are whole hundredths of a
/// second (the rounding spread so that the total time stays right), at least
/// 2 (browsers slow shorter ones down to 10). The file loops forever unless
/// told otherwise and is written atomically (docs/method.md §10).
///
/// Reading (read_gif) gives every frame composited as a viewer shows it, for
/// tests and tools. Every failure throws lpuppet::Error(path, problem).
#include <gif_lib.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/image.hpp"
#include "file_util.hpp"

namespace lpuppet {

struct GifOptions {
  std::array<std::uint8_t, 3> background = {255, 255, 255};  ///< RGB the frames are composited over
  bool transparent = false;  ///< pixels with alpha < 128 transparent (and the rest over the background)
  int loops = 0;             ///< times the animation plays; 0: forever
  int colours = 256;         ///< palette size, transparent entry included (2 to 256)

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    if (loops < 0 || loops > 65535) throw Error("loops", "must be from 0 (forever) to 65535");
    if (colours < 2 || colours > 256) throw Error("colours", "must be from 2 to 256");
  }
};

/// A decoded GIF: every frame as a viewer shows it.
struct GifAnimation {
  int width = 0, height = 0;
  std::vector<ImageF> frames;   ///< W by H by 3, RGB in [0, 1]
  std::vector<Mask> alpha;      ///< W by H, 0 where transparent, else 255
  std::vector<double> seconds;  ///< how long each frame shows
  int loops = 1;                ///< 0: forever (the NETSCAPE2.0 extension); 1 without it
};

namespace io_detail {

/// One 8-bit frame as the writer keeps it: RGB composited, plus the opaque flag.
struct GifFrame {
  std::vector<std::uint8_t> rgb;     ///< W·H·3
  std::vector<std::uint8_t> opaque;  ///< W·H, 1 where shown
  double seconds = 0;
};

inline int gif_cell(const std::uint8_t* c) { return (c[0] >> 3) << 10 | (c[1] >> 3) << 5 | (c[2] >> 3); }

/// Median cut over the occupied 5-5-5 cells: palette colours and, per cell, its palette index.
inline std::vector<std::array<std::uint8_t, 3>> median_cut(const std::vector<GifFrame>& frames, int colours,
                                                           std::vector<std::uint8_t>& cell_index) {
  constexpr int kCells = 1 << 15;
  std::vector<double> count(kCells, 0), sum(3 * kCells, 0);
  for (const GifFrame& f : frames)
    for (std::size_t i = 0; i < f.opaque.size(); ++i) {
      if (!f.opaque[i]) continue;
      const std::uint8_t* c = &f.rgb[3 * i];
      const int k = gif_cell(c);
      count[k] += 1;
      for (int ch = 0; ch < 3; ++ch) sum[3 * k + ch] += c[ch];
    }
  struct Cell {
    int index;
    double n;
    std::array<double, 3> mean;
  };
  std::vector<Cell> cells;
  for (int k = 0; k < kCells; ++k)
    if (count[k] > 0) cells.push_back({k, count[k], {sum[3 * k] / count[k], sum[3 * k + 1] / count[k], sum[3 * k + 2] / count[k]}});
  // A box: a range of `cells`, its squared error and the axis of its largest spread.
  struct Box {
    std::size_t lo, hi;
    double error = 0;
    int axis = 0;
  };
  auto measure = [&](Box& b) {
    double n = 0;
    std::array<double, 3> m{0, 0, 0}, v{0, 0, 0};
    for (std::size_t i = b.lo; i < b.hi; ++i) {
      n += cells[i].n;
      for (int a = 0; a < 3; ++a) m[a] += cells[i].n * cells[i].mean[a];
    }
    for (int a = 0; a < 3; ++a) m[a] /= n;
    for (std::size_t i = b.lo; i < b.hi; ++i)
      for (int a = 0; a < 3; ++a) v[a] += cells[i].n * (cells[i].mean[a] - m[a]) * (cells[i].mean[a] - m[a]);
    b.error = b.hi - b.lo > 1 ? v[0] + v[1] + v[2] : 0.0;
    b.axis = static_cast<int>(std::max_element(v.begin(), v.end()) - v.begin());
  };
  std::vector<Box> boxes;
  if (!cells.empty()) {
    boxes.push_back({0, cells.size()});
    measure(boxes[0]);
  }
  while (static_cast<int>(boxes.size()) < colours) {
    std::size_t pick = 0;
    for (std::size_t b = 1; b < boxes.size(); ++b)
      if (boxes[b].error > boxes[pick].error) pick = b;
    if (boxes.empty() || boxes[pick].error <= 0) break;
    Box b = boxes[pick];
    const int axis = b.axis;
    std::stable_sort(cells.begin() + static_cast<std::ptrdiff_t>(b.lo), cells.begin() + static_cast<std::ptrdiff_t>(b.hi),
                     [axis](const Cell& x, const Cell& y) { return x.mean[axis] < y.mean[axis]; });
    double total = 0, run = 0;
    for (std::size_t i = b.lo; i < b.hi; ++i) total += cells[i].n;
    std::size_t cut = b.lo + 1;
    for (std::size_t i = b.lo; i + 1 < b.hi; ++i) {
      run += cells[i].n;
      cut = i + 1;
      if (run >= 0.5 * total) break;
    }
    Box left{b.lo, cut}, right{cut, b.hi};
    measure(left);
    measure(right);
    boxes[pick] = left;
    boxes.push_back(right);
  }
  std::vector<std::array<std::uint8_t, 3>> palette;
  cell_index.assign(kCells, 0);
  for (const Box& b : boxes) {
    double n = 0;
    std::array<double, 3> m{0, 0, 0};
    for (std::size_t i = b.lo; i < b.hi; ++i) {
      n += cells[i].n;
      for (int a = 0; a < 3; ++a) m[a] += cells[i].n * cells[i].mean[a];
    }
    std::array<std::uint8_t, 3> c{};
    for (int a = 0; a < 3; ++a) c[a] = static_cast<std::uint8_t>(std::clamp(std::lround(m[a] / n), 0L, 255L));
    palette.push_back(c);
  }
  // Each occupied cell to its nearest palette colour (its own box's colour is not always the nearest).
  for (const Cell& cell : cells) {
    double best = 1e300;
    for (std::size_t p = 0; p < palette.size(); ++p) {
      double d = 0;
      for (int a = 0; a < 3; ++a) d += (cell.mean[a] - palette[p][a]) * (cell.mean[a] - palette[p][a]);
      if (d < best) best = d, cell_index[cell.index] = static_cast<std::uint8_t>(p);
    }
  }
  return palette;
}

inline std::string gif_error(int code) {
  const char* s = GifErrorString(code);
  return s ? s : "giflib error " + std::to_string(code);
}

struct GifFileCloser {
  void operator()(GifFileType* f) const {
    int err = 0;
    if (f) EGifCloseFile(f, &err);
  }
};
struct GifDecoderCloser {
  void operator()(GifFileType* f) const {
    int err = 0;
    if (f) DGifCloseFile(f, &err);
  }
};
struct GifMapDeleter {
  void operator()(ColorMapObject* m) const { GifFreeMapObject(m); }
};

inline int gif_append(GifFileType* f, const GifByteType* bytes, int n) {
  static_cast<std::string*>(f->UserData)->append(reinterpret_cast<const char*>(bytes), static_cast<std::size_t>(n));
  return n;
}

struct GifSource {
  const std::string* bytes;
  std::size_t at = 0;
};
inline int gif_read(GifFileType* f, GifByteType* out, int n) {
  GifSource* s = static_cast<GifSource*>(f->UserData);
  const std::size_t k = std::min(static_cast<std::size_t>(std::max(n, 0)), s->bytes->size() - s->at);
  std::memcpy(out, s->bytes->data() + s->at, k);
  s->at += k;
  return static_cast<int>(k);
}

}  // namespace io_detail

/// Collects frames, then writes them as one animated GIF (see the file comment).
class GifWriter {
 public:
  /// @param path  the .gif to write (nothing is written before write())
  /// @param width, height  the size of every frame
  GifWriter(std::string path, int width, int height, const GifOptions& options = {})
      : path_(std::move(path)), width_(width), height_(height), options_(options) {
    options.validate();
    if (width <= 0 || height <= 0 || width > 65535 || height > 65535)
      throw Error(path_, "cannot write a GIF of " + std::to_string(width) + "x" + std::to_string(height) + " pixels");
  }

  /// Adds a frame shown for `seconds` (> 0).
  /// @param rgb    W by H by 3, RGB in [0, 1]
  /// @param alpha  W by H, or empty for an opaque frame
  void add_frame(const ImageF& rgb, const Mask& alpha, double seconds) {
    if (rgb.width != width_ || rgb.height != height_ || rgb.channels != 3)
      throw Error(path_, "frame " + std::to_string(frames_.size()) + " is " + std::to_string(rgb.width) + "x" +
                             std::to_string(rgb.height) + "x" + std::to_string(rgb.channels) + ", the GIF is " +
                             std::to_string(width_) + "x" + std::to_string(height_) + "x3");
    if (!alpha.empty() && (alpha.width != width_ || alpha.height != height_ || alpha.channels != 1))
      throw Error(path_, "the alpha of frame " + std::to_string(frames_.size()) + " is not the GIF's size");
    if (!(std::isfinite(seconds) && seconds > 0 && seconds < 1e5))
      throw Error(path_, "frame " + std::to_string(frames_.size()) + ": its duration must be a positive number of seconds");
    io_detail::GifFrame f;
    const std::size_t n = static_cast<std::size_t>(width_) * height_;
    f.rgb.resize(3 * n);
    f.opaque.assign(n, 1);
    for (std::size_t i = 0; i < n; ++i) {
      const double a = alpha.empty() ? 1.0 : alpha.data[i] / 255.0;
      const bool shown = !options_.transparent || alpha.empty() || alpha.data[i] >= 128;
      f.opaque[i] = shown;
      for (int c = 0; c < 3; ++c) {
        const double v = std::clamp(static_cast<double>(rgb.data[3 * i + c]), 0.0, 1.0);
        const double mixed = shown ? a * 255.0 * v + (1 - a) * options_.background[static_cast<std::size_t>(c)] : 0.0;
        f.rgb[3 * i + c] = static_cast<std::uint8_t>(std::clamp(std::lround(mixed), 0L, 255L));
      }
    }
    if (!frames_.empty() && frames_.back().rgb == f.rgb && frames_.back().opaque == f.opaque) {
      frames_.back().seconds += seconds;  // the same picture: one longer frame
      return;
    }
    f.seconds = seconds;
    frames_.push_back(std::move(f));
  }

  int frame_count() const { return static_cast<int>(frames_.size()); }

  /// Quantises every frame with one palette and writes the file atomically.
  void write() const {
    using namespace io_detail;
    if (frames_.empty()) throw Error(path_, "cannot write a GIF without frames");
    const bool transparent = options_.transparent;
    const int colours = options_.colours - (transparent ? 1 : 0);
    std::vector<std::uint8_t> cell_index;
    const std::vector<std::array<std::uint8_t, 3>> palette = median_cut(frames_, colours, cell_index);
    const int used = static_cast<int>(palette.size()) + (transparent ? 1 : 0);
    int bits = 1;
    while ((1 << bits) < std::max(used, 2)) ++bits;
    std::vector<GifColorType> table(static_cast<std::size_t>(1) << bits, GifColorType{0, 0, 0});
    for (std::size_t p = 0; p < palette.size(); ++p) table[p] = GifColorType{palette[p][0], palette[p][1], palette[p][2]};
    const int clear = transparent ? static_cast<int>(palette.size()) : -1;
    if (transparent) {
      const auto& bg = options_.background;
      table[static_cast<std::size_t>(clear)] = GifColorType{bg[0], bg[1], bg[2]};
    }
    const std::unique_ptr<ColorMapObject, GifMapDeleter> map(GifMakeMapObject(1 << bits, table.data()));
    if (!map) throw Error(path_, "cannot write (out of memory)");

    std::string bytes;
    int err = 0;
    std::unique_ptr<GifFileType, GifFileCloser> gif(EGifOpen(&bytes, gif_append, &err));
    if (!gif) throw Error(path_, "cannot write (" + gif_error(err) + ")");
    auto check = [&](int status) {
      if (status != GIF_OK) throw Error(path_, "cannot write (" + gif_error(gif->Error) + ")");
    };
    EGifSetGifVersion(gif.get(), true);
    check(EGifPutScreenDesc(gif.get(), width_, height_, bits, transparent ? clear : 0, map.get()));
    if (options_.loops != 1) {  // NETSCAPE2.0: the number of repeats after the first play, 0 forever
      const int repeats = options_.loops == 0 ? 0 : options_.loops - 1;
      const GifByteType loop[3] = {1, static_cast<GifByteType>(repeats & 0xff), static_cast<GifByteType>(repeats >> 8)};
      check(EGifPutExtensionLeader(gif.get(), APPLICATION_EXT_FUNC_CODE));
      check(EGifPutExtensionBlock(gif.get(), 11, "NETSCAPE2.0"));
      check(EGifPutExtensionBlock(gif.get(), 3, loop));
      check(EGifPutExtensionTrailer(gif.get()));
    }
    const std::size_t n = static_cast<std::size_t>(width_) * height_;
    std::vector<GifPixelType> index(n), previous;
    double elapsed = 0;
    long shown_cs = 0;
    for (std::size_t f = 0; f < frames_.size(); ++f) {
      const GifFrame& fr = frames_[f];
      for (std::size_t i = 0; i < n; ++i)
        index[i] = fr.opaque[i] ? cell_index[gif_cell(&fr.rgb[3 * i])] : static_cast<GifPixelType>(clear);
      // The delay: the rounding spread over the frames, at least 2/100 s.
      elapsed += fr.seconds;
      const long delay = std::max(2L, std::lround(100.0 * elapsed) - shown_cs);
      shown_cs += delay;
      // The rectangle that changed (an opaque GIF keeps the previous frame under the next).
      int x0 = 0, y0 = 0, x1 = width_ - 1, y1 = height_ - 1;
      if (!transparent && !previous.empty()) {
        x0 = width_, y0 = height_, x1 = -1, y1 = -1;
        for (int y = 0; y < height_; ++y)
          for (int x = 0; x < width_; ++x) {
            const std::size_t i = static_cast<std::size_t>(y) * width_ + x;
            if (index[i] != previous[i]) x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x), y1 = std::max(y1, y);
          }
        if (x1 < 0) x0 = y0 = x1 = y1 = 0;  // same indices (different colours in one cell): one pixel
      }
      GraphicsControlBlock gcb;
      gcb.DisposalMode = transparent ? DISPOSE_BACKGROUND : DISPOSE_DO_NOT;
      gcb.UserInputFlag = false;
      gcb.DelayTime = static_cast<int>(std::min(delay, 65535L));
      gcb.TransparentColor = transparent ? clear : NO_TRANSPARENT_COLOR;
      GifByteType ext[4];
      const std::size_t len = EGifGCBToExtension(&gcb, ext);
      check(EGifPutExtension(gif.get(), GRAPHICS_EXT_FUNC_CODE, static_cast<int>(len), ext));
      check(EGifPutImageDesc(gif.get(), x0, y0, x1 - x0 + 1, y1 - y0 + 1, false, nullptr));
      for (int y = y0; y <= y1; ++y)
        check(EGifPutLine(gif.get(), &index[static_cast<std::size_t>(y) * width_ + x0], x1 - x0 + 1));
      previous = index;
    }
    GifFileType* raw = gif.release();
    if (EGifCloseFile(raw, &err) != GIF_OK) throw Error(path_, "cannot write (" + gif_error(err) + ")");
    write_file_atomic(path_, bytes);
  }

 private:
  std::string path_;
  int width_, height_;
  GifOptions options_;
  std::vector<io_detail::GifFrame> frames_;
};

/// Writes frames as an animated GIF (GifWriter in one call).
/// @param frames   each W by H by 3, RGB in [0, 1]
/// @param alpha    empty (opaque frames) or one W by H mask per frame
/// @param seconds  per frame, how long it shows (> 0)
inline void write_gif(const std::string& path, const std::vector<ImageF>& frames, const std::vector<Mask>& alpha,
                      const std::vector<double>& seconds, const GifOptions& options = {}) {
  if (frames.empty()) throw Error(path, "cannot write a GIF without frames");
  if (seconds.size() != frames.size() || (!alpha.empty() && alpha.size() != frames.size()))
    throw Error(path, "cannot write: " + std::to_string(frames.size()) + " frames, " + std::to_string(alpha.size()) +
                          " alphas and " + std::to_string(seconds.size()) + " durations");
  GifWriter w(path, frames[0].width, frames[0].height, options);
  for (std::size_t i = 0; i < frames.size(); ++i) w.add_frame(frames[i], alpha.empty() ? Mask() : alpha[i], seconds[i]);
  w.write();
}

/// Reads a GIF: every frame composited as a viewer shows it (disposal modes
/// applied, the canvas transparent where nothing was drawn).
inline GifAnimation read_gif(const std::string& path) {
  using namespace io_detail;
  const std::string bytes = read_file(path, std::uintmax_t(1) << 30);
  if (bytes.size() < 6 || (bytes.compare(0, 6, "GIF87a") != 0 && bytes.compare(0, 6, "GIF89a") != 0))
    throw Error(path, "not a GIF file");
  GifSource src{&bytes, 0};
  int err = 0;
  std::unique_ptr<GifFileType, GifDecoderCloser> gif(DGifOpen(&src, gif_read, &err));
  if (!gif) throw Error(path, "not a GIF file (" + gif_error(err) + ")");
  const int W = gif->SWidth, H = gif->SHeight;
  if (W <= 0 || H <= 0 || static_cast<std::uint64_t>(W) * static_cast<std::uint64_t>(H) > (std::uint64_t(1) << 28))
    throw Error(path, "not a usable GIF (" + std::to_string(W) + "x" + std::to_string(H) + " pixels)");
  if (DGifSlurp(gif.get()) != GIF_OK) throw Error(path, "cannot decode the GIF (" + gif_error(gif->Error) + ")");
  GifAnimation out;
  out.width = W;
  out.height = H;
  auto loops_in = [&](int count, const ExtensionBlock* blocks) {
    for (int b = 0; b + 1 < count; ++b)
      if (blocks[b].Function == APPLICATION_EXT_FUNC_CODE && blocks[b].ByteCount == 11 &&
          std::memcmp(blocks[b].Bytes, "NETSCAPE2.0", 11) == 0 && blocks[b + 1].ByteCount >= 3 && blocks[b + 1].Bytes[0] == 1) {
        const int repeats = blocks[b + 1].Bytes[1] | (blocks[b + 1].Bytes[2] << 8);
        out.loops = repeats == 0 ? 0 : repeats + 1;
      }
  };
  loops_in(gif->ExtensionBlockCount, gif->ExtensionBlocks);
  std::vector<std::uint8_t> canvas(3 * static_cast<std::size_t>(W) * H, 0), shown(static_cast<std::size_t>(W) * H, 0);
  for (int f = 0; f < gif->ImageCount; ++f) {
    const SavedImage& im = gif->SavedImages[f];
    loops_in(im.ExtensionBlockCount, im.ExtensionBlocks);
    GraphicsControlBlock gcb{DISPOSAL_UNSPECIFIED, false, 0, NO_TRANSPARENT_COLOR};
    DGifSavedExtensionToGCB(gif.get(), f, &gcb);
    const ColorMapObject* cmap = im.ImageDesc.ColorMap ? im.ImageDesc.ColorMap : gif->SColorMap;
    if (!cmap) throw Error(path, "frame " + std::to_string(f) + " has no colour table");
    const std::vector<std::uint8_t> saved_canvas = canvas, saved_shown = shown;
    const GifImageDesc& d = im.ImageDesc;
    for (int y = 0; y < d.Height; ++y)
      for (int x = 0; x < d.Width; ++x) {
        const int cx = d.Left + x, cy = d.Top + y;
        if (cx < 0 || cy < 0 || cx >= W || cy >= H) continue;
        const int k = im.RasterBits[static_cast<std::size_t>(y) * d.Width + x];
        if (k == gcb.TransparentColor || k >= cmap->ColorCount) continue;
        const std::size_t i = static_cast<std::size_t>(cy) * W + cx;
        canvas[3 * i] = cmap->Colors[k].Red;
        canvas[3 * i + 1] = cmap->Colors[k].Green;
        canvas[3 * i + 2] = cmap->Colors[k].Blue;
        shown[i] = 255;
      }
    ImageF rgb(W, H, 3);
    Mask a(W, H, 1);
    for (std::size_t i = 0; i < shown.size(); ++i) {
      for (int c = 0; c < 3; ++c) rgb.data[3 * i + c] = canvas[3 * i + c] / 255.0f;
      a.data[i] = shown[i];
    }
    out.frames.push_back(std::move(rgb));
    out.alpha.push_back(std::move(a));
    out.seconds.push_back(gcb.DelayTime / 100.0);
    if (gcb.DisposalMode == DISPOSE_BACKGROUND) {
      for (int y = std::max(0, d.Top); y < std::min(H, d.Top + d.Height); ++y)
        for (int x = std::max(0, d.Left); x < std::min(W, d.Left + d.Width); ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          shown[i] = 0;
          canvas[3 * i] = canvas[3 * i + 1] = canvas[3 * i + 2] = 0;
        }
    } else if (gcb.DisposalMode == DISPOSE_PREVIOUS) {
      canvas = saved_canvas;
      shown = saved_shown;
    }
  }
  if (out.frames.empty()) throw Error(path, "the GIF has no frames");
  return out;
}

}  // namespace lpuppet
