#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <lpuppet/render/rasterize.hpp>
#include <lpuppet/synth/characters.hpp>

#include "cache.hpp"

using namespace lpuppet;
using test::character;

namespace {

const std::uint64_t kSeeds[] = {0, 1};

bool near_opaque(const Mask& a, const Vec2d& p, double r) {
  for (int y = static_cast<int>(std::floor(p.y() - r)); y <= static_cast<int>(std::ceil(p.y() + r)); ++y)
    for (int x = static_cast<int>(std::floor(p.x() - r)); x <= static_cast<int>(std::ceil(p.x() + r)); ++x)
      if (a.contains(x, y) && opaque(a, x, y) && (Vec2d(x, y) - p).norm() <= r) return true;
  return false;
}

int opaque_count(const Mask& a) {
  int n = 0;
  for (auto v : a.data) n += v >= 128;
  return n;
}

int total_handles(const Puppet& p) {
  int n = 0;
  for (const Layer& l : p.layers) n += l.handle_count();
  return n;
}

/// Fraction of a layer's interior pixels (opaque, 4 px from its edge) whose
/// colour differs from the layer's most frequent colour.
double textured_fraction(const Layer& l) {
  std::map<std::array<int, 3>, int> hist;
  std::vector<std::array<int, 3>> px;
  for (int y = 4; y < l.alpha.height - 4; ++y)
    for (int x = 4; x < l.alpha.width - 4; ++x) {
      bool inside = true;
      for (int dy = -4; dy <= 4 && inside; ++dy)
        for (int dx = -4; dx <= 4 && inside; ++dx) inside = opaque(l.alpha, x + dx, y + dy);
      if (!inside) continue;
      std::array<int, 3> c;
      for (int k = 0; k < 3; ++k) c[k] = static_cast<int>(std::lround(l.texture(x, y, k) * 255));
      ++hist[c];
      px.push_back(c);
    }
  if (px.empty()) return 0;
  int mode = 0;
  for (const auto& [c, n] : hist) mode = std::max(mode, n);
  return 1.0 - double(mode) / px.size();
}

}  // namespace

TEST_CASE("character kinds print and parse by name") {
  CHECK(all_character_kinds().size() == 5);
  for (CharacterKind k : all_character_kinds()) CHECK(parse_character_kind(to_string(k)) == k);
  CHECK(std::string(to_string(CharacterKind::low_texture)) == "low-texture");
  CHECK(parse_character_kind("low_texture") == CharacterKind::low_texture);
  CHECK_THROWS_AS(parse_character_kind("robot"), Error);
}

TEST_CASE("every kind makes a well-formed puppet tree") {
  for (CharacterKind kind : all_character_kinds())
    for (std::uint64_t seed : kSeeds) {
      const std::string kind_name = to_string(kind);
      CAPTURE(kind_name);
      CAPTURE(seed);
      const GeneratedCharacter& ch = character(kind, seed);
      const Puppet& p = ch.puppet;
      CHECK(ch.kind == kind);
      CHECK(p.width == 300);
      CHECK(p.height == 400);
      REQUIRE(p.layer_count() >= 1);
      // One root, parents valid, the tree reaches every layer, names and depths distinct.
      int roots = 0;
      std::set<std::string> names;
      std::set<int> depths;
      for (const Layer& l : p.layers) {
        roots += l.parent < 0;
        CHECK(l.parent < p.layer_count());
        CHECK(l.image == l.name + ".png");
        names.insert(l.name);
        depths.insert(l.depth);
        CHECK(l.texture.width == 300);
        CHECK(l.texture.channels == 3);
        CHECK(l.alpha.width == 300);
        CHECK(l.alpha.height == 400);
        CHECK(l.mesh.vertex_count() == 0);  // handed over unbuilt
        CHECK(opaque_count(l.alpha) > 50);
        if (l.parent >= 0)
          CHECK(l.joints.size() == 1);
        else
          CHECK(l.joints.empty());
      }
      CHECK(roots == 1);
      CHECK(names.size() == p.layers.size());
      CHECK(depths.size() == p.layers.size());
      CHECK(p.tree_order().size() == p.layers.size());
      CHECK(p.centroid.isApprox(opaque_centroid(p)));
    }
}

