// zerog-platform-sim: stands in for the real platform and the motion-capture system.
//
//   in   zerog_valves  (Valves)  the newest valve command is applied from the modulation step after it arrives
//   out  zerog_pose    (Pose)    240 Hz (config: pose_rate_hz), with the scenario's sensing noise
//   file --out DIR               the true trajectory and its report (trajectory.csv, summary.json, plots)
//
// The platform moves under the scenario's true parameters (floor tilt, scripted pushes) at the modulation
// rate, in platform time, which runs `speed` times faster than the wall clock; or, with `lockstep`, as fast as
// the agent (zerog-edge --clock sim) answers (deploy/platform_sim/lockstep.h):
//
//   out  zerog_clock   (Clock)   lockstep: after each pose, "run up to the step before the next pose"
//   in   zerog_valves  (Valves)  lockstep: every command applies from its commanded_for_s step on
//
// so that the flight does not depend on how the two processes are scheduled. With `ros2` the poses go out on the
// lab's pose topic (PoseStamped in the motion capture's frame) and the valves come from its valve topic
// (ByteMultiArray); lockstep pairs each with its zerog_valves twin for the timing.
#pragma once

#include <cstdint>
#include <functional>
#include <optional>
#include <string>

#include "common/episode.h"
#include "common/uncertainty.h"
#include "deploy/edge/dds.h"
#include "edge_config.pb.h"
#include "experiment.pb.h"

namespace zerog::platform_sim {

struct PlatformSimulatorOptions {
  edge::DdsOptions dds;
  pb::ExperimentConfig config;
  EpisodeConditions conditions;
  double speed = 1;
  double duration_s = 0;       // 0: the scenario's time limit
  double pose_rate_hz = 240;
  std::uint64_t seed = 1;      // pose noise
  bool lockstep = false;       // the clock master of a --clock sim agent; `speed` is then unused
  bool clock_every_step = false;  // lockstep: a Clock per modulation step instead of per pose (same flight)
  double agent_silence_s = 30;    // lockstep: give up (LockstepError) after this long without an answer
  // Speak the lab's ROS 2 topics (resolved, deploy/edge/ros2.h): poses as PoseStamped on its pose topic, valves
  // from its ByteMultiArray valve topic.
  std::optional<pb::EdgeConfig> ros2;
};

// What came on the lab's valve topic (ros2 only): messages, and those that were no valid valve message or (in
// lockstep) whose bits differed from their zerog_valves twin.
struct Ros2ValveCounts {
  std::uint64_t messages = 0, mismatches = 0;
};

class PlatformSimulator {
 public:
  explicit PlatformSimulator(PlatformSimulatorOptions options) : options_(std::move(options)) {}
  // Runs until the duration is over or `stop` returns true; the result holds one step per control period of
  // the true state and the nozzles' open fractions. Lockstep: throws LockstepError when the agent is silent.
  EpisodeResult Run(const std::function<bool()>& stop);
  const Ros2ValveCounts& ros2_valves() const { return ros2_valves_; }

 private:
  PlatformSimulatorOptions options_;
  Ros2ValveCounts ros2_valves_;
};

}  // namespace zerog::platform_sim
