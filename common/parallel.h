// Work split over threads by index: every index's result depends only on the index, so the outcome is the
// same whatever the thread count.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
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

// ParallelFor on threads started once: for work split thousands of times a second (the PPO minibatch),
// where starting threads per call would cost more than the work. Not reentrant; one caller at a time.
class ThreadPool {
 public:
  explicit ThreadPool(unsigned threads) {
    for (unsigned t = 1; t < threads; ++t) pool_.emplace_back([this, t] { Serve(t); });
  }
  ~ThreadPool() {
    {
      std::lock_guard lock(mutex_);
      quit_ = true;
    }
    wake_.notify_all();
    for (auto& t : pool_) t.join();
  }
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  unsigned threads() const { return static_cast<unsigned>(pool_.size()) + 1; }

  void ParallelFor(int count, const std::function<void(unsigned thread, int i)>& body) {
    if (pool_.empty() || count <= 1) {
      for (int i = 0; i < count; ++i) body(0, i);
      return;
    }
    {
      std::lock_guard lock(mutex_);
      body_ = &body;
      count_ = count;
      next_ = 0;
      busy_ = static_cast<int>(pool_.size());
      generation_.fetch_add(1, std::memory_order_release);
    }
    wake_.notify_all();
    Take(0);
    // The helpers finish within microseconds of the caller when the work is balanced: spin a while before
    // sleeping, since a wake-up through the kernel costs more than a minibatch's hand-off is worth.
    for (int spin = 0; spin < kSpins && busy_.load(std::memory_order_acquire) != 0; ++spin) Pause();
    if (busy_.load(std::memory_order_acquire) != 0) {
      std::unique_lock lock(mutex_);
      done_.wait(lock, [this] { return busy_.load(std::memory_order_acquire) == 0; });
    }
    body_ = nullptr;
  }

 private:
  static constexpr int kSpins = 20000;  // 0.40-0.44 ms of PAUSE on this project's AMD EPYC

  static void Pause() {
#if defined(__x86_64__)
    __builtin_ia32_pause();
#endif
  }
  void Take(unsigned thread) {
    for (int i = next_++; i < count_; i = next_++) (*body_)(thread, i);
  }
  void Serve(unsigned thread) {
    std::uint64_t seen = 0;
    for (;;) {
      for (int spin = 0; spin < kSpins && generation_.load(std::memory_order_acquire) == seen && !quit_; ++spin)
        Pause();
      if (generation_.load(std::memory_order_acquire) == seen) {
        std::unique_lock lock(mutex_);
        wake_.wait(lock, [&] { return quit_ || generation_.load(std::memory_order_acquire) != seen; });
        if (quit_) return;
      }
      seen = generation_.load(std::memory_order_acquire);
      Take(thread);
      if (busy_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
        std::lock_guard lock(mutex_);  // a caller that went to sleep is woken under the lock: no lost wake-up
        done_.notify_one();
      }
    }
  }

  std::vector<std::thread> pool_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(unsigned, int)>* body_ = nullptr;
  int count_ = 0;
  std::atomic<int> next_{0};
  std::atomic<int> busy_{0};
  std::atomic<std::uint64_t> generation_{0};
  std::atomic<bool> quit_{false};
};

}  // namespace zerog
