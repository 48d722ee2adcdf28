#pragma once
/// @file bare_pixels.hpp
/// [choice] E_bare, a term beyond docs/method.md §3: the character pixels that the
/// puppet leaves bare. E_color (Eq. 8) runs over the puppet's own pixels and
/// charges those that land off the character (its 1 − m), but asks nothing
/// of the character pixels no layer reaches: a deformable layer fitted
/// compact inside a character drawn stretched (a ghost's skirt half as wide
/// again) matches its colours everywhere and costs almost nothing. Each bare
/// character pixel p is paired, as in ICP, with the reference point q of
/// the rendered pixel nearest to it:
///   E_bare = (1 / N) Σ_p ‖P(Θ, q) − p‖²,
/// N the character's sampled pixels, so that the term is the mean over the
/// character and vanishes once the puppet covers it. The pairs are made
/// again from each iteration's fit (capture_pose), and are plain squares:
/// bare pixels 20–40 px away must pull hardest, not least.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <algorithm>
#include <cstdint>
#include <vector>

#include "../core/image.hpp"
#include "../core/nearest_pixel.hpp"
#include "../energy/correspondence.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"
#include "target_frame.hpp"

namespace lpuppet {

struct BarePixelOptions {
  int stride = 2;                   ///< every stride-th pixel in x and y is sampled
  double max_distance_px = 40;      ///< a bare pixel farther than this from the puppet pulls nothing (<= 0: none pulls)
  /// Only layers of several handles are pulled: a rigid layer cannot
  /// stretch over bare pixels, and pulled toward those of a missing limb it
  /// would only leave its own place. [choice]
  bool bendable_layers_only = true;
  /// [choice] With bendable_layers_only, a bare pixel nearer to a rigid
  /// layer than to any bendable one pulls nothing: it is most likely that
  /// rigid limb's, misplaced or hidden, and a body pulled over it is bent
  /// out of shape.
  bool skip_beside_rigid_layers = true;
};

/// Whether E_bare can pull any layer of the puppet: with
/// bendable_layers_only, only a puppet with a layer of several handles.
template <class Deferred = void>
inline bool bare_pixels_can_pull(const Puppet& puppet, const BarePixelOptions& options = {}) {
  if (!options.bendable_layers_only) return true;
  for (const Layer& l : puppet.layers)
    if (l.handle_count() > 1) return true;
  return false;
}

/// The pairs of E_bare at a rendered pose, as correspondences: layer, the
/// reference point under the rendered pixel nearest to a bare pixel, and
/// the bare pixel. Each has the weight n / N (n pairs, N sampled character
/// pixels, those left out by `judged` included: the term stays a mean over
/// the whole character), so that E_corrs's mean over the pairs is E_bare's
/// mean over the character.
/// @param puppet    the puppet rendered
/// @param rendered  the puppet at the pose, W by H (render)
/// @param mask      W by H, the character where >= 128
/// @param judged    optional, W by H: only its non-zero pixels may be bare
///                  (detail::capture::judged_pixels leaves out parts the
///                  reference drawing hid behind a nearer layer)
template <class Deferred = void>
inline std::vector<Correspondence> bare_pixel_pairs(const Puppet& puppet, const Rendering& rendered, const Mask& mask,
                                                    const BarePixelOptions& options = {},
                                                    const Mask* judged = nullptr) {
  const int W = mask.width, H = mask.height;
  if (rendered.layer.width != W || rendered.layer.height != H)
    throw Error("", "bare_pixel_pairs: the rendering is not the size of the mask");
  if (judged && (judged->width != W || judged->height != H))
    throw Error("", "bare_pixel_pairs: the judged pixels are not the size of the mask");
  if (!bare_pixels_can_pull(puppet, options)) return {};
  std::vector<std::uint8_t> shown(static_cast<std::size_t>(W) * static_cast<std::size_t>(H), 0);
  for (std::size_t i = 0; i < shown.size(); ++i) {
    const int l = rendered.layer.data[i];
    shown[i] = l >= 0 && (!options.bendable_layers_only || puppet.layers[static_cast<std::size_t>(l)].handle_count() > 1);
  }
  const std::vector<int> nearest = nearest_marked_pixel(shown, W, H);
  // The nearest rendered pixel of any layer, where rigid layers are left out above.
  std::vector<int> nearest_any;
  if (options.bendable_layers_only && options.skip_beside_rigid_layers) {
    std::vector<std::uint8_t> any(shown.size(), 0);
    for (std::size_t i = 0; i < any.size(); ++i) any[i] = rendered.layer.data[i] >= 0;
    nearest_any = nearest_marked_pixel(any, W, H);
  }
  auto squared_distance = [W](int j, int x, int y) { return double(j % W - x) * (j % W - x) + double(j / W - y) * (j / W - y); };
  const int s = std::max(1, options.stride);
  // A limit of 0 or less (or NaN) leaves no pair.
  const double max_d2 = options.max_distance_px > 0 ? options.max_distance_px * options.max_distance_px : -1.0;
  std::vector<Correspondence> out;
  long sampled = 0;
  for (int y = 0; y < H; y += s)
    for (int x = 0; x < W; x += s) {
      if (mask(x, y) < 128) continue;
      ++sampled;
      const std::size_t i = static_cast<std::size_t>(y) * W + x;
      // Bare: no layer shows the pixel (the rendered coverage is below half).
      if (rendered.alpha.data[i] >= 128 || rendered.layer.data[i] >= 0 || (judged && !judged->data[i])) continue;
      const int j = nearest[i];
      if (j < 0) continue;
      const int nx = j % W, ny = j / W;
      const double d2 = squared_distance(j, x, y);
      if (!(d2 <= max_d2)) continue;
      if (!nearest_any.empty() && nearest_any[i] >= 0 && squared_distance(nearest_any[i], x, y) < d2) continue;
      const Vec2d q(rendered.reference(nx, ny, 0), rendered.reference(nx, ny, 1));
      if (!q.allFinite()) continue;
      out.push_back({rendered.layer(nx, ny), q, Vec2d(x, y), 1.0});
    }
  const double weight = static_cast<double>(out.size()) / static_cast<double>(std::max(1L, sampled));
  for (Correspondence& c : out) c.weight = weight;
  return out;
}

}  // namespace lpuppet
