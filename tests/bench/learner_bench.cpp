// Learner kernels: the deployed actor at batch 1 and one PPO minibatch step (targets in the README, "Benchmarks":
// <= 1 us per actor evaluation, >= 300,000 samples/s per minibatch step on one core).
#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <algorithm>
#include <numeric>
#include <random>
#include <vector>

#include "common/config.h"
#include "common/policy.h"
#include "learner/actor_critic.h"
#include "learner/gaussian.h"
#include "learner/ppo_learner.h"

namespace zerog::learner {
namespace {

// The paper config's PPO parameters, one epoch and no early stop: every iteration does the same work.
pb::PpoParams Params() {
  pb::PpoParams p = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt").ppo();
  p.set_epochs(1);
  p.set_kl_early_stop(1e9);
  return p;
}

std::vector<Observation> RandomObservations(int n, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Observation> out;
  for (int k = 0; k < n; ++k) {
    Eigen::Matrix<double, 6, 1> s;
    s << u(rng), u(rng), 0.1 * u(rng), 0.1 * u(rng), 3 * u(rng), 0.1 * u(rng);
    out.push_back(FromState(s));
  }
  return out;
}

void BM_ActorForward(benchmark::State& state) {
  LearnerOptions o;
  o.ppo = Params();
  PpoLearner learner(o);
  Policy policy;
  if (!policy.Load(learner.Snapshot()).ok()) state.SkipWithError("snapshot refused");
  std::mt19937_64 rng(1);
  const auto obs = RandomObservations(64, rng);
  std::size_t k = 0;
  for (auto _ : state) {
    Eigen::Vector3f mean = policy.Mean(obs[k++ & 63]);
    benchmark::DoNotOptimize(mean);
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["eigen_threads"] = Eigen::nbThreads();
}
BENCHMARK(BM_ActorForward);

// One minibatch step: actor + critic forward and backward over 4096 samples (a shuffled column order, as in an
// epoch) in leaves of 64, the leaves' sum, then Adam. `gflops` counts the passes' multiply-adds
// (TrainingFlopsPerSample) per second, to set beside BM_FmaPeak's for as many threads measured in the same session
// (--benchmark_filter='BM_PpoMinibatch|BM_FmaPeak').
void BM_PpoMinibatch(benchmark::State& state) {
  const int n = 4096;
  std::mt19937_64 rng(2);
  const Precision precision = state.range(1) ? Precision::kBf16HiddenLayers : Precision::kFloat32;
  ActorCritic net(kPaperObservationSize, -0.5f, rng, static_cast<unsigned>(state.range(0)), precision);
  Eigen::MatrixXf obs = Eigen::MatrixXf::Random(kPaperObservationSize, n);
  Eigen::MatrixXf action = Eigen::MatrixXf::Random(kActionSize, n) * 0.5f;
  Eigen::MatrixXf advantage = Eigen::MatrixXf::Random(1, n);
  Eigen::MatrixXf target = Eigen::MatrixXf::Random(1, n);
  Eigen::MatrixXf means(kActionSize, n), old_log_prob(1, n);
  net.Means(obs, means);
  for (int j = 0; j < n; ++j) old_log_prob(0, j) = GaussianLogProb(action.col(j), means.col(j), net.log_std);
  std::vector<int> columns(n);
  std::iota(columns.begin(), columns.end(), 0);
  std::shuffle(columns.begin(), columns.end(), rng);
  for (auto _ : state) {
    // A tiny learning rate keeps the ratios near 1 (the usual case) however many iterations run.
    MinibatchStats s = net.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-7, 1e-7);
    benchmark::DoNotOptimize(s);
  }
  state.SetItemsProcessed(state.iterations() * n);
  state.counters["threads"] = static_cast<double>(net.threads());
  state.counters["gflops"] = benchmark::Counter(static_cast<double>(state.iterations()) * n *
                                                    TrainingFlopsPerSample(kPaperObservationSize) * 1e-9,
                                                benchmark::Counter::kIsRate);
}
// Args: threads; 0 float, 1 bf16 between the hidden layers (the counter still counts float-equivalent FLOPs).
BENCHMARK(BM_PpoMinibatch)->ArgsProduct({{1, 2}, {0, 1}})->Unit(benchmark::kMillisecond)->UseRealTime();

// A whole update, one epoch, on 200 episodes of 100 steps: normalization, values, GAE, the minibatch
// steps and the KL pass. Items are samples.
void BM_PpoUpdateOneEpoch(benchmark::State& state) {
  LearnerOptions o;
  o.ppo = Params();
  o.threads = static_cast<unsigned>(state.range(0));
  o.ppo.set_update_precision(state.range(1) ? pb::BFLOAT16_HIDDEN : pb::FLOAT32);
  PpoLearner learner(o);
  std::mt19937_64 rng(3);
  std::normal_distribution<float> noise(0, 1);
  std::vector<pb::Trajectory> batch(200);
  for (auto& t : batch) {
    for (const Observation& ob : RandomObservations(100, rng)) {
      for (float v : ob) t.add_observation(v);
      for (int i = 0; i < 3; ++i) t.add_action(0.6f * noise(rng));
      t.add_log_prob(-1.0f);
      t.add_reward(noise(rng));
    }
    t.set_truncated(true);
    const Observation final_observation = RandomObservations(1, rng)[0];  // a copy: the vector is a temporary
    for (float v : final_observation) t.add_final_observation(v);
  }
  for (auto _ : state) {
    UpdateSummary s = learner.Update(batch);
    benchmark::DoNotOptimize(s);
  }
  state.SetItemsProcessed(state.iterations() * 200 * 100);
}
// Args: threads, precision (as BM_PpoMinibatch).
BENCHMARK(BM_PpoUpdateOneEpoch)->ArgsProduct({{1, 2}, {0, 1}})->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace zerog::learner
