#pragma once
// Hand-built puppets for unit tests that must not depend on the mesher or BBW:
// rectangular layers meshed by a regular grid, weights by a simple formula.
#include <lpuppet/model/puppet.hpp>

namespace lpuppet::test {

/// A regular grid of n×m cells over [x0, x0 + n·h] × [y0, y0 + m·h], two CCW faces a cell.
inline Mesh grid_mesh(int n, int m, double h, double x0 = 0, double y0 = 0) {
  Mesh mesh;
  mesh.V.resize((n + 1) * (m + 1), 2);
  for (int j = 0; j <= m; ++j)
    for (int i = 0; i <= n; ++i) mesh.V.row(j * (n + 1) + i) << x0 + i * h, y0 + j * h;
  mesh.F.resize(2 * n * m, 3);
  int f = 0;
  for (int j = 0; j < m; ++j)
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      mesh.F.row(f++) << a, b, d;
      mesh.F.row(f++) << a, d, c;
    }
  return mesh;
}

/// A rectangular layer: opaque over pixels [x0, x1) × [y0, y1) of a W×H frame
/// with a texture that varies per pixel; a grid mesh covering the pixel squares
/// plus `margin` px; handles at the given points; weights = normalised inverse
/// squared distance to the handles (smooth, a partition of unity, δ at handles
/// only approximately: good enough for LBS and rendering tests).
inline Layer rect_layer(const std::string& name, int W, int H, int x0, int y0, int x1, int y1, int depth,
                        std::vector<Vec2d> handles, double margin = 2, double cell = 4) {
  Layer l;
  l.name = name;
  l.image = name + ".png";
  l.depth = depth;
  l.handles = std::move(handles);
  l.texture = ImageF(W, H, 3, 0.f);
  l.alpha = Mask(W, H, 1, 0);
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) {
      l.alpha(x, y) = 255;
      l.texture(x, y, 0) = static_cast<float>((x * 37 + y * 11) % 256) / 255.f;
      l.texture(x, y, 1) = static_cast<float>((x * 5 + y * 71) % 256) / 255.f;
      l.texture(x, y, 2) = static_cast<float>(depth * 40 % 256) / 255.f;
    }
  l.textured = l.alpha;
  const double lx = x0 - 0.5 - margin, ly = y0 - 0.5 - margin;
  const double wx = (x1 - x0) + 2 * margin, wy = (y1 - y0) + 2 * margin;
  const int n = std::max(1, static_cast<int>(std::ceil(wx / cell))), m = std::max(1, static_cast<int>(std::ceil(wy / cell)));
  l.mesh = grid_mesh(n, m, 1.0, 0, 0);
  for (int v = 0; v < l.mesh.vertex_count(); ++v) {
    l.mesh.V(v, 0) = lx + l.mesh.V(v, 0) * wx / n;
    l.mesh.V(v, 1) = ly + l.mesh.V(v, 1) * wy / m;
  }
  const int k = static_cast<int>(l.handles.size());
  l.weights.resize(l.mesh.vertex_count(), k);
  for (int v = 0; v < l.mesh.vertex_count(); ++v) {
    double sum = 0;
    for (int i = 0; i < k; ++i) {
      const double d2 = (l.mesh.vertex(v) - l.handles[i]).squaredNorm();
      l.weights(v, i) = 1.0 / (1e-6 + d2);
      sum += l.weights(v, i);
    }
    l.weights.row(v) /= sum;
  }
  l.handle_vertex.assign(k, -1);
  return l;
}

}  // namespace lpuppet::test
