#pragma once
/// @file parallel.hpp
/// parallel_for over a fixed number of chunks: the split of work does not
/// depend on the thread count, so results that are combined chunk by chunk in
/// order are the same on any number of threads.
#include <algorithm>
#include <atomic>
#include <exception>
#include <thread>
#include <vector>

namespace lpuppet {

/// Calls body(chunk) for chunk = 0..chunks-1 on up to `threads` threads.
/// An exception thrown by a body is rethrown on the calling thread.
template <class Body>
void parallel_for_chunks(int chunks, int threads, Body&& body) {
  threads = std::max(1, std::min(threads, chunks));
  if (threads == 1) {
    for (int c = 0; c < chunks; ++c) body(c);
    return;
  }
  std::atomic<int> next{0};
  std::exception_ptr error;
  std::atomic<bool> failed{false};
  auto worker = [&] {
    for (int c = next++; c < chunks && !failed; c = next++) {
      try {
        body(c);
      } catch (...) {
        if (!failed.exchange(true)) error = std::current_exception();
      }
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(threads - 1));
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (std::thread& t : pool) t.join();
  if (error) std::rethrow_exception(error);
}

}  // namespace lpuppet
