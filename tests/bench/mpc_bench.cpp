// BM_MpcPaper: one MPC reference solve (eq. 9) at the paper config's weights, over states drawn from the
// training distribution. BM_MpcConstrained: the same states with input_weight = [10, 10, 10], so that the input
// bounds are active in most solves. BM_MpcOffsetFree / BM_MpcOffsetFreeConstrained: the same two, solved by the
// offset-free MPC with a constant disturbance d = (0.25 N, -0.15 N, 0.02 N m) (the box in the net input is then
// asymmetric). BM_MpcOffsetFreeZero: the offset-free overload with d = 0. One iteration = one solve.
#include <benchmark/benchmark.h>

#include <random>
#include <vector>

#include "common/config.h"
#include "common/mpc_reference.h"

namespace zerog {
namespace {

constexpr int kStates = 1024;

// Uniform |x|, |y| <= 1 m, |v| <= 0.1 m/s per axis, |theta| <= 45 deg, |omega| <= 5 deg/s (fixed seed).
std::vector<State> TrainingStates() {
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<State> states(kStates);
  for (State& s : states) s << u(rng), u(rng), 0.1 * u(rng), 0.1 * u(rng), DegToRad(45) * u(rng), DegToRad(5) * u(rng);
  return states;
}

void RunSolves(benchmark::State& state, const pb::ExperimentConfig& config, const Disturbance* d = nullptr) {
  const MpcReference mpc(config);
  const std::vector<State> states = TrainingStates();
  MpcSolution sol;
  std::size_t k = 0;
  int64_t constrained = 0, iterations = 0, failed = 0;
  for (auto _ : state) {
    const State& s = states[k++ % kStates];
    failed += !(d == nullptr ? mpc.Solve(s, &sol) : mpc.Solve(s, *d, &sol)).ok();
    benchmark::DoNotOptimize(sol);
    constrained += sol.constrained;
    iterations += sol.iterations;
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["constrained"] = constrained / n;
  state.counters["iterations"] = iterations / n;
  state.counters["failed"] = static_cast<double>(failed);
}

pb::ExperimentConfig PaperConfig() { return LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt"); }

void BM_MpcPaper(benchmark::State& state) { RunSolves(state, PaperConfig()); }
BENCHMARK(BM_MpcPaper);

void BM_MpcConstrained(benchmark::State& state) {
  auto config = PaperConfig();
  for (int j = 0; j < 3; ++j) config.mutable_mpc()->set_input_weight(j, 10);
  RunSolves(state, config);
}
BENCHMARK(BM_MpcConstrained);

const Disturbance kTiltForce(0.25, -0.15, 0.02);

void BM_MpcOffsetFree(benchmark::State& state) { RunSolves(state, PaperConfig(), &kTiltForce); }
BENCHMARK(BM_MpcOffsetFree);

void BM_MpcOffsetFreeConstrained(benchmark::State& state) {
  auto config = PaperConfig();
  for (int j = 0; j < 3; ++j) config.mutable_mpc()->set_input_weight(j, 10);
  RunSolves(state, config, &kTiltForce);
}
BENCHMARK(BM_MpcOffsetFreeConstrained);

void BM_MpcOffsetFreeZero(benchmark::State& state) {
  const Disturbance zero = Disturbance::Zero();
  RunSolves(state, PaperConfig(), &zero);
}
BENCHMARK(BM_MpcOffsetFreeZero);

}  // namespace
}  // namespace zerog
