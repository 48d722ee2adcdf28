#pragma once
// Generated characters shared by the synth tests (each made and built once).
#include <lpuppet/model/build.hpp>
#include <lpuppet/model/lbs.hpp>
#include <lpuppet/model/mesh.hpp>
#include <lpuppet/synth/characters.hpp>

#include <map>
#include <utility>

namespace lpuppet::test {

inline const GeneratedCharacter& character(CharacterKind kind, std::uint64_t seed) {
  static std::map<std::pair<int, std::uint64_t>, GeneratedCharacter> cache;
  const auto key = std::make_pair(static_cast<int>(kind), seed);
  auto it = cache.find(key);
  if (it == cache.end()) it = cache.emplace(key, make_character(kind, seed)).first;
  return it->second;
}

/// The character's puppet, built with the default options.
inline const Puppet& built(CharacterKind kind, std::uint64_t seed) {
  static std::map<std::pair<int, std::uint64_t>, Puppet> cache;
  const auto key = std::make_pair(static_cast<int>(kind), seed);
  auto it = cache.find(key);
  if (it == cache.end()) it = cache.emplace(key, character(kind, seed).built_puppet()).first;
  return it->second;
}

/// P(Θ, x) of a reference point of a layer, global scale included.
inline Vec2d skin_reference(const Puppet& p, const Pose& pose, int layer, const Vec2d& x) {
  const Layer& L = p.layers[layer];
  const MeshPoint mp = MeshLocator(L.mesh).locate(x);
  return apply_scale<double>(pose.scale, p.centroid, skin_point<double>(L, pose.layers[layer].data(), mp));
}

inline bool rigid(const Layer& l) { return l.handle_count() == 1; }

}  // namespace lpuppet::test
