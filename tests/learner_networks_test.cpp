// The networks' gradients against finite differences, and Adam against its formula.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include <numeric>
#include <vector>

#include "common/observation.h"
#include "learner/actor_critic.h"
#include "learner/adam.h"
#include "learner/dense.h"
#include "learner/gaussian.h"
#include "learner/mlp.h"
#include "learner/mlp_pass.h"
#include "learner/ppo_loss.h"

namespace zerog::learner {
namespace {

using MatD = Eigen::MatrixXd;
using VecD = Eigen::VectorXd;

MatD Gaussian(int rows, int cols, std::mt19937_64& rng, double scale = 1.0) {
  std::normal_distribution<double> n(0.0, scale);
  MatD m(rows, cols);
  for (int j = 0; j < cols; ++j)
    for (int i = 0; i < rows; ++i) m(i, j) = n(rng);
  return m;
}

// A PPO policy-loss problem on a small batch, evaluated in double so that central differences are exact
// to ~1e-9 and any real gradient error stands out.
struct PolicyProblem {
  explicit PolicyProblem(std::mt19937_64& rng) : actor({7, 128, 64, 3}, kBatch) {
    actor.Initialize(rng, std::sqrt(2.0), 1.0);  // output gain 1: gradients of every layer are sizeable
    obs = Gaussian(7, kBatch, rng);
    action = Gaussian(3, kBatch, rng);
    log_std = VecD(3);
    log_std << -0.5, 0.1, -1.0;
    advantage = Gaussian(1, kBatch, rng);
    // Old log-probs a little off the current ones, so that some ratios leave [1 - clip, 1 + clip].
    const MatD mean = actor.Forward(obs);
    old_log_prob.resize(1, kBatch);
    std::uniform_real_distribution<double> shift(-0.4, 0.4);
    for (int j = 0; j < kBatch; ++j)
      old_log_prob(0, j) = GaussianLogProb(action.col(j), mean.col(j), log_std) + shift(rng);
  }
  double Loss() {
    MatD mean_grad(3, kBatch);
    VecD ls_grad = VecD::Zero(3);
    return PolicyLossAndGradient<double>(actor.Forward(obs), log_std, action, old_log_prob, advantage, kClip, kBatch,
                                         mean_grad, ls_grad)
        .loss;
  }
  static constexpr int kBatch = 24;
  static constexpr double kClip = 0.2;
  MlpT<double> actor;
  MatD obs, action, advantage, old_log_prob;
  VecD log_std;
};

// Largest |analytic - numeric| / max(|numeric|, 1e-3 * max|analytic|) over the checked entries: relative,
// except that entries a thousand times smaller than the largest are judged against the largest (central
// differences carry ~eps * |loss| / h ~ 1e-9 of round-off, which would swamp tiny entries).
template <typename LossFn>
double WorstRelativeError(VecD& params, const VecD& analytic, LossFn loss, int stride) {
  const double h = 1e-6;
  const double scale_floor = 1e-3 * analytic.cwiseAbs().maxCoeff();
  double worst = 0;
  for (Eigen::Index i = 0; i < params.size(); i += stride) {
    const double saved = params[i];
    params[i] = saved + h;
    const double up = loss();
    params[i] = saved - h;
    const double down = loss();
    params[i] = saved;
    const double numeric = (up - down) / (2 * h);
    worst = std::max(worst, std::abs(analytic[i] - numeric) / std::max(scale_floor, std::abs(numeric)));
  }
  return worst;
}

// The actor's backpropagated gradient and log_std_grad against finite differences of p.Loss(): a sample of every
// layer, every parameter of the output layer (where a transposition error would show first), and log-std.
template <typename Problem>
void ExpectActorGradientsMatchFiniteDifferences(Problem& p, const VecD& log_std_grad) {
  const VecD analytic = p.actor.gradients();
  EXPECT_LT(WorstRelativeError(p.actor.parameters(), analytic, [&] { return p.Loss(); }, 7), 1e-5);
  const int last = static_cast<int>(p.actor.parameters().size()) - 3 * 64 - 3;
  VecD tail = p.actor.parameters().tail(3 * 64 + 3);
  auto tail_loss = [&] {
    p.actor.parameters().tail(3 * 64 + 3) = tail;
    return p.Loss();
  };
  EXPECT_LT(WorstRelativeError(tail, analytic.segment(last, 3 * 64 + 3), tail_loss, 1), 1e-5);
  p.actor.parameters().tail(3 * 64 + 3) = tail;
  EXPECT_LT(WorstRelativeError(p.log_std, log_std_grad, [&] { return p.Loss(); }, 1), 1e-5);
}

TEST(MlpGradient, PolicyLossGradientMatchesFiniteDifferences) {
  std::mt19937_64 rng(7);
  PolicyProblem p(rng);
  MatD mean_grad(3, PolicyProblem::kBatch);
  VecD log_std_grad = VecD::Zero(3);
  p.actor.ZeroGradients();
  const PolicyLossStats stats =
      PolicyLossAndGradient<double>(p.actor.Forward(p.obs), p.log_std, p.action, p.old_log_prob, p.advantage,
                                    PolicyProblem::kClip, PolicyProblem::kBatch, mean_grad, log_std_grad);
  p.actor.Backward(mean_grad);
  // Both branches of the clipped surrogate are exercised.
  ASSERT_GT(stats.clipped, 0);
  ASSERT_LT(stats.clipped, PolicyProblem::kBatch);

  ExpectActorGradientsMatchFiniteDifferences(p, log_std_grad);
}

// The decoupled surrogate: proximal log-probs a little off the behaviour ones (weights pi_prox / pi_behaviour
// between e^-0.3 and e^0.3) and off the current ones, so that both branches of the clip are taken.
struct DecoupledProblem : PolicyProblem {
  explicit DecoupledProblem(std::mt19937_64& rng) : PolicyProblem(rng) {
    const MatD mean = actor.Forward(obs);
    prox_log_prob.resize(1, kBatch);
    std::uniform_real_distribution<double> shift(-0.3, 0.3);
    for (int j = 0; j < kBatch; ++j)
      prox_log_prob(0, j) = GaussianLogProb(action.col(j), mean.col(j), log_std) + shift(rng);
  }
  double Loss() {
    MatD mean_grad(3, kBatch);
    VecD ls_grad = VecD::Zero(3);
    return DecoupledPolicyLossAndGradient<double>(actor.Forward(obs), log_std, action, old_log_prob, prox_log_prob,
                                                  advantage, kClip, kBatch, mean_grad, ls_grad)
        .loss;
  }
  MatD prox_log_prob;
};

TEST(MlpGradient, DecoupledPolicyLossGradientMatchesFiniteDifferences) {
  std::mt19937_64 rng(29);
  DecoupledProblem p(rng);
  MatD mean_grad(3, PolicyProblem::kBatch);
  VecD log_std_grad = VecD::Zero(3);
  p.actor.ZeroGradients();
  const PolicyLossStats stats = DecoupledPolicyLossAndGradient<double>(
      p.actor.Forward(p.obs), p.log_std, p.action, p.old_log_prob, p.prox_log_prob, p.advantage, PolicyProblem::kClip,
      PolicyProblem::kBatch, mean_grad, log_std_grad);
  p.actor.Backward(mean_grad);
  ASSERT_GT(stats.clipped, 0);
  ASSERT_LT(stats.clipped, PolicyProblem::kBatch);

  ExpectActorGradientsMatchFiniteDifferences(p, log_std_grad);
}

TEST(MlpGradient, DecoupledPolicyLossIsTheWeightedSurrogateOfTheRatioToTheProximalPolicy) {
  std::mt19937_64 rng(31);
  DecoupledProblem p(rng);
  const MatD mean = p.actor.Forward(p.obs);
  // By hand: -mean(pi_prox / pi_behaviour * min(r A, clip(r) A)), r = pi / pi_prox.
  double expected = 0;
  for (int j = 0; j < PolicyProblem::kBatch; ++j) {
    const double r = std::exp(GaussianLogProb(p.action.col(j), mean.col(j), p.log_std) - p.prox_log_prob(0, j));
    const double w = std::exp(p.prox_log_prob(0, j) - p.old_log_prob(0, j));
    const double a = p.advantage(0, j);
    expected -= w * std::min(r * a, std::clamp(r, 1 - PolicyProblem::kClip, 1 + PolicyProblem::kClip) * a);
  }
  expected /= PolicyProblem::kBatch;
  EXPECT_NEAR(p.Loss(), expected, 1e-12 * std::abs(expected));
  // And the ratio is not the plain loss's: the proximal policy matters.
  EXPECT_GT(std::abs(p.Loss() - p.PolicyProblem::Loss()), 1e-3 * std::abs(expected));
}

// With the proximal policy the behaviour policy (on-policy data), the decoupled loss is the plain one, bit for bit.
template <typename Scalar>
void ExpectDecoupledAtBehaviourIsPlain(std::uint64_t seed) {
  using M = Mat<Scalar>;
  using V = Vec<Scalar>;
  std::mt19937_64 rng(seed);
  PolicyProblem p(rng);
  const M mean = p.actor.Forward(p.obs).template cast<Scalar>();
  const V log_std = p.log_std.cast<Scalar>();
  const M action = p.action.cast<Scalar>(), old_lp = p.old_log_prob.cast<Scalar>();
  const M adv = p.advantage.cast<Scalar>();
  M plain_grad(3, PolicyProblem::kBatch), decoupled_grad(3, PolicyProblem::kBatch);
  V plain_ls = V::Zero(3), decoupled_ls = V::Zero(3);
  const PolicyLossStats plain = PolicyLossAndGradient<Scalar>(mean, log_std, action, old_lp, adv, Scalar(0.2),
                                                              PolicyProblem::kBatch, plain_grad, plain_ls);
  const PolicyLossStats decoupled = DecoupledPolicyLossAndGradient<Scalar>(
      mean, log_std, action, old_lp, old_lp, adv, Scalar(0.2), PolicyProblem::kBatch, decoupled_grad, decoupled_ls);
  ASSERT_GT(plain.clipped, 0);
  EXPECT_EQ(decoupled.loss, plain.loss);
  EXPECT_EQ(decoupled.clipped, plain.clipped);
  EXPECT_TRUE((decoupled_grad.array() == plain_grad.array()).all());
  EXPECT_TRUE((decoupled_ls.array() == plain_ls.array()).all());
}

TEST(MlpGradient, DecoupledPolicyLossWithTheProximalPolicyAtTheBehaviourOneIsThePlainLoss) {
  ExpectDecoupledAtBehaviourIsPlain<double>(37);
  ExpectDecoupledAtBehaviourIsPlain<float>(41);
}

TEST(MlpGradient, PolicyLogProbsAreTheGaussianLogDensity) {
  std::mt19937_64 rng(43);
  PolicyProblem p(rng);
  const MatD mean = p.actor.Forward(p.obs);
  MatD lp(1, PolicyProblem::kBatch);
  PolicyLogProbs<double>(mean, p.log_std, p.action, lp);
  for (int j = 0; j < PolicyProblem::kBatch; ++j)
    EXPECT_NEAR(lp(0, j), GaussianLogProb(p.action.col(j), mean.col(j), p.log_std), 1e-12);
}

TEST(MlpGradient, ValueLossGradientMatchesFiniteDifferences) {
  std::mt19937_64 rng(11);
  const int n = 20;
  MlpT<double> critic({7, 128, 64, 8, 1}, n);
  critic.Initialize(rng, std::sqrt(2.0), 1.0);
  const MatD obs = Gaussian(7, n, rng);
  const MatD target = Gaussian(1, n, rng, 3.0);
  MatD value_grad(1, n);
  auto loss = [&] { return ValueLossAndGradient<double>(critic.Forward(obs), target, n, value_grad); };
  critic.ZeroGradients();
  loss();
  critic.Backward(value_grad);
  const VecD analytic = critic.gradients();
  EXPECT_LT(WorstRelativeError(critic.parameters(), analytic, loss, 5), 1e-5);
}

TEST(MlpGradient, FloatNetworkAgreesWithDoubleNetwork) {
  std::mt19937_64 rng(3);
  const int n = 32;
  MlpT<double> ref({7, 128, 64, 8, 1}, n);
  ref.Initialize(rng, std::sqrt(2.0), 1.0);
  Mlp net({7, 128, 64, 8, 1}, n);
  net.parameters() = ref.parameters().cast<float>();
  const MatD obs = Gaussian(7, n, rng);
  const MatD out_grad = Gaussian(1, n, rng);
  ref.ZeroGradients();
  net.ZeroGradients();
  const MatD ref_out = ref.Forward(obs);
  const Eigen::MatrixXf out = net.Forward(obs.cast<float>());
  ref.Backward(out_grad);
  net.Backward(out_grad.cast<float>());
  EXPECT_LT((out.cast<double>() - ref_out).cwiseAbs().maxCoeff(), 1e-4);
  const double rel = (net.gradients().cast<double>() - ref.gradients()).norm() / ref.gradients().norm();
  EXPECT_LT(rel, 1e-5);
}

TEST(MlpGradient, BlocksAccumulateToTheWholeBatchGradient) {
  std::mt19937_64 rng(5);
  MlpT<double> whole({7, 16, 3}, 8), blocks({7, 16, 3}, 4);
  whole.Initialize(rng, 1.0, 1.0);
  blocks.parameters() = whole.parameters();
  const MatD obs = Gaussian(7, 8, rng), g = Gaussian(3, 8, rng);
  whole.ZeroGradients();
  blocks.ZeroGradients();
  whole.Forward(obs);
  whole.Backward(g);
  for (int b = 0; b < 8; b += 4) {
    blocks.Forward(obs.middleCols(b, 4));
    blocks.Backward(g.middleCols(b, 4));
  }
  EXPECT_LT((whole.gradients() - blocks.gradients()).cwiseAbs().maxCoeff(), 1e-12);
}

// The dense kernels' passes against the Eigen network in double, on the learner's shapes and on odd ones whose
// rows fill no whole vector, for a single sample, a ragged block and a full leaf.
TEST(MlpPass, ForwardAndGradientsMatchTheDoubleNetwork) {
  std::mt19937_64 rng(11);
  for (const std::vector<int>& sizes : std::vector<std::vector<int>>{
           {7, 128, 64, 3}, {10, 128, 64, 8, 1}, {5, 20, 17, 2}, {33, 1, 40}}) {
    for (int n : {1, 9, 64}) {
      MlpT<double> ref(sizes, n);
      ref.Initialize(rng, std::sqrt(2.0), 1.0);
      Mlp net(sizes, 1);
      net.parameters() = ref.parameters().cast<float>();
      for (Eigen::Index i = 0; i < net.parameters().size(); ++i)  // non-zero biases too
        if (i % 7 == 0) net.parameters()[i] += 0.05f;
      ref.parameters() = net.parameters().cast<double>();
      const MatD obs = Gaussian(sizes.front(), n, rng);
      const MatD out_grad = Gaussian(sizes.back(), n, rng);
      PackedMlp packed(sizes);
      packed.Pack(net);
      MlpPass pass(sizes, 64);
      // The input 3 rows apart from column to column beyond its size: strides are honoured.
      const int stride = sizes.front() + 3;
      std::vector<float> input(static_cast<std::size_t>(stride) * n, 1e30f);
      for (int j = 0; j < n; ++j)
        for (int i = 0; i < sizes.front(); ++i) input[j * stride + i] = static_cast<float>(obs(i, j));
      const float* out = pass.Forward(packed, input.data(), stride, n);
      const MatD ref_out = ref.Forward(obs);
      double worst = 0;
      for (int j = 0; j < n; ++j)
        for (int i = 0; i < sizes.back(); ++i)
          worst = std::max(worst, std::abs(out[j * pass.output_stride() + i] - ref_out(i, j)));
      EXPECT_LT(worst, 1e-4) << "layers " << sizes.size() << ", n " << n;
      ref.ZeroGradients();
      ref.Backward(out_grad);
      std::vector<float> grads(net.parameters().size(), 1e30f);  // every entry must be written
      const Eigen::MatrixXf out_grad_f = out_grad.cast<float>();
      pass.Backward(packed, out_grad_f.data(), sizes.back(), grads.data());
      pass.ToMlpLayout(grads.data());
      const VecD got = Eigen::Map<const Eigen::VectorXf>(grads.data(), grads.size()).cast<double>();
      EXPECT_LT((got - ref.gradients()).norm() / ref.gradients().norm(), 1e-5) << "layers " << sizes.size()
                                                                               << ", n " << n;
    }
  }
}

// With the hidden-to-hidden products in bf16 (8 bits of mantissa, float sums), the passes stay within bf16's
// rounding of the double network (relative 2^-8 per product, partly cancelling over 128 of them) and differ from the
// float passes: the bf16 kernels ran.
TEST(MlpPass, Bf16HiddenLayersStayWithinBf16RoundingOfTheDoubleNetwork) {
  if constexpr (!dense::kBf16Native) GTEST_SKIP() << "this build's CPU target has no AVX-512 BF16";
  std::mt19937_64 rng(17);
  for (const std::vector<int>& sizes : std::vector<std::vector<int>>{{7, 128, 64, 3}, {7, 128, 64, 8, 1}}) {
    const int n = 64;
    MlpT<double> ref(sizes, n);
    ref.Initialize(rng, std::sqrt(2.0), 1.0);
    Mlp net(sizes, 1);
    net.parameters() = ref.parameters().cast<float>();
    ref.parameters() = net.parameters().cast<double>();
    const MatD obs = Gaussian(sizes.front(), n, rng);
    const MatD out_grad = Gaussian(sizes.back(), n, rng);
    const MatD ref_out = ref.Forward(obs);
    ref.ZeroGradients();
    ref.Backward(out_grad);
    const Eigen::MatrixXf obs_f = obs.cast<float>(), out_grad_f = out_grad.cast<float>();
    std::vector<VecD> grads;
    std::vector<MatD> outs;
    for (const Precision precision : {Precision::kFloat32, Precision::kBf16HiddenLayers}) {
      PackedMlp packed(sizes, precision);
      packed.Pack(net);
      EXPECT_EQ(packed.layers()[1].bf16, precision == Precision::kBf16HiddenLayers);
      EXPECT_FALSE(packed.layers().front().bf16 || packed.layers().back().bf16);
      MlpPass pass(sizes, n);
      const float* out = pass.Forward(packed, obs_f.data(), sizes.front(), n);
      outs.push_back(Eigen::Map<const Eigen::MatrixXf, 0, Eigen::OuterStride<>>(
                         out, sizes.back(), n, Eigen::OuterStride<>(pass.output_stride()))
                         .cast<double>());
      std::vector<float> g(net.parameters().size());
      pass.Backward(packed, out_grad_f.data(), sizes.back(), g.data());
      pass.ToMlpLayout(g.data());
      grads.push_back(Eigen::Map<const Eigen::VectorXf>(g.data(), g.size()).cast<double>());
    }
    const double out_scale = ref_out.cwiseAbs().maxCoeff();
    EXPECT_LT((outs[1] - ref_out).cwiseAbs().maxCoeff(), 2e-2 * out_scale);
    EXPECT_GT((outs[1] - outs[0]).cwiseAbs().maxCoeff(), 1e-5 * out_scale);
    EXPECT_LT((grads[1] - ref.gradients()).norm() / ref.gradients().norm(), 2e-2);
    EXPECT_GT((grads[1] - grads[0]).norm() / ref.gradients().norm(), 1e-5);
  }
}

// The yardstick of the update's rate, by hand for the paper's 7 inputs: actor 7-128-64-3 forward 9,280
// multiply-adds, as many for the weight gradients, 8,384 into the hidden layers; critic 7-128-64-8-1: 9,608, 9,608
// and 8,712; two FLOPs each.
TEST(ActorCritic, TrainingFlopsPerSampleCountsEveryPassesMultiplyAdds) {
  EXPECT_EQ(TrainingFlopsPerSample(7), 2.0 * (2 * 9280 + 8384 + 2 * 9608 + 8712));
  EXPECT_EQ(TrainingFlopsPerSample(7), 109744.0);
}

TEST(MlpPass, RefusesAnEmptyOrOversizedBlockAndABackwardWithoutForward) {
  const std::vector<int> sizes = {4, 8, 2};
  Mlp net(sizes, 1);
  PackedMlp packed(sizes);
  packed.Pack(net);
  MlpPass pass(sizes, 16);
  std::vector<float> grads(net.parameters().size()), g(2 * 16);
  EXPECT_THROW(pass.Backward(packed, g.data(), 2, grads.data()), std::logic_error);
  EXPECT_THROW(pass.Forward(packed, pass.input(), pass.input_stride(), 17), std::invalid_argument);
  EXPECT_THROW(pass.Forward(packed, pass.input(), pass.input_stride(), 0), std::invalid_argument);
  EXPECT_THROW(packed.Pack(Mlp({4, 9, 2}, 1)), std::invalid_argument);
}

// A minibatch step's gradient is the mean loss's gradient over exactly the listed columns, whatever their order:
// checked against the double network and losses on those columns, gathered by hand.
TEST(ActorCritic, MinibatchGradientIsTheGradientOverTheListedColumns) {
  std::mt19937_64 rng(13);
  const int n_obs = kPaperObservationSize, total = 700, picked = 150;  // 3 leaves of 64 and one of 22
  ActorCritic net(n_obs, -0.5f, rng, 2);
  const MatD obs = Gaussian(n_obs, total, rng), action = Gaussian(kActionSize, total, rng, 0.5);
  const MatD advantage = Gaussian(1, total, rng), target = Gaussian(1, total, rng);
  MatD old_log_prob(1, total);
  std::uniform_real_distribution<double> shift(-0.3, 0.3);
  Eigen::MatrixXf means(kActionSize, total);
  net.Means(obs.cast<float>(), means);
  for (int j = 0; j < total; ++j)
    old_log_prob(0, j) = GaussianLogProb(action.col(j), means.col(j).cast<double>().eval(),
                                         net.log_std.cast<double>().eval()) + shift(rng);
  std::vector<int> columns(total);
  std::iota(columns.begin(), columns.end(), 0);
  std::shuffle(columns.begin(), columns.end(), rng);
  columns.resize(picked);

  // The reference: the same columns gathered, in double.
  MatD o(n_obs, picked), a(kActionSize, picked), lp(1, picked), adv(1, picked), t(1, picked);
  for (int j = 0; j < picked; ++j) {
    o.col(j) = obs.col(columns[j]);
    a.col(j) = action.col(columns[j]);
    lp(0, j) = old_log_prob(0, columns[j]);
    adv(0, j) = advantage(0, columns[j]);
    t(0, j) = target(0, columns[j]);
  }
  MlpT<double> actor(net.actor.layer_sizes(), picked), critic(net.critic.layer_sizes(), picked);
  actor.parameters() = net.actor.parameters().cast<double>();
  critic.parameters() = net.critic.parameters().cast<double>();
  actor.ZeroGradients();
  critic.ZeroGradients();
  MatD mean_grad(kActionSize, picked), value_grad(1, picked);
  VecD log_std_grad = VecD::Zero(kActionSize);
  const VecD log_std = net.log_std.cast<double>();
  const PolicyLossStats p = PolicyLossAndGradient<double>(actor.Forward(o), log_std, a, lp, adv, 0.2, picked,
                                                          mean_grad, log_std_grad);
  actor.Backward(mean_grad);
  const double value_loss = ValueLossAndGradient<double>(critic.Forward(o), t, picked, value_grad);
  critic.Backward(value_grad);

  const MinibatchStats s = net.TrainMinibatch(obs.cast<float>(), action.cast<float>(), old_log_prob.cast<float>(),
                                              advantage.cast<float>(), target.cast<float>(), columns, 0.2f, 1e-4,
                                              1e-4);
  const VecD got = net.gradient().cast<double>();
  const auto relative = [](const VecD& x, const VecD& y) { return (x - y).norm() / y.norm(); };
  EXPECT_LT(relative(got.head(actor.parameters().size()), actor.gradients()), 1e-5);
  EXPECT_LT(relative(got.segment(actor.parameters().size(), critic.parameters().size()), critic.gradients()), 1e-5);
  EXPECT_LT(relative(got.tail(kActionSize), log_std_grad), 1e-5);
  EXPECT_NEAR(s.policy_loss, p.loss, 1e-5 * std::abs(p.loss) + 1e-7);
  EXPECT_NEAR(s.value_loss, value_loss, 1e-5 * value_loss);
  EXPECT_EQ(s.clipped, static_cast<int>(p.clipped));
}

// A minibatch's inputs drawn at random, with the acting log-probs of `net`'s current policy.
struct RandomMinibatch {
  RandomMinibatch(ActorCritic& net, int total, std::mt19937_64& rng)
      : obs(Gaussian(net.actor.input_size(), total, rng).cast<float>()),
        action(Gaussian(kActionSize, total, rng, 0.5).cast<float>()),
        advantage(Gaussian(1, total, rng).cast<float>()),
        target(Gaussian(1, total, rng).cast<float>()),
        means(kActionSize, total),
        old_log_prob(1, total) {
    net.Means(obs, means);
    PolicyLogProbs<float>(means, net.log_std, action, old_log_prob);
  }
  Eigen::MatrixXf obs, action, advantage, target, means, old_log_prob;
};

// The minibatch step with proximal log-probs equal to the acting ones takes the plain step, bit for bit; with
// others it takes another.
TEST(ActorCritic, DecoupledStepWithTheProximalAtTheActingLogProbsIsThePlainStep) {
  std::mt19937_64 rng(17);
  const int n_obs = kPaperObservationSize, total = 300;  // 4 leaves of 64 and one of 44
  std::mt19937_64 init_a(5), init_b(5), init_c(5);
  ActorCritic plain(n_obs, -0.5f, init_a, 2), decoupled(n_obs, -0.5f, init_b, 2), other(n_obs, -0.5f, init_c, 2);
  RandomMinibatch in(plain, total, rng);
  const auto& [obs, action, advantage, target, means, _] = in;
  Eigen::MatrixXf& old_log_prob = in.old_log_prob;
  std::uniform_real_distribution<float> shift(-0.3f, 0.3f);
  for (int j = 0; j < total; ++j) old_log_prob(0, j) += shift(rng);
  Eigen::MatrixXf prox_log_prob = old_log_prob;
  for (int j = 0; j < total; ++j) prox_log_prob(0, j) += shift(rng);
  std::vector<int> columns(total);
  std::iota(columns.begin(), columns.end(), 0);
  std::shuffle(columns.begin(), columns.end(), rng);
  const Eigen::Ref<const Eigen::MatrixXf> same(old_log_prob), prox(prox_log_prob);
  const MinibatchStats a =
      plain.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-3, 1e-3);
  const MinibatchStats b =
      decoupled.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-3, 1e-3, &same);
  const MinibatchStats c =
      other.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-3, 1e-3, &prox);
  EXPECT_EQ(a.policy_loss, b.policy_loss);
  EXPECT_EQ(a.clipped, b.clipped);
  EXPECT_TRUE((plain.gradient().array() == decoupled.gradient().array()).all());
  EXPECT_TRUE((plain.actor.parameters().array() == decoupled.actor.parameters().array()).all());
  EXPECT_NE(a.policy_loss, c.policy_loss);
  EXPECT_FALSE((plain.actor.parameters().array() == other.actor.parameters().array()).all());
}

