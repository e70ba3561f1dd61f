// zerog eval: a policy (or the MPC baseline) on the paper's scripted experiment or on randomized test episodes.
//   zerog eval POLICY --scenario paper-disturbance --out DIR [--config FILE] [--json]
//   zerog eval POLICY --episodes N [--seed S] [--config FILE] [--json]
//   zerog eval --controller mpc --config FILE (--scenario ... --out DIR | --episodes N)
//   zerog eval --telemetry LOG --config FILE --scenario paper-disturbance --out DIR   (a flight, from zerog-edge's log)
// The config defaults to config.pbtxt beside the policy (its run folder). --truth CALIBRATION: every episode runs on
// that platform (mass, inertia, tilt, nozzle thrust) instead of one drawn from the config's ranges.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <sstream>
#include <thread>

#include "common/calibration.h"
#include "common/config.h"
#include "common/episode.h"
#include "common/files.h"
#include "common/parallel.h"
#include "common/policy.h"
#include "common/trajectory_csv.h"
#include "common/uncertainty.h"
#include "deploy/cli/args.h"
#include "deploy/cli/plot.h"
#include "deploy/cli/scenario_report.h"
#include "deploy/cli/train.h"
#include "deploy/edge/telemetry_log.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;

// Test episodes use their own seed stream (worker index 2^21), apart from training and the learner's evaluation.
constexpr std::uint64_t kTestWorker = 1u << 21;

// Makes a controller per thread: a Policy is not thread-safe, so each thread gets its own copy.
struct ControllerFactory {
  bool use_mpc = false;
  pb::PolicySnapshot snapshot;
  pb::ExperimentConfig config;

  Controller Make(std::shared_ptr<Policy>& holder) const {
    if (use_mpc) return MpcController(config);
    holder = std::make_shared<Policy>();
    holder->Load(snapshot);
    Policy* p = holder.get();
    return [p](const State& observed, const MpcSolution&, double) -> Action {
      return p->Mean(FromState(observed)).cast<double>();
    };
  }
};

int Scenario(const pb::ExperimentConfig& config, const ControllerFactory& factory, const std::string& name,
             const std::string& dir, bool json, const std::optional<PlatformTruth>& truth) {
  EpisodeConditions cond = ScenarioByName(name, config, config.seed());
  if (truth) cond.truth = *truth;
  EpisodeRunner runner(config);
  std::shared_ptr<Policy> holder;
  const EpisodeResult r = runner.Run(cond, factory.Make(holder), /*record=*/true);
  ReportScenario(r, cond, config, name, dir, json);
  return 0;
}

int Episodes(const pb::ExperimentConfig& config, const ControllerFactory& factory, int count, std::uint64_t seed,
             bool json, const std::optional<PlatformTruth>& truth) {
  std::vector<EpisodeResult> results(count);
  const unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  std::vector<EpisodeRunner> runners;
  std::vector<std::shared_ptr<Policy>> holders(threads);
  std::vector<Controller> controllers;
  for (unsigned t = 0; t < threads; ++t) {
    runners.emplace_back(config);
    controllers.push_back(factory.Make(holders[t]));
  }
  ParallelFor(count, threads, [&](unsigned t, int i) {
    EpisodeConditions cond = SampleConditions(config, EpisodeSeed(seed, kTestWorker, i), false);
    if (truth) cond.truth = *truth;
    results[i] = runners[t].Run(cond, controllers[t], false);
  });

  int ok = 0;
  std::vector<double> times;
  double worst_pos = 0, worst_att = 0, mean_pos = 0, nozzle = 0;
  for (const auto& r : results) {
    ok += r.success;
    if (r.success) times.push_back(r.stabilize_time_s);
    worst_pos = std::max(worst_pos, r.final_position_error_m);
    worst_att = std::max(worst_att, r.final_attitude_error_deg);
    mean_pos += r.final_position_error_m / count;
    nozzle += r.nozzle_seconds / count;
  }
  std::sort(times.begin(), times.end());
  double mean_time = 0;
  for (double t : times) mean_time += t / std::max<std::size_t>(1, times.size());
  const double p95 = times.empty() ? -1 : times[std::min(times.size() - 1, times.size() * 95 / 100)];
  const double rate = static_cast<double>(ok) / count;
  if (json) {
    std::printf("{\"episodes\":%d,\"success_rate\":%.4f,\"mean_stabilize_time_s\":%.2f,\"p95_stabilize_time_s\":%.2f,"
                "\"mean_final_position_error_m\":%.4f,\"worst_final_position_error_m\":%.4f,"
                "\"worst_final_attitude_error_deg\":%.3f,\"mean_nozzle_seconds\":%.2f}\n",
                count, rate, mean_time, p95, mean_pos, worst_pos, worst_att, nozzle);
  } else {
    std::printf("episodes                      %d (seed %llu, 100 s limit)\n", count, static_cast<unsigned long long>(seed));
    std::printf("success rate                  %.1f %%\n", 100 * rate);
    std::printf("time to stabilize (s)         mean %.1f  p95 %.1f\n", mean_time, p95);
    std::printf("final position error (m)      mean %.4f  worst %.4f\n", mean_pos, worst_pos);
    std::printf("final attitude error (deg)    worst %.2f\n", worst_att);
    std::printf("nozzle-seconds per episode    %.2f\n", nozzle);
  }
  return 0;
}

