#include "learner/actor_critic.h"

#include <algorithm>
#include <cmath>

#include "learner/ppo_loss.h"

namespace zerog::learner {

ActorCritic::ActorCritic(int block_size, float initial_log_std, std::mt19937_64& rng)
    : actor(kActorLayerSizes, std::max(1, block_size)),
      critic(kCriticLayerSizes, std::max(1, block_size)),
      log_std(Eigen::VectorXf::Constant(kActionSize, initial_log_std)),
      actor_adam(static_cast<int>(actor.parameters().size())),
      log_std_adam(kActionSize),
      critic_adam(static_cast<int>(critic.parameters().size())),
      block_(std::max(1, block_size)),
      log_std_grad_(Eigen::VectorXf::Zero(kActionSize)),
      mean_grad_(kActionSize, block_),
      value_grad_(1, block_) {
  // A small policy output layer: the first actions are near 0 and exploration comes from log_std.
  actor.Initialize(rng, std::sqrt(2.0f), 0.01f);
  critic.Initialize(rng, std::sqrt(2.0f), 1.0f);
}

MinibatchStats ActorCritic::TrainMinibatch(const Eigen::Ref<const Eigen::MatrixXf>& obs,
                                           const Eigen::Ref<const Eigen::MatrixXf>& action,
                                           const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                                           const Eigen::Ref<const Eigen::MatrixXf>& advantage,
                                           const Eigen::Ref<const Eigen::MatrixXf>& target, float clip,
                                           double actor_lr, double critic_lr) {
  const int n = static_cast<int>(obs.cols());
  MinibatchStats stats;
  if (n == 0) return stats;
  actor.ZeroGradients();
  critic.ZeroGradients();
  log_std_grad_.setZero();
  for (int b = 0; b < n; b += block_) {
    const int m = std::min(block_, n - b);
    const auto input = obs.middleCols(b, m);
    const PolicyLossStats p = PolicyLossAndGradient<float>(
        actor.Forward(input), log_std, action.middleCols(b, m), old_log_prob.middleCols(b, m),
        advantage.middleCols(b, m), clip, n, mean_grad_.leftCols(m), log_std_grad_);
    actor.Backward(mean_grad_.leftCols(m));
    stats.value_loss +=
        ValueLossAndGradient<float>(critic.Forward(input), target.middleCols(b, m), n, value_grad_.leftCols(m));
    critic.Backward(value_grad_.leftCols(m));
    stats.policy_loss += p.loss;
    stats.clipped += static_cast<int>(p.clipped);
  }
  actor_adam.Step(actor.parameters(), actor.gradients(), actor_lr);
  log_std_adam.Step(log_std, log_std_grad_, actor_lr);
  critic_adam.Step(critic.parameters(), critic.gradients(), critic_lr);
  return stats;
}

void ActorCritic::Means(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out) {
  for (Eigen::Index b = 0; b < obs.cols(); b += block_) {
    const Eigen::Index m = std::min<Eigen::Index>(block_, obs.cols() - b);
    out.middleCols(b, m) = actor.Forward(obs.middleCols(b, m));
  }
}

void ActorCritic::Values(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out) {
  for (Eigen::Index b = 0; b < obs.cols(); b += block_) {
    const Eigen::Index m = std::min<Eigen::Index>(block_, obs.cols() - b);
    out.middleCols(b, m) = critic.Forward(obs.middleCols(b, m));
  }
}

}  // namespace zerog::learner
