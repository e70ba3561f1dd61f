// The excitation of system identification: a 60 s nozzle sequence of whole 0.1 s on/off periods that makes
// mass, inertia, floor tilt, every nozzle's thrust and the valves' delays observable (common/sysid/system_id.h fits
// them). Each nozzle fires alone for 0.2 s (0.1 s in every other round of 8 doublets: two pulse lengths tell
// the valves' pulse-width change from the thrust), then its partner at the same anchor (the opposite wrench)
// cancels the velocity and spin it gave; the platform turns about 10 degrees per doublet, so body-frame thrust
// and the lab-frame tilt separate. In the idle slots between doublets a guard pushes the platform back toward
// the centre when the tilt makes it drift, and damps spin: an open-loop script cannot stay on a 5 m x 3 m floor
// under an unknown tilt. Every period is whole on/off, so a recording's nozzle fractions are exactly 0 or 1.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/state.h"
#include "common/thrusters.h"
#include "common/uncertainty.h"
#include "experiment.pb.h"

namespace zerog {

constexpr double kExcitationDurationS = 60;
constexpr double kExcitationPeriodS = 0.1;  // valve patterns change only at multiples of this

class Excitation {
 public:
  explicit Excitation(const ThrusterLayout& layout);

  // Valve pattern (bit i = nozzle i open) for the period that starts at t_s, given the pose estimate then (the
  // guard needs position, velocity, attitude and rate). 0 after kExcitationDurationS.
  std::uint8_t Valves(double t_s, const State& estimate) const;
  // The scripted doublets alone: the pattern at t_s, 0 in the guard's slots.
  std::uint8_t Script(double t_s) const;

 private:
  struct Pattern {
    std::uint8_t valves;
    Wrench wrench;  // body frame, nominal nozzles
  };
  std::vector<Pattern> pure_forces_;  // nozzle pairs whose torques cancel
  Pattern spin_up_{}, spin_down_{};   // nozzle pairs whose forces cancel
};

// One recorded pose: measured x, y, theta at time_s, and the fraction of [time_s, next row's time_s) each
// nozzle was open (the recording contract of zerog sysid).
struct PoseSample {
  double time_s = 0;
  double x = 0, y = 0, theta = 0;
  NozzleDuty open = NozzleDuty::Zero();
};

// One commanded valve switch: at time_s (platform time, the poses' time base) nozzle was commanded open or
// closed. The events file (ValveEventsCsv) records them beside a pose log, so that the fit knows when each
// command was made, not only in which pose interval.
struct ValveEvent {
  double time_s = 0;
  int nozzle = 0;
  bool open = false;
};

// The events file that goes with a pose log: "DIR/NAME.csv" -> "DIR/NAME.valves.csv" (any other name gets
// ".valves.csv" appended).
std::string ValveEventsPath(const std::string& pose_log_path);
// time_s,nozzle,open (one row per switch, in time order; several switches may share a time).
std::string ValveEventsCsv(const std::vector<ValveEvent>& events);

// The "sysid" scenario: a platform drawn from the config's ranges (seeded), at rest at the centre, no pushes,
// sensing noise as configured, kExcitationDurationS long.
EpisodeConditions SysidScenario(const pb::ExperimentConfig& config, std::uint64_t seed);

// The scenarios that tools take with --scenario (common/uncertainty.h's and the sysid one); throws
// std::invalid_argument for others.
EpisodeConditions ScenarioByName(const std::string& name, const pb::ExperimentConfig& config, std::uint64_t seed);

// Plays the excitation on the platform of `conditions` (PlatformSim, valves held whole periods) and samples the
// pose at pose_rate_hz (a multiple of 1 / kExcitationPeriodS) with the conditions' pose noise. The guard sees the
// true state. The valve commands go to *events when given (switches at period starts; the platform's valve
// delays, if any, act on them). Throws std::invalid_argument for a rate that does not divide the period.
std::vector<PoseSample> RecordExcitation(const pb::ExperimentConfig& config, const EpisodeConditions& conditions,
                                         double pose_rate_hz, std::vector<ValveEvent>* events = nullptr);

// time_s,x,y,theta,n0..n7 (SI units, radians).
std::string PoseLogCsv(const std::vector<PoseSample>& samples);

}  // namespace zerog
