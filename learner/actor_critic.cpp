#include "learner/actor_critic.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>

#include "learner/dense.h"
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
    const float* y = pass.Forward(net, obs.col(b).data(), static_cast<int>(obs.outerStride()), m, false);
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

ActorCritic::ActorCritic(int observation_size, float initial_log_std, std::mt19937_64& rng, unsigned threads,
                         Precision precision)
    : actor(ActorLayerSizes(observation_size), 1),
      critic(CriticLayerSizes(observation_size), 1),
      log_std(Eigen::VectorXf::Constant(kActionSize, initial_log_std)),
      actor_adam(static_cast<int>(actor.parameters().size())),
      log_std_adam(kActionSize),
      critic_adam(static_cast<int>(critic.parameters().size())),
      packed_actor_(actor.layer_sizes(), precision),
      packed_critic_(critic.layer_sizes(), precision),
      pool_(std::make_unique<ThreadPool>(std::clamp(threads, 1u, kMaxLearnerThreads))) {
  // A small policy output layer: the first actions are near 0 and exploration comes from log_std.
  actor.Initialize(rng, std::sqrt(2.0f), 0.01f);
  critic.Initialize(rng, std::sqrt(2.0f), 1.0f);
  for (unsigned t = 0; t < pool_->threads(); ++t)
    lanes_.push_back({MlpPass(actor.layer_sizes(), kLeafSamples), MlpPass(critic.layer_sizes(), kLeafSamples),
                      Eigen::MatrixXf(kActionSize, kLeafSamples), Eigen::MatrixXf(1, kLeafSamples),
                      Eigen::MatrixXf(1, kLeafSamples), Eigen::MatrixXf(1, kLeafSamples),
                      Eigen::MatrixXf(1, kLeafSamples), Eigen::MatrixXf(kActionSize, kLeafSamples),
                      Eigen::MatrixXf(1, kLeafSamples), Eigen::MatrixXf(), std::vector<int>()});
}

void ActorCritic::ComputeLeaf(Lane& lane, int leaf, float* g, int n, const Eigen::Ref<const Eigen::MatrixXf>& obs,
                              const Eigen::Ref<const Eigen::MatrixXf>& action,
                              const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                              const Eigen::Ref<const Eigen::MatrixXf>& advantage,
                              const Eigen::Ref<const Eigen::MatrixXf>& target, std::span<const int> columns,
                              float clip, const Eigen::Ref<const Eigen::MatrixXf>* prox_log_prob,
                              const KlLimit* kl_limit, const GaussianKlOfMeans* kl) {
  const int actor_size = static_cast<int>(actor.parameters().size());
  const int critic_size = static_cast<int>(critic.parameters().size());
  const int n_obs = actor.input_size();
  const int b = leaf * kLeafSamples;
  const int m = std::min(kLeafSamples, n - b);
  float* in = lane.actor.input();  // both networks read it
  const int* picked = columns.data() + b;
  dense::GatherColumns(obs.data(), static_cast<int>(obs.outerStride()), n_obs, picked, m, in,
                       lane.actor.input_stride());
  dense::GatherColumns(action.data(), static_cast<int>(action.outerStride()), kActionSize, picked, m,
                       lane.action.data(), kActionSize);
  for (int j = 0; j < m; ++j) {
    const Eigen::Index c = picked[j];
    lane.old_log_prob(0, j) = old_log_prob(0, c);
    lane.advantage(0, j) = advantage(0, c);
    lane.target(0, j) = target(0, c);
  }
  if (prox_log_prob)
    for (int j = 0; j < m; ++j) lane.prox_log_prob(0, j) = (*prox_log_prob)(0, picked[j]);
  Eigen::Map<Eigen::VectorXf> log_std_grad(g + actor_size + critic_size, kActionSize);
  log_std_grad.setZero();

  const float* mean = lane.actor.Forward(packed_actor_, in, lane.actor.input_stride(), m);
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
  double kl_sum = 0;
  if (kl_limit)
    for (int j = 0; j < m; ++j) kl_sum += (*kl)((*kl_limit->old_mean).col(picked[j]), mean_map.col(j));

  const float* value = lane.critic.Forward(packed_critic_, in, lane.actor.input_stride(), m);
  const double value_loss = ValueLossAndGradient<float>(
      StridedMap(value, 1, m, Eigen::OuterStride<>(lane.critic.output_stride())), lane.target.leftCols(m), n,
      lane.value_grad.leftCols(m));
  lane.critic.Backward(packed_critic_, lane.value_grad.data(), 1, g + actor_size);
  leaf_stats_[leaf] = {.policy_loss = p.loss, .value_loss = value_loss, .clipped = static_cast<int>(p.clipped),
                       .kl = kl_sum};
}

