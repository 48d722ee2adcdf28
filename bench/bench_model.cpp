// The puppet's model: meshing time and triangle quality for a 300×400 layer,
// BBW time for a 2,000-vertex layer with 10 handles, and rendering time of a
// 7-layer 300×400 puppet against OpenCV (warpAffine + alpha compositing of
// each rigid layer, the same picture) measured in the same run.
// Usage: bench_model [--quick]
#include <cmath>
#include <cstdio>
#include <cstring>
#include <lpuppet/model/build.hpp>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/synth/characters.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "timing.hpp"

using namespace lpuppet;

namespace {

// A blobby 300×400 layer: a union of random ellipses with a hole.
Mask blob_layer(int W, int H, std::uint64_t seed) {
  cv::Mat m(H, W, CV_8U, cv::Scalar(0));
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  for (int i = 0; i < 6; ++i)
    cv::ellipse(m, cv::Point(static_cast<int>(W * (0.3 + 0.4 * u(rng))), static_cast<int>(H * (0.25 + 0.5 * u(rng)))),
                cv::Size(static_cast<int>(W * (0.1 + 0.15 * u(rng))), static_cast<int>(H * (0.1 + 0.15 * u(rng)))),
                360 * u(rng), 0, 360, cv::Scalar(255), cv::FILLED);
  cv::circle(m, cv::Point(W / 2, H / 2), W / 12, cv::Scalar(0), cv::FILLED);
  Mask out(W, H, 1, 0);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) out(x, y) = m.at<std::uint8_t>(y, x);
  return out;
}

std::vector<Vec2d> opaque_points(const Mask& a, int n, std::uint64_t seed) {
  std::vector<Vec2d> pts;
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> ux(0, a.width - 1), uy(0, a.height - 1);
  while (static_cast<int>(pts.size()) < n) {
    const int x = ux(rng), y = uy(rng);
    bool far = opaque(a, x, y);
    for (const Vec2d& p : pts) far = far && (p - Vec2d(x, y)).norm() > 25;
    if (far) pts.push_back(Vec2d(x, y));
  }
  return pts;
}

// The peer renderer: for rigid layers, warpAffine of texture and alpha, composited back to front.
void opencv_render(const std::vector<cv::Mat>& rgba, const std::vector<cv::Mat>& affine, cv::Mat& out) {
  out = cv::Mat(rgba[0].rows, rgba[0].cols, CV_32FC3, cv::Scalar(0, 0, 0));
  cv::Mat warped, alpha3;
  std::vector<cv::Mat> ch;
  for (std::size_t l = 0; l < rgba.size(); ++l) {
    cv::warpAffine(rgba[l], warped, affine[l], rgba[l].size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
    cv::split(warped, ch);
    cv::Mat a = ch[3];
    cv::Mat col;
    cv::merge(std::vector<cv::Mat>{ch[0], ch[1], ch[2]}, col);
    cv::merge(std::vector<cv::Mat>{a, a, a}, alpha3);
    out = col.mul(alpha3) + out.mul(cv::Scalar(1, 1, 1) - alpha3);
  }
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && !std::strcmp(argv[1], "--quick");
  const int reps = quick ? 3 : 15;

  // ---- meshing ----------------------------------------------------------------
  const Mask layer = blob_layer(300, 400, 5);
  const std::vector<Vec2d> handles = opaque_points(layer, 10, 6);
  Mesh mesh;
  std::vector<int> hv;
  TriangulateOptions topt;
  const double t_mesh = bench::median_seconds(reps, [&] { triangulate_layer(layer, handles, topt, mesh, hv); });
  const MeshQuality q = mesh_quality(mesh);
  std::printf("## The puppet's model (median of %d runs, one core)\n\n", reps);
  std::printf("| what | size | time (ms) | notes |\n|---|---|---|---|\n");
  std::printf("| meshing a 300×400 layer (margin 10 %%, automatic edge length) | %d vertices, %d faces | %.2f | min angle "
              "%.1f°, max edge %.1f px |\n",
              mesh.vertex_count(), mesh.face_count(), t_mesh * 1e3, q.min_angle, q.max_edge);

  // ---- BBW: a 2,000-vertex mesh, 10 handles -------------------------------------
  TriangulateOptions fine = topt;
  for (double e = 12; e > 2; e *= 0.95) {
    fine.max_edge = e;
    triangulate_layer(layer, handles, fine, mesh, hv);
    if (mesh.vertex_count() >= 2000) break;
  }
  Eigen::MatrixXd W;
  const double t_bbw = bench::median_seconds(reps, [&] { bounded_biharmonic_weights(mesh.V, mesh.F, hv, W); });
  std::printf("| bounded biharmonic weights, 10 handles | %d vertices | %.2f | aim < 50 ms |\n", mesh.vertex_count(),
              t_bbw * 1e3);

  // ---- rendering a 7-layer 300×400 puppet, rigid layers ------------------------
  GeneratedCharacter gc = make_character(CharacterKind::articulated, 4);  // 8 layers
  Puppet puppet = gc.built_puppet();
  while (puppet.layer_count() > 7) puppet.layers.pop_back();
  std::mt19937_64 rng(9);
  Pose pose = Pose::reference(puppet);
  std::uniform_real_distribution<double> ua(-0.4, 0.4), ut(-10, 10);
  for (auto& v : pose.layers)
    for (int i = 0; i < v.size(); i += 3) v[i] = ua(rng), v[i + 1] = ut(rng), v[i + 2] = ut(rng);
  // Keep rigid layers only so the peer draws the same picture.
  bool all_rigid = true;
  for (const Layer& l : puppet.layers) all_rigid = all_rigid && l.handle_count() == 1;
  Rendering r;
  const double t_ours = bench::median_seconds(reps * 4, [&] { render_into(puppet, pose, r); });
  const double t_fresh = bench::median_seconds(reps * 4, [&] { r = render(puppet, pose); });
  std::vector<cv::Mat> rgba, affine;
  for (int l : puppet.back_to_front()) {
    const Layer& L = puppet.layers[l];
    cv::Mat m(L.alpha.height, L.alpha.width, CV_32FC4);
    for (int y = 0; y < m.rows; ++y)
      for (int x = 0; x < m.cols; ++x)
        m.at<cv::Vec4f>(y, x) = cv::Vec4f(L.texture(x, y, 0), L.texture(x, y, 1), L.texture(x, y, 2), L.alpha(x, y) / 255.f);
    rgba.push_back(m);
    // x' = R(θ)(x − h) + h + t for the first handle
    const double th = pose.layers[l][0];
    const Vec2d h = L.handles[0], t(pose.layers[l][1], pose.layers[l][2]);
    const Vec2d off = h + t - rotate<double>(th, h);
    affine.push_back((cv::Mat_<double>(2, 3) << std::cos(th), -std::sin(th), off.x(), std::sin(th), std::cos(th), off.y()));
  }
  cv::Mat peer;
  const double t_cv = bench::median_seconds(reps * 4, [&] { opencv_render(rgba, affine, peer); });
  int faces = 0;
  for (const Layer& l : puppet.layers) faces += l.mesh.face_count();
  std::printf("| rendering a %d-layer 300×400 puppet (colour, alpha, layer, inverse map) | %d faces | %.2f | OpenCV "
              "warpAffine + compositing (colour only%s): %.2f ms, ratio ours/OpenCV %.2f; aim < 2 ms; with fresh buffers each time %.2f ms |\n",
              puppet.layer_count(), faces, t_ours * 1e3, all_rigid ? "" : ", first handle of each layer", t_cv * 1e3,
              t_ours / t_cv, t_fresh * 1e3);
  return 0;
}