TEST_CASE("layer and handle counts follow the kind") {
  for (std::uint64_t seed : kSeeds) {
    CAPTURE(seed);
    for (CharacterKind kind : {CharacterKind::articulated, CharacterKind::occlusion, CharacterKind::low_texture}) {
      const std::string kind_name = to_string(kind);
      CAPTURE(kind_name);
      const Puppet& p = character(kind, seed).puppet;
      CHECK(p.layer_count() >= 6);
      CHECK(p.layer_count() <= 9);
      for (const Layer& l : p.layers) CHECK(l.handle_count() == 1);
      CHECK(p.find_layer("torso") == p.root());
      CHECK(p.find_layer("head") >= 0);
    }
    {
      const Puppet& p = character(CharacterKind::deformable, seed).puppet;
      CHECK(p.layer_count() >= 1);
      CHECK(p.layer_count() <= 3);
      CHECK(total_handles(p) >= 5);
      CHECK(total_handles(p) <= 12);
      int most = 0;
      for (const Layer& l : p.layers) most = std::max(most, l.handle_count());
      CHECK(most >= 5);
    }
    {
      const Puppet& p = character(CharacterKind::mixed, seed).puppet;
      CHECK(p.layer_count() >= 6);
      CHECK(p.layer_count() <= 9);
      int rigid = 0, multi = 0;
      for (const Layer& l : p.layers) (l.handle_count() == 1 ? rigid : multi) += 1;
      CHECK(rigid >= 3);
      CHECK(multi >= 3);
      CHECK(p.find_layer("tail") >= 0);
      CHECK(p.layers[p.find_layer("tail")].handle_count() >= 3);
    }
  }
  // Over several seeds the articulated kind covers whole and split arms, with and without a hat.
  std::set<int> counts;
  bool welded = false;
  for (std::uint64_t seed = 0; seed < 6; ++seed) {
    const Puppet& p = character(CharacterKind::articulated, seed).puppet;
    counts.insert(p.layer_count());
    for (const Layer& l : p.layers)
      for (const Joint& j : l.joints) welded = welded || j.type == JointType::welded;
  }
  CHECK(counts.size() >= 2);
  CHECK(welded);
}

TEST_CASE("handles lie on opaque pixels and joints within 3 px of both layers") {
  for (CharacterKind kind : all_character_kinds())
    for (std::uint64_t seed : kSeeds) {
      const std::string kind_name = to_string(kind);
      CAPTURE(kind_name);
      CAPTURE(seed);
      const Puppet& p = character(kind, seed).puppet;
      for (const Layer& l : p.layers) {
        CAPTURE(l.name);
        for (const Vec2d& h : l.handles) {
          const int x = static_cast<int>(std::lround(h.x())), y = static_cast<int>(std::lround(h.y()));
          REQUIRE(l.alpha.contains(x, y));
          CHECK(opaque(l.alpha, x, y));
        }
        for (std::size_t i = 0; i < l.handles.size(); ++i)
          for (std::size_t j = i + 1; j < l.handles.size(); ++j) CHECK((l.handles[i] - l.handles[j]).norm() > 3);
        for (const Joint& j : l.joints) {
          CHECK(near_opaque(l.alpha, j.at, 3));
          CHECK(near_opaque(p.layers[l.parent].alpha, j.at, 3));
        }
      }
    }
}

TEST_CASE("the character fills about two thirds of the frame height, inside it") {
  for (CharacterKind kind : all_character_kinds())
    for (std::uint64_t seed : kSeeds) {
      const std::string kind_name = to_string(kind);
      CAPTURE(kind_name);
      CAPTURE(seed);
      const Puppet& t = character(kind, seed).truth;
      int x0 = 1 << 20, y0 = 1 << 20, x1 = -1, y1 = -1;
      for (const Layer& l : t.layers)
        for (int y = 0; y < l.alpha.height; ++y)
          for (int x = 0; x < l.alpha.width; ++x)
            if (opaque(l.alpha, x, y)) {
              x0 = std::min(x0, x);
              x1 = std::max(x1, x);
              y0 = std::min(y0, y);
              y1 = std::max(y1, y);
            }
      const double fill = (y1 - y0 + 1) / 400.0;
      CHECK(fill >= 0.58);
      CHECK(fill <= 0.78);
      CHECK(x0 >= 10);
      CHECK(x1 <= 289);
      CHECK(y0 >= 20);
      CHECK(y1 <= 379);
    }
}

