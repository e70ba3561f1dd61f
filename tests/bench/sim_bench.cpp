// BM_SimStep: one 0.1 s control step of the platform with 8 nozzles through their PWPF modulators at the
// default modulation rate (one iteration = one step).
#include <benchmark/benchmark.h>

#include <random>

#include "common/config.h"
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

}  // namespace
}  // namespace zerog
