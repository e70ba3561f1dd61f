// The MLP's forward and backward passes on blocks of samples, with the dense kernels (learner/dense.h).
// PackedMlp lays a network's weights out for them once per minibatch; each thread then runs its own MlpPass
// on the packed weights, which it only reads. Mlp (learner/mlp.h) stays the owner of the parameters and the
// reference the tests check these passes against.
#pragma once

#include <vector>

#include "learner/dense.h"
#include "learner/mlp.h"

namespace zerog::learner {

// The arithmetic of the passes: float throughout, or the products between hidden layers (128 -> 64) in bf16 with
// float sums (dense::ForwardBf16), twice the rate; the input and output layers, the sums, the activations and the
// weight gradients stay in float. A build without AVX-512 BF16 (dense::kBf16Native) keeps every product in float.
enum class Precision { kFloat32, kBf16HiddenLayers };

class PackedMlp {
 public:
  explicit PackedMlp(const std::vector<int>& layer_sizes, Precision precision = Precision::kFloat32);
  // Copies net's weights in (net's layer sizes must be the ones this was made for).
  void Pack(const Mlp& net);

  struct Layer {
    int out = 0, in = 0;
    std::vector<float> w;     // Padded(out) x in, column-major
    std::vector<float> wt;    // w transposed: Padded(in) x out
    std::vector<float> bias;  // Padded(out)
    bool bf16 = false;        // forward and input gradient from w_pairs and wt_pairs (dense::PackBf16Pairs)
    std::vector<dense::Bf16> w_pairs, wt_pairs;
  };
  const std::vector<Layer>& layers() const { return layers_; }

 private:
  std::vector<Layer> layers_;
};

class MlpPass {
 public:
  MlpPass(const std::vector<int>& layer_sizes, int max_batch);

  // A block the caller may gather inputs into: input_size rows per column, input_stride() floats apart.
  float* input() { return acts_.front().data(); }
  int input_stride() const { return strides_.front(); }

  // Forward on n <= max_batch columns of input (input_size rows each, `stride` floats apart), which must stay
  // unchanged until Backward. The output, output_stride() floats per column, stays valid until the next call.
  // for_backward false: an inference pass, which keeps less and allows no Backward.
  const float* Forward(const PackedMlp& net, const float* input, int stride, int n, bool for_backward = true);
  int output_stride() const { return strides_.back(); }

  // dLoss/dOutput of the last Forward (output_size x n, `stride` floats per column) in; dLoss/dParameters of
  // those n samples written to gradients, in Mlp's flat layout (Mlp::gradients()) except that the weight gradients
  // of layers with fewer than 16 outputs are transposed (dense::WeightGradient). Gradients so laid out add up
  // entry by entry; ToMlpLayout turns their sum into Mlp's layout.
  void Backward(const PackedMlp& net, const float* output_grad, int stride, float* gradients);
  void ToMlpLayout(float* gradients);

 private:
  std::vector<int> sizes_, strides_;
  std::vector<int> offsets_;  // of each layer in Mlp's flat layout: the weight (out x in), then the bias
  int max_batch_, batch_ = 0;
  const float* input_ = nullptr;  // of the last Forward
  int input_stride_ = 0;
  std::vector<std::vector<float>> acts_;    // acts_[0]: input(); acts_[l + 1]: output of layer l
  std::vector<std::vector<float>> deltas_;  // dLoss/d(pre-activation) of the hidden layers
  // Their bf16 roundings, where a bf16 layer reads them.
  std::vector<std::vector<dense::Bf16>> acts_bf16_, deltas_bf16_;  // by columns
  std::vector<std::vector<dense::Bf16>> acts_pairs_, deltas_pairs_;  // by sample pairs (dense::Bf16Out)
  std::vector<float> scratch_;              // for ToMlpLayout
};

}  // namespace zerog::learner