TEST_CASE("the truth has the same layers, full textures, a finer mesh and its own weights") {
  for (CharacterKind kind : all_character_kinds()) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const GeneratedCharacter& ch = character(kind, 0);
    const Puppet& p = test::built(kind, 0);
    const Puppet& t = ch.truth;
    REQUIRE(t.layer_count() == p.layer_count());
    CHECK(t.centroid.isApprox(p.centroid));
    for (int i = 0; i < p.layer_count(); ++i) {
      const Layer &a = p.layers[i], &b = t.layers[i];
      CAPTURE(a.name);
      CHECK(a.name == b.name);
      CHECK(a.depth == b.depth);
      CHECK(a.parent == b.parent);
      REQUIRE(a.handles.size() == b.handles.size());
      for (std::size_t k = 0; k < a.handles.size(); ++k) CHECK(a.handles[k] == b.handles[k]);
      REQUIRE(a.joints.size() == b.joints.size());
      for (std::size_t k = 0; k < a.joints.size(); ++k) CHECK(a.joints[k].at == b.joints[k].at);
      // The puppet's opaque pixels are the truth's, with the same colours.
      int missing = 0, differ = 0;
      for (int y = 0; y < a.alpha.height; ++y)
        for (int x = 0; x < a.alpha.width; ++x)
          if (opaque(a.alpha, x, y)) {
            missing += !opaque(b.alpha, x, y);
            for (int c = 0; c < 3; ++c) differ += a.texture(x, y, c) != b.texture(x, y, c);
          }
      CHECK(missing == 0);
      CHECK(differ == 0);
      // Finer mesh.
      CHECK(b.mesh.vertex_count() > 2 * a.mesh.vertex_count());
      // Weights: a partition of unity in [0, 1], δ at the handles, not the puppet's.
      REQUIRE(b.weights.rows() == b.mesh.vertex_count());
      REQUIRE(b.weights.cols() == b.handle_count());
      CHECK(b.weights.minCoeff() >= 0.0);
      CHECK(b.weights.maxCoeff() <= 1.0 + 1e-12);
      CHECK((b.weights.rowwise().sum().array() - 1.0).abs().maxCoeff() < 1e-9);
      for (int k = 0; k < b.handle_count(); ++k) CHECK(b.weights(b.handle_vertex[k], k) == doctest::Approx(1.0));
      if (b.handle_count() > 1) {
        // Compare the weights at the puppet's vertices (truth weights interpolated there).
        const MeshLocator loc(b.mesh);
        double diff = 0;
        for (int v = 0; v < a.mesh.vertex_count(); ++v) {
          const MeshPoint mp = loc.locate(a.mesh.vertex(v));
          Eigen::RowVectorXd w = Eigen::RowVectorXd::Zero(b.handle_count());
          for (int k = 0; k < 3; ++k) w += mp.bary[k] * b.weights.row(b.mesh.F(mp.face, k));
          diff = std::max(diff, (w - a.weights.row(v)).cwiseAbs().maxCoeff());
        }
        CHECK(diff > 0.02);
      }
    }
  }
}

TEST_CASE("the same seed gives the same character, another seed another") {
  const GeneratedCharacter a = make_character(CharacterKind::articulated, 7);
  const GeneratedCharacter b = make_character(CharacterKind::articulated, 7);
  const GeneratedCharacter c = make_character(CharacterKind::articulated, 8);
  REQUIRE(a.puppet.layer_count() == b.puppet.layer_count());
  for (int i = 0; i < a.puppet.layer_count(); ++i) {
    CHECK(a.puppet.layers[i].name == b.puppet.layers[i].name);
    CHECK(a.puppet.layers[i].texture.data == b.puppet.layers[i].texture.data);
    CHECK(a.puppet.layers[i].alpha.data == b.puppet.layers[i].alpha.data);
    CHECK(a.puppet.layers[i].handles == b.puppet.layers[i].handles);
    CHECK(a.truth.layers[i].mesh.V == b.truth.layers[i].mesh.V);
    CHECK(a.truth.layers[i].weights == b.truth.layers[i].weights);
  }
  const Rendering ra = composite_reference(a.puppet), rc = composite_reference(c.puppet);
  CHECK(ra.color.data != rc.color.data);
  // Kinds differ for one seed.
  CHECK(composite_reference(character(CharacterKind::occlusion, 0).puppet).color.data !=
        composite_reference(character(CharacterKind::low_texture, 0).puppet).color.data);
}

