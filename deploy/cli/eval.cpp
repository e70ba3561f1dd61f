// zerog eval: a policy (or the MPC baseline) on the paper's scripted experiment or on randomized test episodes.
//   zerog eval POLICY --scenario paper-disturbance --out DIR [--config FILE] [--json]
//   zerog eval POLICY --episodes N [--seed S] [--config FILE] [--json]
//   zerog eval --controller mpc --config FILE (--scenario ... --out DIR | --episodes N)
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
#include "deploy/cli/train.h"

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

struct PushRecovery {
  double time_s = 0;
  bool recovered = false;
  double position_error_m = 0, attitude_error_deg = 0;  // at the end of the window, before the next push
  double recovery_time_s = -1;                           // from the push until the criteria hold to the window's end
};

std::vector<PushRecovery> Recoveries(const EpisodeResult& r, const EpisodeConditions& cond,
                                     const pb::SuccessCriteria& criteria) {
  std::vector<PushRecovery> out;
  for (std::size_t i = 0; i < cond.pushes.size(); ++i) {
    const double start = cond.pushes[i].time_s;
    const double end = i + 1 < cond.pushes.size() ? cond.pushes[i + 1].time_s : r.duration_s + 1;
    PushRecovery p;
    p.time_s = start;
    double since = -1;
    const StepRecord* last = nullptr;
    for (const StepRecord& s : r.steps) {
      if (s.time_s < start || s.time_s >= end) continue;
      last = &s;
      if (IsStabilized(s.state, criteria)) {
        if (since < 0) since = s.time_s;
      } else {
        since = -1;
      }
    }
    const State final_state = (i + 1 == cond.pushes.size() || !last) ? r.final_state : last->state;
    p.position_error_m = final_state.head<2>().norm();
    p.attitude_error_deg = RadToDeg(std::abs(final_state[kTheta]));
    p.recovered = IsStabilized(final_state, criteria);
    p.recovery_time_s = p.recovered && since >= 0 ? since - start : -1;
    out.push_back(p);
  }
  return out;
}

bool PlotScenario(const EpisodeResult& r, const EpisodeConditions& cond, const std::string& dir, std::string* error) {
  const std::string csv = (fs::path(dir) / "trajectory.csv").string();
  std::ostringstream gp;
  gp << "set terminal pngcairo size 1100,700 font ',11'\nset datafile separator ','\nset grid\n";
  gp << "set output '" << (fs::path(dir) / "errors.png").string() << "'\n"
     << "set multiplot layout 2,1 title 'paper-disturbance: errors against time (pushes marked)'\n";
  for (const Push& p : cond.pushes)
    gp << "set arrow from " << p.time_s << ", graph 1 to " << p.time_s << ", graph 0.75 lc rgb 'red' lw 2\n";
  gp << "set ylabel 'position error (m)'\nset xlabel 'time (s)'\n"
     << "plot '" << csv << "' every ::1 using 1:(sqrt($2**2+$3**2)) with lines lw 2 title '|r|', "
     << "0.05 with lines dt 2 lc rgb 'black' title '0.05 m'\n"
     << "set ylabel 'attitude error (deg)'\n"
     << "plot '" << csv << "' every ::1 using 1:(abs($6)*180/pi) with lines lw 2 title '|theta|', "
     << "5 with lines dt 2 lc rgb 'black' title '5 deg'\n"
     << "unset multiplot\nunset arrow\n";
  gp << "set output '" << (fs::path(dir) / "nozzles.png").string() << "'\n"
     << "set multiplot layout 8,1 margins 0.07,0.98,0.08,0.94 spacing 0,0.015 "
        "title 'nozzle pulses (fraction of each 0.1 s step open)'\n"
     << "set yrange [0:1.05]\nset ytics 1\nunset xlabel\nset format x ''\n";
  for (int i = 0; i < kNozzleCount; ++i) {
    if (i == kNozzleCount - 1) gp << "set xlabel 'time (s)'\nset format x '%g'\n";
    gp << "set ylabel 'n" << i << "'\nplot '" << csv << "' every ::1 using 1:" << 11 + i
       << " with impulses lc rgb 'navy' notitle\n";
  }
  gp << "unset multiplot\n";
  (void)r;
  return RunGnuplot(gp.str(), error);
}

int Scenario(const pb::ExperimentConfig& config, const ControllerFactory& factory, const std::string& name,
             const std::string& dir, bool json, const std::optional<PlatformTruth>& truth) {
  EpisodeConditions cond = ScenarioByName(name, config, config.seed());
  if (truth) cond.truth = *truth;
  EpisodeRunner runner(config);
  std::shared_ptr<Policy> holder;
  const EpisodeResult r = runner.Run(cond, factory.Make(holder), /*record=*/true);
  WriteFileOrThrow((fs::path(dir) / "trajectory.csv").string(), TrajectoryCsv(r));
  const auto recoveries = Recoveries(r, cond, config.success());
  std::string plot_error;
  const bool plotted = PlotScenario(r, cond, dir, &plot_error);

  std::ostringstream js;
  js << "{\"scenario\":\"" << name << "\",\"success_rate\":" << (r.success ? 1 : 0)
     << ",\"final_position_error_m\":" << r.final_position_error_m
     << ",\"final_attitude_error_deg\":" << r.final_attitude_error_deg << ",\"nozzle_seconds\":" << r.nozzle_seconds
     << ",\"pushes\":[";
  for (std::size_t i = 0; i < recoveries.size(); ++i) {
    const auto& p = recoveries[i];
    js << (i ? "," : "") << "{\"time_s\":" << p.time_s << ",\"recovered\":" << (p.recovered ? "true" : "false")
       << ",\"position_error_m\":" << p.position_error_m << ",\"attitude_error_deg\":" << p.attitude_error_deg
       << ",\"recovery_time_s\":" << p.recovery_time_s << "}";
  }
  js << "]}";
  WriteFileOrThrow((fs::path(dir) / "summary.json").string(), js.str() + "\n");
  if (json) {
    std::printf("%s\n", js.str().c_str());
  } else {
    std::printf("%s\n", EpisodeSummaryLine(r).c_str());
    for (std::size_t i = 0; i < recoveries.size(); ++i) {
      const auto& p = recoveries[i];
      std::printf("push %zu at %5.1f s: %s  position error %.4f m  attitude error %.2f deg  recovery time %.1f s\n",
                  i + 1, p.time_s, p.recovered ? "recovered" : "NOT recovered", p.position_error_m,
                  p.attitude_error_deg, p.recovery_time_s);
    }
    std::printf("wrote %s/trajectory.csv, summary.json%s\n", dir.c_str(),
                plotted ? ", errors.png, nozzles.png" : (" (no plots: " + plot_error + ")").c_str());
  }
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

}  // namespace

int Eval(const std::vector<std::string>& argv) {
  const Args args(argv, {"config", "scenario", "out", "episodes", "seed", "controller", "truth"}, {"json"});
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
