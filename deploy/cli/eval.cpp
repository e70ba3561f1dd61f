// zerog eval: a policy (or an MPC) on a scripted scenario or on randomized test episodes.
//   zerog eval POLICY --scenario paper-disturbance|hold --out DIR [--config FILE] [--json]
//   zerog eval POLICY --scenario hold --tilt-deg T [--tilt-dir-deg D] [--duration S] [--out DIR] [--json]
//   zerog eval POLICY --episodes N [--seed S] [--config FILE] [--episodes-csv FILE] [--json]
//   zerog eval --controller mpc|offset-free-mpc --config FILE (--scenario ... | --episodes N)
//   zerog eval --telemetry LOG --config FILE --scenario paper-disturbance --out DIR   (a flight, from zerog-edge's log)
// A policy runs under the config it was trained with (its snapshot's, else config.pbtxt beside it); --config FILE
// then gives the episodes' uncertainty and success criteria, so that controllers meet the same episodes.
// --truth CALIBRATION: every episode runs on that platform (mass, inertia, tilt, nozzle thrust) instead of one drawn
// from the config's ranges (for hold, --tilt-deg replaces its tilt).
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <sstream>

#include "common/sysid/calibration.h"
#include "common/sysid/excitation.h"
#include "common/config.h"
#include "common/episode.h"
#include "common/files.h"
#include "common/policy.h"
#include "common/trajectory_csv.h"
#include "common/uncertainty.h"
#include "common/args.h"
#include "deploy/cli/evaluation.h"
#include "common/scenario_report.h"
#include "deploy/cli/commands.h"
#include "deploy/edge/telemetry_log.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;

int Scenario(const Contender& contender, const std::string& name, const std::string& dir, bool json,
             const std::optional<PlatformTruth>& truth) {
  EpisodeConditions cond = ScenarioByName(name, contender.config, contender.config.seed());
  if (truth) cond.truth = *truth;
  EpisodeRunner runner(contender.config);
  std::shared_ptr<Policy> holder;
  const EpisodeResult r = runner.Run(cond, contender.Make(holder), /*record=*/true);
  ReportScenario(r, cond, contender.config, name, dir, json);
  return 0;
}

int Hold(const Contender& contender, const Args& args, bool json, const std::optional<PlatformTruth>& truth) {
  const double tilt = args.GetNumber("tilt-deg", 0, 0, 5);
  const double direction = args.GetNumber("tilt-dir-deg", 0, -360, 360);
  const double duration = args.GetNumber("duration", contender.config.success().test_time_limit_s(), 1, 3600);
  EpisodeConditions cond = HoldScenario(contender.config, tilt, direction, duration);
  if (truth) {
    const Eigen::Vector2d tilt_accel = cond.truth.tilt_accel_mps2;
    cond.truth = *truth;
    if (args.Get("tilt-deg")) cond.truth.tilt_accel_mps2 = tilt_accel;
  }
  EpisodeRunner runner(contender.config);
  std::shared_ptr<Policy> holder;
  const EpisodeResult r = runner.Run(cond, contender.Make(holder), /*record=*/true);
  const HoldStats h = HoldStatistics(r);
  if (const auto dir = args.Get("out")) {
    fs::create_directories(*dir);
    WriteFileOrThrow((fs::path(*dir) / "trajectory.csv").string(), TrajectoryCsv(r));
  }
  if (json) {
    std::printf("{\"scenario\":\"hold\",\"controller\":\"%s\",\"tilt_deg\":%g,\"tilt_dir_deg\":%g,\"duration_s\":%g,"
                "\"steady_mean_position_error_m\":%.6f,\"steady_max_position_error_m\":%.6f,"
                "\"steady_max_attitude_error_deg\":%.4f,\"nozzle_seconds\":%.3f}\n",
                contender.name.c_str(), tilt, direction, duration, h.steady_mean_position_error_m,
                h.steady_max_position_error_m, h.steady_max_attitude_error_deg, h.nozzle_seconds);
  } else {
    std::printf("station keeping, %s, floor tilt %g deg towards %g deg, %g s\n", contender.name.c_str(), tilt,
                direction, duration);
    std::printf("position error over the last half (m)   mean %.4f  max %.4f\n", h.steady_mean_position_error_m,
                h.steady_max_position_error_m);
    std::printf("attitude error over the last half (deg) max %.3f\n", h.steady_max_attitude_error_deg);
    std::printf("nozzle-seconds                          %.2f\n", h.nozzle_seconds);
  }
  return 0;
}

