#include "learner/actor_critic.h"

#include <algorithm>
#include <cmath>

#include "learner/ppo_loss.h"

namespace zerog::learner {

ActorCritic::ActorCritic(int observation_size, int block_size, float initial_log_std, std::mt19937_64& rng,
                         unsigned threads)
    : actor(ActorLayerSizes(observation_size), std::max(1, block_size)),
      critic(CriticLayerSizes(observation_size), std::max(1, block_size)),
      log_std(Eigen::VectorXf::Constant(kActionSize, initial_log_std)),
      actor_adam(static_cast<int>(actor.parameters().size())),
      log_std_adam(kActionSize),
      critic_adam(static_cast<int>(critic.parameters().size())),
      block_(std::max(1, block_size)),
      log_std_grad_(Eigen::VectorXf::Zero(kActionSize)),
      pool_(std::make_unique<ThreadPool>(std::clamp(threads, 1u, static_cast<unsigned>(kGradientShards)))) {
  // A small policy output layer: the first actions are near 0 and exploration comes from log_std.
  actor.Initialize(rng, std::sqrt(2.0f), 0.01f);
  critic.Initialize(rng, std::sqrt(2.0f), 1.0f);
  for (unsigned t = 0; t < pool_->threads(); ++t)
    lanes_.push_back({Mlp(actor.layer_sizes(), block_), Mlp(critic.layer_sizes(), block_), Eigen::MatrixXf(kActionSize, block_),
                      Eigen::MatrixXf(1, block_)});
  shards_.resize(kGradientShards);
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
  const int blocks = (n + block_ - 1) / block_;
  const int used = std::min(kGradientShards, blocks);
  for (Lane& lane : lanes_) {
    lane.actor.parameters() = actor.parameters();
    lane.critic.parameters() = critic.parameters();
  }
  pool_->ParallelFor(used, [&](unsigned t, int s) {
    Lane& lane = lanes_[t];
    Shard& shard = shards_[s];
    lane.actor.ZeroGradients();
    lane.critic.ZeroGradients();
    shard.log_std_grad.setZero(kActionSize);
    shard.stats = {};
    for (int k = blocks * s / used; k < blocks * (s + 1) / used; ++k) {
      const int b = k * block_;
      const int m = std::min(block_, n - b);
      const auto input = obs.middleCols(b, m);
      const PolicyLossStats p = PolicyLossAndGradient<float>(
          lane.actor.Forward(input), log_std, action.middleCols(b, m), old_log_prob.middleCols(b, m),
          advantage.middleCols(b, m), clip, n, lane.mean_grad.leftCols(m), shard.log_std_grad);
      lane.actor.Backward(lane.mean_grad.leftCols(m));
      shard.stats.value_loss += ValueLossAndGradient<float>(lane.critic.Forward(input), target.middleCols(b, m), n,
                                                            lane.value_grad.leftCols(m));
      lane.critic.Backward(lane.value_grad.leftCols(m));
      shard.stats.policy_loss += p.loss;
      shard.stats.clipped += static_cast<int>(p.clipped);
    }
    shard.actor_grad = lane.actor.gradients();
    shard.critic_grad = lane.critic.gradients();
  });
  actor.ZeroGradients();
  critic.ZeroGradients();
  log_std_grad_.setZero();
  for (int s = 0; s < used; ++s) {
    actor.gradients() += shards_[s].actor_grad;
    critic.gradients() += shards_[s].critic_grad;
    log_std_grad_ += shards_[s].log_std_grad;
    stats.policy_loss += shards_[s].stats.policy_loss;
    stats.value_loss += shards_[s].stats.value_loss;
    stats.clipped += shards_[s].stats.clipped;
  }
  actor_adam.Step(actor.parameters(), actor.gradients(), actor_lr);
  log_std_adam.Step(log_std, log_std_grad_, actor_lr);
  critic_adam.Step(critic.parameters(), critic.gradients(), critic_lr);
  return stats;
}

// Forward passes only: each block's columns are independent, so any split gives the same numbers.
void ActorCritic::Means(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out) {
  const int blocks = static_cast<int>((obs.cols() + block_ - 1) / block_);
  for (Lane& lane : lanes_) lane.actor.parameters() = actor.parameters();
  pool_->ParallelFor(blocks, [&](unsigned t, int k) {
    const Eigen::Index b = static_cast<Eigen::Index>(k) * block_;
    const Eigen::Index m = std::min<Eigen::Index>(block_, obs.cols() - b);
    out.middleCols(b, m) = lanes_[t].actor.Forward(obs.middleCols(b, m));
  });
}

void ActorCritic::Values(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out) {
  const int blocks = static_cast<int>((obs.cols() + block_ - 1) / block_);
  for (Lane& lane : lanes_) lane.critic.parameters() = critic.parameters();
  pool_->ParallelFor(blocks, [&](unsigned t, int k) {
    const Eigen::Index b = static_cast<Eigen::Index>(k) * block_;
    const Eigen::Index m = std::min<Eigen::Index>(block_, obs.cols() - b);
    out.middleCols(b, m) = lanes_[t].critic.Forward(obs.middleCols(b, m));
  });
}

}  // namespace zerog::learner
