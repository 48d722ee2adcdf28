#pragma once
/// @file build.hpp
/// Builds what a puppet derives from its layers: per layer a mesh over the
/// opaque pixels plus margin (handles as vertices), skinning weights (one
/// handle: rigid; several: bounded biharmonic weights), and the centroid of
/// the global scale (docs/method.md §2).
#include "../core/error.hpp"
#include "puppet.hpp"
#include "triangulate.hpp"
#include "weights.hpp"

namespace lpuppet {

struct BuildOptions {
  TriangulateOptions mesh;
  BBWOptions weights;
};

/// Meshes one layer and computes its weights. Throws lpuppet::Error naming the layer.
inline void build_layer(Layer& layer, const BuildOptions& options = {}) {
  triangulate_layer(layer.alpha, layer.handles, options.mesh, layer.mesh, layer.handle_vertex);
  if (layer.handle_count() <= 1) {
    layer.weights = Eigen::MatrixXd::Ones(layer.mesh.vertex_count(), layer.handle_count());
  } else if (!bounded_biharmonic_weights(layer.mesh.V, layer.mesh.F, layer.handle_vertex, layer.weights,
                                         options.weights)) {
    throw Error(layer.image, "could not compute skinning weights for layer '" + layer.name + "'");
  }
  if (layer.textured.empty()) {
    layer.textured = Mask(layer.alpha.width, layer.alpha.height, 1, 0);
    for (std::size_t i = 0; i < layer.alpha.data.size(); ++i) layer.textured.data[i] = layer.alpha.data[i] >= 128 ? 255 : 0;
  }
}

/// Builds every layer and sets the centroid.
inline void build_puppet(Puppet& puppet, const BuildOptions& options = {}) {
  for (Layer& l : puppet.layers) build_layer(l, options);
  puppet.centroid = opaque_centroid(puppet);
}

}  // namespace lpuppet
