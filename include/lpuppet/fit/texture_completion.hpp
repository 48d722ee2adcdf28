#pragma once
/// @file texture_completion.hpp
/// Texture completion (paper §4.4, docs/method.md §7.7): target pixels that the warped
/// puppet does not cover, labelled l, whose reference point P⁻¹(Θ, p) on layer
/// l has never been seen, give layer l their colour. P⁻¹ reaches them through
/// the layer's transparent margin (docs/method.md §2). The puppet grows as frames are fitted.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <vector>

#include "../model/lbs.hpp"
#include "../model/puppet.hpp"
#include "../segment/layers.hpp"
#include "capture.hpp"
#include "target_frame.hpp"

namespace lpuppet {

/// One reference pixel that a frame completed: layer, pixel, colour.
struct CompletedTexel {
  int layer = -1;
  int x = 0, y = 0;  ///< reference pixel
  float rgb[3] = {0, 0, 0};
};

/// What texture completion (docs/method.md §7.7) takes from a fitted frame, without
/// changing the puppet: target pixels that the warped puppet does not cover,
/// labelled l, whose reference point on layer l has never been seen
/// (Layer::textured is 0 there), each reference pixel once (the first target
/// pixel in scan order that reaches it).
/// @param puppet  the puppet that was fitted
/// @param fit     capture_pose's result for `frame`
/// @return the texels, layer by layer in scan order of the frame
template <class Deferred = void>
inline std::vector<CompletedTexel> texture_completion(const Puppet& puppet, const CaptureResult& fit,
                                                      const TargetFrame& frame) {
  const int W = frame.width(), H = frame.height();
  std::vector<CompletedTexel> out;
  if (fit.labels.width != W || fit.labels.height != H || !fit.pose.fits(puppet)) return out;
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, fit.pose);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Layer& layer = puppet.layers[static_cast<std::size_t>(l)];
    if (layer.textured.empty()) continue;
    Mask taken = layer.textured;  // seen before, or taken by an earlier pixel of this frame
    detail::segment::for_each_covered_pixel(layer, posed[static_cast<std::size_t>(l)], W, H,
                                            [&](int x, int y, double rx, double ry) {
      if (frame.mask(x, y) < 128 || fit.labels(x, y) != l) return;
      if (fit.rendering.alpha.contains(x, y) && fit.rendering.alpha(x, y) >= 128) return;  // covered by the puppet
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!taken.contains(ix, iy) || taken(ix, iy) != 0) return;
      taken(ix, iy) = 255;
      CompletedTexel t;
      t.layer = l, t.x = ix, t.y = iy;
      const float* c = frame.rgb.pixel(x, y);
      t.rgb[0] = c[0], t.rgb[1] = c[1], t.rgb[2] = c[2];
      out.push_back(t);
    });
  }
  return out;
}

/// Writes completed texels into the puppet's texture and marks them textured,
/// skipping those already textured (an earlier completion wins).
/// @return per layer, the number of reference pixels written
template <class Deferred = void>
inline std::vector<long> apply_texture_completion(Puppet& puppet, const std::vector<CompletedTexel>& texels) {
  std::vector<long> added(puppet.layers.size(), 0);
  for (const CompletedTexel& t : texels) {
    if (t.layer < 0 || t.layer >= puppet.layer_count()) continue;
    Layer& layer = puppet.layers[static_cast<std::size_t>(t.layer)];
    if (!layer.textured.contains(t.x, t.y) || layer.textured(t.x, t.y) != 0) continue;
    float* c = layer.texture.pixel(t.x, t.y);
    c[0] = t.rgb[0], c[1] = t.rgb[1], c[2] = t.rgb[2];
    layer.textured(t.x, t.y) = 255;
    ++added[static_cast<std::size_t>(t.layer)];
  }
  return added;
}

/// Copies the colours of a fitted frame into the never-seen texture of its
/// labelled layers (docs/method.md §7.7) and marks them textured (Layer::textured):
/// texture_completion, then apply_texture_completion.
/// Alpha is left as it is: the fit of later frames uses the drawn shape, and
/// save_puppet writes the completed pixels opaque.
/// @param puppet  the puppet that was fitted (changed in place)
/// @param fit     capture_pose's result for `frame`
/// @return per layer, the number of reference pixels completed
template <class Deferred = void>
inline std::vector<long> complete_texture(Puppet& puppet, const CaptureResult& fit, const TargetFrame& frame) {
  return apply_texture_completion(puppet, texture_completion(puppet, fit, frame));
}

}  // namespace lpuppet
