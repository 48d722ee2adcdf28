#pragma once
/// @file baselines.hpp
/// The baselines of docs/method.md §11 (paper §6.3), as puppets fitted by the same code:
/// - single-layer ARAP (after Sýkora et al. 2009): one layer for the whole
///   character (the reference composite), handles on a regular grid;
/// - layered rigid (after GOTT, Zhu et al. 2016): every layer one handle.
/// Fitted with the same CaptureOptions, E_bare included: it pulls the
/// single layer (bendable) and leaves layered rigid's layers alone.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../model/build.hpp"
#include "../model/lbs.hpp"
#include "../model/mesh.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"

namespace lpuppet {

/// A model fitted in place of the puppet, and which of its layers stands for
/// each layer of the puppet (for tracks, errors and labels).
struct ModelPuppet {
  Puppet puppet;
  std::vector<int> layer_of;  ///< per puppet layer, the model layer carrying its reference pixels
};

/// The puppet itself as a model (the identity map).
template <class Deferred = void>
inline ModelPuppet layered_model(const Puppet& puppet) {
  ModelPuppet m{puppet, {}};
  for (int l = 0; l < puppet.layer_count(); ++l) m.layer_of.push_back(l);
  return m;
}

/// Single-layer ARAP baseline: one layer "character" holding the reference
/// composite (what the drawing shows), with handles on a regular grid of
/// `grid` cells along the longer side of the character's bounding box: one
/// handle per cell that has opaque pixels, at the opaque pixel nearest the
/// cell centre.
/// @param puppet  a built puppet (its layers give the composite)
/// @param grid    cells along the longer side (≥ 1); 3 is coarse, 6 fine
template <class Deferred = void>
inline ModelPuppet single_layer_model(const Puppet& puppet, int grid, const BuildOptions& build = {}) {
  if (grid < 1) throw Error("--grid", "the grid needs at least one cell");
  const Rendering ref = composite_reference(puppet);
  Layer layer;
  layer.name = "character";
  layer.image = "character.png";
  layer.texture = ref.color;
  layer.alpha = ref.alpha;
  int x0 = puppet.width, y0 = puppet.height, x1 = -1, y1 = -1;
  for (int y = 0; y < puppet.height; ++y)
    for (int x = 0; x < puppet.width; ++x)
      if (opaque(ref.alpha, x, y)) x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x), y1 = std::max(y1, y);
  if (x1 < 0) throw Error("", "the puppet has no opaque pixel");
  const double cell = std::max(x1 - x0 + 1, y1 - y0 + 1) / static_cast<double>(grid);
  const int nx = std::max(1, static_cast<int>(std::ceil((x1 - x0 + 1) / cell)));
  const int ny = std::max(1, static_cast<int>(std::ceil((y1 - y0 + 1) / cell)));
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const double cx = x0 + (i + 0.5) * cell - 0.5, cy = y0 + (j + 0.5) * cell - 0.5;
      double best = std::numeric_limits<double>::infinity();
      Vec2d pick;
      for (int y = static_cast<int>(y0 + j * cell); y < std::min<double>(y0 + (j + 1) * cell, y1 + 1); ++y)
        for (int x = static_cast<int>(x0 + i * cell); x < std::min<double>(x0 + (i + 1) * cell, x1 + 1); ++x) {
          if (!opaque(ref.alpha, x, y)) continue;
          const double d = (x - cx) * (x - cx) + (y - cy) * (y - cy);
          if (d < best) best = d, pick = Vec2d(x, y);
        }
      if (best < std::numeric_limits<double>::infinity()) layer.handles.push_back(pick);
    }
  ModelPuppet m;
  m.puppet.width = puppet.width;
  m.puppet.height = puppet.height;
  m.puppet.layers.push_back(std::move(layer));
  build_puppet(m.puppet, build);
  m.layer_of.assign(puppet.layers.size(), 0);
  return m;
}

/// Layered rigid baseline: the puppet's layers, depths and joints, each with
/// one handle (the handle nearest its opaque centroid), so that it moves rigidly.
template <class Deferred = void>
inline ModelPuppet layered_rigid_model(const Puppet& puppet, const BuildOptions& build = {}) {
  ModelPuppet m = layered_model(puppet);
  for (Layer& l : m.puppet.layers) {
    if (l.handle_count() <= 1) continue;
    const Vec2d c = mask_centroid(l.alpha);
    Vec2d best = l.handles[0];
    for (const Vec2d& h : l.handles)
      if ((h - c).squaredNorm() < (best - c).squaredNorm()) best = h;
    l.handles = {best};
    build_layer(l, build);
  }
  m.puppet.centroid = opaque_centroid(m.puppet);
  return m;
}

/// Where a reference point of puppet layer `layer` lands under a model's fitted pose.
template <class Deferred = void>
inline Vec2d model_point(const ModelPuppet& model, const Pose& pose, int layer, const Vec2d& at) {
  const int m = model.layer_of.at(static_cast<std::size_t>(layer));
  const Layer& ml = model.puppet.layers[static_cast<std::size_t>(m)];
  const MeshLocator loc(ml.mesh);
  return apply_scale<double>(pose.scale, model.puppet.centroid,
                             skin_point<double>(ml, pose.layers[static_cast<std::size_t>(m)].data(), loc.locate(at)));
}

/// The labels of a model's fit in terms of the puppet's layers: where the
/// model is the puppet (or keeps its layers), its own labels; for the
/// single-layer model, the puppet layer the reference composite shows at
/// each pixel's reference point.
/// @param labels          W by H model labels (−1 background)
/// @param correspondence  W by H by 2 reference points (CaptureResult::correspondence)
/// @param puppet_reference composite_reference(puppet) of the original puppet
template <class Deferred = void>
inline LabelImage puppet_labels(const ModelPuppet& model, const LabelImage& labels, const ImageF& correspondence,
                                const Rendering& puppet_reference) {
  const bool same = model.puppet.layer_count() == static_cast<int>(model.layer_of.size());
  if (same) return labels;
  LabelImage out(labels.width, labels.height, 1, -1);
  for (int y = 0; y < labels.height; ++y)
    for (int x = 0; x < labels.width; ++x) {
      if (labels(x, y) < 0) continue;
      const float rx = correspondence(x, y, 0), ry = correspondence(x, y, 1);
      if (!std::isfinite(rx) || !std::isfinite(ry)) continue;
      const int ix = static_cast<int>(std::lround(rx)), iy = static_cast<int>(std::lround(ry));
      if (!puppet_reference.layer.contains(ix, iy)) continue;
      out(x, y) = puppet_reference.layer(ix, iy);
    }
  return out;
}

}  // namespace lpuppet
