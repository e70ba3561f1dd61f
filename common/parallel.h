// Work split over threads by index, for episodes: an episode's result depends only on its index, so the
// outcome is the same whatever the thread count.
#pragma once

#include <atomic>
#include <thread>
#include <vector>

namespace zerog {

// Calls body(thread, i) once for every i in [0, count), on `threads` threads (the caller's is thread 0); each
// thread takes the next free index, and `thread` names per-thread state the body may use.
template <typename Body>
void ParallelFor(int count, unsigned threads, Body&& body) {
  std::atomic<int> next{0};
  const auto run = [&](unsigned thread) {
    for (int i = next++; i < count; i = next++) body(thread, i);
  };
  std::vector<std::thread> pool;
  for (unsigned t = 1; t < threads; ++t) pool.emplace_back(run, t);
  run(0);
  for (auto& t : pool) t.join();
}

}  // namespace zerog