TEST_CASE("at the reference pose the built puppet renders as its composited layers") {
  for (CharacterKind kind : all_character_kinds()) {
    const std::string kind_name = to_string(kind);
    CAPTURE(kind_name);
    const Puppet& p = test::built(kind, 0);
    const Rendering r = render(p, Pose::reference(p));
    const Rendering c = composite_reference(p);
    int label_diff = 0, color_diff = 0;
    for (std::size_t i = 0; i < r.layer.data.size(); ++i) label_diff += r.layer.data[i] != c.layer.data[i];
    // Premultiplied: where coverage is zero the colour means nothing.
    for (std::size_t i = 0; i < r.color.data.size(); ++i)
      color_diff += std::abs(r.color.data[i] * r.alpha.data[i / 3] - c.color.data[i] * c.alpha.data[i / 3]) > 0.3f;
    CHECK(r.alpha.data == c.alpha.data);
    CHECK(label_diff <= 5);
    CHECK(color_diff <= 15);
    // The truth composites to the same reference frame (hidden parts stay hidden).
    const Rendering t = composite_reference(character(kind, 0).truth);
    int truth_diff = 0;
    for (std::size_t i = 0; i < t.color.data.size(); ++i)
      truth_diff += std::abs(t.color.data[i] - c.color.data[i]) > 1e-6f;
    CHECK(truth_diff == 0);
    CHECK(t.alpha.data == c.alpha.data);
  }
}

TEST_CASE("occlusion: the puppet lacks what nearer layers hide, the truth has it") {
  for (std::uint64_t seed : kSeeds) {
    CAPTURE(seed);
    const GeneratedCharacter& ch = character(CharacterKind::occlusion, seed);
    REQUIRE(!ch.occluded_layers.empty());
    CHECK(std::find(ch.occluded_layers.begin(), ch.occluded_layers.end(), "arm_r") != ch.occluded_layers.end());
    for (const std::string& name : ch.occluded_layers) {
      CAPTURE(name);
      const int i = ch.puppet.find_layer(name);
      REQUIRE(i >= 0);
      const Layer &a = ch.puppet.layers[i], &b = ch.truth.layers[i];
      const int hidden = opaque_count(b.alpha) - opaque_count(a.alpha);
      CHECK(hidden > 300);
      // Every truth pixel the puppet lacks is covered by a nearer layer.
      int uncovered = 0;
      for (int y = 0; y < a.alpha.height; ++y)
        for (int x = 0; x < a.alpha.width; ++x)
          if (opaque(b.alpha, x, y) && !opaque(a.alpha, x, y)) {
            bool covered = false;
            for (const Layer& o : ch.truth.layers) covered = covered || (o.depth < a.depth && opaque(o.alpha, x, y));
            uncovered += !covered;
          }
      CHECK(uncovered == 0);
    }
  }
  // Other kinds hand over full layers.
  for (CharacterKind kind :
       {CharacterKind::articulated, CharacterKind::deformable, CharacterKind::mixed, CharacterKind::low_texture}) {
    const GeneratedCharacter& ch = character(kind, 0);
    CHECK(ch.occluded_layers.empty());
    for (int i = 0; i < ch.puppet.layer_count(); ++i)
      CHECK(ch.puppet.layers[i].alpha.data == ch.truth.layers[i].alpha.data);
  }
}

TEST_CASE("low-texture characters are flat colours; the others carry texture") {
  for (std::uint64_t seed : kSeeds) {
    CAPTURE(seed);
    const Puppet& low = character(CharacterKind::low_texture, seed).puppet;
    double low_mean = 0;
    for (const Layer& l : low.layers) {
      CAPTURE(l.name);
      const double f = textured_fraction(l);
      CHECK(f < (l.name == "head" ? 0.12 : 0.02));
      low_mean += f / low.layer_count();
    }
    const Puppet& art = character(CharacterKind::articulated, seed).puppet;
    double art_mean = 0;
    for (const Layer& l : art.layers) art_mean += textured_fraction(l) / art.layer_count();
    CHECK(art_mean > 3 * low_mean);
    CHECK(textured_fraction(art.layers[art.find_layer("head")]) > 0.1);  // a face with white eyes
  }
}
