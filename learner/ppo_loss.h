// The PPO losses (3)-(5) on one block of samples, with their gradients. Blocks of one minibatch
// accumulate: each call divides by `minibatch_size`, so the sum over blocks is the minibatch mean.
#pragma once

#include <Eigen/Core>

namespace zerog::learner {

template <typename Scalar>
using Mat = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
template <typename Scalar>
using Vec = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;

struct PolicyLossStats {
  double loss = 0;           // -mean(min(r A, clip(r, 1 - eps, 1 + eps) A)), this block's share
  double clipped = 0;        // samples whose gradient the clip removed
};

// Clipped surrogate. mean: action_size x n (the actor's output); action: the sampled actions;
// old_log_prob and advantage: 1 x n. Writes dL/dmean into mean_grad and adds dL/dlog_std to log_std_grad.
template <typename Scalar>
PolicyLossStats PolicyLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& mean,
                                      const Eigen::Ref<const Vec<Scalar>>& log_std,
                                      const Eigen::Ref<const Mat<Scalar>>& action,
                                      const Eigen::Ref<const Mat<Scalar>>& old_log_prob,
                                      const Eigen::Ref<const Mat<Scalar>>& advantage, Scalar clip,
                                      int minibatch_size, Eigen::Ref<Mat<Scalar>> mean_grad,
                                      Eigen::Ref<Vec<Scalar>> log_std_grad);

// The decoupled clipped surrogate of Hilton, Cobbe & Schulman 2022 ("Batch size-invariance for policy
// optimization"), for batches acted by an older policy than the one the update starts from:
//   -mean(w min(r A, clip(r, 1 - eps, 1 + eps) A)),  r = pi / pi_prox,  w = pi_prox / pi_behaviour,
// pi_prox the policy at the start of the update (the proximal policy, which the clip keeps pi near) and
// pi_behaviour the acting policy (the trajectory's log_prob). prox_log_prob: 1 x n, constants like
// behaviour_log_prob. With prox_log_prob == behaviour_log_prob it is PolicyLossAndGradient bit for bit.
template <typename Scalar>
PolicyLossStats DecoupledPolicyLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& mean,
                                               const Eigen::Ref<const Vec<Scalar>>& log_std,
                                               const Eigen::Ref<const Mat<Scalar>>& action,
                                               const Eigen::Ref<const Mat<Scalar>>& behaviour_log_prob,
                                               const Eigen::Ref<const Mat<Scalar>>& prox_log_prob,
                                               const Eigen::Ref<const Mat<Scalar>>& advantage, Scalar clip,
                                               int minibatch_size, Eigen::Ref<Mat<Scalar>> mean_grad,
                                               Eigen::Ref<Vec<Scalar>> log_std_grad);

// log N(action; mean, diag(exp(log_std))^2) for every column, into log_prob (1 x n), computed exactly as the
// losses compute the current policy's: the proximal log-probs of the decoupled loss.
template <typename Scalar>
void PolicyLogProbs(const Eigen::Ref<const Mat<Scalar>>& mean, const Eigen::Ref<const Vec<Scalar>>& log_std,
                    const Eigen::Ref<const Mat<Scalar>>& action, Eigen::Ref<Mat<Scalar>> log_prob);

// Value MSE (5): mean((V - R)^2), this block's share. value and target: 1 x n; writes dL/dV.
template <typename Scalar>
double ValueLossAndGradient(const Eigen::Ref<const Mat<Scalar>>& value,
                            const Eigen::Ref<const Mat<Scalar>>& target, int minibatch_size,
                            Eigen::Ref<Mat<Scalar>> value_grad);

}  // namespace zerog::learner
