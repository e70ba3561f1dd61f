// BM_SimStep: one 0.1 s control step of the platform with 8 nozzles through their PWPF modulators at the
// default modulation rate (one iteration = one step). BM_EstimatorPose: one motion-capture pose through the
// disturbance estimator, with a command every 24 poses as at 240 Hz and 10 Hz; BM_NozzleMonitorPose: the same
// through the dead-nozzle monitor's 17 filters of the lab config (all work, 8 dead, 8 weak; none named, so all run).
#include <benchmark/benchmark.h>

#include <random>

#include "common/config.h"
#include "common/disturbance_estimator.h"
#include "common/nozzle_monitor.h"
#include "common/platform.h"
#include "common/thrusters.h"
#include "common/uncertainty.h"

namespace zerog {
namespace {

void BM_SimStep(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  const EpisodeConditions cond = SampleConditions(config, 7, true);
  PlatformSim sim(config, cond.truth);
  sim.Reset(cond.initial);
  const ThrusterLayout layout(config.thrusters());
  // A cycle of realizable wrench commands, so the modulators switch as they do in an episode.
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<NozzleDuty> duties;
  for (int i = 0; i < 64; ++i)
    duties.push_back(layout.Allocate(Wrench(u(rng) * config.limits().force_n(), u(rng) * config.limits().force_n(),
                                            u(rng) * config.limits().torque_nm())));
  std::size_t k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(sim.Step(duties[k++ & 63]));
    if ((k & 1023) == 0) sim.Reset(cond.initial);  // stay near the floor's centre
  }
  state.counters["substeps"] = sim.substeps();
}
BENCHMARK(BM_SimStep);

// The same with solenoid valve delays (uncertainty.valve_timing: open 2-6 ms, close 1-4 ms per nozzle): the
// thrust follows the commands late, so every switch is a transition inside a modulation step.
void BM_SimStepWithValveDelays(benchmark::State& state) {
  auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  auto* v = config.mutable_uncertainty()->mutable_valve_timing();
  v->set_enabled(true);
  v->set_min_open_delay_ms(2);
  v->set_max_open_delay_ms(6);
  v->set_min_close_delay_ms(1);
  v->set_max_close_delay_ms(4);
  const EpisodeConditions cond = SampleConditions(config, 7, true);
  PlatformSim sim(config, cond.truth);
  sim.Reset(cond.initial);
  const ThrusterLayout layout(config.thrusters());
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<NozzleDuty> duties;
  for (int i = 0; i < 64; ++i)
    duties.push_back(layout.Allocate(Wrench(u(rng) * config.limits().force_n(), u(rng) * config.limits().force_n(),
                                            u(rng) * config.limits().torque_nm())));
  std::size_t k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(sim.Step(duties[k++ & 63]));
    if ((k & 1023) == 0) sim.Reset(cond.initial);
  }
}
BENCHMARK(BM_SimStepWithValveDelays);

// A noisy, slowly moving pose stream at the lab config's pose rate (one iteration = one pose), a random command
// every 24 poses (10 Hz), through `filter` (an estimator or the nozzle monitor); `command` turns the wrench into
// what the filter takes.
template <typename Filter, typename Command>
void PoseStream(benchmark::State& state, const pb::ExperimentConfig& config, Filter& filter, const Command& command) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> noise(0, 0.001);
  std::uniform_real_distribution<double> u(-1, 1);
  const double dt = 1.0 / config.estimator().pose_rate_hz();
  long k = 0;
  for (auto _ : state) {
    const double t = k * dt;
    if (k % 24 == 0) command(t, Wrench(0.3 * u(rng), 0.3 * u(rng), 0.05 * u(rng)));
    filter.AddPose(t, 0.01 * std::sin(0.3 * t) + noise(rng), noise(rng), 0.002 * std::cos(0.2 * t) + noise(rng));
    if (++k == 240 * 600) {  // every 10 minutes of poses, from the start again
      filter.Reset();
      k = 0;
    }
  }
}

void BM_EstimatorPose(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-floor.pbtxt");
  DisturbanceEstimator estimator(config);
  PoseStream(state, config, estimator, [&](double t, const Wrench& w) { estimator.Command(t, w); });
  benchmark::DoNotOptimize(estimator.load());
}
BENCHMARK(BM_EstimatorPose);

void BM_NozzleMonitorPose(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-floor.pbtxt");
  const ThrusterLayout layout(config.thrusters());
  NozzleMonitor monitor(config);
  PoseStream(state, config, monitor, [&](double t, const Wrench& w) { monitor.Command(t, layout.Allocate(w)); });
  benchmark::DoNotOptimize(monitor.estimator().load());
  state.counters["named"] = monitor.failed_nozzle();
}
BENCHMARK(BM_NozzleMonitorPose);

}  // namespace
}  // namespace zerog
