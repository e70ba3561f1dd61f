#include "learner/actor_critic.h"

#include <algorithm>
#include <cmath>

#include "learner/ppo_loss.h"

namespace zerog::learner {

namespace {

constexpr int kReductionSlice = 1024;  // parameters per unit of the leaves' sum

using StridedMap = Eigen::Map<const Eigen::MatrixXf, 0, Eigen::OuterStride<>>;

// Forward passes only: each column's result depends on that column alone, so any split gives the same numbers.
// pass_of(t): thread t's MlpPass for this network.
template <typename PassOf>
void ForwardAll(ThreadPool& pool, PassOf&& pass_of, const PackedMlp& net, const Eigen::Ref<const Eigen::MatrixXf>& obs,
                Eigen::Ref<Eigen::MatrixXf> out) {
  const int blocks = static_cast<int>((obs.cols() + kLeafSamples - 1) / kLeafSamples);
  pool.ParallelFor(blocks, [&](unsigned t, int k) {
    const Eigen::Index b = static_cast<Eigen::Index>(k) * kLeafSamples;
    const int m = static_cast<int>(std::min<Eigen::Index>(kLeafSamples, obs.cols() - b));
    MlpPass& pass = pass_of(t);
    const float* y = pass.Forward(net, obs.col(b).data(), static_cast<int>(obs.outerStride()), m);
    out.middleCols(b, m) = StridedMap(y, out.rows(), m, Eigen::OuterStride<>(pass.output_stride()));
  });
}

double ForwardBackwardMultiplyAdds(const std::vector<int>& sizes) {
  double forward = 0, input_gradients = 0;
  for (std::size_t l = 0; l + 1 < sizes.size(); ++l) {
    forward += static_cast<double>(sizes[l]) * sizes[l + 1];
    if (l > 0) input_gradients += static_cast<double>(sizes[l]) * sizes[l + 1];
  }
  return 2 * forward + input_gradients;  // forward, weight gradient, and the gradient into each hidden layer
}

}  // namespace

double TrainingFlopsPerSample(int observation_size) {
  return 2 * (ForwardBackwardMultiplyAdds(ActorLayerSizes(observation_size)) +
              ForwardBackwardMultiplyAdds(CriticLayerSizes(observation_size)));
}

ActorCritic::ActorCritic(int observation_size, float initial_log_std, std::mt19937_64& rng, unsigned threads)
    : actor(ActorLayerSizes(observation_size), 1),
      critic(CriticLayerSizes(observation_size), 1),
      log_std(Eigen::VectorXf::Constant(kActionSize, initial_log_std)),
      actor_adam(static_cast<int>(actor.parameters().size())),
      log_std_adam(kActionSize),
      critic_adam(static_cast<int>(critic.parameters().size())),
      packed_actor_(actor.layer_sizes()),
      packed_critic_(critic.layer_sizes()),
      gradient_(Eigen::VectorXf::Zero(actor.parameters().size() + critic.parameters().size() + kActionSize)),
      pool_(std::make_unique<ThreadPool>(std::clamp(threads, 1u, kMaxLearnerThreads))) {
  // A small policy output layer: the first actions are near 0 and exploration comes from log_std.
  actor.Initialize(rng, std::sqrt(2.0f), 0.01f);
  critic.Initialize(rng, std::sqrt(2.0f), 1.0f);
  for (unsigned t = 0; t < pool_->threads(); ++t)
    lanes_.push_back({MlpPass(actor.layer_sizes(), kLeafSamples), MlpPass(critic.layer_sizes(), kLeafSamples),
                      Eigen::MatrixXf(kActionSize, kLeafSamples), Eigen::MatrixXf(1, kLeafSamples),
                      Eigen::MatrixXf(1, kLeafSamples), Eigen::MatrixXf(1, kLeafSamples),
                      Eigen::MatrixXf(1, kLeafSamples), Eigen::MatrixXf(kActionSize, kLeafSamples),
                      Eigen::MatrixXf(1, kLeafSamples)});
}

MinibatchStats ActorCritic::TrainMinibatch(const Eigen::Ref<const Eigen::MatrixXf>& obs,
                                           const Eigen::Ref<const Eigen::MatrixXf>& action,
                                           const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                                           const Eigen::Ref<const Eigen::MatrixXf>& advantage,
                                           const Eigen::Ref<const Eigen::MatrixXf>& target,
                                           std::span<const int> columns, float clip, double actor_lr,
                                           double critic_lr, const Eigen::Ref<const Eigen::MatrixXf>* prox_log_prob) {
  const int n = static_cast<int>(columns.size());
  MinibatchStats stats;
  if (n == 0) return stats;
  const int leaves = (n + kLeafSamples - 1) / kLeafSamples;
  const int actor_size = static_cast<int>(actor.parameters().size());
  const int critic_size = static_cast<int>(critic.parameters().size());
  const int total = static_cast<int>(gradient_.size());
  if (leaf_gradients_.cols() < leaves) leaf_gradients_.resize(total, leaves);
  if (static_cast<int>(leaf_stats_.size()) < leaves) leaf_stats_.resize(leaves);
  packed_actor_.Pack(actor);
  packed_critic_.Pack(critic);
  const int n_obs = actor.input_size();

  pool_->ParallelFor(leaves, [&](unsigned t, int leaf) {
    Lane& lane = lanes_[t];
    const int b = leaf * kLeafSamples;
    const int m = std::min(kLeafSamples, n - b);
    float* actor_in = lane.actor.input();
    float* critic_in = lane.critic.input();
    for (int j = 0; j < m; ++j) {
      const Eigen::Index c = columns[b + j];
      std::copy_n(obs.col(c).data(), n_obs, actor_in + j * lane.actor.input_stride());
      std::copy_n(obs.col(c).data(), n_obs, critic_in + j * lane.critic.input_stride());
      lane.action.col(j) = action.col(c);
      lane.old_log_prob(0, j) = old_log_prob(0, c);
      lane.advantage(0, j) = advantage(0, c);
      lane.target(0, j) = target(0, c);
    }
    if (prox_log_prob)
      for (int j = 0; j < m; ++j) lane.prox_log_prob(0, j) = (*prox_log_prob)(0, columns[b + j]);
    float* g = leaf_gradients_.col(leaf).data();
    Eigen::Map<Eigen::VectorXf> log_std_grad(g + actor_size + critic_size, kActionSize);
    log_std_grad.setZero();

    const float* mean = lane.actor.Forward(packed_actor_, actor_in, lane.actor.input_stride(), m);
    const StridedMap mean_map(mean, kActionSize, m, Eigen::OuterStride<>(lane.actor.output_stride()));
    const PolicyLossStats p =
        prox_log_prob
            ? DecoupledPolicyLossAndGradient<float>(mean_map, log_std, lane.action.leftCols(m),
                                                    lane.old_log_prob.leftCols(m), lane.prox_log_prob.leftCols(m),
                                                    lane.advantage.leftCols(m), clip, n, lane.mean_grad.leftCols(m),
                                                    log_std_grad)
            : PolicyLossAndGradient<float>(mean_map, log_std, lane.action.leftCols(m), lane.old_log_prob.leftCols(m),
                                           lane.advantage.leftCols(m), clip, n, lane.mean_grad.leftCols(m),
                                           log_std_grad);
    lane.actor.Backward(packed_actor_, lane.mean_grad.data(), kActionSize, g);

    const float* value = lane.critic.Forward(packed_critic_, critic_in, lane.critic.input_stride(), m);
    const double value_loss = ValueLossAndGradient<float>(
        StridedMap(value, 1, m, Eigen::OuterStride<>(lane.critic.output_stride())), lane.target.leftCols(m), n,
        lane.value_grad.leftCols(m));
    lane.critic.Backward(packed_critic_, lane.value_grad.data(), 1, g + actor_size);
    leaf_stats_[leaf] = {p.loss, value_loss, static_cast<int>(p.clipped)};
  });

  // The sum over leaves, in leaf order, for each slice of the parameters.
  const int slices = (total + kReductionSlice - 1) / kReductionSlice;
  pool_->ParallelFor(slices, [&](unsigned, int s) {
    const int begin = s * kReductionSlice;
    const int count = std::min(kReductionSlice, total - begin);
    auto sum = gradient_.segment(begin, count);
    sum = leaf_gradients_.col(0).segment(begin, count);
    for (int leaf = 1; leaf < leaves; ++leaf) sum += leaf_gradients_.col(leaf).segment(begin, count);
  });
  for (int leaf = 0; leaf < leaves; ++leaf) {
    stats.policy_loss += leaf_stats_[leaf].policy_loss;
    stats.value_loss += leaf_stats_[leaf].value_loss;
    stats.clipped += leaf_stats_[leaf].clipped;
  }
  actor_adam.Step(actor.parameters(), gradient_.head(actor_size), actor_lr);
  log_std_adam.Step(log_std, gradient_.tail(kActionSize), actor_lr);
  critic_adam.Step(critic.parameters(), gradient_.segment(actor_size, critic_size), critic_lr);
  return stats;
}

void ActorCritic::Means(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out) {
  packed_actor_.Pack(actor);
  ForwardAll(*pool_, [&](unsigned t) -> MlpPass& { return lanes_[t].actor; }, packed_actor_, obs, out);
}

void ActorCritic::Values(const Eigen::Ref<const Eigen::MatrixXf>& obs, Eigen::Ref<Eigen::MatrixXf> out) {
  packed_critic_.Pack(critic);
  ForwardAll(*pool_, [&](unsigned t) -> MlpPass& { return lanes_[t].critic; }, packed_critic_, obs, out);
}

}  // namespace zerog::learner
