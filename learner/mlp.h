// A multilayer perceptron with tanh hidden layers and a linear output, batched column-major
// (one sample per column). All activation and gradient buffers are allocated once for `max_batch`
// columns, so Forward/Backward never allocate; callers feed blocks of at most max_batch samples.
#pragma once

#include <Eigen/Core>
#include <random>
#include <vector>

namespace zerog::learner {

template <typename Scalar>
class MlpT {
 public:
  using Matrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
  using Vector = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;

  // layer_sizes: input, hidden..., output (at least two entries, all > 0).
  MlpT(std::vector<int> layer_sizes, int max_batch);

  // Orthogonal weights scaled by hidden_gain (output layer: output_gain), zero biases.
  void Initialize(std::mt19937_64& rng, Scalar hidden_gain, Scalar output_gain);

  const std::vector<int>& layer_sizes() const { return sizes_; }
  int input_size() const { return sizes_.front(); }
  int output_size() const { return sizes_.back(); }
  int layer_count() const { return static_cast<int>(sizes_.size()) - 1; }
  int max_batch() const { return max_batch_; }

  // Flat parameters and gradients: per layer, the weight (out x in, column-major) then the bias.
  Vector& parameters() { return params_; }
  const Vector& parameters() const { return params_; }
  Vector& gradients() { return grads_; }
  void ZeroGradients() { grads_.setZero(); }

  Eigen::Map<const Matrix> Weight(int layer) const;
  Eigen::Map<Matrix> Weight(int layer);
  Eigen::Map<const Vector> Bias(int layer) const;
  Eigen::Map<Vector> Bias(int layer);

  // input: input_size x n, n <= max_batch. The result views an internal buffer, valid until the next call.
  Eigen::Ref<const Matrix> Forward(const Eigen::Ref<const Matrix>& input);

  // dLoss/dOutput (output_size x n) for the last Forward; adds dLoss/dParameters to gradients().
  void Backward(const Eigen::Ref<const Matrix>& output_grad);

 private:
  Eigen::Map<Matrix> WeightGrad(int layer);
  Eigen::Map<Vector> BiasGrad(int layer);

  std::vector<int> sizes_;
  int max_batch_;
  int batch_ = 0;                    // columns of the last Forward
  std::vector<int> weight_offset_;   // into params_ / grads_
  std::vector<int> bias_offset_;
  Vector params_;
  Vector grads_;
  std::vector<Matrix> acts_;         // acts_[0] = input, acts_[l + 1] = output of layer l
  std::vector<Matrix> deltas_;       // dLoss/d(pre-activation) of layer l
};

using Mlp = MlpT<float>;

extern template class MlpT<float>;
extern template class MlpT<double>;

}  // namespace zerog::learner
