#include "common/episode.h"

#include <random>

namespace zerog {

bool IsStabilized(const State& s, const pb::SuccessCriteria& c) {
  return std::hypot(s[kX], s[kY]) <= c.position_m() && std::hypot(s[kVx], s[kVy]) <= c.velocity_mps() &&
         std::abs(WrapAngle(s[kTheta])) <= DegToRad(c.attitude_deg()) &&
         std::abs(s[kOmega]) <= DegToRad(c.rate_degps());
}

Controller MpcController(const pb::ExperimentConfig& config) {
  const Wrench limits(config.limits().force_n(), config.limits().force_n(), config.limits().torque_nm());
  return [limits](const State&, const MpcSolution& mpc, double) -> Action {
    return mpc.input_body.cwiseQuotient(limits).cwiseMax(-1.0).cwiseMin(1.0);
  };
}

Controller ZeroController() {
  return [](const State&, const MpcSolution&, double) -> Action { return Action::Zero(); };
}

EpisodeRunner::EpisodeRunner(const pb::ExperimentConfig& config)
    : config_(config),
      mpc_(config),
      layout_(config.thrusters()),
      reward_(config),
      limits_(config.limits().force_n(), config.limits().force_n(), config.limits().torque_nm()) {}

EpisodeResult EpisodeRunner::Run(const EpisodeConditions& cond, const Controller& controller, bool record) {
  const double dt = config_.control_period_s();
  const int max_steps = static_cast<int>(std::lround(cond.time_limit_s / dt));
  PlatformSim sim(config_, cond.truth);
  sim.Reset(cond.initial);
  std::mt19937_64 noise_rng(cond.noise_seed);
  std::normal_distribution<double> normal(0.0, 1.0);

  EpisodeResult result;
  if (record) result.steps.reserve(max_steps);
  NozzleDuty pending = NozzleDuty::Zero();  // the command of the previous step, for the actuation delay
  std::size_t next_push = 0;
  MpcSolution mpc;
  bool stabilized_at_end = false;
  for (int k = 0; k < max_steps; ++k) {
    const double t = k * dt;
    const State s = sim.state();
    State observed = s;
    if (cond.position_noise_m > 0 || cond.attitude_noise_rad > 0) {
      observed[kX] += cond.position_noise_m * normal(noise_rng);
      observed[kY] += cond.position_noise_m * normal(noise_rng);
      observed[kTheta] = WrapAngle(observed[kTheta] + cond.attitude_noise_rad * normal(noise_rng));
    }
    mpc_.SolveWarm(observed, &mpc);
    const Action action = controller(observed, mpc, t).cwiseMax(-1.0).cwiseMin(1.0);
    const Wrench wrench = action.cwiseProduct(limits_);
    NozzleDuty duty = layout_.Allocate(wrench);
    if (cond.actuation_delay) std::swap(duty, pending);

    const NozzleDuty open = sim.Step(duty);
    bool pushed = false;
    while (next_push < cond.pushes.size() && cond.pushes[next_push].time_s < t + dt) {
      sim.Kick(cond.pushes[next_push].dv_mps, cond.pushes[next_push].dw_radps);
      ++next_push;
      pushed = true;
    }
    const State& next = sim.state();
    State realized = (next - s) / dt;
    realized[kTheta] = WrapAngle(next[kTheta] - s[kTheta]) / dt;
    const RewardTerms r = reward_.Evaluate(mpc.derivative, realized, action, t + dt, next.head<2>().norm(),
                                           std::abs(next[kTheta]));
    result.total_reward += r.total;
    ++result.step_count;
    if (record) {
      result.steps.push_back({t, s, observed, action, wrench, open, mpc.derivative, realized, r, pushed});
    }
    const bool stabilized = IsStabilized(next, config_.success());
    if (stabilized && result.stabilize_time_s < 0) result.stabilize_time_s = t + dt;
    if (!stabilized) result.stabilize_time_s = -1;
    stabilized_at_end = stabilized;
    if (stabilized && cond.end_on_success) break;
  }
  result.success = stabilized_at_end;
  result.duration_s = result.step_count * dt;
  result.final_state = sim.state();
  result.final_position_error_m = result.final_state.head<2>().norm();
  result.final_attitude_error_deg = RadToDeg(std::abs(result.final_state[kTheta]));
  result.nozzle_seconds = sim.nozzle_seconds();
  return result;
}

}  // namespace zerog
