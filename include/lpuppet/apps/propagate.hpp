#pragma once
/// @file propagate.hpp
/// Edit propagation (docs/method.md §9, paper §7 and Figures 1 and 17): a layer's
/// drawing is changed once, in the reference frame, and the change is carried
/// into every fitted frame through the fitted deformation, where the fit
/// labels that layer; the rest of the drawing is left as it is.
///
/// Per frame and edited layer L (several edits: back to front), with the
/// pose Θ and the fitted labels, each pixel p with its reference point
/// q = P_L⁻¹(Θ, p) on L's posed mesh:
/// - labelled L, q on L's old or new shape: the new drawing at q over what
///   lies behind L (the puppet's layers drawn before L, at Θ, the other edits
///   included; nothing: transparent, or the background colour of a drawing
///   without alpha). Where the new shape is smaller, the layers behind show;
/// - labelled with a layer behind L or the background, q on the new shape
///   but not the old: the new drawing over the drawing (the shape grew);
/// - the region to fill: pixels labelled L that the warped layer does not
///   reach (the labels follow the drawing, the warp is a fit), and the gaps
///   the paper finds (§7): reference neighbours of different layers, one of
///   them a pixel the edit added to L, that the frame pulls apart by more
///   than `gap` and at most `max_gap` pixels (farther, the layers slide past
///   each other rather than open); the pixels on the segment between them
///   that the labels give to L or to the background. They are filled from
///   the edited layer: each takes the colour of the nearest pixel where the
///   warped new drawing is opaque;
/// - labelled with a layer nearer than L: untouched (it hides L).
/// The new shape moves with L's mesh, which covers the old shape plus a
/// margin (docs/method.md §2); new pixels beyond the mesh do not show.
/// Its functions are templates (`template <class Deferred = void>`) only so that
/// a translation unit compiles their bodies when it calls them
/// (bench/results/compile_time.md).
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/image.hpp"
#include "../core/nearest_pixel.hpp"
#include "../model/lbs.hpp"
#include "../model/mesh.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "../render/rasterize.hpp"

namespace lpuppet {

/// A layer's new drawing, in the puppet's reference frame (what its PNG in the puppet folder holds).
struct LayerEdit {
  int layer = -1;   ///< index into Puppet::layers
  ImageF texture;   ///< W by H by 3, RGB in [0, 1], W by H the puppet's reference size
  Mask alpha;       ///< W by H, the new shape (opaque where >= 128)
};

struct PropagateOptions {
  /// What shows where an edit leaves nothing, in a drawing without alpha (RGB in [0, 1]).
  std::array<float, 3> background = {1.f, 1.f, 1.f};
  /// Reference neighbours farther apart than this in the frame (pixels, times
  /// the pose's global scale) leave a gap to fill (paper §7).
  double gap = 1.5;
  /// Farther apart than this (pixels, times the scale), the two layers slide
  /// past each other rather than open a gap: nothing is filled between them.
  double max_gap = 8;

