#pragma once
// Timing helpers for the benchmarks: the median of repeated runs.
#include <algorithm>
#include <chrono>
#include <vector>

namespace lpuppet::bench {

/// Median wall time in seconds of `reps` calls of f (after one warm-up call).
template <class F>
double median_seconds(int reps, F&& f) {
  f();
  std::vector<double> t;
  for (int i = 0; i < reps; ++i) {
    const auto a = std::chrono::steady_clock::now();
    f();
    t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - a).count());
  }
  std::nth_element(t.begin(), t.begin() + t.size() / 2, t.end());
  return t[t.size() / 2];
}

}  // namespace lpuppet::bench
