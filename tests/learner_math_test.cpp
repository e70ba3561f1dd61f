// Advantages, Gaussian policy math, observation normalization and the adaptive KL schedule.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "learner/gae.h"
#include "learner/gaussian.h"
#include "learner/kl_schedule.h"
#include "learner/normalizer.h"
#include "common/observation.h"

namespace zerog::learner {
namespace {

std::vector<float> Gae(const std::vector<float>& r, const std::vector<float>& v, float bootstrap, double gamma,
                       double lambda) {
  std::vector<float> a(r.size());
  ComputeGae(r, v, bootstrap, gamma, lambda, a);
  return a;
}

TEST(Gae, LambdaOneGivesDiscountedReturnsMinusValues) {
  // Returns by hand, gamma 0.9: G2 = 3, G1 = 2 + 0.9 * 3 = 4.7, G0 = 1 + 0.9 * 4.7 = 5.23.
  const auto a = Gae({1, 2, 3}, {0.5f, 1.0f, 1.5f}, 0.0f, 0.9, 1.0);
  EXPECT_NEAR(a[0], 5.23 - 0.5, 1e-6);
  EXPECT_NEAR(a[1], 4.7 - 1.0, 1e-6);
  EXPECT_NEAR(a[2], 3.0 - 1.5, 1e-6);
}

TEST(Gae, TruncatedEpisodeBootstrapsTheFinalValue) {
  // With V(s_3) = 2: G2 = 3 + 0.9 * 2 = 4.8, G1 = 2 + 0.9 * 4.8 = 6.32, G0 = 1 + 0.9 * 6.32 = 6.688.
  const auto a = Gae({1, 2, 3}, {0.5f, 1.0f, 1.5f}, 2.0f, 0.9, 1.0);
  EXPECT_NEAR(a[0], 6.688 - 0.5, 1e-5);
  EXPECT_NEAR(a[1], 6.32 - 1.0, 1e-5);
  EXPECT_NEAR(a[2], 4.8 - 1.5, 1e-5);
}

TEST(Gae, LambdaZeroGivesOneStepTemporalDifferences) {
  const auto a = Gae({1, 2, 3}, {0.5f, 1.0f, 1.5f}, 0.0f, 0.9, 0.0);
  EXPECT_NEAR(a[0], 1 + 0.9 * 1.0 - 0.5, 1e-6);
  EXPECT_NEAR(a[1], 2 + 0.9 * 1.5 - 1.0, 1e-6);
  EXPECT_NEAR(a[2], 3 - 1.5, 1e-6);
}

TEST(Gae, IntermediateLambdaIsTheDiscountedSumOfTemporalDifferences) {
  const std::vector<float> r = {0.3f, -1.0f, 2.0f, 0.5f}, v = {0.1f, 0.4f, -0.2f, 0.7f};
  const float bootstrap = 0.9f;
  const double gamma = 0.98, lambda = 0.95;
  const auto a = Gae(r, v, bootstrap, gamma, lambda);
  for (std::size_t t = 0; t < r.size(); ++t) {
    double expected = 0;
    for (std::size_t k = t; k < r.size(); ++k) {
      const double next = k + 1 < r.size() ? v[k + 1] : bootstrap;
      expected += std::pow(gamma * lambda, static_cast<double>(k - t)) * (r[k] + gamma * next - v[k]);
    }
    EXPECT_NEAR(a[t], expected, 1e-5) << "step " << t;
  }
}

TEST(GaussianKl, IsZeroForIdenticalPolicies) {
  Eigen::Vector3d m(0.3, -1.2, 2.0), s(-0.5, 0.2, -2.0);
  EXPECT_EQ(GaussianKl(m, s, m, s), 0.0);
}

TEST(GaussianKl, MatchesTheClosedFormForKnownGaussians) {
  // Per dimension: N(0, 1) || N(1, 2^2) = log 2 + (1 + 1) / 8 - 1/2; equal dims give 0;
  // N(-1, 2^2) || N(1, 1) = -log 2 + (4 + 4) / 2 - 1/2. The sum is 3.25.
  Eigen::Vector3d mp(0, 0.5, -1), sp(0, std::log(0.5), std::log(2.0));
  Eigen::Vector3d mq(1, 0.5, 1), sq(std::log(2.0), std::log(0.5), 0);
  EXPECT_NEAR(GaussianKl(mp, sp, mq, sq), 3.25, 1e-12);
  EXPECT_GT(GaussianKl(mq, sq, mp, sp), 0.0);
  EXPECT_NE(GaussianKl(mq, sq, mp, sp), GaussianKl(mp, sp, mq, sq));  // KL is not symmetric
}

TEST(GaussianKl, AgreesWithAMonteCarloEstimateFromLogProbs) {
  const Eigen::Vector3d mp(0.2, -0.1, 0.4), sp(-0.3, -0.6, 0.1), mq(0.0, 0.2, 0.3), sq(-0.5, -0.4, 0.0);
  std::mt19937_64 rng(2);
  std::normal_distribution<double> n(0, 1);
  double sum = 0;
  const int samples = 200000;
  for (int k = 0; k < samples; ++k) {
    Eigen::Vector3d a;
    for (int i = 0; i < 3; ++i) a[i] = mp[i] + std::exp(sp[i]) * n(rng);
    sum += GaussianLogProb(a, mp, sp) - GaussianLogProb(a, mq, sq);
  }
  EXPECT_NEAR(sum / samples, GaussianKl(mp, sp, mq, sq), 0.01);
}

TEST(GaussianLogProb, MatchesTheUnivariateDensity) {
  Eigen::Matrix<double, 1, 1> a(1.5), m(0.5), s(std::log(2.0));
  const double expected = std::log(std::exp(-0.5 * 0.25) / (2.0 * std::sqrt(2 * std::numbers::pi)));
  EXPECT_NEAR(GaussianLogProb(a, m, s), expected, 1e-12);
  EXPECT_NEAR(GaussianEntropy(Eigen::Matrix<double, 1, 1>(0.0)), 0.5 * std::log(2 * std::numbers::pi * std::numbers::e),
              1e-12);
}

TEST(Observation, IsBuiltFromTheStateWithThetaAsCosSin) {
  Eigen::Matrix<double, 6, 1> s;
  s << 0.5, -0.25, 0.1, -0.2, std::numbers::pi / 2, 0.3;
  const Observation o = FromState(s);
  EXPECT_FLOAT_EQ(o[0], 0.5f);
  EXPECT_FLOAT_EQ(o[1], -0.25f);
  EXPECT_FLOAT_EQ(o[2], 0.1f);
  EXPECT_FLOAT_EQ(o[3], -0.2f);
  EXPECT_NEAR(o[4], 0.0f, 1e-7);
  EXPECT_FLOAT_EQ(o[5], 1.0f);
  EXPECT_FLOAT_EQ(o[6], 0.3f);
  EXPECT_EQ(kObservationNames[4], "cos_theta");
  EXPECT_EQ(kObservationNames[5], "sin_theta");
  EXPECT_EQ(Observe(pb::PAPER_STATE, s, Disturbance(1, 2, 3)), o);  // the paper's ignores the disturbance
}

// The disturbance comes in the body frame: at theta = 90 deg a lab force along +x is along -y of the body.
TEST(Observation, AddsTheDisturbanceInTheBodyFrame) {
  State s;
  s << 0.5, -0.25, 0.1, -0.2, std::numbers::pi / 2, 0.3;
  const Observation o = Observe(pb::STATE_AND_DISTURBANCE, s, Disturbance(0.2, 0.0, -0.05));
  ASSERT_EQ(o.size(), 10);
  EXPECT_EQ(o.head(7), FromState(s));
  EXPECT_NEAR(o[7], 0.0f, 1e-7);
  EXPECT_FLOAT_EQ(o[8], -0.2f);
  EXPECT_FLOAT_EQ(o[9], -0.05f);
  s[kTheta] = 0.7;
  const Observation p = Observe(pb::STATE_AND_DISTURBANCE, s, Disturbance(0.3, -0.1, 0));
  EXPECT_NEAR(std::hypot(p[7], p[8]), std::hypot(0.3, 0.1), 1e-6);  // a rotation keeps the magnitude
  EXPECT_NEAR(std::cos(0.7) * p[7] - std::sin(0.7) * p[8], 0.3, 1e-6);  // and rotating back gives the lab force
  EXPECT_EQ(ObservationNames(pb::STATE_AND_DISTURBANCE).back(), "disturbance_m");
  EXPECT_EQ(ObservationSize(pb::OBSERVATION_UNSPECIFIED), 7);
}

TEST(RunningNormalizer, MergedBatchesGiveTheStatisticsOfAllData) {
  std::mt19937_64 rng(4);
  std::normal_distribution<float> n(0, 1);
  Eigen::MatrixXf data(7, 3000);
  for (int j = 0; j < data.cols(); ++j)
    for (int i = 0; i < 7; ++i) data(i, j) = 3.0f + (i + 1) * n(rng);
  RunningNormalizer norm;
  norm.Update(data.leftCols(1000));
  norm.Update(data.middleCols(1000, 1500));
  norm.Update(data.rightCols(500));
  const Eigen::VectorXd mean = data.cast<double>().rowwise().mean();
  const Eigen::VectorXd std =
      ((data.cast<double>().colwise() - mean).array().square().rowwise().mean()).sqrt().matrix();
  for (int i : {0, 1, 2, 3, 6}) {
    EXPECT_NEAR(norm.mean()[i], mean[i], 1e-5) << i;
    EXPECT_NEAR(norm.std()[i], std[i], 1e-5) << i;
  }
  EXPECT_EQ(norm.count(), 3000);
}

TEST(RunningNormalizer, LeavesCosAndSinUnscaledAndClipsAtTen) {
  Eigen::MatrixXf data = Eigen::MatrixXf::Random(7, 100) * 0.01f;
  data.row(4).array() += 0.9f;  // a cos theta with a clear nonzero mean
  RunningNormalizer norm;
  norm.Update(data);
  EXPECT_EQ(norm.mean()[4], 0.0f);
  EXPECT_EQ(norm.std()[4], 1.0f);
  EXPECT_EQ(norm.mean()[5], 0.0f);
  Observation raw = data.col(0);
  raw[0] = 1e3f;  // far outside the data, on both sides
  raw[1] = -1e3f;
  const Observation z = norm.Normalize(raw);
  EXPECT_EQ(z[0], 10.0f);
  EXPECT_EQ(z[1], -10.0f);
  EXPECT_FLOAT_EQ(z[4], raw[4]);
}

TEST(RunningNormalizer, IsTheIdentityBeforeAnyData) {
  RunningNormalizer norm;
  Observation raw(kPaperObservationSize);
  raw << 1, 2, 3, 4, 0.5f, -0.5f, 7;
  EXPECT_EQ(norm.Normalize(raw), raw);
}

pb::PpoParams ScheduleParams() {
  pb::PpoParams p;
  p.set_kl_target(0.01);
  p.set_kl_adapt_factor(1.5);
  p.set_lr_initial(1e-3);
  p.set_lr_min(1e-4);
  p.set_lr_max(3e-3);
  p.set_clip_initial(0.2);
  p.set_clip_min(0.05);
  p.set_clip_max(0.3);
  return p;
}

TEST(KlAdaptiveSchedule, ShrinksLearningRateAndClipWhenKlOvershoots) {
  KlAdaptiveSchedule s(ScheduleParams());
  EXPECT_EQ(s.Adapt(0.05), KlAdaptiveSchedule::Change::kShrunk);  // > 2 * 0.01
  EXPECT_NEAR(s.learning_rate(), 1e-3 / 1.5, 1e-15);
  EXPECT_NEAR(s.clip(), 0.2 / 1.5, 1e-15);
  for (int k = 0; k < 20; ++k) s.Adapt(1.0);
  EXPECT_EQ(s.learning_rate(), 1e-4);  // clamped to the bounds
  EXPECT_EQ(s.clip(), 0.05);
}

TEST(KlAdaptiveSchedule, GrowsLearningRateAndClipWhenKlUndershoots) {
  KlAdaptiveSchedule s(ScheduleParams());
  EXPECT_EQ(s.Adapt(0.001), KlAdaptiveSchedule::Change::kGrown);  // < 0.01 / 2
  EXPECT_NEAR(s.learning_rate(), 1.5e-3, 1e-15);
  EXPECT_NEAR(s.clip(), 0.3, 1e-15);
  for (int k = 0; k < 20; ++k) s.Adapt(0.0);
  EXPECT_EQ(s.learning_rate(), 3e-3);
  EXPECT_EQ(s.clip(), 0.3);
}

TEST(KlAdaptiveSchedule, KeepsLearningRateAndClipInsideTheBand) {
  KlAdaptiveSchedule s(ScheduleParams());
  for (double kl : {0.005, 0.01, 0.02}) EXPECT_EQ(s.Adapt(kl), KlAdaptiveSchedule::Change::kNone) << kl;
  EXPECT_EQ(s.learning_rate(), 1e-3);
  EXPECT_EQ(s.clip(), 0.2);
}

}  // namespace
}  // namespace zerog::learner
