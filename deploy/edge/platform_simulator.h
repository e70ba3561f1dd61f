// zerog-platform-sim: stands in for the real platform and the motion-capture system.
//
//   in   zerog_valves  (Valves)  the newest valve command is applied from the modulation step after it arrives
//   out  zerog_pose    (Pose)    240 Hz (config: pose_rate_hz), with the scenario's sensing noise
//   file --out DIR               the true trajectory and its report (trajectory.csv, summary.json, plots)
//
// The platform moves under the scenario's true parameters (floor tilt, scripted pushes) at the modulation
// rate, in platform time, which runs `speed` times faster than the wall clock.
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "common/episode.h"
#include "common/uncertainty.h"
#include "deploy/edge/dds.h"
#include "experiment.pb.h"

namespace zerog::edge {

struct PlatformSimulatorOptions {
  DdsOptions dds;
  pb::ExperimentConfig config;
  EpisodeConditions conditions;
  double speed = 1;
  double duration_s = 0;       // 0: the scenario's time limit
  double pose_rate_hz = 240;
  std::uint64_t seed = 1;      // pose noise
};

class PlatformSimulator {
 public:
  explicit PlatformSimulator(PlatformSimulatorOptions options) : options_(std::move(options)) {}
  // Runs until the duration is over or `stop` returns true; the result holds one step per control period of
  // the true state and the nozzles' open fractions.
  EpisodeResult Run(const std::function<bool()>& stop);

 private:
  PlatformSimulatorOptions options_;
};

}  // namespace zerog::edge