// The early stop's KL is measured in the minibatch's own forward pass: it is the minibatch's mean KL from the old
// policy, computed in double apart; under the limit the step is the one taken without a limit, bit for bit,
// and over it no parameter moves.
TEST(ActorCritic, AKlLimitMeasuresTheMinibatchsKlAndHoldsTheStepOverIt) {
  std::mt19937_64 rng(23);
  const int n_obs = kPaperObservationSize, total = 300;
  std::mt19937_64 init_a(9), init_b(9), init_c(9);
  ActorCritic free(n_obs, -0.5f, init_a, 2), limited(n_obs, -0.5f, init_b, 2), held(n_obs, -0.5f, init_c, 2);
  const RandomMinibatch in(free, total, rng);
  const auto& [obs, action, advantage, target, means, old_log_prob] = in;
  // An old policy some way from the current one.
  const Eigen::MatrixXf old_mean = means + Gaussian(kActionSize, total, rng, 0.2).cast<float>();
  const Eigen::Vector3f old_log_std = free.log_std + Eigen::Vector3f(0.1f, -0.05f, 0.02f);
  std::vector<int> columns(200);  // a minibatch of 200 of the 300
  std::vector<int> all(total);
  std::iota(all.begin(), all.end(), 0);
  std::shuffle(all.begin(), all.end(), rng);
  std::copy(all.begin(), all.begin() + 200, columns.begin());
  double expected_kl = 0;
  for (int c : columns)
    expected_kl += GaussianKl(old_mean.col(c).cast<double>(), old_log_std.cast<double>(),
                              means.col(c).cast<double>(), free.log_std.cast<double>());
  expected_kl /= static_cast<double>(columns.size());
  ASSERT_GT(expected_kl, 1e-3);

  const Eigen::Ref<const Eigen::MatrixXf> old_means(old_mean);
  const Eigen::VectorXf before = held.actor.parameters();
  const Eigen::VectorXf log_std_before = held.log_std;
  const MinibatchStats a =
      free.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-3, 1e-3);
  const KlLimit loose{.old_mean = &old_means, .old_log_std = old_log_std, .limit = 10 * expected_kl};
  const MinibatchStats b =
      limited.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-3, 1e-3, nullptr, &loose);
  const KlLimit tight{.old_mean = &old_means, .old_log_std = old_log_std, .limit = expected_kl / 2};
  const MinibatchStats c =
      held.TrainMinibatch(obs, action, old_log_prob, advantage, target, columns, 0.2f, 1e-3, 1e-3, nullptr, &tight);

  EXPECT_FALSE(b.held);
  EXPECT_NEAR(b.kl, expected_kl, 1e-5 * expected_kl);
  EXPECT_EQ(a.policy_loss, b.policy_loss);
  EXPECT_TRUE((free.actor.parameters().array() == limited.actor.parameters().array()).all());
  EXPECT_TRUE((free.critic.parameters().array() == limited.critic.parameters().array()).all());
  EXPECT_FALSE((free.actor.parameters().array() == before.array()).all());
  EXPECT_TRUE(c.held);
  EXPECT_EQ(c.kl, b.kl);
  EXPECT_TRUE((held.actor.parameters().array() == before.array()).all());
  EXPECT_TRUE((held.log_std.array() == log_std_before.array()).all());
  EXPECT_EQ(held.actor_adam.step(), 0u);
}

