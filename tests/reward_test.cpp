#include "common/reward.h"

#include <gtest/gtest.h>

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
    const double weight = config.reward().derivative_weight(i / 2);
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
