// zerog-edge: the agent on the platform.
//
//   in   zerog_policy         (Policy)        the latest policy; verified, then swapped in between two ticks
//   in   zerog_pose           (Pose)          motion capture, 240 Hz
//   in   zerog_clock          (Clock)         --clock sim only: the platform time, from the time master
//   out  zerog_policy_status  (PolicyStatus)  accepted (now active) or rejected, and why
//   out  zerog_valves         (Valves)        the 8 valve states: on change and at every control tick; with
//                                             --clock sim also the acknowledgement of each Clock
//   out  zerog_telemetry      (Telemetry)     one sample per control tick
//   file --log                CSV, one row per pose received (see README, "Edge: flying the policy over DDS")
//
// With options.ros2 (zerog-edge --edge-config FILE, protos/edge_config.proto) the agent speaks the lab's ROS 2
// topics instead of zerog_pose, and beside its zerog topics:
//   in   pose_topic   (geometry_msgs/PoseStamped)   the motion capture (vrpn_mocap); the header stamp is the
//                                                   pose's time, and a pose whose stamp does not advance is dropped
//   in   goal_topic   (geometry_msgs/Pose2D)        where to go; one outside the safe area is refused, with why
//   out  valve_topic  (std_msgs/ByteMultiArray)     with every zerog_valves: the air bearing and the 8 valves in
//                                                   the lab's byte order
//   out  state_topic  (nav_msgs/Odometry)           the state estimate, each control tick
//
// Goals: the policy flies to a goal (x, y, theta) by acting on the error to it, in the goal's frame (the dynamics
// do not depend on where the platform is). Waypoints are flown in order, each held for its hold_s once the success
// criteria are met; the last is held to the end. A goal from the goal topic replaces them.
//
// With options.excitation the valves play the sysid excitation instead of the policy (for `zerog sysid`).
//
// Time: the wall clock (times `speed`), or with sim_clock the Clock topic of a time master
// (zerog-platform-sim --lockstep, deploy/platform_sim/lockstep.h). On the simulated clock the agent runs every
// modulation step and tick up to the Clock's until_s as the wall-clock agent would if it were scheduled
// perfectly, then acknowledges; ticks, the stale-pose timeout and the duration all run on it.
//
// Safety: a pose older than pose_timeout_s, a non-finite policy output or an estimate outside the safe area
// closes all valves and says so in telemetry. Leaving the safe area latches (a person must look); the other two
// clear when good poses and outputs return.
#pragma once

#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "deploy/edge/dds.h"
#include "edge_config.pb.h"
#include "experiment.pb.h"

namespace zerog::edge {

// A place to fly to and how long to hold it once there (the last one is held to the end).
struct Goal {
  double x = 0, y = 0, theta = 0, hold_s = 0;
};

struct EdgeAgentOptions {
  DdsOptions dds;
  pb::ExperimentConfig config;
  double speed = 1;             // every clock, rate and timeout runs K times faster (tests, simulation only)
  bool sim_clock = false;       // --clock sim: platform time is the Clock topic (lockstep); speed is unused
  double pose_timeout_s = 0.1;  // platform seconds; one control period
  double safe_x_m = 0, safe_y_m = 0;  // half extents of the safe area around the lab centre
  // A goal's place: finite and inside the safe area.
  bool InSafeArea(double x, double y) const {
    return std::isfinite(x) && std::isfinite(y) && std::abs(x) <= safe_x_m && std::abs(y) <= safe_y_m;
  }
  double velocity_window_s = 0.2;
  double duration_s = 0;        // platform seconds to run; 0 = until stopped
  std::string log_path;         // empty = no log
  // Fly the system identification's excitation (common/sysid/excitation.h) instead of a policy: whole 0.1 s valve
  // patterns from the first tick on, logged for zerog sysid. Safety stays on; policies are still verified.
  bool excitation = false;
  std::optional<pb::EdgeConfig> ros2;  // the lab's ROS 2 topics (resolved: ResolveEdgeConfig)
  std::vector<Goal> waypoints;         // empty: the origin, as trained
};

// Counts over one run, for the exit line and tests.
struct EdgeAgentReport {
  std::uint64_t ticks = 0, missed_ticks = 0, policies_accepted = 0, policies_rejected = 0, poses = 0;
  std::uint64_t active_version = 0;
};

class EdgeAgent {
 public:
  explicit EdgeAgent(EdgeAgentOptions options);
  ~EdgeAgent();
  // Flies until `stop` returns true or the duration is over. Throws DdsError when DDS cannot start.
  EdgeAgentReport Run(const std::function<bool()>& stop);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace zerog::edge
