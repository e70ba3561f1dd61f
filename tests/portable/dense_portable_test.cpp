// The learner's passes as a build without AVX-512 runs them (Eigen's products; CMake compiles this binary's copy
// of learner/dense.cpp with -mno-avx512f): the same answers as the double network, and a bf16 request that keeps
// every product in float.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "learner/dense.h"
#include "learner/mlp.h"
#include "learner/mlp_pass.h"

namespace zerog::learner {
namespace {

#if defined(__AVX512F__)
#error "this binary is meant to be built without AVX-512 (see CMakeLists.txt)"
#endif
static_assert(!dense::kBf16Native);

TEST(PortablePasses, ForwardAndGradientsMatchTheDoubleNetwork) {
  std::mt19937_64 rng(21);
  std::normal_distribution<double> normal(0.0, 1.0);
  for (const std::vector<int>& sizes : std::vector<std::vector<int>>{{7, 128, 64, 3}, {10, 128, 64, 8, 1}, {5, 20, 17, 2}}) {
    for (int n : {1, 9, 64}) {
      MlpT<double> ref(sizes, n);
      ref.Initialize(rng, std::sqrt(2.0), 1.0);
      Mlp net(sizes, 1);
      net.parameters() = ref.parameters().cast<float>();
      ref.parameters() = net.parameters().cast<double>();
      Eigen::MatrixXd obs(sizes.front(), n), out_grad(sizes.back(), n);
      for (double& v : obs.reshaped()) v = normal(rng);
      for (double& v : out_grad.reshaped()) v = normal(rng);
      PackedMlp packed(sizes, Precision::kBf16HiddenLayers);  // asked for, but this build has no BF16
      packed.Pack(net);
      for (const auto& layer : packed.layers()) EXPECT_FALSE(layer.bf16);
      MlpPass pass(sizes, 64);
      const Eigen::MatrixXf obs_f = obs.cast<float>(), out_grad_f = out_grad.cast<float>();
      const float* out = pass.Forward(packed, obs_f.data(), sizes.front(), n);
      const Eigen::MatrixXd ref_out = ref.Forward(obs);
      double worst = 0;
      for (int j = 0; j < n; ++j)
        for (int i = 0; i < sizes.back(); ++i)
          worst = std::max(worst, std::abs(out[j * pass.output_stride() + i] - ref_out(i, j)));
      EXPECT_LT(worst, 1e-4) << "layers " << sizes.size() << ", n " << n;
      ref.ZeroGradients();
      ref.Backward(out_grad);
      std::vector<float> grads(net.parameters().size(), 1e30f);
      pass.Backward(packed, out_grad_f.data(), sizes.back(), grads.data());
      pass.ToMlpLayout(grads.data());
      const Eigen::VectorXd got = Eigen::Map<const Eigen::VectorXf>(grads.data(), grads.size()).cast<double>();
      EXPECT_LT((got - ref.gradients()).norm() / ref.gradients().norm(), 1e-5) << "layers " << sizes.size()
                                                                               << ", n " << n;
    }
  }
}

}  // namespace
}  // namespace zerog::learner
