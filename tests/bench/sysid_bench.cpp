// BM_SysidFit: system identification of a 60 s recording at 240 Hz (14,401 poses, the excitation of
// common/sysid/excitation.h with motion-capture noise and its valve events) on one thread: solve with the valve delays,
// observability check and covariance.
// Target: <= 1 s per fit.
#include <benchmark/benchmark.h>

#include "common/config.h"
#include "common/sysid/excitation.h"
#include "common/sysid/system_id.h"

namespace zerog {
namespace {

void BM_SysidFit(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  EpisodeConditions cond = SysidScenario(config, 3);
  // With its valve events, as zerog simulate --scenario sysid writes them: the open and close delays are fitted.
  sysid::Recording recording{"bench", {}, {}, "bench.valves.csv"};
  recording.samples = RecordExcitation(config, cond, 240, &recording.events);
  const sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  int iterations = 0;
  for (auto _ : state) {
    const sysid::FitSummary fit = sysid::Fit({recording}, config, options);
    if (!fit.ok) state.SkipWithError(fit.message.c_str());
    iterations = fit.iterations;
  }
  state.counters["poses"] = static_cast<double>(recording.samples.size());
  state.counters["solver_iterations"] = iterations;
}
BENCHMARK(BM_SysidFit)->Unit(benchmark::kMillisecond)->MinTime(2.0);

}  // namespace
}  // namespace zerog
