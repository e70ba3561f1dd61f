// zerog export: building and serializing the ONNX model of a full-size policy (7-128-64-3), in memory. The issue's
// bound for the whole command is 1 s; the command adds reading the policy and writing the file.
#include <benchmark/benchmark.h>

#include "common/config.h"
#include "deploy/cli/onnx_export.h"
#include "learner/ppo_learner.h"

namespace zerog {
namespace {

void BM_OnnxExport(benchmark::State& state) {
  const pb::ExperimentConfig config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  const learner::PpoLearner learner(learner::OptionsFromConfig(config, "bench"));
  const pb::PolicySnapshot snapshot = learner.Snapshot();
  std::size_t bytes = 0;
  for (auto _ : state) {
    const std::string model = cli::OnnxModelBytes(snapshot);
    bytes = model.size();
    benchmark::DoNotOptimize(model.data());
  }
  state.counters["model_bytes"] = static_cast<double>(bytes);
}
BENCHMARK(BM_OnnxExport)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace zerog
