#include "common/reward.h"

#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <utility>

#include "tests/test_util.h"

namespace zerog {
namespace {

TEST(Reward, PerfectTrackingAtTheTargetEarnsBothFullBonusesHalfEach) {
  const auto config = testing::PaperConfig();
  const Reward reward(config);
  State d;
  d << 0.1, 0.2, 0.3, 0.4, 0.5, 0.6;
  const RewardTerms t = reward.Evaluate(d, d, Action::Zero(), 0.0, 0.0, 0.0);
  const double scale = config.reward().scale();
  EXPECT_DOUBLE_EQ(t.derivative, 0.0);
  EXPECT_DOUBLE_EQ(t.action, 0.0);
  // 1 / (1 + e^0) = 1/2
  EXPECT_DOUBLE_EQ(t.attitude_bonus, scale * config.reward().attitude_bonus() / 2);
  EXPECT_DOUBLE_EQ(t.position_bonus, scale * config.reward().position_bonus() / 2);
  EXPECT_DOUBLE_EQ(t.total, t.attitude_bonus + t.position_bonus);
}

TEST(Reward, DerivativeErrorIsWeightedBlockwiseInScaledUnits) {
  const auto config = testing::PaperConfig();
  const Reward reward(config);
  const auto& m = config.mpc();
  const double scale = config.reward().scale();
  for (int i = 0; i < 6; ++i) {
    State e = State::Zero();
    e[i] = 0.01;
    const double unit[] = {m.position_scale_m(), m.position_scale_m(), m.velocity_scale_mps(),
                           m.velocity_scale_mps(), DegToRad(m.attitude_scale_deg()), DegToRad(m.rate_scale_degps())};
    const double weight = std::array{1.0, 10.0, 5.0}[i / 2];  // Table I: M = diag(1, 10, 5), per block
    const RewardTerms t = reward.Evaluate(e, State::Zero(), Action::Zero(), 0, 1, 1);
    EXPECT_NEAR(t.derivative, -scale * weight * std::pow(0.01 / unit[i], 2), 1e-15) << i;
  }
}

TEST(Reward, SiUnitsUseTheRawDerivative) {
  auto config = testing::PaperConfig();
  config.mutable_reward()->set_error_units(pb::RewardParams::SI);
  config.mutable_reward()->set_scale(1.0);
  const Reward reward(config);
  State e = State::Zero();
  e[kVx] = 0.5;
  EXPECT_DOUBLE_EQ(reward.Evaluate(e, State::Zero(), Action::Zero(), 0, 1, 1).derivative, -10 * 0.25);
}

TEST(Reward, PpoOnlyIgnoresTheMpcReference) {
  auto config = testing::PaperConfig();
  config.mutable_reward()->set_reference(pb::RewardParams::ZERO);
  const Reward reward(config);
  State ref = State::Constant(3.0), realized = State::Zero();
  EXPECT_FALSE(reward.uses_mpc());
  EXPECT_DOUBLE_EQ(reward.Evaluate(ref, realized, Action::Zero(), 0, 1, 1).derivative, 0.0);
  realized[kVx] = 0.1;
  EXPECT_LT(reward.Evaluate(ref, realized, Action::Zero(), 0, 1, 1).derivative, 0.0);
}

TEST(Reward, ActionCostIsQuadraticWithP) {
  const auto config = testing::PaperConfig();
  const Reward reward(config);
  const RewardTerms t = reward.Evaluate(State::Zero(), State::Zero(), Action(1, -0.5, 0.2), 0, 1, 1);
  EXPECT_NEAR(t.action, -config.reward().scale() * 10 * (1 + 0.25 + 0.04), 1e-15);
}

TEST(Reward, BonusNarrowsAsTheEpisodeGoesOn) {
  const auto config = testing::PaperConfig();
  const Reward reward(config);
  const auto early = reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), 1.0, 0.1, 0.1);
  const auto late = reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), 50.0, 0.1, 0.1);
  EXPECT_GT(early.position_bonus, late.position_bonus);
  EXPECT_GT(early.attitude_bonus, late.attitude_bonus);
  // closer is better at any time
  const auto closer = reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), 50.0, 0.01, 0.01);
  EXPECT_GT(closer.position_bonus, late.position_bonus);
}

