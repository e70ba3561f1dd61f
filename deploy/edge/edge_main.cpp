// zerog-edge: the agent on the platform (deploy/edge/edge_agent.h).
//   zerog-edge --config FILE [--domain D] [--log CSV] [--speed K] [--duration S] [--pose-timeout S]
//              [--safe-area X,Y] [--security DIR --identity edge] [--excitation] [--clock wall|sim]
//              [--edge-config FILE] [--waypoints CSV]
//              [--network loopback|interface|environment] [--interface ADDRESS|NAME]
// --network (deploy/edge/program_options.h): loopback (default) discovers by unicast on --interface (default
// 127.0.0.1) only; interface: Cyclone's multicast discovery on the interface --interface names (eth0, or its
// address), as stock ROS 2 nodes on the lab network; environment: Cyclone's own configuration, CYCLONEDDS_URI or
// its defaults (no --interface, no --security). Without --domain, ROS_DOMAIN_ID is the domain when set.
// --clock sim: platform time is the zerog_clock topic of a time master (zerog-platform-sim --lockstep), not the
// wall clock times --speed; the agent acknowledges each clock on zerog_valves (deploy/platform_sim/lockstep.h).
// --excitation: fly the system identification's excitation instead of a policy (common/sysid/excitation.h); the --log
// is then a recording for zerog sysid.
// --edge-config: the lab's ROS 2 topics (protos/edge_config.proto; deploy/configs/lab-ros2.pbtxt).
// --waypoints: rows of x,y,theta,hold_s (m, rad, s): flown in order, each held hold_s once reached, the last to the
// end; every one must lie inside the safe area.
#include <cstdio>

#include <optional>
#include <vector>

#include "common/args.h"
#include "common/config.h"
#include "common/files.h"
#include "common/named_csv.h"
#include "deploy/edge/edge_agent.h"
#include "deploy/edge/program_options.h"

namespace {

std::vector<zerog::edge::Goal> ReadWaypoints(const std::string& path, const zerog::edge::EdgeAgentOptions& o) {
  using zerog::cli::UsageError;
  std::string text;
  if (const zerog::Status s = zerog::ReadFile(path, &text); !s.ok()) throw UsageError("--waypoints: " + s.message());
  std::optional<zerog::NamedCsv> csv;
  if (const zerog::Status s = zerog::NamedCsv::Open(std::move(text), path, {"x", "y", "theta", "hold_s"},
                                                    "x, y, theta, hold_s (m, m, rad, s)", &csv);
      !s.ok())
    throw UsageError("--waypoints: " + s.message());
  std::vector<zerog::edge::Goal> goals;
  std::vector<double> v;
  bool got_row = false;
  zerog::Status status = zerog::Status::Ok();
  while ((status = csv->Next(&v, &got_row)).ok() && got_row) {
    if (!o.InSafeArea(v[0], v[1]))
      throw UsageError("--waypoints: " + csv->Where() + "goal (" + csv->Cell(0) + ", " + csv->Cell(1) +
                       ") is outside the safe area |x| <= " + std::to_string(o.safe_x_m) + " m, |y| <= " +
                       std::to_string(o.safe_y_m) + " m");
    if (v[3] < 0) throw UsageError("--waypoints: " + csv->Where() + "hold_s " + csv->Cell(3) + ": expected >= 0");
    goals.push_back({v[0], v[1], v[2], v[3]});
  }
  if (!status.ok()) throw UsageError("--waypoints: " + status.message());
  if (goals.empty()) throw UsageError("--waypoints: " + path + ": no rows after the header");
  return goals;
}

int Run(const std::vector<std::string>& argv) {
  using zerog::cli::UsageError;
  std::set<std::string> names = {"config", "log", "speed", "duration", "pose-timeout", "safe-area", "velocity-window",
                                 "clock", "edge-config", "waypoints"};
  names.insert(zerog::edge::kDdsOptionNames.begin(), zerog::edge::kDdsOptionNames.end());
  const zerog::cli::Args args(argv, names, {"excitation"});
  if (!args.positional().empty()) throw UsageError("unexpected argument '" + args.positional()[0] + "'");
  zerog::edge::EdgeAgentOptions o;
  o.config = zerog::LoadConfig(args.Require("config"));
  o.dds = zerog::edge::DdsFromArgs(args, "edge");
  o.sim_clock = args.GetChoice("clock", {"wall", "sim"}, "wall") == "sim";
  if (o.sim_clock && args.Get("speed"))
    throw UsageError("--speed is for --clock wall: with --clock sim the time master sets the pace");
  o.speed = args.GetNumber("speed", 1, 0.01, 100);
  o.duration_s = args.GetNumber("duration", 0, 0, 1e9);
  o.pose_timeout_s = args.GetNumber("pose-timeout", o.config.control_period_s(), 0.001, 10);
  o.velocity_window_s = args.GetNumber("velocity-window", 0.2, 0.01, 1);
  o.log_path = args.GetOr("log", "");
  o.excitation = args.Has("excitation");
  // Default safe area: the floor (mpc.floor_*_m) less the platform's radius on every side.
  const double r = o.config.platform().radius_m();
  o.safe_x_m = o.config.mpc().floor_x_m() / 2 - r;
  o.safe_y_m = o.config.mpc().floor_y_m() / 2 - r;
  if (const auto area = args.Get("safe-area")) {
    double x = 0, y = 0;
    char tail = 0;
    if (std::sscanf(area->c_str(), "%lf,%lf%c", &x, &y, &tail) != 2 || !(x > 0) || !(y > 0))
      throw UsageError("--safe-area '" + *area + "': expected X,Y (positive half extents in m around the lab centre)");
    o.safe_x_m = x;
    o.safe_y_m = y;
  }
  o.ros2 = zerog::edge::EdgeConfigFromArgs(args);
  if (const auto file = args.Get("waypoints")) o.waypoints = ReadWaypoints(*file, o);
  zerog::edge::EdgeAgent agent(o);
  const auto report = agent.Run(zerog::cli::StopRequested);
  std::printf("zerog-edge: %llu ticks, %llu missed, %llu poses, policies accepted %llu rejected %llu, active version %llu\n",
              static_cast<unsigned long long>(report.ticks), static_cast<unsigned long long>(report.missed_ticks),
              static_cast<unsigned long long>(report.poses), static_cast<unsigned long long>(report.policies_accepted),
              static_cast<unsigned long long>(report.policies_rejected),
              static_cast<unsigned long long>(report.active_version));
  return 0;
}

}  // namespace

int main(int argc, char** argv) { return zerog::cli::RunProgram("zerog-edge", argc, argv, Run); }
