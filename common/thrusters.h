// The nozzle layout and the allocation of a body-frame wrench to the 8 nozzles' duty commands.
//
// Layout (config.thrusters): 4 anchors at anchor_radius_m, at first_anchor_deg + k*90 deg in the body frame;
// anchor k carries nozzle 2k, pushing along +t_k (t_k = the anchor's counter-clockwise tangent, torque +r F),
// and nozzle 2k+1 pushing along -t_k (torque -r F). Every nozzle gives nozzle_force_n when open.
#pragma once

#include <array>

#include "common/state.h"
#include "experiment.pb.h"

namespace zerog {

struct Nozzle {
  Eigen::Vector2d position_m;   // body frame, from the centre of mass
  Eigen::Vector2d direction;    // unit thrust direction, body frame
  double force_n = 0;
};

class ThrusterLayout {
 public:
  explicit ThrusterLayout(const pb::ThrusterLayout& config);

  const std::array<Nozzle, kNozzleCount>& nozzles() const { return nozzles_; }

  // Body-frame wrench of nozzles open with the given duties (linear: sum of duty_i * wrench of nozzle i).
  Wrench WrenchOf(const NozzleDuty& duty) const;
  // Wrench of nozzle i alone, fully open.
  Wrench NozzleWrench(int i) const;

  // Duties in [0, 1] whose wrench equals `wrench` exactly when it is realizable, using the least total
  // duty (gas); outside the realizable set the wrench is scaled down along its own direction to the
  // boundary. Never returns NaN; a non-finite input gives all zeros.
  NozzleDuty Allocate(const Wrench& wrench_body) const;
  // The same without nozzle `failed` (0..7; -1: all work): the other seven realize the wrench where they can.
  NozzleDuty Allocate(const Wrench& wrench_body, int failed) const;

  // Largest s in [0, 1] with s * wrench realizable (1 when it already is), by all nozzles or without `failed`.
  double RealizableFraction(const Wrench& wrench_body, int failed = -1) const;

  // True when every wrench of the box |Fx|, |Fy| <= force_n, |M| <= torque_nm is realizable.
  bool RealizesBox(double force_n, double torque_nm) const;

 private:
  std::array<Nozzle, kNozzleCount> nozzles_;
  double rotation_rad_;   // first_anchor_deg - 45 deg: the allocation works in the 45-deg-aligned frame
  double cos_rotation_, sin_rotation_;  // of rotation_rad_, once: Allocate runs every control step
  double radius_m_;
  double force_n_;
};

// config.limits as a wrench: [force_n, force_n, torque_nm], what an action of 1 commands per component.
Wrench WrenchLimits(const pb::ExperimentConfig& config);

// A normalized action on its way to the nozzles: clipped, as a body-frame wrench, and as duties.
struct Actuation {
  Action action = Action::Zero();  // clipped to [-1, 1]
  Wrench wrench = Wrench::Zero();  // action * the wrench limits
  NozzleDuty duty = NozzleDuty::Zero();
};

// Action -> wrench -> duties, the one chain that simulation (EpisodeRunner) and flight (the edge agent's
// control law) both run: clip to [-1, 1], scale by the wrench limits, allocate without the dead nozzle.
class Actuator {
 public:
  explicit Actuator(const pb::ExperimentConfig& config) : layout_(config.thrusters()), limits_(WrenchLimits(config)) {}
  // failed: the nozzle to do without (0..7), -1 for none.
  Actuation operator()(const Action& action, int failed) const;
  const ThrusterLayout& layout() const { return layout_; }

 private:
  ThrusterLayout layout_;
  Wrench limits_;
};

}  // namespace zerog
