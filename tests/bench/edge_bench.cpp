// The edge agent's costs: one control tick of policy + PWPF on this core, and pose-in to valves-out over
// DDS on loopback with zerog-edge as a separate process.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <filesystem>
#include <map>
#include <random>

#include "common/config.h"
#include "deploy/edge/control_law.h"
#include "deploy/edge/pose_filter.h"
#include "tests/edge_test_util.h"

namespace zerog::testing {
namespace {

pb::ExperimentConfig Config() { return LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt"); }

// The trained network's shape (7-128-64-3) with random weights: the cost does not depend on their values.
pb::PolicySnapshot PaperSizedPolicy() {
  pb::PolicySnapshot s = TestPolicy(1);
  s.clear_layer_sizes();
  s.clear_layers();
  std::mt19937 rng(1);
  std::normal_distribution<float> normal(0, 0.1f);
  const int sizes[] = {kPaperObservationSize, 128, 64, kActionSize};
  for (int n : sizes) s.add_layer_sizes(n);
  for (int l = 0; l < 3; ++l) {
    auto* layer = s.add_layers();
    layer->set_rows(sizes[l + 1]);
    layer->set_cols(sizes[l]);
    for (int i = 0; i < sizes[l + 1] * sizes[l]; ++i) layer->add_weight(normal(rng));
    for (int i = 0; i < sizes[l + 1]; ++i) layer->add_bias(normal(rng));
  }
  s.set_weights_checksum(PolicyChecksum(s));
  return s;
}

// One control period on the agent: the state estimate from the pose window, the policy, the allocation, and
// the PWPF modulators for the period's modulation steps (100 at 1 kHz).
void BM_EdgeTickPolicyAndPwpf(benchmark::State& state) {
  const auto config = Config();
  Policy policy;
  if (!policy.Load(PaperSizedPolicy()).ok()) state.SkipWithError("policy");
  edge::ControlLaw law(config);
  edge::PoseFilter filter(0.2);
  const int substeps = static_cast<int>(std::lround(config.control_period_s() * config.pwpf().rate_hz()));
  double t = 0;
  for (int i = 0; i < 48; ++i, t += 1.0 / 240) filter.Add(t, 0.1 + 0.01 * t, -0.05, 0.02);
  State estimate;
  Action action;
  unsigned valves = 0;
  for (auto _ : state) {
    filter.Add(t, 0.1 + 0.01 * t, -0.05, 0.02);
    t += 1.0 / 240;
    filter.Estimate(&estimate);
    law.Tick(policy, estimate, Disturbance::Zero(), -1, &action);
    for (int k = 0; k < substeps; ++k) valves += law.Modulate();
  }
  benchmark::DoNotOptimize(valves);
  state.counters["substeps"] = substeps;
}
BENCHMARK(BM_EdgeTickPolicyAndPwpf)->Unit(benchmark::kMicrosecond);

// From the publication of a pose to the arrival of the valve command of the control tick that used it, with
// zerog-edge in its own process; includes the wait for the tick (a pose is up to 1/240 s old when a tick
// takes it), the agent's wake-up and two DDS hops on loopback.
void BM_EdgePoseToValvesLatency(benchmark::State& state) {
  using Clock = std::chrono::steady_clock;
  const std::uint32_t domain = 120;
  const std::string dir = std::filesystem::temp_directory_path() / ("zerog_bench_edge_" + std::to_string(getpid()));
  std::filesystem::create_directories(dir);
  const edge::Participant participant(Domain(domain));
  const edge::Topic policy_topic(participant, edge::TopicKind::kPolicy), pose_topic(participant, edge::TopicKind::kPose),
      valves_topic(participant, edge::TopicKind::kValves);
  const edge::Entity policy_writer = edge::CreateWriter(participant, policy_topic);
  const edge::Entity pose_writer = edge::CreateWriter(participant, pose_topic);
  const edge::Entity valves_reader = edge::CreateReader(participant, valves_topic);
  edge::DataWaiter waiter(participant, {valves_reader.get()});
  ChildProcess agent({ZEROG_EDGE_BIN, "--config", std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt",
                      "--domain", std::to_string(domain)},
                     dir + "/edge.log");
  std::string bytes = TestPolicy(1).SerializeAsString();
  const auto message = edge::PolicyMessageOver(bytes, 1, edge::Sha256(bytes.data(), bytes.size()));
  dds_write(policy_writer.get(), &message);

  std::map<std::uint64_t, Clock::time_point> sent;
  std::vector<double> latency_us;
  std::uint64_t seq = 0, last_tick = 0;
  const auto period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / 240));
  Clock::time_point next_pose = Clock::now();
  const auto pump = [&](Clock::time_point until) {
    while (Clock::now() < until) {
      if (Clock::now() >= next_pose) {
        zerog_dds_Pose p{};
        p.seq = ++seq;
        p.timestamp_s = seq / 240.0;
        p.x = 0.3;
        sent[p.seq] = Clock::now();
        dds_write(pose_writer.get(), &p);
        next_pose += period;
      }
      waiter.WaitUntil(dds_time() + std::chrono::duration_cast<std::chrono::nanoseconds>(
                                        std::min(next_pose, until) - Clock::now()).count());
      edge::TakeAll<zerog_dds_Valves>(valves_reader.get(), [&](const zerog_dds_Valves& v, const dds_sample_info_t&) {
        const auto now = Clock::now();
        if (v.tick == last_tick || v.safe_stop) return;  // one sample per flown tick
        last_tick = v.tick;
        const auto it = sent.find(v.pose_seq);
        if (it != sent.end()) latency_us.push_back(std::chrono::duration<double, std::micro>(now - it->second).count());
      });
    }
  };
  pump(Clock::now() + std::chrono::seconds(2));  // discovery, the policy, the first poses
  latency_us.clear();
  for (auto _ : state) pump(Clock::now() + std::chrono::milliseconds(100));  // one control period each
  agent.Stop();
  if (latency_us.empty()) {
    state.SkipWithError("no valve commands arrived from zerog-edge");
    return;
  }
  std::sort(latency_us.begin(), latency_us.end());
  state.counters["p50_us"] = latency_us[latency_us.size() / 2];
  state.counters["p99_us"] = latency_us[std::min(latency_us.size() - 1, latency_us.size() * 99 / 100)];
  state.counters["ticks"] = static_cast<double>(latency_us.size());
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_EdgePoseToValvesLatency)->Iterations(200)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace zerog::testing