// Eq. (10)'s bonus terms written out: Psi / (1 + e^{k(t) e}) with Table I's Psi_1 = 100 (attitude error delta,
// rad) and Psi_2 = 10 (position error sigma, m), and k(t) = 10 + 1.5 t (paper.pbtxt's reading of "monotonically
// increasing"), each times the reward scale.
TEST(Reward, BonusesAreTheLogisticOfEq10WithKOfTEqualTo10Plus1Point5T) {
  const auto config = testing::PaperConfig();
  const Reward reward(config);
  const double scale = config.reward().scale();
  for (const double t : {0.0, 2.0, 10.0, 40.0}) {
    const double k = 10 + 1.5 * t;
    for (const auto& [sigma, delta] : {std::pair{0.0, 0.0}, {0.01, 0.07}, {0.05, 0.02}, {0.3, 0.5}}) {
      const RewardTerms r = reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), t, sigma, delta);
      EXPECT_NEAR(r.attitude_bonus, scale * 100 / (1 + std::exp(k * delta)), 1e-14) << t << " " << delta;
      EXPECT_NEAR(r.position_bonus, scale * 10 / (1 + std::exp(k * sigma)), 1e-14) << t << " " << sigma;
    }
    // k(t) back from the bonus: ln(Psi scale / b - 1) / e.
    const double e = 0.04;
    const RewardTerms r = reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), t, e, e);
    EXPECT_NEAR(std::log(scale * 100 / r.attitude_bonus - 1) / e, k, 1e-9) << t;
    EXPECT_NEAR(std::log(scale * 10 / r.position_bonus - 1) / e, k, 1e-9) << t;
  }
  // An error's sign does not matter (delta and sigma are magnitudes).
  EXPECT_EQ(reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), 3, 0.02, -0.1).attitude_bonus,
            reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), 3, 0.02, 0.1).attitude_bonus);
}

// The whole of eq. (10) for one step, each term by hand: the derivative error in the MPC's scaled units.
TEST(Reward, TotalIsTheSumOfTheFourTermsOfEq10) {
  const auto config = testing::PaperConfig();
  const auto& m = config.mpc();
  const Reward reward(config);
  State ref, realized;
  ref << 0.02, -0.01, 0.003, 0.001, 0.01, -0.02;
  realized << 0.01, 0.0, 0.001, 0.002, 0.0, 0.01;
  const Action a(0.3, -0.2, 0.1);
  const double t = 12, sigma = 0.04, delta = 0.03;
  const double unit[] = {m.position_scale_m(), m.position_scale_m(), m.velocity_scale_mps(),
                         m.velocity_scale_mps(), DegToRad(m.attitude_scale_deg()), DegToRad(m.rate_scale_degps())};
  const double weight[] = {1, 1, 10, 10, 5, 5};
  double derivative = 0;
  for (int i = 0; i < 6; ++i) derivative += weight[i] * std::pow((ref[i] - realized[i]) / unit[i], 2);
  const double action = 10 * (0.09 + 0.04 + 0.01);
  const double k = 10 + 1.5 * t;
  const double expected = config.reward().scale() * (-derivative - action + 100 / (1 + std::exp(k * delta)) +
                                                     10 / (1 + std::exp(k * sigma)));
  const RewardTerms r = reward.Evaluate(ref, realized, a, t, sigma, delta);
  EXPECT_NEAR(r.total, expected, 1e-12 * std::abs(expected));
  EXPECT_NEAR(r.derivative, -config.reward().scale() * derivative, 1e-12 * derivative);
}

TEST(Reward, HugeErrorsGiveZeroBonusNotNaN) {
  const auto config = testing::PaperConfig();
  const Reward reward(config);
  const auto t = reward.Evaluate(State::Zero(), State::Zero(), Action::Zero(), 1e6, 1e9, 1e9);
  EXPECT_EQ(t.position_bonus, 0.0);
  EXPECT_EQ(t.attitude_bonus, 0.0);
  EXPECT_TRUE(std::isfinite(t.total));
}

}  // namespace
}  // namespace zerog
