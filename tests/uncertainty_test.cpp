#include "common/uncertainty.h"

#include <gtest/gtest.h>

#include <array>
#include <cmath>

#include "common/config.h"
#include "common/sysid/excitation.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

TEST(Uncertainty, SameSeedSameEpisodeDifferentSeedDifferentEpisode) {
  const auto config = testing::PaperConfig();
  const auto a = SampleConditions(config, 42, true), b = SampleConditions(config, 42, true);
  const auto c = SampleConditions(config, 43, true);
  EXPECT_EQ(a.initial, b.initial);
  EXPECT_EQ(a.truth.mass_kg, b.truth.mass_kg);
  EXPECT_NE(a.initial, c.initial);
}

TEST(Uncertainty, EpisodeSeedsDifferAcrossWorkersAndEpisodes) {
  EXPECT_NE(EpisodeSeed(1, 0, 0), EpisodeSeed(1, 1, 0));
  EXPECT_NE(EpisodeSeed(1, 0, 0), EpisodeSeed(1, 0, 1));
  EXPECT_NE(EpisodeSeed(1, 0, 1), EpisodeSeed(1, 1, 0));
  EXPECT_EQ(EpisodeSeed(5, 2, 9), EpisodeSeed(5, 2, 9));
}

TEST(Uncertainty, DrawsStayInsideTheConfiguredRanges) {
  const auto config = testing::PaperConfig();
  const auto& u = config.uncertainty();
  const double g_tilt = kGravityMps2 * std::sin(DegToRad(u.tilt().max_deg()));
  bool some_push = false, some_tilt = false;
  for (std::uint64_t seed = 0; seed < 500; ++seed) {
    const auto c = SampleConditions(config, seed, true);
    ASSERT_LE(std::abs(c.initial[kX]), u.initial().max_position_m());
    ASSERT_LE(std::abs(c.initial[kTheta]), DegToRad(u.initial().max_attitude_deg()));
    ASSERT_LE(std::abs(c.initial[kOmega]), DegToRad(u.initial().max_rate_degps()));
    ASSERT_LE(c.truth.tilt_accel_mps2.norm(), g_tilt + 1e-12);
    ASSERT_LE(std::abs(c.truth.mass_kg / config.platform().mass_kg() - 1), u.model_error().mass_frac() + 1e-12);
    ASSERT_LE(c.pushes.size(), u.pushes().max_count());
    for (const Push& p : c.pushes) {
      ASSERT_GE(p.time_s, u.pushes().earliest_s());
      ASSERT_LE(p.time_s, u.pushes().latest_s());
      ASSERT_LE(p.dv_mps.norm(), u.pushes().max_dv_mps() + 1e-12);
    }
    for (double s : c.truth.force_scale) {
      ASSERT_GE(s, u.nozzles().min_force_scale());
      ASSERT_LE(s, u.nozzles().max_force_scale());
    }
    some_push |= !c.pushes.empty();
    some_tilt |= c.truth.tilt_accel_mps2.norm() > 0.5 * g_tilt;
    EXPECT_DOUBLE_EQ(c.time_limit_s, config.success().train_time_limit_s());
  }
  EXPECT_TRUE(some_push);
  EXPECT_TRUE(some_tilt);
}

TEST(Uncertainty, EachSourceCanBeSwitchedOff) {
  const auto config = testing::NominalConfig();
  for (std::uint64_t seed = 0; seed < 50; ++seed) {
    const auto c = SampleConditions(config, seed, false);
    EXPECT_EQ(c.truth.tilt_accel_mps2.norm(), 0.0);
    EXPECT_TRUE(c.pushes.empty());
    EXPECT_EQ(c.truth.mass_kg, config.platform().mass_kg());
    EXPECT_EQ(c.truth.force_scale[3], 1.0);
    EXPECT_EQ(c.truth.failed_nozzle, -1);
    EXPECT_EQ(c.position_noise_m, 0.0);
    EXPECT_DOUBLE_EQ(c.time_limit_s, config.success().test_time_limit_s());
  }
}

