// zerog: the user's command-line tool.
//   zerog mpc --config FILE --states CSV
//   zerog simulate --config FILE --controller mpc|zero --scenario paper-disturbance|random --seed N --out DIR
//   zerog simulate --config FILE --scenario sysid [--pose-rate HZ] [--truth CALIBRATION] --out DIR
//   zerog sysid LOG... --config FILE --out CALIBRATION.pbtxt
// Usage errors, bad configs and malformed input: one line on stderr and exit code 2.
#include <cstdio>
#include <filesystem>
#include <iostream>

#include "common/sysid/calibration.h"
#include "common/config.h"
#include "common/episode.h"
#include "common/sysid/excitation.h"
#include "common/files.h"
#include "common/mpc_reference.h"
#include "common/state_csv.h"
#include "common/trajectory_csv.h"
#include "common/uncertainty.h"
#include "common/args.h"
#include "deploy/cli/commands.h"
#include "deploy/cli/commands.h"
#include "deploy/ground/policy_push.h"
#include "deploy/cli/commands.h"

namespace zerog::cli {
namespace {

constexpr const char* kUsage =
    "usage: zerog <command> [options]\n"
    "  mpc       --config FILE --states CSV          MPC input u*_0 (body frame) and s' for each state row\n"
    "  simulate  --config FILE [--controller mpc|zero] [--scenario paper-disturbance|random] [--seed N]\n"
    "            [--truth CALIBRATION] --out DIR     one closed-loop episode through the nozzle chain\n"
    "  simulate  --config FILE --scenario sysid [--pose-rate HZ] [--seed N] [--truth CALIBRATION] --out DIR\n"
    "                                                the system identification excitation: DIR/pose_log.csv\n"
    "                                                and its valve commands, DIR/pose_log.valves.csv\n"
    "  sysid     LOG... --config FILE --out CALIBRATION.pbtxt [--mass-kg M] [--no-valve-delays]\n"
    "                                                fit mass, inertia, floor tilt, nozzle thrust (Ceres)\n"
    "  train     --config FILE --out DIR [--episodes N] [--seed S] [--threads T | --workers N\n"
    "            [--transport shared-memory|tcp] [--curve-dir DIR]] [--calibration FILE]\n"
    "                                                PPO training; resumes from DIR's checkpoint; --workers:\n"
    "                                                N worker processes sharing each batch in memory with\n"
    "                                                this one, or 1 learner + N workers over ZeroMQ (tcp;\n"
    "                                                with --curve-dir: CURVE)\n"
    "            [--publish-domain D [--publish-every]]  and pushes the final policy to zerog-edge\n"
    "  eval      POLICY --scenario paper-disturbance --out DIR | POLICY --episodes N [--seed S]\n"
    "            [--controller mpc|offset-free-mpc] [--config FILE] [--truth CALIBRATION] [--json]\n"
    "                                                the policy (or an MPC) on test episodes: held and reached\n"
    "  eval      POLICY --scenario hold --tilt-deg T [--tilt-dir-deg D] [--duration S] [--json]\n"
    "                                                station keeping on a tilted floor: the steady offset\n"
    "  robustness POLICY --out DIR [--episodes N] [--json]\n"
    "                                                tilt x mass x nozzles matrix: policy, MPC, offset-free MPC\n"
    "  eval      --telemetry LOG --config FILE --scenario paper-disturbance --out DIR\n"
    "                                                the same report from zerog-edge's log of a flight\n"
    "  plot      compare RUN_A RUN_B [--out PNG]     training curves of two runs on one chart\n"
    "  keygen    --out DIR [--force]                 CURVE keys for distributed training: learner.key/.pub,\n"
    "                                                worker.key/.pub\n"
    "  push      POLICY [--domain D] [--timeout S] [--hold] [--security DIR --identity ground]\n"
    "            [--network loopback|interface|environment] [--interface ADDRESS|NAME]\n"
    "                                                sends a policy to zerog-edge over DDS; exit 0 active,\n"
    "                                                1 rejected, 3 no answer\n"
    "  export    POLICY --onnx FILE                  the deterministic policy as an ONNX model (input obs [N, D],\n"
    "                                                output action [N, 3], opset 13)\n"
    "  act       POLICY --observations CSV | --states CSV | --fields\n"
    "                                                the clipped mean action a_fx,a_fy,a_m per row\n";

std::vector<State> ReadStates(const std::string& path) {
  std::string text;
  if (const Status s = ReadFile(path, &text); !s.ok()) throw UsageError(s.message());
  std::vector<State> states;
  if (const Status s = ParseStates(text, path, &states); !s.ok()) throw UsageError(s.message());
  return states;
}

int Mpc(const std::vector<std::string>& argv) {
  const Args args(argv, {"config", "states"}, {});
  const auto config = LoadConfig(args.Require("config"));
  const auto states = ReadStates(args.Require("states"));
  MpcReference mpc(config);
  std::printf("Fx,Fy,M,dx,dy,dvx,dvy,dtheta,domega\n");
  MpcSolution sol;
  for (const State& s : states) {
    if (const Status solved = mpc.Solve(s, &sol); !solved.ok())
      std::fprintf(stderr, "zerog mpc: warning: %s\n", solved.message().c_str());
    const Wrench u = sol.input_body.array() + 0.0;  // + 0.0 prints -0 as 0
    const State d = sol.derivative.array() + 0.0;
    std::printf("%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", u[0], u[1], u[2], d[0], d[1], d[2], d[3], d[4],
                d[5]);
  }
  return 0;
}

int Simulate(const std::vector<std::string>& argv) {
  const Args args(argv, {"config", "controller", "scenario", "seed", "out", "pose-rate", "truth"}, {});
  const auto config = LoadConfig(args.Require("config"));
  const std::string controller_name = args.GetChoice("controller", {"mpc", "zero"}, "mpc");
  const std::string scenario = args.GetChoice("scenario", {"paper-disturbance", "random", "sysid"}, "random");
  const std::uint64_t seed = args.GetUint("seed", config.seed());
  const std::string out = args.Require("out");

  EpisodeConditions conditions = ScenarioByName(scenario, config, seed);
  if (const auto truth = args.Get("truth")) {  // a given true platform instead of the drawn one
    pb::Calibration c;
    if (const Status s = ReadCalibration(*truth, &c); !s.ok()) throw UsageError("--truth: " + s.message());
    conditions.truth = TruthFromCalibration(c);
  }
  if (scenario == "sysid") {
    if (args.Get("controller")) throw UsageError("--controller: the sysid scenario is open loop (its own guard)");
    const double rate = static_cast<double>(args.GetUint("pose-rate", 240));
    std::vector<ValveEvent> events;
    const auto samples = RecordExcitation(config, conditions, rate, &events);
    const std::string path = (std::filesystem::path(out) / "pose_log.csv").string();
    WriteFileOrThrow(path, PoseLogCsv(samples));
    WriteFileOrThrow(ValveEventsPath(path), ValveEventsCsv(events));
    const PoseSample& last = samples.back();
    std::printf("scenario=sysid rows=%zu pose_rate_hz=%g duration_s=%g final_position_m=%.3f,%.3f seed=%llu "
                "pose_log=%s valve_events=%s (%zu)\n",
                samples.size(), rate, last.time_s, last.x, last.y, static_cast<unsigned long long>(seed), path.c_str(),
                ValveEventsPath(path).c_str(), events.size());
    return 0;
  }
  if (args.Get("pose-rate")) throw UsageError("--pose-rate: only with --scenario sysid");
  EpisodeRunner runner(config);
  const Controller controller = controller_name == "mpc" ? MpcController(config) : ZeroController();
  const EpisodeResult result = runner.Run(conditions, controller, /*record=*/true);
  const std::string path = (std::filesystem::path(out) / "trajectory.csv").string();
  WriteFileOrThrow(path, TrajectoryCsv(result));
  std::printf("%s controller=%s scenario=%s seed=%llu trajectory=%s\n", EpisodeSummaryLine(result).c_str(),
              controller_name.c_str(), scenario.c_str(), static_cast<unsigned long long>(seed), path.c_str());
  return 0;
}

int Main(int argc, char** argv) {
  if (argc < 2) {
    std::fputs(kUsage, stderr);
    return 2;
  }
  const std::string command = argv[1];
  const std::vector<std::string> rest(argv + 2, argv + argc);
  try {
    if (command == "mpc") return Mpc(rest);
    if (command == "simulate") return Simulate(rest);
    if (command == "train") return Train(rest);
    if (command == "plot") return Plot(rest);
    if (command == "eval") return Eval(rest);
    if (command == "robustness") return Robustness(rest);
    if (command == "keygen") return Keygen(rest);
    if (command == "sysid") return Sysid(rest);
    if (command == "push") return Push(rest);
    if (command == "export") return Export(rest);
    if (command == "act") return Act(rest);
    if (command == "help" || command == "--help" || command == "-h") {
      std::fputs(kUsage, stdout);
      return 0;
    }
    std::fprintf(stderr, "zerog: unknown command '%s' (expected mpc, simulate, sysid, train, eval, robustness, plot, keygen, push, export or act; see zerog help)\n",
                 command.c_str());
    return 2;
  } catch (const UsageError& e) {
    std::fprintf(stderr, "zerog %s: %s\n", command.c_str(), e.what());
  } catch (const ConfigError& e) {
    std::fprintf(stderr, "zerog %s: bad config: %s\n", command.c_str(), e.what());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "zerog %s: %s\n", command.c_str(), e.what());
  }
  return 2;
}

}  // namespace
}  // namespace zerog::cli

int main(int argc, char** argv) { return zerog::cli::Main(argc, argv); }
