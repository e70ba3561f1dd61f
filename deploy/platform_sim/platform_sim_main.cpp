// zerog-platform-sim: the platform and the motion capture on DDS (deploy/platform_sim/platform_simulator.h).
//   zerog-platform-sim --config FILE [--scenario paper-disturbance|random|sysid|hold] [--seed N] [--domain D] [--speed K]
//                      [--duration S] [--out DIR] [--truth CALIBRATION] [--security DIR --identity sim]
//                      [--lockstep [--lockstep-clock per-pose|per-step] [--agent-silence S]] [--edge-config FILE]
//                      [--network loopback|interface|environment] [--interface ADDRESS|NAME]
// --network, --interface, and ROS_DOMAIN_ID without --domain: as for zerog-edge (deploy/edge/program_options.h).
// --truth: the platform of a calibration text (mass, inertia, floor tilt, nozzle thrust) instead of the scenario's.
// --lockstep: the clock master of a zerog-edge --clock sim (deploy/platform_sim/lockstep.h), instead of the wall clock.
// --edge-config: speak the lab's ROS 2 topics (protos/edge_config.proto), as the platform and vrpn_mocap would.
#include <cstdio>
#include <filesystem>

#include "common/sysid/calibration.h"
#include "common/sysid/excitation.h"
#include "common/config.h"
#include "common/trajectory_csv.h"
#include "common/args.h"
#include "common/scenario_report.h"
#include "deploy/platform_sim/platform_simulator.h"
#include "deploy/edge/program_options.h"

namespace {

int Run(const std::vector<std::string>& argv) {
  using zerog::cli::UsageError;
  std::set<std::string> names = {"config", "scenario", "seed", "speed", "duration", "out", "pose-rate", "lockstep-clock",
                                 "agent-silence", "truth", "edge-config"};
  names.insert(zerog::edge::kDdsOptionNames.begin(), zerog::edge::kDdsOptionNames.end());
  const zerog::cli::Args args(argv, names, {"lockstep"});
  if (!args.positional().empty()) throw UsageError("unexpected argument '" + args.positional()[0] + "'");
  zerog::platform_sim::PlatformSimulatorOptions o;
  o.config = zerog::LoadConfig(args.Require("config"));
  const std::string scenario = args.GetChoice("scenario", {"paper-disturbance", "random", "sysid", "hold"}, "paper-disturbance");
  o.seed = args.GetUint("seed", o.config.seed());
  o.conditions = zerog::ScenarioByName(scenario, o.config, o.seed);
  if (const auto file = args.Get("truth")) {
    zerog::pb::Calibration c;
    if (const zerog::Status s = zerog::ReadCalibration(*file, &c); !s.ok()) throw UsageError("--truth: " + s.message());
    o.conditions.truth = zerog::TruthFromCalibration(c);
  }
  o.dds = zerog::edge::DdsFromArgs(args, "sim");
  o.speed = args.GetNumber("speed", 1, 0.01, 100);
  o.duration_s = args.GetNumber("duration", 0, 0, 1e9);
  o.pose_rate_hz = args.GetNumber("pose-rate", 240, 1, 10000);
  o.lockstep = args.Has("lockstep");
  if (!o.lockstep && (args.Get("lockstep-clock") || args.Get("agent-silence")))
    throw UsageError("--lockstep-clock and --agent-silence need --lockstep");
  if (o.lockstep && args.Get("speed")) throw UsageError("--speed is for the wall clock: --lockstep runs as fast as the agent answers");
  o.clock_every_step = args.GetChoice("lockstep-clock", {"per-pose", "per-step"}, "per-pose") == "per-step";
  o.agent_silence_s = args.GetNumber("agent-silence", 30, 0.1, 3600);
  o.ros2 = zerog::edge::EdgeConfigFromArgs(args);
  const std::string out = args.GetOr("out", "");
  if (!out.empty()) std::filesystem::create_directories(out);
  zerog::platform_sim::PlatformSimulator simulator(o);
  const zerog::EpisodeResult result = simulator.Run(zerog::cli::StopRequested);
  if (o.ros2)
    std::printf("valve messages on %s: %llu, invalid or unlike their zerog_valves twin: %llu\n",
                o.ros2->ros2().valve_topic().c_str(),
                static_cast<unsigned long long>(simulator.ros2_valves().messages),
                static_cast<unsigned long long>(simulator.ros2_valves().mismatches));
  if (!out.empty()) zerog::ReportScenario(result, o.conditions, o.config, scenario, out, /*json=*/false);
  else std::printf("%s\n", zerog::EpisodeSummaryLine(result).c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) { return zerog::cli::RunProgram("zerog-platform-sim", argc, argv, Run); }
