#pragma once
/// @file puppet.hpp
/// The puppet (docs/method.md §2): a tree of layers, each with texture and alpha in
/// reference-frame pixels, a depth (smaller is nearer), handles, joints to its
/// parent, a mesh and skinning weights.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "../core/image.hpp"
#include "mesh.hpp"

namespace lpuppet {

enum class JointType { hinge, welded };

inline const char* to_string(JointType t) { return t == JointType::hinge ? "hinge" : "welded"; }

/// A joint of a layer to its parent: a reference point followed on both layers.
struct Joint {
  Vec2d at = Vec2d::Zero();
  JointType type = JointType::hinge;
};

struct Layer {
  std::string name;
  std::string image;              ///< file name of its PNG inside the puppet folder
  int depth = 0;                  ///< smaller is nearer the viewer
  int parent = -1;                ///< index into Puppet::layers, -1 for the root
  std::vector<Vec2d> handles;     ///< rest positions h_i
  std::vector<Joint> joints;      ///< joints to the parent

  ImageF texture;                 ///< RGB in [0, 1], reference frame size
  Mask alpha;                     ///< 0..255, reference frame size
  Mask textured;                  ///< 255 where the texture is known (opaque or completed)

  Mesh mesh;                      ///< covers the opaque pixels plus a transparent margin
  std::vector<int> handle_vertex; ///< mesh vertex of each handle
  Eigen::MatrixXd weights;        ///< #V by #handles, rows sum to one (BBW, docs/method.md §2)

  int handle_count() const { return static_cast<int>(handles.size()); }
  int parameter_count() const { return 3 * handle_count(); }
};

struct Puppet {
  int width = 0;                  ///< reference frame size
  int height = 0;
  std::vector<Layer> layers;
  Vec2d centroid = Vec2d::Zero(); ///< centre of the global scale (docs/method.md §2)

  int layer_count() const { return static_cast<int>(layers.size()); }
  int find_layer(const std::string& name) const {
    for (int i = 0; i < layer_count(); ++i)
      if (layers[i].name == name) return i;
    return -1;
  }
  int root() const {
    for (int i = 0; i < layer_count(); ++i)
      if (layers[i].parent < 0) return i;
    return -1;
  }
  /// Layers in tree order: every parent before its children (breadth first from the root).
  std::vector<int> tree_order() const {
    std::vector<int> order;
    for (int i = 0; i < layer_count(); ++i)
      if (layers[i].parent < 0) order.push_back(i);
    for (std::size_t k = 0; k < order.size(); ++k)
      for (int i = 0; i < layer_count(); ++i)
        if (layers[i].parent == order[k]) order.push_back(i);
    return order;
  }
  /// Layers from back (largest depth) to front; ties by index.
  std::vector<int> back_to_front() const {
    std::vector<int> order(layers.size());
    for (int i = 0; i < layer_count(); ++i) order[i] = i;
    std::stable_sort(order.begin(), order.end(),
                     [&](int a, int b) { return layers[a].depth > layers[b].depth; });
    return order;
  }
};

/// Centroid of all opaque pixels of all layers (the centre of the global scale).
inline Vec2d opaque_centroid(const Puppet& p) {
  Vec2d sum = Vec2d::Zero();
  double n = 0;
  for (const Layer& l : p.layers)
    for (int y = 0; y < l.alpha.height; ++y)
      for (int x = 0; x < l.alpha.width; ++x)
        if (opaque(l.alpha, x, y)) {
          sum += Vec2d(x, y);
          n += 1;
        }
  return n > 0 ? Vec2d(sum / n) : Vec2d(0.5 * (p.width - 1), 0.5 * (p.height - 1));
}

}  // namespace lpuppet
