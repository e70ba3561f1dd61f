// The machine's arithmetic limit, for judging the learner's update against it: independent 512-bit single-precision
// FMAs (16 lanes x 2 FLOP each), 16 chains per thread so that the FMA latency is hidden on both FMA pipes, on one thread and on every
// core. GFLOP/s is the counter `gflops` (per second of wall time, all threads together).
#include <benchmark/benchmark.h>
#include <immintrin.h>

#include <thread>
#include <vector>

namespace zerog {
namespace {

constexpr int kChains = 16;
constexpr long kRounds = 1 << 24;  // ~0.1 s: long enough that a freshly started thread's slow start does not count

// FLOPs done: kRounds x kChains FMAs of 16 lanes.
__attribute__((target("avx512f"), noinline)) float FmaChains(float seed) {
  __m512 acc[kChains];
  for (int c = 0; c < kChains; ++c) acc[c] = _mm512_set1_ps(seed + c);
  const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-7f);
  for (long r = 0; r < kRounds; ++r)
    for (int c = 0; c < kChains; ++c) acc[c] = _mm512_fmadd_ps(acc[c], a, b);
  __m512 sum = acc[0];
  for (int c = 1; c < kChains; ++c) sum = _mm512_add_ps(sum, acc[c]);
  return _mm512_reduce_add_ps(sum);
}

void BM_FmaPeak(benchmark::State& state) {
  const unsigned threads = state.range(0) == 0 ? std::max(1u, std::thread::hardware_concurrency())
                                                : static_cast<unsigned>(state.range(0));
  double flops = 0;
  for (auto _ : state) {
    std::vector<std::thread> pool;
    std::vector<float> out(threads);
    for (unsigned t = 0; t < threads; ++t) pool.emplace_back([&, t] { out[t] = FmaChains(1.0f + t); });
    for (auto& th : pool) th.join();
    benchmark::DoNotOptimize(out.data());
    flops += static_cast<double>(threads) * kRounds * kChains * 16 * 2;
  }
  state.counters["gflops"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsRate);
  state.counters["threads"] = threads;
}
// 1: one core; 0: every core of the machine.
BENCHMARK(BM_FmaPeak)->Arg(1)->Arg(0)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace zerog
