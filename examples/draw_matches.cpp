// draw_matches: the sparse correspondences (docs/method.md §5) between two drawings
// of a character, drawn side by side for a person to look at, with a line
// per match coloured by its confidence (as the paper's Figure 7): red for
// the least confident, through yellow, to green for the most.
//
//   draw_matches REF.png TARGET.png OUT.png [--min-confidence C] [--paper] [--seed N]
//
// REF and TARGET are RGBA images whose alpha marks the character. Prints a
// summary line; errors are one line naming the file.
#include <lpuppet/core/error.hpp>
#include <lpuppet/io/image_io.hpp>
#include <lpuppet/match/voting.hpp>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <numeric>
#include <string>
#include <vector>

namespace {

const char* kUsage =
    "usage: draw_matches REF.png TARGET.png OUT.png [--min-confidence C] [--paper] [--seed N]\n"
    "  REF, TARGET  RGBA images; alpha marks the character\n"
    "  OUT          the two images side by side with the matches (PNG)\n"
    "  --min-confidence C  draw matches with confidence >= C (default 0.05)\n"
    "  --paper      the paper's literal voting (MatchOptions::paper()) instead of the defaults\n"
    "  --seed N     seed of the voting (default 0)\n";

/// The image composited over white, 8-bit RGB.
cv::Mat over_white(const lpuppet::ImageF& rgb, const lpuppet::Mask& alpha) {
  cv::Mat m(rgb.height, rgb.width, CV_8UC3);
  for (int y = 0; y < rgb.height; ++y)
    for (int x = 0; x < rgb.width; ++x) {
      const float a = alpha(x, y) / 255.f;
      cv::Vec3b& p = m.at<cv::Vec3b>(y, x);
      for (int c = 0; c < 3; ++c) p[c] = cv::saturate_cast<std::uint8_t>(255.f * (a * rgb(x, y, c) + 1.f - a));
    }
  return m;
}

/// Red (0) → yellow (0.5) → green (1), RGB.
cv::Scalar confidence_colour(double c) {
  c = std::clamp(c, 0.0, 1.0);
  const double r = c < 0.5 ? 1.0 : 2.0 * (1.0 - c), g = c < 0.5 ? 2.0 * c : 1.0;
  return cv::Scalar(230 * r, 200 * g, 30);
}

void check_character(const std::string& path, const lpuppet::Mask& alpha) {
  int opaque = 0, clear = 0;
  for (std::uint8_t v : alpha.data) (v >= 128 ? opaque : clear)++;
  if (opaque == 0) throw lpuppet::Error(path, "the alpha channel marks no character pixel");
  if (clear == 0) throw lpuppet::Error(path, "no transparent pixel: the alpha channel must mark the character");
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> files;
  double min_confidence = 0.05;
  lpuppet::ImageMatchOptions options;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      return 0;
    }
    if (a == "--paper") {
      const lpuppet::NearestOptions nearest = options.match.nearest;
      options.match = lpuppet::MatchOptions::paper();
      options.match.nearest = nearest;
    } else if ((a == "--min-confidence" || a == "--seed") && i + 1 < argc) {
      char* end = nullptr;
      const std::string v = argv[++i];
      if (a == "--seed") {
        options.match.seed = std::strtoull(v.c_str(), &end, 10);
      } else {
        min_confidence = std::strtod(v.c_str(), &end);
      }
      if (end == v.c_str() || *end) {
        std::cerr << "draw_matches: " << a << ": not a number: '" << v << "'\n";
        return 2;
      }
    } else if (!a.empty() && a[0] == '-') {
      std::cerr << "draw_matches: unknown option '" << a << "'\n" << kUsage;
      return 2;
    } else {
      files.push_back(a);
    }
  }
  if (files.size() != 3) {
    std::cerr << kUsage;
    return 2;
  }
  try {
    lpuppet::ImageF ref_rgb, tgt_rgb;
    lpuppet::Mask ref_alpha, tgt_alpha;
    lpuppet::read_rgba(files[0], ref_rgb, ref_alpha);
    check_character(files[0], ref_alpha);
    lpuppet::read_rgba(files[1], tgt_rgb, tgt_alpha);
    check_character(files[1], tgt_alpha);
    const lpuppet::ImageMatch m = lpuppet::match_images(ref_rgb, ref_alpha, tgt_rgb, tgt_alpha, options);

    // Side by side over white, a gap between.
    const int gap = 16, W = ref_rgb.width + gap + tgt_rgb.width, H = std::max(ref_rgb.height, tgt_rgb.height);
    cv::Mat canvas(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
    over_white(ref_rgb, ref_alpha).copyTo(canvas(cv::Rect(0, 0, ref_rgb.width, ref_rgb.height)));
    over_white(tgt_rgb, tgt_alpha).copyTo(canvas(cv::Rect(ref_rgb.width + gap, 0, tgt_rgb.width, tgt_rgb.height)));
    cv::Mat faded;
    cv::addWeighted(canvas, 0.55, cv::Mat(canvas.size(), canvas.type(), cv::Scalar(255, 255, 255)), 0.45, 0, faded);
    canvas = faded;
    // Least confident first, so that the confident lines are drawn on top.
    const lpuppet::MatchResult& r = m.result;
    std::vector<int> order(r.corr.size());
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
      return r.confidence[static_cast<std::size_t>(a)] < r.confidence[static_cast<std::size_t>(b)];
    });
    const int shift = 4;  // sub-pixel bits of OpenCV's drawing
    auto fixed = [&](const lpuppet::Vec2d& p, int dx) {
      return cv::Point(static_cast<int>(std::lround((p.x() + dx) * (1 << shift))),
                       static_cast<int>(std::lround(p.y() * (1 << shift))));
    };
    int drawn = 0;
    for (int q : order) {
      const double c = r.confidence[static_cast<std::size_t>(q)];
      const int t = r.corr[static_cast<std::size_t>(q)];
      if (t < 0 || c < min_confidence) continue;
      const cv::Point a = fixed(m.ref[static_cast<std::size_t>(q)].pos, 0);
      const cv::Point b = fixed(m.tgt[static_cast<std::size_t>(t)].pos, ref_rgb.width + gap);
      const cv::Scalar col = confidence_colour(c);
      cv::line(canvas, a, b, col, 1, cv::LINE_AA, shift);
      cv::circle(canvas, a, 2 << shift, col, cv::FILLED, cv::LINE_AA, shift);
      cv::circle(canvas, b, 2 << shift, col, cv::FILLED, cv::LINE_AA, shift);
      ++drawn;
    }
    lpuppet::ImageF out(W, H, 3);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        for (int c = 0; c < 3; ++c) out(x, y, c) = canvas.at<cv::Vec3b>(y, x)[c] / 255.f;
    lpuppet::write_rgb_png(files[2], out);
    std::cout << files[2] << ": " << m.ref.size() << " reference and " << m.tgt.size() << " target keypoints, "
              << r.mutual.size() << " mutual nearest neighbours, " << r.rounds_cast << " votes; " << drawn
              << " matches with confidence >= " << min_confidence << " drawn\n";
    return 0;
  } catch (const lpuppet::Error& e) {
    std::cerr << "draw_matches: " << e.what() << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "draw_matches: " << e.what() << "\n";
    return 1;
  }
}