MinibatchStats ActorCritic::TrainMinibatch(const Eigen::Ref<const Eigen::MatrixXf>& obs,
                                           const Eigen::Ref<const Eigen::MatrixXf>& action,
                                           const Eigen::Ref<const Eigen::MatrixXf>& old_log_prob,
                                           const Eigen::Ref<const Eigen::MatrixXf>& advantage,
                                           const Eigen::Ref<const Eigen::MatrixXf>& target,
                                           std::span<const int> columns, float clip, double actor_lr,
                                           double critic_lr, const Eigen::Ref<const Eigen::MatrixXf>* prox_log_prob,
                                           const KlLimit* kl_limit) {
  const int n = static_cast<int>(columns.size());
  MinibatchStats stats;
  if (n == 0) return stats;
  const int leaves = (n + kLeafSamples - 1) / kLeafSamples;
  const int actor_size = static_cast<int>(actor.parameters().size());
  const int critic_size = static_cast<int>(critic.parameters().size());
  const int total = actor_size + critic_size + kActionSize;
  if (leaf_gradients_.cols() < leaves) leaf_gradients_.resize(total, leaves);
  if (static_cast<int>(leaf_stats_.size()) < leaves) leaf_stats_.resize(leaves);
  pool_->ParallelFor(2, [&](unsigned, int k) { k == 0 ? packed_actor_.Pack(actor) : packed_critic_.Pack(critic); });

  // The leaves' sum is a fixed binary tree: node (h, k) covers leaves [k 2^h, (k + 1) 2^h), cut at `leaves`, and is
  // its left half plus its right half, or its left half alone when the right one is empty. Thread r computes the
  // leaves [a_r, b_r) in order onto a stack of subtrees and adds up every node inside its range as soon as the
  // node is complete (its two halves are then the stack's top two), in its core's cache. The subtrees left go
  // to leaf_gradients_, each in the column of its first leaf, and the nodes that span ranges are added there
  // afterwards, by parameter slices, so the root ends in column 0. Which thread adds a node never changes its
  // value.
  std::optional<GaussianKlOfMeans> kl;
  if (kl_limit) kl.emplace(kl_limit->old_log_std, log_std);
  const int ranges = static_cast<int>(std::min<unsigned>(pool_->threads(), static_cast<unsigned>(leaves)));
  const auto range_begin = [&](int r) { return static_cast<int>(static_cast<std::int64_t>(leaves) * r / ranges); };
  int height = 0;
  while ((1 << height) < leaves) ++height;
  pool_->ParallelFor(ranges, [&](unsigned t, int r) {
    Lane& lane = lanes_[t];
    // At most one subtree per height left of the first aligned node, and one per height of the rest.
    if (lane.subtrees.rows() != total || lane.subtrees.cols() < 2 * height + 2) lane.subtrees.resize(total, 2 * height + 2);
    lane.subtree_first.clear();
    const int first = range_begin(r), end = range_begin(r + 1);
    for (int leaf = first; leaf < end; ++leaf) {
      int top = static_cast<int>(lane.subtree_first.size());
      lane.subtree_first.push_back(leaf);
      ComputeLeaf(lane, leaf, lane.subtrees.col(top).data(), n, obs, action, old_log_prob, advantage, target, columns,
                  clip, prox_log_prob, kl_limit, kl ? &*kl : nullptr);
      for (int h = 1; h <= height; ++h) {
        const int node_first = (leaf >> h) << h, half = 1 << (h - 1);
        if (std::min(node_first + (1 << h), leaves) - 1 != leaf || node_first < first) break;
        if (node_first + half < leaves) {  // else the node is its left half, already on top
          lane.subtrees.col(top - 1) += lane.subtrees.col(top);
          lane.subtree_first.pop_back();
          --top;
        }
      }
    }
    for (std::size_t i = 0; i < lane.subtree_first.size(); ++i)
      leaf_gradients_.col(lane.subtree_first[i]) = lane.subtrees.col(static_cast<Eigen::Index>(i));
  });
  if (kl_limit) {
    for (int leaf = 0; leaf < leaves; ++leaf) stats.kl += leaf_stats_[leaf].kl;
    stats.kl /= n;
    if (stats.kl > kl_limit->limit) {
      stats.held = true;
      return stats;
    }
  }
  cross_range_sums_.clear();
  for (int h = 1; h <= height; ++h)
    for (int node_first = 0; node_first < leaves; node_first += 1 << h) {
      const int half = 1 << (h - 1), node_end = std::min(node_first + (1 << h), leaves);
      if (node_first + half >= leaves) continue;
      bool inside = false;
      for (int r = 0; r < ranges && !inside; ++r) inside = range_begin(r) <= node_first && node_end <= range_begin(r + 1);
      if (!inside) cross_range_sums_.push_back({node_first, node_first + half});
    }
  if (!cross_range_sums_.empty()) {
    const int slices = (total + kReductionSlice - 1) / kReductionSlice;
    pool_->ParallelFor(slices, [&](unsigned, int s) {
      const int begin = s * kReductionSlice;
      const int count = std::min(kReductionSlice, total - begin);
      for (const auto& [into, from] : cross_range_sums_)
        leaf_gradients_.col(into).segment(begin, count) += leaf_gradients_.col(from).segment(begin, count);
    });
  }
  for (int leaf = 0; leaf < leaves; ++leaf) {
    stats.policy_loss += leaf_stats_[leaf].policy_loss;
    stats.value_loss += leaf_stats_[leaf].value_loss;
    stats.clipped += leaf_stats_[leaf].clipped;
  }
  const auto gradient = leaf_gradients_.col(0);
  pool_->ParallelFor(2, [&](unsigned t, int k) {
    if (k == 0) {
      lanes_[t].actor.ToMlpLayout(leaf_gradients_.col(0).data());
      actor_adam.Step(actor.parameters(), gradient.head(actor_size), actor_lr);
      log_std_adam.Step(log_std, gradient.tail(kActionSize), actor_lr);
    } else {
      lanes_[t].critic.ToMlpLayout(leaf_gradients_.col(0).data() + actor_size);
      critic_adam.Step(critic.parameters(), gradient.segment(actor_size, critic_size), critic_lr);
    }
  });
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
