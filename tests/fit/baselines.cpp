// The baselines of docs/method.md §11 (fit/baselines.hpp): the single-layer ARAP model,
// the layered rigid model and the identity model, their structure, and that
// capture_pose fits them like any puppet.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <lpuppet/fit/baselines.hpp>
#include <lpuppet/fit/capture.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>
#include <string>

#include "../support/fit_truth.hpp"
#include "../synth/cache.hpp"

using namespace lpuppet;

namespace {

Pose mild_pose(const Puppet& truth, std::uint64_t seed) {
  PoseRanges r;
  r.limb = 25.0 * 3.14159265358979 / 180;
  r.body_rotation = 8.0 * 3.14159265358979 / 180;
  r.translation = 8;
  r.scale_min = 0.97;
  r.scale_max = 1.03;
  std::mt19937_64 rng(seed);
  return random_pose(truth, rng, r);
}

bool on_opaque_pixel(const Layer& l, const Vec2d& h) {
  const int x = static_cast<int>(std::lround(h.x())), y = static_cast<int>(std::lround(h.y()));
  return l.alpha.contains(x, y) && opaque(l.alpha, x, y);
}

void check_quick_fit(const ModelPuppet& model, const GeneratedCharacter& gc, const std::string& what) {
  const TruthFrame f = render_truth(gc.truth, mild_pose(gc.truth, 41));
  CaptureOptions options;
  options.max_iterations = 2;
  const CaptureResult r = capture_pose(model.puppet, Pose::reference(model.puppet), test::target_of(f), options);
  MESSAGE(what << ": " << r.iterations << " iterations, confidence " << r.confidence << ", " << r.seconds << " s");
  CHECK(r.pose.fits(model.puppet));
  CHECK(test::finite_pose(r.pose));
  CHECK(r.iterations >= 1);
  CHECK(r.iterations <= 2);
  CHECK(r.confidence >= 0.0);
  CHECK(r.confidence <= 1.0);
  CHECK(r.soft_masks.size() == model.puppet.layers.size());
  long bad_labels = 0;
  for (int v : r.labels.data) bad_labels += v < -1 || v >= model.puppet.layer_count();
  CHECK(bad_labels == 0);
}

}  // namespace

TEST_CASE("single_layer_model: one layer holding the composite, handles on a grid of opaque pixels") {
  const Puppet& puppet = test::built(CharacterKind::articulated, 7);
  const Rendering ref = composite_reference(puppet);
  const ModelPuppet coarse = single_layer_model(puppet, 3);
  const ModelPuppet fine = single_layer_model(puppet, 6);
  for (const ModelPuppet* m : {&coarse, &fine}) {
    REQUIRE(m->puppet.layer_count() == 1);
    const Layer& l = m->puppet.layers[0];
    CHECK(m->puppet.width == puppet.width);
    CHECK(m->puppet.height == puppet.height);
    CHECK(l.parent == -1);
    CHECK(l.joints.empty());
    CHECK(l.texture.data == ref.color.data);  // the texture is the reference composite
    CHECK(l.alpha.data == ref.alpha.data);
    CHECK(l.handle_count() >= 2);
    for (const Vec2d& h : l.handles) CHECK(on_opaque_pixel(l, h));
    double closest = std::numeric_limits<double>::infinity();  // one handle a cell: no two alike
    for (std::size_t i = 0; i < l.handles.size(); ++i)
      for (std::size_t j = i + 1; j < l.handles.size(); ++j) closest = std::min(closest, (l.handles[i] - l.handles[j]).norm());
    CHECK(closest >= 1.0);
    // Built: a mesh, weights per handle, rows summing to one.
    CHECK(l.mesh.vertex_count() > 0);
    CHECK(l.weights.rows() == l.mesh.vertex_count());
    CHECK(l.weights.cols() == l.handle_count());
    CHECK((l.weights.rowwise().sum().array() - 1.0).abs().maxCoeff() < 1e-6);
    // Every puppet layer is carried by model layer 0.
    CHECK(m->layer_of == std::vector<int>(puppet.layers.size(), 0));
    CHECK(m->puppet.centroid.isApprox(opaque_centroid(m->puppet)));
  }
  MESSAGE("single-layer handles: grid 3 -> " << coarse.puppet.layers[0].handle_count() << ", grid 6 -> "
                                             << fine.puppet.layers[0].handle_count());
  CHECK(coarse.puppet.layers[0].handle_count() < fine.puppet.layers[0].handle_count());
  CHECK(single_layer_model(puppet, 1).puppet.layers[0].handle_count() == 1);
  CHECK_THROWS_AS(single_layer_model(puppet, 0), Error);
}

TEST_CASE("layered_rigid_model: one handle a layer, the same layers, joints and depths") {
  // A mixed character has multi-handle layers (torso, arms, tail).
  const Puppet& puppet = test::built(CharacterKind::mixed, 4);
  int multi = 0;
  for (const Layer& l : puppet.layers) multi += l.handle_count() > 1;
  REQUIRE(multi >= 2);
  const ModelPuppet m = layered_rigid_model(puppet);
  REQUIRE(m.puppet.layer_count() == puppet.layer_count());
  CHECK(m.puppet.width == puppet.width);
  CHECK(m.puppet.height == puppet.height);
  for (int i = 0; i < puppet.layer_count(); ++i) {
    const Layer& a = puppet.layers[i];
    const Layer& b = m.puppet.layers[i];
    CAPTURE(a.name);
    CHECK(b.name == a.name);
    CHECK(b.parent == a.parent);
    CHECK(b.depth == a.depth);
    REQUIRE(b.joints.size() == a.joints.size());
    for (std::size_t j = 0; j < a.joints.size(); ++j) {
      CHECK(b.joints[j].at == a.joints[j].at);
      CHECK(b.joints[j].type == a.joints[j].type);
    }
    CHECK(b.texture.data == a.texture.data);
    CHECK(b.alpha.data == a.alpha.data);
    REQUIRE(b.handle_count() == 1);
    bool one_of_them = false;
    for (const Vec2d& h : a.handles) one_of_them = one_of_them || h == b.handles[0];
    CHECK(one_of_them);  // one of the layer's own handles (the one nearest its centroid)
    CHECK(b.weights.cols() == 1);
    CHECK(b.weights.rows() == b.mesh.vertex_count());
    CHECK((b.weights.array() == 1.0).all());
    if (a.handle_count() == 1) CHECK(b.handles[0] == a.handles[0]);
  }
  CHECK(m.puppet.centroid.isApprox(puppet.centroid));
  std::vector<int> identity;
  for (int i = 0; i < puppet.layer_count(); ++i) identity.push_back(i);
  CHECK(m.layer_of == identity);
  CHECK(layered_model(puppet).layer_of == identity);
  CHECK(layered_model(puppet).puppet.layer_count() == puppet.layer_count());
}

TEST_CASE("capture_pose fits the baselines like any puppet") {
  const GeneratedCharacter& articulated = test::character(CharacterKind::articulated, 7);
  const Puppet& puppet = test::built(CharacterKind::articulated, 7);
  check_quick_fit(single_layer_model(puppet, 3), articulated, "single-layer ARAP (grid 3), articulated");
  check_quick_fit(layered_rigid_model(puppet), articulated, "layered rigid, articulated");
  // On a mixed character the rigid model really differs from the puppet.
  check_quick_fit(layered_rigid_model(test::built(CharacterKind::mixed, 4)), test::character(CharacterKind::mixed, 4),
                  "layered rigid, mixed");
}