TEST(Mlp, ForwardRejectsABatchLargerThanItsBuffers) {
  Mlp net({7, 4, 3}, 2);
  EXPECT_THROW(net.Forward(Eigen::MatrixXf::Zero(7, 3)), std::invalid_argument);
  EXPECT_THROW(net.Forward(Eigen::MatrixXf::Zero(6, 1)), std::invalid_argument);
}

TEST(Mlp, OrthogonalInitializationHasOrthonormalRowsOrColumnsScaledByTheGain) {
  std::mt19937_64 rng(1);
  MlpT<double> net({7, 128, 3}, 1);
  net.Initialize(rng, 2.0, 0.5);
  const MatD w0 = net.Weight(0);  // 128 x 7: orthogonal columns
  EXPECT_LT((w0.transpose() * w0 - 4.0 * MatD::Identity(7, 7)).cwiseAbs().maxCoeff(), 1e-9);
  const MatD w1 = net.Weight(1);  // 3 x 128: orthogonal rows
  EXPECT_LT((w1 * w1.transpose() - 0.25 * MatD::Identity(3, 3)).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_EQ(net.Bias(0).norm(), 0.0);
}

TEST(Adam, TwoStepsMatchTheFormulaByHand) {
  Eigen::VectorXf p(2), g1(2), g2(2);
  p << 1.0f, -2.0f;
  g1 << 0.5f, -0.1f;
  g2 << -0.2f, 0.3f;
  Adam adam(2);
  adam.Step(p, g1, 0.1);
  adam.Step(p, g2, 0.1);
  for (int i = 0; i < 2; ++i) {
    double x = i == 0 ? 1.0 : -2.0, m = 0, v = 0;
    const double grads[2] = {g1[i], g2[i]};
    for (int t = 1; t <= 2; ++t) {
      m = 0.9 * m + 0.1 * grads[t - 1];
      v = 0.999 * v + 0.001 * grads[t - 1] * grads[t - 1];
      const double m_hat = m / (1 - std::pow(0.9, t)), v_hat = v / (1 - std::pow(0.999, t));
      x -= 0.1 * m_hat / (std::sqrt(v_hat) + 1e-8);
    }
    EXPECT_NEAR(p[i], x, 1e-6) << "component " << i;
  }
  EXPECT_EQ(adam.step(), 2u);
  // The first step moves every coordinate by lr against the gradient's sign, whatever its size.
  Eigen::VectorXf q = Eigen::VectorXf::Zero(2);
  Adam fresh(2);
  fresh.Step(q, g1, 0.1);
  EXPECT_NEAR(q[0], -0.1f, 1e-6);
  EXPECT_NEAR(q[1], 0.1f, 1e-6);
}

TEST(Adam, ConvergesOnAnIllConditionedQuadratic) {
  Eigen::VectorXf a(3), c(3), p = Eigen::VectorXf::Zero(3);
  a << 100.0f, 1.0f, 0.01f;  // curvatures over four decades
  c << 1.0f, -2.0f, 0.5f;
  Adam adam(3);
  for (int k = 0; k < 5000; ++k) {
    const Eigen::VectorXf grad = a.cwiseProduct(p - c);
    adam.Step(p, grad, k < 4000 ? 0.01 : 0.001);
  }
  EXPECT_LT((p - c).cwiseAbs().maxCoeff(), 1e-2);
}

TEST(Adam, RestoreRejectsMomentsOfTheWrongSize) {
  Adam adam(3);
  EXPECT_FALSE(adam.Restore(Eigen::VectorXf::Zero(2), Eigen::VectorXf::Zero(3), 5));
  EXPECT_EQ(adam.step(), 0u);
  EXPECT_TRUE(adam.Restore(Eigen::VectorXf::Ones(3), Eigen::VectorXf::Ones(3), 5));
  EXPECT_EQ(adam.step(), 5u);
}

}  // namespace
}  // namespace zerog::learner