// A flight of the scenario, from zerog-edge's telemetry log: the same report as a simulated episode.
int EvalTelemetry(const Args& args, const std::string& log) {
  if (!args.positional().empty()) throw UsageError("--telemetry LOG takes no POLICY");
  const auto config = LoadConfig(args.Require("config"));
  const std::string scenario = args.GetChoice("scenario", {"paper-disturbance"}, "paper-disturbance");
  const EpisodeConditions cond = ScenarioByName(scenario, config, config.seed());
  EpisodeResult r;
  try {
    r = edge::EpisodeFromTelemetryLog(log, config.control_period_s());
  } catch (const std::runtime_error& e) {
    throw UsageError(e.what());
  }
  r.success = IsStabilized(r.final_state, config.success());
  ReportScenario(r, cond, config, scenario, args.Require("out"), args.Has("json"));
  return 0;
}

}  // namespace

int Eval(const std::vector<std::string>& argv) {
  const Args args(argv, {"config", "scenario", "out", "episodes", "seed", "controller", "truth", "telemetry"}, {"json"});
  if (const auto log = args.Get("telemetry")) return EvalTelemetry(args, *log);
  const std::string controller = args.GetChoice("controller", {"policy", "mpc"}, "policy");
  ControllerFactory factory;
  factory.use_mpc = controller == "mpc";
  std::string config_path = args.GetOr("config", "");
  if (!factory.use_mpc) {
    if (args.positional().size() != 1) throw UsageError("expected one POLICY file (or --controller mpc)");
    const std::string policy_path = args.positional()[0];
    const Status s = ReadPolicy(policy_path, &factory.snapshot);
    if (!s.ok()) throw UsageError(s.message());
    if (config_path.empty()) config_path = (fs::path(policy_path).parent_path() / "config.pbtxt").string();
  } else if (!args.positional().empty()) {
    throw UsageError("--controller mpc takes no POLICY");
  }
  if (config_path.empty()) throw UsageError("missing --config");
  factory.config = LoadConfig(config_path);
  const bool json = args.Has("json");
  std::optional<PlatformTruth> truth;
  if (const auto file = args.Get("truth")) {
    pb::Calibration c;
    std::string error;
    if (!ReadCalibration(*file, &c, &error)) throw UsageError("--truth: " + error);
    truth = TruthFromCalibration(c);
  }
  if (args.Get("scenario")) {
    const std::string scenario = args.GetChoice("scenario", {"paper-disturbance"}, "paper-disturbance");
    return Scenario(factory.config, factory, scenario, args.Require("out"), json, truth);
  }
  if (!args.Get("episodes")) throw UsageError("expected --scenario paper-disturbance --out DIR or --episodes N");
  const auto episodes = args.GetUint("episodes", 0);
  if (episodes < 1 || episodes > 1000000) throw UsageError("--episodes: expected 1..1000000");
  return Episodes(factory.config, factory, static_cast<int>(episodes), args.GetUint("seed", 1), json, truth);
}

}  // namespace zerog::cli
