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

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "deploy/edge/dds.h"
#include "experiment.pb.h"

namespace zerog::edge {

struct EdgeAgentOptions {
  DdsOptions dds;
  pb::ExperimentConfig config;
  double speed = 1;             // every clock, rate and timeout runs K times faster (tests, simulation only)
  bool sim_clock = false;       // --clock sim: platform time is the Clock topic (lockstep); speed is unused
  double pose_timeout_s = 0.1;  // platform seconds; one control period
  double safe_x_m = 0, safe_y_m = 0;  // half extents of the safe area around the lab centre
  double velocity_window_s = 0.2;
  double duration_s = 0;        // platform seconds to run; 0 = until stopped
  std::string log_path;         // empty = no log
  // Fly the system identification's excitation (common/sysid/excitation.h) instead of a policy: whole 0.1 s valve
  // patterns from the first tick on, logged for zerog sysid. Safety stays on; policies are still verified.
  bool excitation = false;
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