TEST(Uncertainty, FailedNozzleIsDrawnWithItsProbability) {
  auto config = testing::PaperConfig();
  auto* nozzles = config.mutable_uncertainty()->mutable_nozzles();
  // Over 4,000 episodes at p = 0.3: 1,200 failures, binomial sd 29; the seeds are fixed, so the count is too, and
  // 5 sd only says that the draw is the configured probability, not a fluke of these seeds.
  nozzles->set_failed_probability(0.3);
  const int episodes = 4000;
  int failed = 0;
  std::array<int, kNozzleCount> per_nozzle{};
  for (int seed = 0; seed < episodes; ++seed) {
    const int n = SampleConditions(config, seed, true).truth.failed_nozzle;
    ASSERT_GE(n, -1);
    ASSERT_LT(n, kNozzleCount);
    if (n >= 0) ++failed, ++per_nozzle[n];
  }
  const double sd = std::sqrt(episodes * 0.3 * 0.7);
  EXPECT_NEAR(failed, 0.3 * episodes, 5 * sd);
  for (int i = 0; i < kNozzleCount; ++i) EXPECT_GT(per_nozzle[i], 0) << "nozzle " << i << " never fails";
  nozzles->set_failed_probability(1.0);
  for (int seed = 0; seed < 100; ++seed) EXPECT_GE(SampleConditions(config, seed, true).truth.failed_nozzle, 0);
  nozzles->set_failed_probability(0.0);
  for (int seed = 0; seed < 100; ++seed) EXPECT_EQ(SampleConditions(config, seed, true).truth.failed_nozzle, -1);
}

TEST(Uncertainty, PaperDisturbanceHasFourPushesTheSecondMostlyRotational) {
  const auto config = testing::PaperConfig();
  const auto c = PaperDisturbanceScenario(config);
  ASSERT_EQ(c.pushes.size(), 4u);
  EXPECT_FALSE(c.end_on_success);
  EXPECT_DOUBLE_EQ(c.time_limit_s, 100.0);
  // "mostly rotational": the rim speed of the spin exceeds the translational kick
  const double r = config.platform().radius_m();
  EXPECT_GT(std::abs(c.pushes[1].dw_radps) * r, c.pushes[1].dv_mps.norm());
  for (int i : {0, 2, 3}) EXPECT_LT(std::abs(c.pushes[i].dw_radps) * r, c.pushes[i].dv_mps.norm());
  for (int i = 1; i < 4; ++i) EXPECT_GT(c.pushes[i].time_s, c.pushes[i - 1].time_s);
}

TEST(Uncertainty, UnknownScenarioIsAnError) {
  const auto config = testing::PaperConfig();
  EXPECT_THROW(ScenarioByName("moon-landing", config, 1), std::invalid_argument);
}

// The paper's configs fly ideal valves; with valve_timing on, each nozzle draws its own delays in the range, and
// every other quantity of the episode is drawn exactly as without (the delays come last).
TEST(Uncertainty, ValveDelaysAreOffByDefaultAndDrawnPerNozzleInTheirRange) {
  const auto paper = testing::PaperConfig();
  auto timed = paper;
  auto* v = timed.mutable_uncertainty()->mutable_valve_timing();
  v->set_enabled(true);
  v->set_min_open_delay_ms(2);
  v->set_max_open_delay_ms(6);
  v->set_min_close_delay_ms(1);
  v->set_max_close_delay_ms(4);
  Status status = ValidateConfig(timed);
  ASSERT_TRUE(status.ok()) << status.message();
  for (std::uint64_t seed = 0; seed < 30; ++seed) {
    const auto a = SampleConditions(paper, seed, true), b = SampleConditions(timed, seed, true);
    EXPECT_FALSE(a.truth.HasValveDelays());
    EXPECT_EQ(a.initial, b.initial);
    EXPECT_EQ(a.truth.mass_kg, b.truth.mass_kg);
    EXPECT_EQ(a.truth.tilt_accel_mps2, b.truth.tilt_accel_mps2);
    EXPECT_EQ(a.truth.force_scale, b.truth.force_scale);
    EXPECT_EQ(a.noise_seed, b.noise_seed);
    for (int i = 0; i < kNozzleCount; ++i) {
      EXPECT_GE(b.truth.open_delay_s[i], 0.002);
      EXPECT_LE(b.truth.open_delay_s[i], 0.006);
      EXPECT_GE(b.truth.close_delay_s[i], 0.001);
      EXPECT_LE(b.truth.close_delay_s[i], 0.004);
    }
    EXPECT_NE(b.truth.open_delay_s[0], b.truth.open_delay_s[1]);
  }
  v->set_max_close_delay_ms(0.5);
  status = ValidateConfig(timed);
  EXPECT_FALSE(status.ok());
  EXPECT_EQ(status.message(),
            "uncertainty.valve_timing.max_close_delay_ms: 0.5: expected a value in [min_close_delay_ms (1), 100]");
  v->set_max_close_delay_ms(4);
  v->set_min_open_delay_ms(-1);
  status = ValidateConfig(timed);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("uncertainty.valve_timing.min_open_delay_ms: -1"), std::string::npos)
      << status.message();
}

}  // namespace
}  // namespace zerog
