// The PPO networks and their optimizers: a Gaussian actor (MLP mean + state-independent log-std), a critic,
// and one minibatch step of the clipped surrogate + value MSE with Adam. Minibatches are column blocks of
// the caller's matrices; the step walks them in blocks of block_size samples (activations stay in cache)
// and accumulates the gradients, so a step never allocates.
//
// Threads: a minibatch is cut into kGradientShards fixed runs of blocks, each accumulating its own gradient;
// the shards' gradients are summed in shard order. The cut does not depend on the thread
// count, so the result is the same bit for bit with 1 thread or 8.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <random>
#include <vector>

#include "common/parallel.h"
#include "learner/adam.h"
#include "learner/mlp.h"
#include "common/observation.h"

namespace zerog::learner {

inline std::vector<int> ActorLayerSizes(int observation_size) { return {observation_size, 128, 64, kActionSize}; }
inline std::vector<int> CriticLayerSizes(int observation_size) { return {observation_size, 128, 64, 8, 1}; }

constexpr int kGradientShards = 8;

struct MinibatchStats {
  double policy_loss = 0;
  double value_loss = 0;
  int clipped = 0;  // samples whose policy gradient the clip removed
};

class ActorCritic {
 public:
  // threads: 1 computes every shard on the caller's thread.
  ActorCritic(int observation_size, int block_size, float initial_log_std, std::mt19937_64& rng,
              unsigned threads = 1);

  // Normalized observations (observation_size x n), sampled actions (3 x n), and 1 x n old log-probs, normalized
  // advantages and value targets.
  MinibatchStats TrainMinibatch(const Eigen::Ref<const Eigen::MatrixXf>& obs,
                                const Eigen::Ref<const Eigen::MatrixXf>& action,
                                const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                                const Eigen::Ref<const Eigen::MatrixXf>& advantage,
                                const Eigen::Ref<const Eigen::MatrixXf>& target, float clip, double actor_lr,
                                double critic_lr);

  // Actor means (3 x n) and values (1 x n) for normalized observations, any n.
  void Means(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out);
  void Values(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out);

  int block_size() const { return block_; }
  unsigned threads() const { return pool_->threads(); }

  Mlp actor;
  Mlp critic;
  Eigen::VectorXf log_std;
  Adam actor_adam;
  Adam log_std_adam;
  Adam critic_adam;

 private:
  // One thread's networks (parameters copied from the actor and critic) and scratch.
  struct Lane {
    Mlp actor, critic;
    Eigen::MatrixXf mean_grad;   // 3 x block
    Eigen::MatrixXf value_grad;  // 1 x block
  };
  // One shard's gradients, summed in shard order after all shards ran.
  struct Shard {
    Eigen::VectorXf actor_grad, critic_grad, log_std_grad;
    MinibatchStats stats;
  };

  int block_;
  std::vector<Lane> lanes_;    // one per thread: activations stay in that core's cache
  std::vector<Shard> shards_;  // kGradientShards
  Eigen::VectorXf log_std_grad_;
  std::unique_ptr<ThreadPool> pool_;
};

}  // namespace zerog::learner
