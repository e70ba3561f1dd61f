#include "learner/ppo_loss.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace zerog::learner {

namespace {

// Both surrogates. kDecoupled: the ratio is taken against prox_log_prob and the advantage weighted by
// pi_prox / pi_behaviour (w > 0, so w min(r A, clip(r) A) = min(r wA, clip(r) wA) and the flat test is unchanged);
// otherwise prox_log_prob is not read and the loop is the plain clipped surrogate's.
// The diagonal Gaussian's log-density, column by column: one expression for the losses and PolicyLogProbs, so that
// a log-prob computed by one matches the other bit for bit.
template <typename Scalar>
struct GaussianColumns {
  GaussianColumns(const Eigen::Ref<const Vec<Scalar>>& log_std)
      : dims(static_cast<int>(log_std.size())),
        inv_std((-log_std.array()).exp()),
        log_norm(log_std.sum() + Scalar(0.5 * std::log(2.0 * std::numbers::pi)) * Scalar(dims)) {}
  Scalar LogProb(const Eigen::Ref<const Mat<Scalar>>& mean, const Eigen::Ref<const Mat<Scalar>>& action,
                 Eigen::Index j) const {
    Scalar sq = 0;
    for (int i = 0; i < dims; ++i) {
      const Scalar z = (action(i, j) - mean(i, j)) * inv_std[i];
      sq += z * z;
    }
    return Scalar(-0.5) * sq - log_norm;
  }
  int dims;
  // Fixed-capacity storage: no heap allocation inside the training loop.
  Eigen::Matrix<Scalar, Eigen::Dynamic, 1, 0, 8, 1> inv_std;
  Scalar log_norm;
};

template <bool kDecoupled, typename Scalar>
PolicyLossStats SurrogateLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& mean,
                                         const Eigen::Ref<const Vec<Scalar>>& log_std,
                                         const Eigen::Ref<const Mat<Scalar>>& action,
                                         const Eigen::Ref<const Mat<Scalar>>& old_log_prob,
                                         const Eigen::Ref<const Mat<Scalar>>* prox_log_prob,
                                         const Eigen::Ref<const Mat<Scalar>>& advantage, Scalar clip,
                                         int minibatch_size, Eigen::Ref<Mat<Scalar>> mean_grad,
                                         Eigen::Ref<Vec<Scalar>> log_std_grad) {
  const GaussianColumns<Scalar> gaussian(log_std);
  const int dims = gaussian.dims;
  const auto& inv_std = gaussian.inv_std;
  const Scalar inv_n = Scalar(1) / Scalar(minibatch_size);
  PolicyLossStats stats;
  for (Eigen::Index j = 0; j < mean.cols(); ++j) {
    const Scalar log_prob = gaussian.LogProb(mean, action, j);
    Scalar ratio, adv;
    if constexpr (kDecoupled) {
      const Scalar prox = (*prox_log_prob)(0, j);
      ratio = std::exp(log_prob - prox);
      adv = std::exp(prox - old_log_prob(0, j)) * advantage(0, j);
    } else {
      ratio = std::exp(log_prob - old_log_prob(0, j));
      adv = advantage(0, j);
    }
    const Scalar unclipped = ratio * adv;
    const Scalar clipped = std::clamp(ratio, Scalar(1) - clip, Scalar(1) + clip) * adv;
    // min(): the gradient flows through r unless the clipped branch is the smaller one and is flat.
    const bool flat = clipped < unclipped && (ratio < Scalar(1) - clip || ratio > Scalar(1) + clip);
    stats.loss -= static_cast<double>(std::min(unclipped, clipped) * inv_n);
    const Scalar dlogp = flat ? Scalar(0) : -unclipped * inv_n;  // dL/dlog_prob
    if (flat) stats.clipped += 1;
    for (int i = 0; i < dims; ++i) {
      const Scalar z = (action(i, j) - mean(i, j)) * inv_std[i];
      mean_grad(i, j) = dlogp * z * inv_std[i];      // dlogp/dmean = (a - mean) / std^2
      log_std_grad[i] += dlogp * (z * z - Scalar(1));  // dlogp/dlog_std = z^2 - 1
    }
  }
  return stats;
}

}  // namespace

