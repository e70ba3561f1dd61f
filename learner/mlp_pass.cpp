#include "learner/mlp_pass.h"

#include <algorithm>
#include <stdexcept>
#include <string>

#include "learner/dense.h"

namespace zerog::learner {

PackedMlp::PackedMlp(const std::vector<int>& sizes, Precision precision) {
  for (std::size_t l = 0; l + 1 < sizes.size(); ++l) {
    Layer layer;
    layer.out = sizes[l + 1];
    layer.in = sizes[l];
    // Only between hidden layers, where the products are many: the raw input and the output stay in float.
    layer.bf16 = precision == Precision::kBf16HiddenLayers && dense::kBf16Native && l >= 1 && l + 2 < sizes.size() && layer.out >= 16 &&
                 layer.in >= 16;
    layer.w.assign(static_cast<std::size_t>(dense::Padded(layer.out)) * layer.in, 0.0f);
    layer.wt.assign(static_cast<std::size_t>(dense::Padded(layer.in)) * layer.out, 0.0f);
    layer.bias.assign(dense::Padded(layer.out), 0.0f);
    if (layer.bf16) {
      layer.w_pairs.assign(dense::Bf16PairsSize(dense::Padded(layer.out), layer.in), 0);
      layer.wt_pairs.assign(dense::Bf16PairsSize(dense::Padded(layer.in), layer.out), 0);
    }
    layers_.push_back(std::move(layer));
  }
}

void PackedMlp::Pack(const Mlp& net) {
  if (net.layer_count() != static_cast<int>(layers_.size()))
    throw std::invalid_argument("PackedMlp::Pack: the network has another number of layers");
  for (int l = 0; l < net.layer_count(); ++l) {
    Layer& layer = layers_[l];
    const auto w = net.Weight(l);
    const auto b = net.Bias(l);
    if (w.rows() != layer.out || w.cols() != layer.in)
      throw std::invalid_argument("PackedMlp::Pack: layer " + std::to_string(l) + " has another shape");
    const int ldw = dense::Padded(layer.out), ldwt = dense::Padded(layer.in);
    for (int c = 0; c < layer.in; ++c)
      for (int r = 0; r < layer.out; ++r) {
        layer.w[static_cast<std::size_t>(c) * ldw + r] = w(r, c);
        layer.wt[static_cast<std::size_t>(r) * ldwt + c] = w(r, c);
      }
    for (int r = 0; r < layer.out; ++r) layer.bias[r] = b[r];
    if (layer.bf16) {
      dense::PackBf16Pairs(layer.w.data(), ldw, layer.out, layer.in, layer.w_pairs.data(), ldw);
      dense::PackBf16Pairs(layer.wt.data(), ldwt, layer.in, layer.out, layer.wt_pairs.data(), ldwt);
    }
  }
}

MlpPass::MlpPass(const std::vector<int>& sizes, int max_batch) : sizes_(sizes), max_batch_(max_batch) {
  if (sizes_.size() < 2 || max_batch_ < 1) throw std::invalid_argument("MlpPass: need >= 2 layer sizes and max_batch >= 1");
  for (int size : sizes_) {
    strides_.push_back(dense::Padded(size));
    acts_.emplace_back(static_cast<std::size_t>(strides_.back()) * max_batch_, 0.0f);
    deltas_.emplace_back(static_cast<std::size_t>(strides_.back()) * max_batch_, 0.0f);
    acts_bf16_.emplace_back(static_cast<std::size_t>(strides_.back()) * max_batch_, dense::Bf16(0));
    deltas_bf16_.emplace_back(static_cast<std::size_t>(strides_.back()) * max_batch_, dense::Bf16(0));
    acts_pairs_.emplace_back(static_cast<std::size_t>(strides_.back()) * (max_batch_ + 1), dense::Bf16(0));
    deltas_pairs_.emplace_back(static_cast<std::size_t>(strides_.back()) * (max_batch_ + 1), dense::Bf16(0));
  }
  std::size_t largest = 0;
  for (std::size_t l = 0; l + 1 < sizes_.size(); ++l)
    largest = std::max(largest, static_cast<std::size_t>(sizes_[l]) * sizes_[l + 1]);
  scratch_.resize(largest);
  offsets_.push_back(0);
  for (std::size_t l = 0; l + 1 < sizes_.size(); ++l) offsets_.push_back(offsets_.back() + sizes_[l + 1] * (sizes_[l] + 1));
}

const float* MlpPass::Forward(const PackedMlp& net, const float* input, int stride, int n, bool for_backward) {
  if (n < 1 || n > max_batch_)
    throw std::invalid_argument("MlpPass::Forward: " + std::to_string(n) + " columns, expected [1, " +
                                std::to_string(max_batch_) + "]");
  batch_ = for_backward ? n : 0;
  input_ = input;
  input_stride_ = stride;
  const int layers = static_cast<int>(net.layers().size());
  for (int l = 0; l < layers; ++l) {
    const PackedMlp::Layer& layer = net.layers()[l];
    const bool tanh = l + 1 < layers;
    // A next layer in bf16 reads this layer's output in bf16 too: by columns for its forward pass, by sample pairs
    // for its weight gradient.
    dense::Bf16Out bf16;
    if (l + 1 < layers && net.layers()[l + 1].bf16) {
      bf16 = {acts_bf16_[l + 1].data(), strides_[l + 1], nullptr, 0};
      if (for_backward) bf16.sample_pairs = acts_pairs_[l + 1].data(), bf16.ld_pairs = strides_[l + 1];
    }
    if (layer.bf16)
      dense::ForwardBf16(layer.w_pairs.data(), strides_[l + 1], layer.bias.data(), layer.out, layer.in,
                         acts_bf16_[l].data(), strides_[l], n, acts_[l + 1].data(), strides_[l + 1], tanh, bf16);
    else
      dense::Forward(layer.w.data(), strides_[l + 1], layer.wt.data(), strides_[l], layer.bias.data(), layer.out,
                     layer.in, l == 0 ? input_ : acts_[l].data(), l == 0 ? input_stride_ : strides_[l], n,
                     acts_[l + 1].data(), strides_[l + 1], tanh, bf16);
  }
  return acts_.back().data();
}

void MlpPass::Backward(const PackedMlp& net, const float* output_grad, int stride, float* gradients) {
  if (batch_ == 0) throw std::logic_error("MlpPass::Backward without a Forward for it");
  const int n = batch_;
  const int layers = static_cast<int>(net.layers().size());
  const float* delta = output_grad;
  int delta_stride = stride;
  for (int l = layers - 1; l >= 0; --l) {
    const PackedMlp::Layer& layer = net.layers()[l];
    float* dw = gradients + offsets_[l];
    if (layer.bf16) {
      dense::WeightGradientBf16(deltas_pairs_[l + 1].data(), strides_[l + 1], layer.out, acts_pairs_[l].data(),
                                strides_[l], layer.in, n, dw, layer.out);
      dense::BiasGradient(delta, delta_stride, layer.out, n, dw + layer.out * layer.in);
    } else {
      dense::WeightGradient(delta, delta_stride, layer.out, l == 0 ? input_ : acts_[l].data(),
                            l == 0 ? input_stride_ : strides_[l], layer.in, n, dw, layer.out,
                            dw + layer.out * layer.in);
    }
    if (l > 0) {
      // The gradient into a bf16 layer's output goes to it in bf16 too, in both layouts.
      dense::Bf16Out bf16;
      if (net.layers()[l - 1].bf16)
        bf16 = {deltas_bf16_[l].data(), strides_[l], deltas_pairs_[l].data(), strides_[l]};
      if (layer.bf16)
        dense::InputGradientBf16(layer.wt_pairs.data(), strides_[l], layer.in, layer.out, deltas_bf16_[l + 1].data(),
                                 strides_[l + 1], acts_[l].data(), strides_[l], n, deltas_[l].data(), strides_[l],
                                 bf16);
      else
        dense::InputGradient(layer.wt.data(), strides_[l], layer.in, layer.out, delta, delta_stride, acts_[l].data(),
                             strides_[l], n, deltas_[l].data(), strides_[l], bf16);
      delta = deltas_[l].data();
      delta_stride = strides_[l];
    }
  }
}

void MlpPass::ToMlpLayout(float* gradients) {
  for (std::size_t l = 0; l + 1 < sizes_.size(); ++l)
    if (sizes_[l + 1] < 16) dense::Untranspose(gradients + offsets_[l], sizes_[l + 1], sizes_[l], scratch_.data());
}

}  // namespace zerog::learner