  /// Throws lpuppet::Error naming the option.
  void validate() const {
    for (float c : background)
      if (!(c >= 0.f && c <= 1.f)) throw Error("background", "each channel must be in [0, 1]");
    if (!(std::isfinite(gap) && gap >= 1.0 && gap <= 1000.0)) throw Error("gap", "must be from 1 to 1000 pixels");
    if (!(std::isfinite(max_gap) && max_gap >= gap && max_gap <= 1000.0))
      throw Error("max_gap", "must be from gap to 1000 pixels");
  }
};

/// What an edit did to a frame, in pixels (summed over the edits).
struct PropagationCounts {
  long recoloured = 0;   ///< labelled with an edited layer, showing its new drawing
  long uncovered = 0;    ///< labelled with an edited layer that its new shape leaves: what lies behind shows
  long grown = 0;        ///< beyond the layer's labels, covered by its new shape
  long filled = 0;       ///< filled from the edited layer (see the file comment)
};

/// One frame after propagation.
struct PropagatedFrame {
  ImageF rgb;                ///< W by H by 3, the frame's size
  Mask alpha;                ///< W by H (255 everywhere for a drawing without alpha)
  PropagationCounts counts;
};

/// The edits of a puppet prepared once for many frames.
class EditPropagator {
 public:
  /// @param puppet  a built puppet, the one the poses fit (its meshes carry the edits)
  /// @param edits   at most one per layer; sizes as LayerEdit says
  /// Throws lpuppet::Error for a bad edit or option.
  EditPropagator(const Puppet& puppet, std::vector<LayerEdit> edits, const PropagateOptions& options = {})
      : puppet_(&puppet), options_(options), edited_(puppet) {
    options.validate();
    if (edits.empty()) throw Error("", "no edit to propagate");
    const std::vector<int> order = puppet.back_to_front();
    rank_.assign(puppet.layers.size(), 0);
    for (std::size_t r = 0; r < order.size(); ++r) rank_[order[r]] = static_cast<int>(r);
    for (const LayerEdit& e : edits) {
      if (e.layer < 0 || e.layer >= puppet.layer_count()) throw Error("", "an edit names no layer of the puppet");
      const Layer& l = puppet.layers[e.layer];
      const std::string size = std::to_string(puppet.width) + "x" + std::to_string(puppet.height);
      if (e.texture.width != puppet.width || e.texture.height != puppet.height || e.texture.channels != 3)
        throw Error("", "the new drawing of layer '" + l.name + "' is " + std::to_string(e.texture.width) + "x" +
                            std::to_string(e.texture.height) + " (" + std::to_string(e.texture.channels) +
                            " channels); the puppet's layers are " + size + " RGB");
      if (e.alpha.width != puppet.width || e.alpha.height != puppet.height || e.alpha.channels != 1)
        throw Error("", "the new alpha of layer '" + l.name + "' is not " + size + " (1 channel)");
      for (const LayerEdit& other : edits)
        if (&other != &e && other.layer == e.layer) throw Error("", "layer '" + l.name + "' is edited twice");
    }
    std::sort(edits.begin(), edits.end(), [&](const LayerEdit& a, const LayerEdit& b) { return rank_[a.layer] < rank_[b.layer]; });
    for (const LayerEdit& e : edits) {
      Layer& l = edited_.layers[e.layer];
      l.texture = e.texture;
      l.alpha = e.alpha;
    }
    const Rendering reference = composite_reference(edited_);
    std::vector<MeshLocator> locators;
    for (const Layer& l : puppet.layers) locators.emplace_back(l.mesh);
    for (LayerEdit& e : edits) {
      Prepared p;
      p.layer = e.layer;
      const Layer& old = puppet.layers[e.layer];
      // The gap pairs (paper §7): a pixel the edit added to L, visible in the
      // edited reference, next to a visible pixel of another layer.
      const MeshLocator& on_l = locators[static_cast<std::size_t>(e.layer)];
      const int W = puppet.width, H = puppet.height;
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          if (reference.layer(x, y) != e.layer || opaque(old.alpha, x, y)) continue;
          const int nx[4] = {x + 1, x - 1, x, x}, ny[4] = {y, y, y + 1, y - 1};
          for (int k = 0; k < 4; ++k) {
            if (nx[k] < 0 || ny[k] < 0 || nx[k] >= W || ny[k] >= H) continue;
            const int other = reference.layer(nx[k], ny[k]);
            if (other < 0 || other == e.layer) continue;
            p.pairs.push_back({on_l.locate(Vec2d(x, y)), other, locators[other].locate(Vec2d(nx[k], ny[k]))});
          }
        }
      p.edit = std::move(e);
      prepared_.push_back(std::move(p));
    }
  }

