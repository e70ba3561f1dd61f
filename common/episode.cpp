#include "common/episode.h"

namespace zerog {

bool IsStabilized(const State& s, const pb::SuccessCriteria& c) {
  return std::hypot(s[kX], s[kY]) <= c.position_m() && std::hypot(s[kVx], s[kVy]) <= c.velocity_mps() &&
         std::abs(WrapAngle(s[kTheta])) <= DegToRad(c.attitude_deg()) &&
         std::abs(s[kOmega]) <= DegToRad(c.rate_degps());
}

Controller MpcController(const pb::ExperimentConfig& config) {
  const Wrench limits = WrenchLimits(config);
  return [limits](const Sensed&, const MpcSolution& mpc, double) -> Action {
    return ClipAction(mpc.input_body.cwiseQuotient(limits));
  };
}

Controller PolicyController(Policy& policy) {
  return [&policy](const Sensed& sensed, const MpcSolution&, double) -> Action {
    return policy.UnclippedAction(sensed.state, sensed.disturbance);  // the runner clips
  };
}

Controller ZeroController() {
  return [](const Sensed&, const MpcSolution&, double) -> Action { return Action::Zero(); };
}

EpisodeRunner::EpisodeRunner(const pb::ExperimentConfig& config)
    : config_(config),
      mpc_(config),
      actuator_(config),
      reward_(config) {
  if (config.estimator().enabled()) {
    monitor_.emplace(config);
    poses_.period_s = 1.0 / config.estimator().pose_rate_hz();
    poses_.poses.reserve(static_cast<std::size_t>(config.control_period_s() * config.estimator().pose_rate_hz()) + 2);
  }
}

EpisodeResult EpisodeRunner::Run(const EpisodeConditions& cond, const Controller& controller, bool record,
                                 const std::function<void(const RewardTerms&)>& on_reward) {
  const double dt = config_.control_period_s();
  const int max_steps = static_cast<int>(std::lround(cond.time_limit_s / dt));
  const bool estimating = config_.estimator().enabled();
  const bool offset_free = config_.mpc().offset_free();
  const double range_m = config_.success().position_m(), range_rad = DegToRad(config_.success().attitude_deg());
  PlatformSim sim(config_, cond.truth);
  sim.Reset(cond.initial);
  PoseNoise noisy(cond, cond.noise_seed);  // a pose as the motion capture reports it
  if (estimating) {
    monitor_->Reset();
    const Eigen::Vector3d p = noisy(cond.initial[kX], cond.initial[kY], cond.initial[kTheta]);
    monitor_->AddPose(0.0, p[0], p[1], p[2]);
    poses_.next_s = poses_.period_s;
  }
  auto sense = [&](const State& truth) {
    Sensed sensed;
    if (estimating) {
      sensed.state = monitor_->estimator().state();
      sensed.disturbance = monitor_->estimator().load();
    } else {
      const Eigen::Vector3d p = noisy(truth[kX], truth[kY], truth[kTheta]);
      sensed.state = truth;
      sensed.state[kX] = p[0];
      sensed.state[kY] = p[1];
      sensed.state[kTheta] = WrapAngle(p[2]);
    }
    return sensed;
  };

  EpisodeResult result;
  if (record) result.steps.reserve(max_steps);
  NozzleDuty pending = NozzleDuty::Zero();  // the command of the previous step, for the actuation delay
  std::size_t next_push = 0;
  MpcSolution mpc;
  bool stabilized_at_end = false;
  double late_error_sum = 0;
  int late_steps = 0;
  bool awaiting_reach = true, left_range = false;  // for held
  double recovered_s = 0;                          // when it last met the criteria after a push (or the start)
  for (int k = 0; k < max_steps; ++k) {
    const double t = k * dt;
    const State s = sim.state();
    const Sensed sensed = sense(s);
    // A solve that fails leaves its best feasible iterate (a non-finite state: the last plan), which is used as it is.
    if (offset_free)
      (void)mpc_.SolveWarm(sensed.state, sensed.disturbance, &mpc);
    else
      (void)mpc_.SolveWarm(sensed.state, &mpc);
    const Actuation act = actuator_(controller(sensed, mpc, t), estimating ? monitor_->failed_nozzle() : -1);
    const Action& action = act.action;
    NozzleDuty duty = act.duty;
    if (cond.actuation_delay) std::swap(duty, pending);
    if (estimating) monitor_->Command(t, duty);  // what the nozzles are told during this step

    const NozzleDuty open = sim.Step(duty, estimating ? &poses_ : nullptr);
    if (estimating)
      for (const PoseStream::Pose& pose : poses_.poses) {
        const Eigen::Vector3d p = noisy(pose.x, pose.y, pose.theta);
        monitor_->AddPose(pose.time_s, p[0], p[1], p[2]);
      }
    if (estimating && monitor_->failed_nozzle() != result.found_nozzle) {
      result.found_nozzle = monitor_->failed_nozzle();
      result.found_time_s = t + dt;
      ++result.nozzle_names;
    }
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
    if (on_reward) on_reward(r);
    if (2 * k >= max_steps) {
      late_error_sum += next.head<2>().norm();
      ++late_steps;
    }
    if (record) {
      result.steps.push_back(
          {t, s, sensed.state, sensed.disturbance, action, act.wrench, open, mpc.derivative, realized, r, pushed});
    }
    const bool stabilized = IsStabilized(next, config_.success());
    if (stabilized && !result.reached) {
      result.reached = true;
      result.reach_time_s = t + dt;
      result.reach_speed_mps = next.segment<2>(kVx).norm();
    }
    if (pushed) awaiting_reach = true;
    // After a push the recovery is reached once the criteria hold, from the next step on, with the platform no
    // longer moving away from the target: a push too soft to break them still carries the platform on, and that
    // is the push's excursion.
    const bool moving_away = next_push > 0 && (pushed || next[kX] * next[kVx] + next[kY] * next[kVy] > 0);
    if (stabilized && awaiting_reach && !moving_away) {
      awaiting_reach = false;
      recovered_s = t + dt;
    } else if (!awaiting_reach && !left_range &&
               (next.head<2>().norm() > range_m || std::abs(WrapAngle(next[kTheta])) > range_rad)) {
      left_range = true;
      result.exit_time_s = t + dt;
    }
    if (stabilized && result.stabilize_time_s < 0) result.stabilize_time_s = t + dt;
    if (!stabilized) result.stabilize_time_s = -1;
    stabilized_at_end = stabilized;
    if (left_range && cond.exit_ends) {
      result.exited = true;
      break;
    }
    // The paper's episodes end when they meet the criteria; with hold_s, once within the range since they met them,
    // for hold_s, and meeting them now.
    if (cond.end_on_success && stabilized &&
        (cond.hold_s == 0 || (!left_range && !awaiting_reach && t + dt - recovered_s >= cond.hold_s - 1e-9)))
      break;
  }
  result.success = stabilized_at_end && !result.exited;
  result.held = !awaiting_reach && !left_range;
  result.duration_s = result.step_count * dt;
  result.final_state = sim.state();
  // The final observation bootstraps the value; without the estimator it has always been the true state.
  result.final_sensed = estimating ? sense(result.final_state) : Sensed{result.final_state, Disturbance::Zero()};
  result.final_position_error_m = result.final_state.head<2>().norm();
  result.final_attitude_error_deg = RadToDeg(std::abs(result.final_state[kTheta]));
  result.nozzle_seconds = sim.nozzle_seconds();
  result.late_mean_position_error_m = late_steps ? late_error_sum / late_steps : result.final_position_error_m;
  return result;
}

}  // namespace zerog
