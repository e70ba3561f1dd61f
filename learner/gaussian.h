// Diagonal Gaussian policy math: log density, entropy and the closed-form KL divergence.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <numbers>

namespace zerog::learner {

// log N(action; mean, diag(exp(log_std))^2).
template <typename A, typename M, typename S>
auto GaussianLogProb(const Eigen::MatrixBase<A>& action, const Eigen::MatrixBase<M>& mean,
                     const Eigen::MatrixBase<S>& log_std) {
  using Scalar = typename A::Scalar;
  const auto z = ((action - mean).array() * (-log_std.array()).exp());
  return Scalar(-0.5) * z.square().sum() - log_std.sum() -
         Scalar(0.5 * std::log(2.0 * std::numbers::pi)) * Scalar(action.size());
}

template <typename S>
auto GaussianEntropy(const Eigen::MatrixBase<S>& log_std) {
  using Scalar = typename S::Scalar;
  return log_std.sum() + Scalar(0.5 * std::log(2.0 * std::numbers::pi * std::numbers::e)) * Scalar(log_std.size());
}

// KL(p || q) = sum_i log(sq/sp) + (sp^2 + (mp - mq)^2) / (2 sq^2) - 1/2.
template <typename M1, typename S1, typename M2, typename S2>
auto GaussianKl(const Eigen::MatrixBase<M1>& mean_p, const Eigen::MatrixBase<S1>& log_std_p,
                const Eigen::MatrixBase<M2>& mean_q, const Eigen::MatrixBase<S2>& log_std_q) {
  using Scalar = typename M1::Scalar;
  const auto var_p = (Scalar(2) * log_std_p.array()).exp();
  const auto var_q = (Scalar(2) * log_std_q.array()).exp();
  return ((log_std_q.array() - log_std_p.array()) +
          (var_p + (mean_p - mean_q).array().square()) / (Scalar(2) * var_q) - Scalar(0.5))
      .sum();
}

// GaussianKl of two 3-dimensional policies whose log-stds do not depend on the state, for many states: the
// exponentials are taken once, and each state's means cost a few multiply-adds.
struct GaussianKlOfMeans {
  GaussianKlOfMeans(const Eigen::Vector3f& log_std_p, const Eigen::Vector3f& log_std_q)
      : log_ratio(log_std_q.array() - log_std_p.array()),
        var_p((2.0f * log_std_p.array()).exp()),
        twice_var_q(2.0f * (2.0f * log_std_q.array()).exp()) {}
  template <typename A, typename B>
  float operator()(const Eigen::MatrixBase<A>& mean_p, const Eigen::MatrixBase<B>& mean_q) const {
    return (log_ratio + (var_p + (mean_p - mean_q).array().square()) / twice_var_q - 0.5f).sum();
  }
  Eigen::Array3f log_ratio, var_p, twice_var_q;
};

}  // namespace zerog::learner