  /// The frame with every edit carried into it.
  /// @param pose    the frame's fitted pose (fits the puppet)
  /// @param labels  W by H fitted labels: −1 background, else the layer index (STEM.labels.png minus 1)
  /// @param rgb     W by H by 3, the drawing
  /// @param alpha   W by H, the drawing's alpha; null for a drawing without alpha (on options.background)
  /// Throws lpuppet::Error for a pose that does not fit, or sizes or labels that do not match.
  PropagatedFrame operator()(const Pose& pose, const LabelImage& labels, const ImageF& rgb, const Mask* alpha) const {
    const Puppet& puppet = *puppet_;
    if (!pose.fits(puppet)) throw Error("", "the pose does not fit the puppet (layer or handle count)");
    const int W = rgb.width, H = rgb.height;
    if (rgb.channels != 3 || W <= 0 || H <= 0) throw Error("", "the drawing is empty or not RGB");
    if (labels.width != W || labels.height != H)
      throw Error("", "the labels are " + std::to_string(labels.width) + "x" + std::to_string(labels.height) +
                          ", the drawing " + std::to_string(W) + "x" + std::to_string(H));
    if (alpha && (alpha->width != W || alpha->height != H)) throw Error("", "the drawing's alpha is not its size");
    for (int v : labels.data)
      if (v < -1 || v >= puppet.layer_count())
        throw Error("", "the labels name layer " + std::to_string(v) + " but the puppet has " +
                            std::to_string(puppet.layer_count()) + " layers");
    PropagatedFrame out;
    out.rgb = rgb;
    out.alpha = alpha ? *alpha : Mask(W, H, 1, 255);
    const std::vector<Eigen::MatrixX2d> posed = posed_vertices(puppet, pose);
    const std::size_t N = static_cast<std::size_t>(W) * H;
    for (const Prepared& p : prepared_) {
      const int L = p.layer;
      const Layer& layer = puppet.layers[L];
      const Warp warp = warp_layer(layer, posed[L], W, H);
      // What lies behind L: the layers drawn before it (the others collapsed to a point draw nothing).
      std::vector<Eigen::MatrixX2d> behind_posed = posed;
      for (int l = 0; l < puppet.layer_count(); ++l)
        if (rank_[l] >= rank_[L]) behind_posed[l].setZero();
      const Rendering behind = render_vertices(edited_, behind_posed, RenderOptions{W, H});
      auto nearer = [&](int label) { return label >= 0 && rank_[label] > rank_[L]; };
      std::vector<std::uint8_t> fill(N, 0), source(N, 0);
      ImageF new_colour(W, H, 3, 0.f);
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          const int label = labels(x, y);
          if (nearer(label)) continue;
          double old_a = 0, new_a = 0, c[3] = {0, 0, 0};
          const float qx = warp.reference(x, y, 0), qy = warp.reference(x, y, 1);
          const bool reached = std::isfinite(qx) && inside(puppet, qx, qy);
          if (reached) {
            sample_bilinear<double>(layer.alpha, double(qx), double(qy), &old_a);
            sample_bilinear<double>(p.edit.alpha, double(qx), double(qy), &new_a);
            sample_bilinear<double>(p.edit.texture, double(qx), double(qy), c);
            old_a /= 255.0;
            new_a /= 255.0;
            if (new_a >= 0.5) {
              source[i] = 1;
              for (int k = 0; k < 3; ++k) new_colour(x, y, k) = static_cast<float>(c[k]);
            }
          }
          if (label == L) {
            if (reached && (old_a >= 0.5 || new_a >= 0.5)) {
              put(out, x, y, c, new_a, behind.color.pixel(x, y), behind.alpha(x, y) / 255.0, alpha != nullptr);
              ++(new_a >= 0.5 ? out.counts.recoloured : out.counts.uncovered);
            } else {
              fill[i] = 1;
            }
          } else if (reached && new_a > old_a && old_a < 0.5) {
            // the shape grew here: the new drawing over what the frame shows
            float under[3] = {out.rgb(x, y, 0), out.rgb(x, y, 1), out.rgb(x, y, 2)};
            put(out, x, y, c, new_a, under, out.alpha(x, y) / 255.0, alpha != nullptr);
            out.counts.grown += new_a >= 0.5;
          }
        }
      // The gaps between a part the edit added to L and the layer it touched in the reference.
      const double reach = options_.gap * pose.scale, longest = options_.max_gap * pose.scale;
      for (const Pair& pr : p.pairs) {
        const Vec2d a = apply_scale<double>(pose.scale, puppet.centroid,
                                            skin_point<double>(layer, pose.layers[L].data(), pr.on_layer));
        const Vec2d b = apply_scale<double>(pose.scale, puppet.centroid,
                                            skin_point<double>(puppet.layers[pr.other], pose.layers[pr.other].data(), pr.on_other));
        const double d = (b - a).norm();
        if (!(d > reach) || d > longest) continue;  // held together, or sliding layers rather than an opening
        const int steps = static_cast<int>(std::ceil(2 * d));
        for (int s = 0; s <= steps; ++s) {
          const Vec2d q = a + (b - a) * (static_cast<double>(s) / steps);
          const int x = static_cast<int>(std::lround(q.x())), y = static_cast<int>(std::lround(q.y()));
          if (x < 0 || y < 0 || x >= W || y >= H) continue;
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          const int label = labels(x, y);
          if (!source[i] && (label < 0 || label == L)) fill[i] = 1;  // what another layer shows there stays
        }
      }
      // The fill: the colour of the nearest pixel of the warped new drawing.
      const bool any_source = std::find(source.begin(), source.end(), 1) != source.end();
      const std::vector<int> nearest = any_source ? nearest_marked_pixel(source, W, H) : std::vector<int>();
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          const std::size_t i = static_cast<std::size_t>(y) * W + x;
          if (!fill[i]) continue;
          if (any_source) {
            const int s = nearest[i];
            for (int k = 0; k < 3; ++k) out.rgb(x, y, k) = new_colour.data[3 * static_cast<std::size_t>(s) + k];
            out.alpha(x, y) = 255;
            ++out.counts.filled;
          } else if (labels(x, y) == L) {  // L is nowhere in this frame's warp: what lies behind
            const double none[3] = {0, 0, 0};
            put(out, x, y, none, 0.0, behind.color.pixel(x, y), behind.alpha(x, y) / 255.0, alpha != nullptr);
            ++out.counts.uncovered;
          }
        }
    }
    return out;
  }

 private:
  struct Pair {
    MeshPoint on_layer;  ///< the pixel the edit added, on L's mesh
    int other = -1;      ///< the layer it touched
    MeshPoint on_other;  ///< the touching pixel on that layer's mesh
  };
  struct Prepared {
    int layer = -1;
    LayerEdit edit;
    std::vector<Pair> pairs;
  };
  struct Warp {
    ImageF reference;  ///< W by H by 2: the reference point of L at each pixel its posed mesh covers, NaN elsewhere
  };

  static bool inside(const Puppet& p, double x, double y) {
    return x >= -0.5 && y >= -0.5 && x <= p.width - 0.5 && y <= p.height - 0.5;
  }

  /// Rasterises one layer's posed mesh, margin included (the first face over each pixel, as render does).
  static Warp warp_layer(const Layer& layer, const Eigen::MatrixX2d& P, int W, int H) {
    Warp w;
    w.reference = ImageF(W, H, 2, std::numeric_limits<float>::quiet_NaN());
    const Eigen::MatrixX2d& R = layer.mesh.V;
    for (int f = 0; f < layer.mesh.face_count(); ++f) {
      const int i = layer.mesh.F(f, 0), j = layer.mesh.F(f, 1), k = layer.mesh.F(f, 2);
      detail::rasterize_triangle(P.row(i).transpose(), P.row(j).transpose(), P.row(k).transpose(), W, H,
                                 [&](int x, int y, double l0, double l1, double l2) {
                                   float* r = w.reference.pixel(x, y);
                                   if (std::isfinite(r[0])) return;
                                   r[0] = static_cast<float>(l0 * R(i, 0) + l1 * R(j, 0) + l2 * R(k, 0));
                                   r[1] = static_cast<float>(l0 * R(i, 1) + l1 * R(j, 1) + l2 * R(k, 1));
                                 });
    }
    return w;
  }

  /// Colour c with alpha a over (under, under_a) into the output pixel; a
  /// drawing without alpha gets the rest of the background colour.
  template <class U>
  void put(PropagatedFrame& out, int x, int y, const double* c, double a, const U* under, double under_a,
           bool has_alpha) const {
    a = std::clamp(a, 0.0, 1.0);
    under_a = std::clamp(under_a, 0.0, 1.0);
    const double A = a + (1 - a) * under_a;
    for (int k = 0; k < 3; ++k) {
      double v = A > 0 ? (a * c[k] + (1 - a) * under_a * double(under[k])) / A : 0.0;
      if (!has_alpha) v = A * v + (1 - A) * options_.background[static_cast<std::size_t>(k)];
      out.rgb(x, y, k) = static_cast<float>(v);
    }
    out.alpha(x, y) = has_alpha ? static_cast<std::uint8_t>(std::lround(255 * A)) : 255;
  }

  const Puppet* puppet_;
  PropagateOptions options_;
  Puppet edited_;  ///< the puppet with every edit applied (what lies behind a layer)
  std::vector<int> rank_;  ///< per layer, its place in back-to-front order
  std::vector<Prepared> prepared_;  ///< back to front
};

/// One frame with the edits carried into it (EditPropagator for one frame;
/// for many frames make the EditPropagator once).
template <class Deferred = void>
inline PropagatedFrame propagate_edits(const Puppet& puppet, const std::vector<LayerEdit>& edits, const Pose& pose,
                                       const LabelImage& labels, const ImageF& rgb, const Mask* alpha,
                                       const PropagateOptions& options = {}) {
  return EditPropagator(puppet, edits, options)(pose, labels, rgb, alpha);
}

}  // namespace lpuppet