template <typename Scalar>
PolicyLossStats PolicyLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& mean,
                                      const Eigen::Ref<const Vec<Scalar>>& log_std,
                                      const Eigen::Ref<const Mat<Scalar>>& action,
                                      const Eigen::Ref<const Mat<Scalar>>& old_log_prob,
                                      const Eigen::Ref<const Mat<Scalar>>& advantage, Scalar clip,
                                      int minibatch_size, Eigen::Ref<Mat<Scalar>> mean_grad,
                                      Eigen::Ref<Vec<Scalar>> log_std_grad) {
  return SurrogateLossAndGradient<false, Scalar>(mean, log_std, action, old_log_prob, nullptr, advantage, clip,
                                                 minibatch_size, mean_grad, log_std_grad);
}

template <typename Scalar>
PolicyLossStats DecoupledPolicyLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& mean,
                                               const Eigen::Ref<const Vec<Scalar>>& log_std,
                                               const Eigen::Ref<const Mat<Scalar>>& action,
                                               const Eigen::Ref<const Mat<Scalar>>& behaviour_log_prob,
                                               const Eigen::Ref<const Mat<Scalar>>& prox_log_prob,
                                               const Eigen::Ref<const Mat<Scalar>>& advantage, Scalar clip,
                                               int minibatch_size, Eigen::Ref<Mat<Scalar>> mean_grad,
                                               Eigen::Ref<Vec<Scalar>> log_std_grad) {
  return SurrogateLossAndGradient<true, Scalar>(mean, log_std, action, behaviour_log_prob, &prox_log_prob, advantage,
                                                clip, minibatch_size, mean_grad, log_std_grad);
}

template <typename Scalar>
void PolicyLogProbs(const Eigen::Ref<const Mat<Scalar>>& mean, const Eigen::Ref<const Vec<Scalar>>& log_std,
                    const Eigen::Ref<const Mat<Scalar>>& action, Eigen::Ref<Mat<Scalar>> log_prob) {
  const GaussianColumns<Scalar> gaussian(log_std);
  for (Eigen::Index j = 0; j < mean.cols(); ++j) log_prob(0, j) = gaussian.LogProb(mean, action, j);
}

template <typename Scalar>
double ValueLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& value,
                            const Eigen::Ref<const Mat<Scalar>>& target, int minibatch_size,
                            Eigen::Ref<Mat<Scalar>> value_grad) {
  const Scalar inv_n = Scalar(1) / Scalar(minibatch_size);
  value_grad = (Scalar(2) * inv_n) * (value - target);
  return static_cast<double>((value - target).squaredNorm() * inv_n);
}

#define ZEROG_INSTANTIATE(Scalar)                                                                         \
  template PolicyLossStats PolicyLossAndGradient<Scalar>(                                                 \
      const Eigen::Ref<const Mat<Scalar>>&, const Eigen::Ref<const Vec<Scalar>>&,                         \
      const Eigen::Ref<const Mat<Scalar>>&, const Eigen::Ref<const Mat<Scalar>>&,                         \
      const Eigen::Ref<const Mat<Scalar>>&, Scalar, int, Eigen::Ref<Mat<Scalar>>, Eigen::Ref<Vec<Scalar>>); \
  template PolicyLossStats DecoupledPolicyLossAndGradient<Scalar>(                                        \
      const Eigen::Ref<const Mat<Scalar>>&, const Eigen::Ref<const Vec<Scalar>>&,                         \
      const Eigen::Ref<const Mat<Scalar>>&, const Eigen::Ref<const Mat<Scalar>>&,                         \
      const Eigen::Ref<const Mat<Scalar>>&, const Eigen::Ref<const Mat<Scalar>>&, Scalar, int,            \
      Eigen::Ref<Mat<Scalar>>, Eigen::Ref<Vec<Scalar>>);                                                  \
  template void PolicyLogProbs<Scalar>(const Eigen::Ref<const Mat<Scalar>>&,                              \
                                       const Eigen::Ref<const Vec<Scalar>>&,                              \
                                       const Eigen::Ref<const Mat<Scalar>>&, Eigen::Ref<Mat<Scalar>>);    \
  template double ValueLossAndGradient<Scalar>(const Eigen::Ref<const Mat<Scalar>>&,                      \
                                               const Eigen::Ref<const Mat<Scalar>>&, int,                 \
                                               Eigen::Ref<Mat<Scalar>>);
ZEROG_INSTANTIATE(float)
ZEROG_INSTANTIATE(double)
#undef ZEROG_INSTANTIATE

}  // namespace zerog::learner
