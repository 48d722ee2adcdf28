#pragma once
/// @file mesh.hpp
/// A 2-D triangle mesh (libigl layout) and point location on it.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "../core/geometry.hpp"

namespace lpuppet {

/// V: #V by 2 rest positions in reference pixels (also the texture coordinates);
/// F: #F by 3 vertex indices, every face with orient2d(a, b, c) > 0.
struct Mesh {
  Eigen::MatrixX2d V;
  Eigen::MatrixX3i F;
  int vertex_count() const { return static_cast<int>(V.rows()); }
  int face_count() const { return static_cast<int>(F.rows()); }
  Vec2d vertex(int i) const { return V.row(i).transpose(); }
};

/// Barycentric coordinates of p in triangle (a, b, c); they may be negative
/// (the affine extension of the triangle outside it).
inline Eigen::Vector3d barycentric(const Vec2d& p, const Vec2d& a, const Vec2d& b, const Vec2d& c) {
  const double d = orient2d<double>(a, b, c);
  if (std::abs(d) < 1e-300) return Eigen::Vector3d(1.0 / 3, 1.0 / 3, 1.0 / 3);
  const double l0 = orient2d<double>(p, b, c) / d;
  const double l1 = orient2d<double>(a, p, c) / d;
  return Eigen::Vector3d(l0, l1, 1.0 - l0 - l1);
}

/// Squared distance from p to the closed triangle (a, b, c).
inline double distance2_to_triangle(const Vec2d& p, const Vec2d& a, const Vec2d& b, const Vec2d& c) {
  const Eigen::Vector3d l = barycentric(p, a, b, c);
  if (l.minCoeff() >= 0) return 0.0;
  auto seg = [&](const Vec2d& u, const Vec2d& v) {
    const Vec2d e = v - u;
    const double n = e.squaredNorm();
    const double t = n > 0 ? std::clamp((p - u).dot(e) / n, 0.0, 1.0) : 0.0;
    return (u + t * e - p).squaredNorm();
  };
  return std::min({seg(a, b), seg(b, c), seg(c, a)});
}

/// Where a reference point sits on a mesh: a face and barycentric coordinates.
struct MeshPoint {
  int face = -1;
  Eigen::Vector3d bary = Eigen::Vector3d::Zero();
  bool inside = false;  ///< false: the affine extension of the nearest face (docs/method.md §2)
};

/// Point location by a uniform grid over face bounding boxes. For a point off
/// the mesh, the nearest face (docs/method.md §2: its affine extension).
class MeshLocator {
 public:
  MeshLocator() = default;
  explicit MeshLocator(const Mesh& mesh, double cell = 0) : mesh_(&mesh) {
    if (mesh.face_count() == 0) return;
    lo_ = mesh.V.colwise().minCoeff().transpose();
    const Vec2d hi = mesh.V.colwise().maxCoeff().transpose();
    if (cell <= 0) {
      double mean_edge = 0;
      for (int f = 0; f < mesh.face_count(); ++f)
        mean_edge += (mesh.vertex(mesh.F(f, 0)) - mesh.vertex(mesh.F(f, 1))).norm();
      cell = std::max(1.0, 2.0 * mean_edge / mesh.face_count());
    }
    cell_ = cell;
    nx_ = std::max(1, static_cast<int>(std::ceil((hi.x() - lo_.x()) / cell_)) + 1);
    ny_ = std::max(1, static_cast<int>(std::ceil((hi.y() - lo_.y()) / cell_)) + 1);
    cells_.assign(static_cast<std::size_t>(nx_) * ny_, {});
    for (int f = 0; f < mesh.face_count(); ++f) {
      Vec2d bmin = mesh.vertex(mesh.F(f, 0)), bmax = bmin;
      for (int k = 1; k < 3; ++k) {
        bmin = bmin.cwiseMin(mesh.vertex(mesh.F(f, k)));
        bmax = bmax.cwiseMax(mesh.vertex(mesh.F(f, k)));
      }
      const int x0 = cx(bmin.x()), x1 = cx(bmax.x()), y0 = cy(bmin.y()), y1 = cy(bmax.y());
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) cells_[static_cast<std::size_t>(y) * nx_ + x].push_back(f);
    }
  }

  /// @param p  a reference point (pixels)
  MeshPoint locate(const Vec2d& p) const {
    MeshPoint out;
    if (!mesh_ || mesh_->face_count() == 0) return out;
    const int x = cx(p.x()), y = cy(p.y());
    const bool in_grid = p.x() >= lo_.x() - cell_ && p.y() >= lo_.y() - cell_ &&
                         p.x() <= lo_.x() + nx_ * cell_ && p.y() <= lo_.y() + ny_ * cell_;
    if (in_grid) {
      for (int f : cells_[static_cast<std::size_t>(y) * nx_ + x]) {
        const Eigen::Vector3d l = bary(f, p);
        if (l.minCoeff() >= -1e-12) {
          out.face = f;
          out.bary = l;
          out.inside = true;
          return out;
        }
      }
    }
    // Off the mesh: search rings of cells outward for the nearest face.
    double best = std::numeric_limits<double>::infinity();
    const int max_ring = std::max(nx_, ny_) + 1;
    for (int r = 0; r <= max_ring; ++r) {
      for (int yy = y - r; yy <= y + r; ++yy)
        for (int xx = x - r; xx <= x + r; ++xx) {
          if (std::max(std::abs(xx - x), std::abs(yy - y)) != r) continue;
          if (xx < 0 || yy < 0 || xx >= nx_ || yy >= ny_) continue;
          for (int f : cells_[static_cast<std::size_t>(yy) * nx_ + xx]) {
            const double d = distance2_to_triangle(p, v(f, 0), v(f, 1), v(f, 2));
            if (d < best) {
              best = d;
              out.face = f;
            }
          }
        }
      // Faces within ring r are at least (r - 1) cells away from p's cell border.
      if (out.face >= 0 && best <= (r * cell_) * (r * cell_)) break;
    }
    if (out.face >= 0) out.bary = bary(out.face, p);
    return out;
  }

  const Mesh* mesh() const { return mesh_; }

 private:
  Vec2d v(int f, int k) const { return mesh_->vertex(mesh_->F(f, k)); }
  Eigen::Vector3d bary(int f, const Vec2d& p) const { return barycentric(p, v(f, 0), v(f, 1), v(f, 2)); }
  int cx(double x) const { return std::clamp(static_cast<int>(std::floor((x - lo_.x()) / cell_)), 0, nx_ - 1); }
  int cy(double y) const { return std::clamp(static_cast<int>(std::floor((y - lo_.y()) / cell_)), 0, ny_ - 1); }

  const Mesh* mesh_ = nullptr;
  Vec2d lo_ = Vec2d::Zero();
  double cell_ = 1;
  int nx_ = 0, ny_ = 0;
  std::vector<std::vector<int>> cells_;
};

}  // namespace lpuppet
