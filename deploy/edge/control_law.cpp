#include "deploy/edge/control_law.h"

#include <cmath>

namespace zerog::edge {

ControlLaw::ControlLaw(const pb::ExperimentConfig& config)
    : layout_(config.thrusters()),
      pwpf_(config.pwpf()),
      limits_(config.limits().force_n(), config.limits().force_n(), config.limits().torque_nm()) {}

bool ControlLaw::Tick(Policy& policy, const State& estimate, const Disturbance& disturbance, int failed,
                      Action* action) {
  // The same path as EpisodeRunner: the clipped mean, scaled by the wrench limits, allocated.
  const Action a = policy.UnclippedAction(estimate, disturbance);
  if (!a.allFinite()) {
    *action = a;
    duty_.setZero();
    wrench_.setZero();
    return false;
  }
  *action = a.cwiseMax(-1.0).cwiseMin(1.0);
  wrench_ = action->cwiseProduct(limits_);
  duty_ = layout_.Allocate(wrench_, failed);
  return true;
}

void ControlLaw::Stop() {
  duty_.setZero();
  wrench_.setZero();
  pwpf_.Reset();
}

}  // namespace zerog::edge
