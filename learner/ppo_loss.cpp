#include "learner/ppo_loss.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace zerog::learner {

template <typename Scalar>
PolicyLossStats PolicyLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& mean,
                                      const Eigen::Ref<const Vec<Scalar>>& log_std,
                                      const Eigen::Ref<const Mat<Scalar>>& action,
                                      const Eigen::Ref<const Mat<Scalar>>& old_log_prob,
                                      const Eigen::Ref<const Mat<Scalar>>& advantage, Scalar clip,
                                      int minibatch_size, Eigen::Ref<Mat<Scalar>> mean_grad,
                                      Eigen::Ref<Vec<Scalar>> log_std_grad) {
  const int dims = static_cast<int>(mean.rows());
  // Fixed-capacity storage: no heap allocation inside the training loop.
  const Eigen::Matrix<Scalar, Eigen::Dynamic, 1, 0, 8, 1> inv_std = (-log_std.array()).exp();
  const Scalar log_norm = log_std.sum() + Scalar(0.5 * std::log(2.0 * std::numbers::pi)) * Scalar(dims);
  const Scalar inv_n = Scalar(1) / Scalar(minibatch_size);
  PolicyLossStats stats;
  for (Eigen::Index j = 0; j < mean.cols(); ++j) {
    Scalar sq = 0;
    for (int i = 0; i < dims; ++i) {
      const Scalar z = (action(i, j) - mean(i, j)) * inv_std[i];
      sq += z * z;
    }
    const Scalar log_prob = Scalar(-0.5) * sq - log_norm;
    const Scalar ratio = std::exp(log_prob - old_log_prob(0, j));
    const Scalar adv = advantage(0, j);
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
  template double ValueLossAndGradient<Scalar>(const Eigen::Ref<const Mat<Scalar>>&,                      \
                                               const Eigen::Ref<const Mat<Scalar>>&, int,                 \
                                               Eigen::Ref<Mat<Scalar>>);
ZEROG_INSTANTIATE(float)
ZEROG_INSTANTIATE(double)
#undef ZEROG_INSTANTIATE

}  // namespace zerog::learner
