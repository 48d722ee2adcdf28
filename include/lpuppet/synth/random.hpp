#pragma once
/// @file random.hpp
/// Deterministic random draws for the generator (synth/): the same numbers on
/// every platform from a seeded std::mt19937_64 (whose output the standard
/// fixes, unlike std::uniform_real_distribution's).
#include <cstdint>
#include <random>

namespace lpuppet {
namespace detail {
namespace synth {

/// Uniform in [a, b) from the top 53 bits of one draw.
inline double uniform(std::mt19937_64& rng, double a, double b) {
  const double u = static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0);
  return a + (b - a) * u;
}
/// Uniform integer in [a, b] (a ≤ b; the modulo bias is negligible here).
inline int uniform_int(std::mt19937_64& rng, int a, int b) {
  const auto span = static_cast<std::uint64_t>(b - a + 1);
  return a + static_cast<int>(rng() % span);
}
/// True with probability p.
inline bool chance(std::mt19937_64& rng, double p) { return uniform(rng, 0, 1) < p; }

}  // namespace synth
}  // namespace detail
}  // namespace lpuppet
