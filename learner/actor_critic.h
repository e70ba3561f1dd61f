// The PPO networks and their optimizers: a Gaussian actor (MLP mean + state-independent log-std), a critic,
// and one minibatch step of the clipped surrogate + value MSE with Adam. A minibatch is a list of columns of the
// caller's matrices (an epoch's shuffle is a permutation of column indices, never a copy); the step gathers them
// into leaves of kLeafSamples, runs each leaf's forward and backward passes on the dense kernels
// (learner/mlp_pass.h), and sums the leaves' gradients. A step never allocates once the buffers have grown.
//
// Threads: each leaf's gradient is its own, and the leaves are summed in a fixed binary tree (actor_critic.cpp).
// Neither the leaves nor the tree depend on the thread count, so the result is the same bit for bit with 1 thread
// or 64; a minibatch of 4096 samples keeps 64 threads busy.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <random>
#include <span>
#include <utility>
#include <vector>

#include "common/observation.h"
#include "common/parallel.h"
#include "learner/adam.h"
#include "learner/gaussian.h"
#include "learner/mlp.h"
#include "learner/mlp_pass.h"

namespace zerog::learner {

inline std::vector<int> ActorLayerSizes(int observation_size) { return {observation_size, 128, 64, kActionSize}; }
inline std::vector<int> CriticLayerSizes(int observation_size) { return {observation_size, 128, 64, 8, 1}; }

constexpr int kLeafSamples = 64;
constexpr unsigned kMaxLearnerThreads = 64;

// Multiply-adds of one sample's actor and critic forward and backward passes (two FLOPs each): the yardstick
// for the update's arithmetic rate.
double TrainingFlopsPerSample(int observation_size);

struct MinibatchStats {
  double policy_loss = 0;
  double value_loss = 0;
  int clipped = 0;  // samples whose policy gradient the clip removed
  double kl = 0;    // with a KlLimit: the mean KL from the old policy over the minibatch, before the step
  bool held = false;  // with a KlLimit: kl was above it, and no parameter changed
};

// PPO's early stop, tested in the minibatch's own forward pass: the KL from the old policy (its means, 3 x N,
// and log-std) to the current one over the minibatch's samples; above `limit` the step is held back.
struct KlLimit {
  const Eigen::Ref<const Eigen::MatrixXf>* old_mean;
  Eigen::Vector3f old_log_std;
  double limit;
};

class ActorCritic {
 public:
  // threads: 1 computes every leaf on the caller's thread; more than kMaxLearnerThreads are not used.
  ActorCritic(int observation_size, float initial_log_std, std::mt19937_64& rng, unsigned threads = 1,
              Precision precision = Precision::kFloat32);

  // One Adam step on the minibatch `columns` of: normalized observations (observation_size x N), sampled actions
  // (3 x N), and 1 x N old (acting) log-probs, normalized advantages and value targets. prox_log_prob (1 x N):
  // null for the plain clipped surrogate (ratio against old_log_prob), else the decoupled one
  // (DecoupledPolicyLossAndGradient, learner/ppo_loss.h) with these proximal log-probs.
  MinibatchStats TrainMinibatch(const Eigen::Ref<const Eigen::MatrixXf>& obs,
                                const Eigen::Ref<const Eigen::MatrixXf>& action,
                                const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                                const Eigen::Ref<const Eigen::MatrixXf>& advantage,
                                const Eigen::Ref<const Eigen::MatrixXf>& target, std::span<const int> columns,
                                float clip, double actor_lr, double critic_lr,
                                const Eigen::Ref<const Eigen::MatrixXf>* prox_log_prob = nullptr,
                                const KlLimit* kl_limit = nullptr);

  // Actor means (3 x n) and values (1 x n) for normalized observations, any n.
  void Means(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out);
  void Values(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out);

  unsigned threads() const { return pool_->threads(); }
  // The last minibatch's gradient: actor, critic, then log-std, in the networks' flat layouts.
  Eigen::VectorXf gradient() const { return leaf_gradients_.col(0); }

  Mlp actor;
  Mlp critic;
  Eigen::VectorXf log_std;
  Adam actor_adam;
  Adam log_std_adam;
  Adam critic_adam;

 private:
  // One thread's passes and the leaf's gathered columns.
  struct Lane {
    MlpPass actor, critic;
    Eigen::MatrixXf action;                              // 3 x leaf
    Eigen::MatrixXf old_log_prob, advantage, target;     // 1 x leaf
    Eigen::MatrixXf prox_log_prob;                       // 1 x leaf (the decoupled loss only)
    Eigen::MatrixXf mean_grad;                           // 3 x leaf
    Eigen::MatrixXf value_grad;                          // 1 x leaf
    // The thread's completed subtrees of the leaves' sum, a stack (one column each, the first leaf of each in
    // subtree_first): a few columns that stay in the core's cache, where a column per leaf would not.
    Eigen::MatrixXf subtrees;
    std::vector<int> subtree_first;
  };

  // One leaf's passes on `lane`: its gradient into `gradient` (actor, critic, log-std), its losses into
  // leaf_stats_.
  void ComputeLeaf(Lane& lane, int leaf, float* gradient, int n, const Eigen::Ref<const Eigen::MatrixXf>& obs,
                   const Eigen::Ref<const Eigen::MatrixXf>& action,
                   const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                   const Eigen::Ref<const Eigen::MatrixXf>& advantage, const Eigen::Ref<const Eigen::MatrixXf>& target,
                   std::span<const int> columns, float clip, const Eigen::Ref<const Eigen::MatrixXf>* prox_log_prob,
                   const KlLimit* kl_limit, const GaussianKlOfMeans* kl);

  PackedMlp packed_actor_, packed_critic_;
  std::vector<Lane> lanes_;              // one per thread: activations stay in that core's cache
  Eigen::MatrixXf leaf_gradients_;       // per leaf: actor, critic, then log-std gradients; their sum in column 0
  std::vector<MinibatchStats> leaf_stats_;
  std::vector<std::pair<int, int>> cross_range_sums_;  // (into, from) columns of the tree nodes that span threads
  std::unique_ptr<ThreadPool> pool_;
};

}  // namespace zerog::learner
