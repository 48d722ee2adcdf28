#pragma once
/// @file ground_truth.hpp
/// Target frames with ground truth, rendered from a puppet's true model
/// (GeneratedCharacter::truth) at a known pose: the colour image and its
/// alpha, the visible layer per pixel, the inverse map P⁻¹, and per layer the
/// true location in the target of every reference pixel, with whether it is
/// visible there. Stored losslessly as PFM (io/image_io.hpp: write_pfm / read_pfm).
#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/image.hpp"
#include "../model/lbs.hpp"
#include "../model/mesh.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"

namespace lpuppet {

/// Third channel of TruthFrame::location.
enum class TruthValidity : int {
  absent = 0,   ///< not an opaque pixel of the layer in the (fitted) puppet
  hidden = 1,   ///< opaque, but hidden in the target (by a nearer layer, by its own layer, or off the frame)
  visible = 2,  ///< opaque and visible in the target
};

struct TruthFrame {
  ImageF rgb;         ///< W×H×3 RGB in [0, 1], straight, over transparent black
  Mask alpha;         ///< W×H character coverage
  LabelImage labels;  ///< W×H visible layer (alpha ≥ 128), −1 for background
  ImageF reference;   ///< W×H×2 reference point of the visible layer (P⁻¹), NaN where none
  /// Per layer, over the REFERENCE frame: (x, y) = P_truth(Θ, pixel) in the
  /// target (global scale included), finite wherever the pixel is opaque in
  /// the truth's or the fitted puppet's layer and NaN elsewhere; third channel
  /// a TruthValidity code.
  std::vector<ImageF> location;
  Pose pose;  ///< the truth model's parameters (also the puppet's known parameters)

  TruthValidity validity(int layer, int x, int y) const {
    return static_cast<TruthValidity>(static_cast<int>(location[layer](x, y, 2)));
  }
};

/// Renders the truth at a pose and computes the ground truth.
/// @param truth   a built puppet (the generator's model)
/// @param pose    must fit `truth`
/// @param fitted  the puppet that will be fitted (same layers and frame size;
///                built or not): validity is about ITS opaque pixels. Null:
///                those of `truth`.
/// A reference pixel counts as visible when the target pixel it lands on
/// (rounded) shows its layer and that pixel's reference point is within
/// `self_tolerance` px of it (else another part of the same layer covers it).
inline TruthFrame render_truth(const Puppet& truth, const Pose& pose, const Puppet* fitted = nullptr,
                               double self_tolerance = 2.0) {
  if (!pose.fits(truth)) throw Error("", "render_truth: the pose does not fit the puppet");
  if (fitted && fitted->layer_count() != truth.layer_count())
    throw Error("", "render_truth: the fitted puppet has a different number of layers");
  const std::vector<Eigen::MatrixX2d> posed = posed_vertices(truth, pose);
  Rendering r = render_vertices(truth, posed);
  TruthFrame out;
  out.rgb = std::move(r.color);
  out.alpha = std::move(r.alpha);
  out.labels = std::move(r.layer);
  out.reference = std::move(r.reference);
  out.pose = pose;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int l = 0; l < truth.layer_count(); ++l) {
    const Layer& L = truth.layers[l];
    const Mask& A = fitted ? fitted->layers[l].alpha : L.alpha;
    if (A.width != L.alpha.width || A.height != L.alpha.height)
      throw Error(fitted->layers[l].image, "render_truth: the fitted layer has a different size");
    ImageF loc(L.alpha.width, L.alpha.height, 3, nan);
    for (int y = 0; y < loc.height; ++y)
      for (int x = 0; x < loc.width; ++x) loc(x, y, 2) = 0.f;
    if (L.mesh.face_count() > 0) {
      const MeshLocator locator(L.mesh);
      const Eigen::MatrixX2d& P = posed[l];
      for (int y = 0; y < loc.height; ++y)
        for (int x = 0; x < loc.width; ++x) {
          const bool mine = opaque(A, x, y);
          if (!mine && !opaque(L.alpha, x, y)) continue;
          const MeshPoint mp = locator.locate(Vec2d(x, y));
          if (mp.face < 0) continue;
          Vec2d p = Vec2d::Zero();
          for (int k = 0; k < 3; ++k) p += mp.bary[k] * P.row(L.mesh.F(mp.face, k)).transpose();
          loc(x, y, 0) = static_cast<float>(p.x());
          loc(x, y, 1) = static_cast<float>(p.y());
          if (!mine) continue;
          const int ix = static_cast<int>(std::lround(p.x())), iy = static_cast<int>(std::lround(p.y()));
          bool seen = out.labels.contains(ix, iy) && out.labels(ix, iy) == l;
          if (seen) {
            const double dx = out.reference(ix, iy, 0) - x, dy = out.reference(ix, iy, 1) - y;
            seen = dx * dx + dy * dy <= self_tolerance * self_tolerance;
          }
          loc(x, y, 2) = static_cast<float>(seen ? TruthValidity::visible : TruthValidity::hidden);
        }
    }
    out.location.push_back(std::move(loc));
  }
  return out;
}

/// The frame's colour composited over a background colour (what a frame
/// "RGB on a known background" looks like).
inline ImageF over_background(const TruthFrame& f, float r, float g, float b) {
  ImageF out(f.rgb.width, f.rgb.height, 3);
  const float bg[3] = {r, g, b};
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      const float a = f.alpha(x, y) / 255.f;
      for (int c = 0; c < 3; ++c) out(x, y, c) = a * f.rgb(x, y, c) + (1.f - a) * bg[c];
    }
  return out;
}

}  // namespace lpuppet
