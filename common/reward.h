// Reward of eq. (10) as the README's decisions read it:
//   r = scale * ( -||s'_ref - s'||^2_M - ||a||^2_P + Psi1 / (1 + e^{k(t) delta}) + Psi2 / (1 + e^{k(t) sigma}) )
// s' is the platform's realized derivative over the step, s'_ref the MPC's (zero for PPO-only); M weighs
// [position rates, accelerations, attitude rates] blockwise; delta = attitude error (rad), sigma = position
// error (m); k(t) = k_initial + k_rate t.
#pragma once

#include "common/state.h"
#include "experiment.pb.h"

namespace zerog {

// Each term already multiplied by the reward scale, so that total is their sum.
struct RewardTerms {
  double derivative = 0;      // -||s'_ref - s'||^2_M  (<= 0)
  double action = 0;          // -||a||^2_P            (<= 0)
  double attitude_bonus = 0;  // Psi1 / (1 + e^{k delta})
  double position_bonus = 0;  // Psi2 / (1 + e^{k sigma})
  double total = 0;
};

class Reward {
 public:
  explicit Reward(const pb::ExperimentConfig& config);

  bool uses_mpc() const { return uses_mpc_; }

  RewardTerms Evaluate(const State& reference_derivative, const State& realized_derivative, const Action& action,
                       double time_s, double position_error_m, double attitude_error_rad) const;

 private:
  State derivative_weight_;  // M expanded to the 6 derivative components, units folded in
  Eigen::Vector3d action_weight_;
  double attitude_bonus_, position_bonus_, k_initial_, k_rate_, scale_;
  bool uses_mpc_;
};

}  // namespace zerog
