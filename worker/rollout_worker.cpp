#include "worker/rollout_worker.h"

#include <cmath>
#include <numbers>

#include "common/uncertainty.h"

namespace zerog::worker {

RolloutWorker::RolloutWorker(const pb::ExperimentConfig& config, std::uint32_t seed_stream)
    : config_(config), seed_stream_(seed_stream), runner_(config) {}

Status RolloutWorker::SetPolicy(const pb::PolicySnapshot& snapshot) { return policy_.Load(snapshot); }

EpisodeResult RolloutWorker::RunTestEpisode(const EpisodeConditions& conditions, bool record) {
  return runner_.Run(conditions, zerog::PolicyController(policy_), record);
}

pb::Trajectory RolloutWorker::RunTrainingEpisode(std::uint64_t episode_index) {
  pb::Trajectory t;
  RunTrainingEpisode(episode_index, &t);
  return t;
}

void RolloutWorker::RunTrainingEpisode(std::uint64_t episode_index, pb::Trajectory* out) {
  const std::uint64_t seed = EpisodeSeed(config_.seed(), seed_stream_, episode_index);
  const EpisodeConditions conditions = SampleConditions(config_, seed, /*training=*/true);
  pb::Trajectory& t = *out;
  t.Clear();  // the repeated fields keep their capacity: a reused message does not allocate again
  const int max_steps = static_cast<int>(std::lround(conditions.time_limit_s / config_.control_period_s()));
  const int observation_size = ObservationSize(config_.observation());
  t.mutable_observation()->Reserve(max_steps * observation_size);
  t.mutable_action()->Reserve(max_steps * kActionSize);
  t.mutable_log_prob()->Reserve(max_steps);
  t.mutable_reward()->Reserve(max_steps);
  t.set_policy_version(policy_.policy_version());
  t.set_worker(seed_stream_);
  t.set_episode_index(episode_index);

  // Exploration noise has its own stream, so the episode's conditions do not depend on the policy.
  std::mt19937_64 rng(seed ^ 0x5eedf00dcafe1234ull);
  std::normal_distribution<float> normal(0.0f, 1.0f);
  const Eigen::Vector3f log_std = policy_.log_std();
  const Eigen::Vector3f std_dev = log_std.array().exp();
  const float log_norm = log_std.sum() + 1.5f * std::log(2.0f * std::numbers::pi_v<float>);
  const pb::ObservationKind kind = config_.observation();
  const Controller sample = [&](const Sensed& sensed, const MpcSolution&, double) -> Action {
    const Observation obs = Observe(kind, sensed.state, sensed.disturbance);
    const Eigen::Vector3f mean = policy_.Mean(obs);
    const Eigen::Vector3f eps(normal(rng), normal(rng), normal(rng));
    const Eigen::Vector3f a = mean + std_dev.cwiseProduct(eps);
    for (float v : obs) t.add_observation(v);
    for (int i = 0; i < 3; ++i) t.add_action(a[i]);
    t.add_log_prob(-0.5f * eps.squaredNorm() - log_norm);
    // The runner clips to [-1, 1]; the log-probability is of the policy's own sample.
    return a.cast<double>() + policy_.Feedforward(sensed.state, sensed.disturbance);
  };
  auto* terms = t.mutable_reward_terms();
  const auto earn = [&](const RewardTerms& r) {
    t.add_reward(static_cast<float>(r.total));
    terms->set_derivative_error(terms->derivative_error() + r.derivative);
    terms->set_action_cost(terms->action_cost() + r.action);
    terms->set_attitude_bonus(terms->attitude_bonus() + r.attitude_bonus);
    terms->set_position_bonus(terms->position_bonus() + r.position_bonus);
  };
  const EpisodeResult r = runner_.Run(conditions, sample, /*record=*/false, earn);
  t.set_success(r.success);
  t.set_truncated(!r.success && !r.exited);  // leaving the range is a true end
  for (float v : Observe(kind, r.final_sensed.state, r.final_sensed.disturbance)) t.add_final_observation(v);
  t.set_duration_s(r.duration_s);
  t.set_final_position_error_m(r.final_position_error_m);
  t.set_final_attitude_error_deg(r.final_attitude_error_deg);
}

}  // namespace zerog::worker
