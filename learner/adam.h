// Adam (Kingma & Ba) over a flat float parameter vector, with bias correction.
#pragma once

#include <Eigen/Core>
#include <cstdint>

namespace zerog::learner {

class Adam {
 public:
  struct Options {
    float beta1 = 0.9f;
    float beta2 = 0.999f;
    float epsilon = 1e-8f;
  };

  explicit Adam(int size) : Adam(size, Options{}) {}
  Adam(int size, Options options);

  // params -= lr * m_hat / (sqrt(v_hat) + eps), after updating the moments with grads.
  void Step(Eigen::Ref<Eigen::VectorXf> params, const Eigen::Ref<const Eigen::VectorXf>& grads, double lr);

  int size() const { return static_cast<int>(m_.size()); }
  std::uint64_t step() const { return step_; }
  const Eigen::VectorXf& first_moment() const { return m_; }
  const Eigen::VectorXf& second_moment() const { return v_; }

  // For checkpoints: false (state unchanged) when the sizes differ from size().
  [[nodiscard]] bool Restore(const Eigen::VectorXf& first_moment, const Eigen::VectorXf& second_moment,
                             std::uint64_t step);

 private:
  Options options_;
  Eigen::VectorXf m_;
  Eigen::VectorXf v_;
  std::uint64_t step_ = 0;
};

}  // namespace zerog::learner
