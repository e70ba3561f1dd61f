// The platform's control chain between two poses: the policy every control period (normalized wrench ->
// body-frame wrench -> nozzle duties) and one PWPF modulator per nozzle at the modulation rate.
// Nothing here allocates after construction: it runs on the control thread.
#pragma once

#include <cstdint>

#include "common/policy.h"
#include "common/pwpf.h"
#include "common/state.h"
#include "common/thrusters.h"
#include "experiment.pb.h"

namespace zerog::edge {

class ControlLaw {
 public:
  explicit ControlLaw(const pb::ExperimentConfig& config);

  // Sets the duties for the next control period from the state and disturbance estimates, without the dead
  // nozzle `failed` (-1: none). False (and all duties zero) when the policy's output is not finite.
  bool Tick(Policy& policy, const State& estimate, const Disturbance& disturbance, int failed, Action* action);
  // The body-frame wrench the duties stand for (zero after Stop).
  Wrench wrench() const { return wrench_; }
  // One modulation period; returns the valve mask (bit i = nozzle i open).
  std::uint8_t Modulate() { return pwpf_.Step(duty_); }
  // All valves closed and the modulators' memory cleared (after a safety stop).
  void Stop();
  const NozzleDuty& duty() const { return duty_; }

 private:
  Actuator actuator_;
  PwpfModulator pwpf_;
  NozzleDuty duty_ = NozzleDuty::Zero();
  Wrench wrench_ = Wrench::Zero();
};

}  // namespace zerog::edge
