#include "deploy/edge/control_law.h"

#include <cmath>

namespace zerog::edge {

ControlLaw::ControlLaw(const pb::ExperimentConfig& config)
    : actuator_(config), pwpf_(config.pwpf()) {}

bool ControlLaw::Tick(Policy& policy, const State& estimate, const Disturbance& disturbance, int failed,
                      Action* action) {
  // The same law and chain as EpisodeRunner's: the policy's action, clipped, scaled, allocated (common/thrusters.h).
  const Action a = policy.UnclippedAction(estimate, disturbance);
  if (!a.allFinite()) {
    *action = a;
    duty_.setZero();
    wrench_.setZero();
    return false;
  }
  const Actuation actuation = actuator_(a, failed);
  *action = actuation.action;
  wrench_ = actuation.wrench;
  duty_ = actuation.duty;
  return true;
}

void ControlLaw::Stop() {
  duty_.setZero();
  wrench_.setZero();
  pwpf_.Reset();
}

}  // namespace zerog::edge
