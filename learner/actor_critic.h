// The PPO networks and their optimizers: a Gaussian actor (MLP mean + state-independent log-std), a critic,
// and one minibatch step of the clipped surrogate + value MSE with Adam. Minibatches are column blocks of
// the caller's matrices; the step walks them in blocks of block_size samples (activations stay in cache)
// and accumulates the gradients, so a step never allocates.
#pragma once

#include <Eigen/Core>
#include <random>
#include <vector>

#include "learner/adam.h"
#include "learner/mlp.h"
#include "common/observation.h"

namespace zerog::learner {

inline const std::vector<int> kActorLayerSizes = {kObservationSize, 128, 64, kActionSize};
inline const std::vector<int> kCriticLayerSizes = {kObservationSize, 128, 64, 8, 1};

struct MinibatchStats {
  double policy_loss = 0;
  double value_loss = 0;
  int clipped = 0;  // samples whose policy gradient the clip removed
};

class ActorCritic {
 public:
  ActorCritic(int block_size, float initial_log_std, std::mt19937_64& rng);

  // Normalized observations (7 x n), sampled actions (3 x n), and 1 x n old log-probs, normalized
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

  Mlp actor;
  Mlp critic;
  Eigen::VectorXf log_std;
  Adam actor_adam;
  Adam log_std_adam;
  Adam critic_adam;

 private:
  int block_;
  Eigen::VectorXf log_std_grad_;
  Eigen::MatrixXf mean_grad_;   // 3 x block
  Eigen::MatrixXf value_grad_;  // 1 x block
};

}  // namespace zerog::learner
