#pragma once
// Ground-truth measures shared by the fit tests: target frames from rendered
// truth, the error of a fitted pose on the visible reference pixels, and the
// label IoU of a segmentation.
#include <algorithm>
#include <cmath>
#include <lpuppet/fit/target_frame.hpp>
#include <lpuppet/model/lbs.hpp>
#include <lpuppet/model/mesh.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <vector>

namespace lpuppet::test {

/// The frame a user would hand over: the rendered colours and the character mask.
inline TargetFrame target_of(const TruthFrame& f) {
  TargetFrame t;
  t.rgb = f.rgb;
  t.mask = f.alpha;
  return t;
}

struct PixelError {
  double mean = 0, max = 0;
  long count = 0;
};

/// Where the fitted pose puts each reference pixel visible in the target,
/// against the truth (plus `offset`: where the truth frame was pasted).
/// @param only  optional: these layers alone (null: every layer)
inline PixelError visible_error(const Puppet& p, const Pose& fit, const TruthFrame& f,
                                const Vec2d& offset = Vec2d::Zero(), const std::vector<int>* only = nullptr) {
  PixelError e;
  for (int l = 0; l < p.layer_count(); ++l) {
    if (only && std::find(only->begin(), only->end(), l) == only->end()) continue;
    const Layer& layer = p.layers[l];
    const MeshLocator loc(layer.mesh);
    for (int y = 0; y < p.height; ++y)
      for (int x = 0; x < p.width; ++x) {
        if (f.validity(l, x, y) != TruthValidity::visible) continue;
        const Vec2d q = apply_scale<double>(fit.scale, p.centroid,
                                            skin_point<double>(layer, fit.layers[l].data(), loc.locate(Vec2d(x, y))));
        const double d = (q - offset - Vec2d(f.location[l](x, y, 0), f.location[l](x, y, 1))).norm();
        e.mean += d;
        e.max = std::max(e.max, d);
        ++e.count;
      }
  }
  e.mean /= std::max<long>(1, e.count);
  return e;
}

struct LayerIoU {
  int layer = 0;
  long truth_pixels = 0;
  double iou = 0;
};

/// Per layer, the IoU of `labels == l` with `truth == l` (same size; labels
/// are compared where either is set).
inline std::vector<LayerIoU> label_iou(const LabelImage& labels, const LabelImage& truth, int layer_count) {
  std::vector<LayerIoU> out;
  for (int l = 0; l < layer_count; ++l) {
    long inter = 0, uni = 0, n = 0;
    for (std::size_t i = 0; i < truth.data.size() && i < labels.data.size(); ++i) {
      const bool a = labels.data[i] == l, b = truth.data[i] == l;
      inter += a && b;
      uni += a || b;
      n += b;
    }
    out.push_back({l, n, uni > 0 ? double(inter) / double(uni) : 1.0});
  }
  return out;
}

inline bool finite_pose(const Pose& p) {
  if (!std::isfinite(p.scale)) return false;
  for (const auto& v : p.layers)
    if (!v.allFinite()) return false;
  return true;
}

inline bool same_pose(const Pose& a, const Pose& b) {
  if (a.scale != b.scale || a.layers.size() != b.layers.size()) return false;
  for (std::size_t l = 0; l < a.layers.size(); ++l) {
    if (a.layers[l].size() != b.layers[l].size()) return false;
    for (Eigen::Index i = 0; i < a.layers[l].size(); ++i)
      if (a.layers[l][i] != b.layers[l][i]) return false;  // bitwise (no NaN expected)
  }
  return true;
}

}  // namespace lpuppet::test
