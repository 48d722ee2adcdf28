#pragma once
/// @file texture_completion.hpp
/// Texture completion (paper §4.4, SPEC §2.5): target pixels that the warped
/// puppet does not cover, labelled l, whose reference point P⁻¹(Θ, p) on layer
/// l has never been seen, give layer l their colour. P⁻¹ reaches them through
/// the layer's transparent margin (SPEC §1). The puppet grows as frames are fitted.
#include <vector>

#include "../model/lbs.hpp"
#include "../model/puppet.hpp"
#include "../segment/layers.hpp"
#include "capture.hpp"
#include "target_frame.hpp"

namespace lpuppet {

/// Copies the colours of a fitted frame into the never-seen texture of its
/// labelled layers (SPEC §2.5) and marks them textured (Layer::textured).
/// Alpha is left as it is: the fit of later frames uses the drawn shape, and
/// save_puppet writes the completed pixels opaque.
/// @param puppet  the puppet that was fitted (changed in place)
/// @param fit     capture_pose's result for `frame`
/// @return per layer, the number of reference pixels completed
inline std::vector<long> complete_texture(Puppet& puppet, const CaptureResult& fit, const TargetFrame& frame) {
  const int W = frame.width(), H = frame.height();
  std::vector<long> added(puppet.layers.size(), 0);
  if (fit.labels.width != W || fit.labels.height != H || !fit.pose.fits(puppet)) return added;
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, fit.pose);
  for (int l = 0; l < puppet.layer_count(); ++l) {
    Layer& layer = puppet.layers[l];
    if (layer.textured.empty()) continue;
    detail::segment::for_each_covered_pixel(layer, posed[l], W, H, [&](int x, int y, double rx, double ry) {
      if (frame.mask(x, y) < 128 || fit.labels(x, y) != l) return;
      if (fit.rendering.alpha.contains(x, y) && fit.rendering.alpha(x, y) >= 128) return;  // covered by the puppet
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!layer.textured.contains(ix, iy) || layer.textured(ix, iy) != 0) return;  // seen before
      const float* c = frame.rgb.pixel(x, y);
      float* t = layer.texture.pixel(ix, iy);
      t[0] = c[0], t[1] = c[1], t[2] = c[2];
      layer.textured(ix, iy) = 255;
      ++added[l];
    });
  }
  return added;
}

}  // namespace lpuppet