int Episodes(const Contender& contender, int count, std::uint64_t seed, bool json,
             const std::optional<PlatformTruth>& truth, const std::optional<std::string>& table_path) {
  std::string table;
  const EpisodeStats s = RunEpisodes(
      contender, count, seed, [&](int, EpisodeConditions& c) {
        if (truth) c.truth = *truth;
      },
      table_path ? &table : nullptr);
  if (table_path) WriteFileOrThrow(*table_path, table);
  if (json) {
    std::printf("{\"controller\":\"%s\",\"episodes\":%d,\"success_rate\":%.4f,\"held_success_rate\":%.4f,"
                "\"mean_stabilize_time_s\":%.2f,\"p95_stabilize_time_s\":%.2f,"
                "\"mean_final_position_error_m\":%.4f,\"worst_final_position_error_m\":%.4f,"
                "\"worst_final_attitude_error_deg\":%.3f,\"mean_nozzle_seconds\":%.2f}\n",
                contender.name.c_str(), count, s.success_rate(), s.held_success_rate(), s.mean_reach_time_s,
                s.p95_reach_time_s, s.mean_final_position_error_m, s.worst_final_position_error_m,
                s.worst_final_attitude_error_deg, s.mean_nozzle_seconds);
  } else {
    std::printf("controller                    %s\n", contender.name.c_str());
    std::printf("episodes                      %d (seed %llu, %g s each)\n", count, static_cast<unsigned long long>(seed),
                contender.config.success().test_time_limit_s());
    std::printf("success rate (reached)        %.1f %%\n", 100 * s.success_rate());
    std::printf("held success rate             %.1f %%  (reached, then within %g m and %g deg to the end)\n",
                100 * s.held_success_rate(), contender.config.success().position_m(),
                contender.config.success().attitude_deg());
    std::printf("time to stabilize (s)         mean %.1f  p95 %.1f\n", s.mean_reach_time_s, s.p95_reach_time_s);
    std::printf("final position error (m)      mean %.4f  worst %.4f\n", s.mean_final_position_error_m,
                s.worst_final_position_error_m);
    std::printf("final attitude error (deg)    worst %.2f\n", s.worst_final_attitude_error_deg);
    std::printf("nozzle-seconds per episode    %.2f\n", s.mean_nozzle_seconds);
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
  const Args args(argv,
                  {"config", "scenario", "out", "episodes", "seed", "controller", "truth", "telemetry", "tilt-deg",
                   "tilt-dir-deg", "duration", "episodes-csv"},
                  {"json"});
  if (const auto log = args.Get("telemetry")) return EvalTelemetry(args, *log);
  const std::string controller = args.GetChoice("controller", {"policy", "mpc", "offset-free-mpc"}, "policy");
  std::optional<pb::ExperimentConfig> file;
  if (const auto path = args.Get("config")) file = LoadConfig(*path);
  Contender contender;
  if (controller == "policy") {
    if (args.positional().size() != 1) throw UsageError("expected one POLICY file (or --controller mpc|offset-free-mpc)");
    const std::string policy_path = args.positional()[0];
    pb::PolicySnapshot snapshot;
    const Status s = ReadPolicy(policy_path, &snapshot);
    if (!s.ok()) throw UsageError(s.message());
    pb::ExperimentConfig fallback;
    if (!snapshot.has_training_config()) {
      const std::string beside = (fs::path(policy_path).parent_path() / "config.pbtxt").string();
      if (!file && !fs::exists(beside)) throw UsageError("missing --config (the policy has no training_config and no " + beside + ")");
      fallback = fs::exists(beside) ? LoadConfig(beside) : *file;
    }
    contender = PolicyContender(snapshot, fallback, file);
  } else {
    if (!args.positional().empty()) throw UsageError("--controller " + controller + " takes no POLICY");
    if (!file) throw UsageError("missing --config");
    contender = MpcContender(*file, controller == "offset-free-mpc");
  }
  const bool json = args.Has("json");
  std::optional<PlatformTruth> truth;
  if (const auto path = args.Get("truth")) {
    pb::Calibration c;
    if (const Status s = ReadCalibration(*path, &c); !s.ok()) throw UsageError("--truth: " + s.message());
    truth = TruthFromCalibration(c);
  }
  if (args.Get("scenario")) {
    const std::string scenario = args.GetChoice("scenario", {"paper-disturbance", "hold"}, "paper-disturbance");
    if (scenario == "hold") return Hold(contender, args, json, truth);
    return Scenario(contender, scenario, args.Require("out"), json, truth);
  }
  if (!args.Get("episodes")) throw UsageError("expected --scenario paper-disturbance|hold or --episodes N");
  const auto episodes = args.GetUint("episodes", 0);
  if (episodes < 1 || episodes > 1000000) throw UsageError("--episodes: expected 1..1000000");
  return Episodes(contender, static_cast<int>(episodes), args.GetUint("seed", 1), json, truth,
                  args.Get("episodes-csv"));
}

}  // namespace zerog::cli
