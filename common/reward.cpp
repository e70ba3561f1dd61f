#include "common/reward.h"

#include <cmath>

namespace zerog {

Reward::Reward(const pb::ExperimentConfig& config)
    : attitude_bonus_(config.reward().attitude_bonus()),
      position_bonus_(config.reward().position_bonus()),
      k_initial_(config.reward().k_initial()),
      k_rate_(config.reward().k_rate()),
      scale_(config.reward().scale()),
      uses_mpc_(config.reward().reference() == pb::RewardParams::MPC) {
  const auto& r = config.reward();
  const auto& m = config.mpc();
  // s' = [x', y', vx', vy', theta', omega']; with MPC_SCALED each component is divided by the MPC's scale
  // of the state it differentiates, so the error is in the units the MPC's weights act on.
  State unit = State::Ones();
  if (r.error_units() == pb::RewardParams::MPC_SCALED) {
    unit << m.position_scale_m(), m.position_scale_m(), m.velocity_scale_mps(), m.velocity_scale_mps(),
        DegToRad(m.attitude_scale_deg()), DegToRad(m.rate_scale_degps());
  }
  const auto& w = r.derivative_weight();
  State blockwise;
  blockwise << w[0], w[0], w[1], w[1], w[2], w[2];
  derivative_weight_ = blockwise.cwiseQuotient(unit.cwiseAbs2());
  action_weight_ << r.action_weight(0), r.action_weight(1), r.action_weight(2);
}

RewardTerms Reward::Evaluate(const State& reference_derivative, const State& realized_derivative,
                             const Action& action, double time_s, double position_error_m,
                             double attitude_error_rad) const {
  const State error = (uses_mpc_ ? reference_derivative : State::Zero()) - realized_derivative;
  const double k = k_initial_ + k_rate_ * time_s;
  RewardTerms t;
  t.derivative = -scale_ * error.cwiseAbs2().dot(derivative_weight_);
  t.action = -scale_ * action.cwiseAbs2().dot(action_weight_);
  // 1 / (1 + e^{k e}) written with exp(-k e) so that a large error underflows to 0 instead of overflowing.
  const auto bonus = [k](double weight, double err) {
    const double e = std::exp(-k * std::abs(err));
    return weight * e / (e + 1.0);
  };
  t.attitude_bonus = scale_ * bonus(attitude_bonus_, attitude_error_rad);
  t.position_bonus = scale_ * bonus(position_bonus_, position_error_m);
  t.total = t.derivative + t.action + t.attitude_bonus + t.position_bonus;
  return t;
}

}  // namespace zerog
