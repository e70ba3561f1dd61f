#include "deploy/edge/control_law.h"

#include <cmath>

namespace zerog::edge {

ControlLaw::ControlLaw(const pb::ExperimentConfig& config)
    : layout_(config.thrusters()),
      pwpf_(config.pwpf()),
      limits_(config.limits().force_n(), config.limits().force_n(), config.limits().torque_nm()) {}

bool ControlLaw::Tick(Policy& policy, const State& estimate, Action* action) {
  // The same path as EpisodeRunner: the clipped mean, scaled by the wrench limits, allocated.
  const Action a = policy.Mean(FromState(estimate)).cast<double>();
  if (!a.allFinite()) {
    *action = a;
    duty_.setZero();
    return false;
  }
  *action = a.cwiseMax(-1.0).cwiseMin(1.0);
  duty_ = layout_.Allocate(action->cwiseProduct(limits_));
  return true;
}

void ControlLaw::Stop() {
  duty_.setZero();
  pwpf_.Reset();
}

}  // namespace zerog::edge
