#include "learner/mlp.h"

#include <Eigen/QR>
#include <stdexcept>
#include <string>

namespace zerog::learner {

template <typename Scalar>
MlpT<Scalar>::MlpT(std::vector<int> layer_sizes, int max_batch)
    : sizes_(std::move(layer_sizes)), max_batch_(max_batch) {
  if (sizes_.size() < 2 || max_batch_ < 1) throw std::invalid_argument("Mlp: need >= 2 layer sizes and max_batch >= 1");
  int offset = 0;
  for (int l = 0; l < layer_count(); ++l) {
    if (sizes_[l] < 1 || sizes_[l + 1] < 1) throw std::invalid_argument("Mlp: layer sizes must be > 0");
    weight_offset_.push_back(offset);
    offset += sizes_[l + 1] * sizes_[l];
    bias_offset_.push_back(offset);
    offset += sizes_[l + 1];
  }
  params_ = Vector::Zero(offset);
  grads_ = Vector::Zero(offset);
  for (int size : sizes_) acts_.push_back(Matrix::Zero(size, max_batch_));
  for (int l = 0; l < layer_count(); ++l) deltas_.push_back(Matrix::Zero(sizes_[l + 1], max_batch_));
}

template <typename Scalar>
void MlpT<Scalar>::Initialize(std::mt19937_64& rng, Scalar hidden_gain, Scalar output_gain) {
  std::normal_distribution<double> normal(0.0, 1.0);
  for (int l = 0; l < layer_count(); ++l) {
    const int rows = sizes_[l + 1], cols = sizes_[l];
    // Orthogonal rows or columns (whichever are fewer) from the QR of a Gaussian matrix.
    const int tall = std::max(rows, cols), k = std::min(rows, cols);
    Eigen::MatrixXd a(tall, k);
    for (int j = 0; j < k; ++j)
      for (int i = 0; i < tall; ++i) a(i, j) = normal(rng);
    Eigen::HouseholderQR<Eigen::MatrixXd> qr(a);
    Eigen::MatrixXd q = qr.householderQ() * Eigen::MatrixXd::Identity(tall, k);
    const Eigen::MatrixXd r = qr.matrixQR().topRows(k).template triangularView<Eigen::Upper>();
    for (int j = 0; j < k; ++j) if (r(j, j) < 0) q.col(j) = -q.col(j);  // uniform over orthogonal matrices
    const double gain = (l + 1 == layer_count()) ? output_gain : hidden_gain;
    if (rows >= cols) Weight(l) = (gain * q).template cast<Scalar>();
    else Weight(l) = (gain * q.transpose()).template cast<Scalar>();
    Bias(l).setZero();
  }
}

template <typename Scalar>
Eigen::Map<const typename MlpT<Scalar>::Matrix> MlpT<Scalar>::Weight(int l) const {
  return {params_.data() + weight_offset_[l], sizes_[l + 1], sizes_[l]};
}
template <typename Scalar>
Eigen::Map<typename MlpT<Scalar>::Matrix> MlpT<Scalar>::Weight(int l) {
  return {params_.data() + weight_offset_[l], sizes_[l + 1], sizes_[l]};
}
template <typename Scalar>
Eigen::Map<const typename MlpT<Scalar>::Vector> MlpT<Scalar>::Bias(int l) const {
  return {params_.data() + bias_offset_[l], sizes_[l + 1]};
}
template <typename Scalar>
Eigen::Map<typename MlpT<Scalar>::Vector> MlpT<Scalar>::Bias(int l) {
  return {params_.data() + bias_offset_[l], sizes_[l + 1]};
}
template <typename Scalar>
Eigen::Map<typename MlpT<Scalar>::Matrix> MlpT<Scalar>::WeightGrad(int l) {
  return {grads_.data() + weight_offset_[l], sizes_[l + 1], sizes_[l]};
}
template <typename Scalar>
Eigen::Map<typename MlpT<Scalar>::Vector> MlpT<Scalar>::BiasGrad(int l) {
  return {grads_.data() + bias_offset_[l], sizes_[l + 1]};
}

template <typename Scalar>
Eigen::Ref<const typename MlpT<Scalar>::Matrix> MlpT<Scalar>::Forward(const Eigen::Ref<const Matrix>& input) {
  const int n = static_cast<int>(input.cols());
  if (input.rows() != input_size() || n < 1 || n > max_batch_)
    throw std::invalid_argument("Mlp::Forward: input is " + std::to_string(input.rows()) + " x " +
                                std::to_string(n) + ", expected " + std::to_string(input_size()) +
                                " x [1, " + std::to_string(max_batch_) + "]");
  batch_ = n;
  acts_[0].leftCols(n) = input;
  for (int l = 0; l < layer_count(); ++l) {
    auto out = acts_[l + 1].leftCols(n);
    out.noalias() = Weight(l) * acts_[l].leftCols(n);
    out.colwise() += Bias(l);
    if (l + 1 < layer_count()) out.array() = out.array().tanh();
  }
  return acts_.back().leftCols(n);
}

template <typename Scalar>
void MlpT<Scalar>::Backward(const Eigen::Ref<const Matrix>& output_grad) {
  const int n = batch_;
  if (output_grad.rows() != output_size() || output_grad.cols() != n)
    throw std::invalid_argument("Mlp::Backward: gradient shape does not match the last Forward");
  deltas_.back().leftCols(n) = output_grad;
  for (int l = layer_count() - 1; l >= 0; --l) {
    const auto delta = deltas_[l].leftCols(n);
    const auto input = acts_[l].leftCols(n);
    WeightGrad(l).noalias() += delta * input.transpose();
    BiasGrad(l) += delta.rowwise().sum();
    if (l > 0) {
      auto prev = deltas_[l - 1].leftCols(n);
      prev.noalias() = Weight(l).transpose() * delta;
      prev.array() *= Scalar(1) - input.array().square();  // tanh' = 1 - tanh^2
    }
  }
}

template class MlpT<float>;
template class MlpT<double>;

}  // namespace zerog::learner
