#include "learner/adam.h"

#include <cmath>

namespace zerog::learner {

Adam::Adam(int size, Options options)
    : options_(options), m_(Eigen::VectorXf::Zero(size)), v_(Eigen::VectorXf::Zero(size)) {}

void Adam::Step(Eigen::Ref<Eigen::VectorXf> params, const Eigen::Ref<const Eigen::VectorXf>& grads, double lr) {
  ++step_;
  const float b1 = options_.beta1, b2 = options_.beta2;
  m_ = b1 * m_ + (1.0f - b1) * grads;
  v_ = b2 * v_ + (1.0f - b2) * grads.cwiseProduct(grads);
  // Bias corrections in double: beta^t underflows gracefully and 1 - beta2^t is tiny for small t.
  const double t = static_cast<double>(step_);
  const float step_size = static_cast<float>(lr / (1.0 - std::pow(double{b1}, t)));
  const float v_scale = static_cast<float>(1.0 / std::sqrt(1.0 - std::pow(double{b2}, t)));
  params.array() -= step_size * m_.array() / (v_.array().sqrt() * v_scale + options_.epsilon);
}

bool Adam::Restore(const Eigen::VectorXf& first_moment, const Eigen::VectorXf& second_moment, std::uint64_t step) {
  if (first_moment.size() != m_.size() || second_moment.size() != v_.size()) return false;
  m_ = first_moment;
  v_ = second_moment;
  step_ = step;
  return true;
}

}  // namespace zerog::learner
