#include "common/episode.h"

#include <gtest/gtest.h>

#include "common/trajectory_csv.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

using testing::NominalConfig;

TEST(IsStabilized, AppliesEveryCriterion) {
  const auto c = testing::PaperConfig().success();
  State s = State::Zero();
  EXPECT_TRUE(IsStabilized(s, c));
  s[kX] = 0.049;
  EXPECT_TRUE(IsStabilized(s, c));
  s[kY] = 0.01;  // |r| = 0.050 > 0.05
  EXPECT_FALSE(IsStabilized(s, c));
  s = State::Zero();
  s[kVx] = 0.11;
  EXPECT_FALSE(IsStabilized(s, c));
  s = State::Zero();
  s[kTheta] = DegToRad(5.1);
  EXPECT_FALSE(IsStabilized(s, c));
  s[kTheta] = WrapAngle(DegToRad(4.9) + 2 * std::numbers::pi);
  EXPECT_TRUE(IsStabilized(s, c));
  s[kOmega] = DegToRad(1.1);
  EXPECT_FALSE(IsStabilized(s, c));
}

// The MPC itself, through allocation, PWPF and the valves, must stabilize the nominal platform
// from the training distribution within the 60 s training limit.
TEST(EpisodeRunner, MpcThroughTheNozzleChainStabilizesNominalStartsWithin60s) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  const Controller mpc = MpcController(config);
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    const EpisodeConditions cond = SampleConditions(config, seed, /*training=*/true);
    const EpisodeResult r = runner.Run(cond, mpc, false);
    EXPECT_TRUE(r.success) << "seed " << seed << ": " << EpisodeSummaryLine(r);
    EXPECT_LE(r.duration_s, 60.0);
  }
}

TEST(EpisodeRunner, WithoutControlThePlatformDriftsAndTimesOut) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  EpisodeConditions cond = SampleConditions(config, 3, true);
  cond.initial[kX] = 0.5;
  const EpisodeResult r = runner.Run(cond, ZeroController(), true);
  EXPECT_FALSE(r.success);
  EXPECT_EQ(r.step_count, 600);
  EXPECT_EQ(r.nozzle_seconds, 0.0);
  ASSERT_EQ(r.steps.size(), 600u);
  EXPECT_NEAR(r.final_state[kX], cond.initial[kX] + 60 * cond.initial[kVx], 1e-9);
}

TEST(EpisodeRunner, RecordsRewardTermsThatAddUp) {
  const auto config = testing::PaperConfig();
  EpisodeRunner runner(config);
  const EpisodeResult r = runner.Run(SampleConditions(config, 11, true), MpcController(config), true);
  ASSERT_FALSE(r.steps.empty());
  double total = 0;
  for (const StepRecord& s : r.steps) {
    EXPECT_NEAR(s.reward.total, s.reward.derivative + s.reward.action + s.reward.attitude_bonus +
                                    s.reward.position_bonus, 1e-12);
    EXPECT_LE(s.reward.derivative, 0.0);
    EXPECT_LE(s.action.cwiseAbs().maxCoeff(), 1.0);
    total += s.reward.total;
  }
  EXPECT_NEAR(total, r.total_reward, 1e-9);
}

TEST(EpisodeRunner, PushesArriveAtTheirTimes) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  const EpisodeConditions cond = PaperDisturbanceScenario(config);
  const EpisodeResult r = runner.Run(cond, MpcController(config), true);
  std::vector<double> pushed_at;
  for (const StepRecord& s : r.steps)
    if (s.pushed) pushed_at.push_back(s.time_s);
  ASSERT_EQ(pushed_at.size(), cond.pushes.size());
  for (std::size_t i = 0; i < pushed_at.size(); ++i) {
    EXPECT_LE(pushed_at[i], cond.pushes[i].time_s);
    EXPECT_GT(pushed_at[i] + config.control_period_s(), cond.pushes[i].time_s);
  }
  EXPECT_EQ(r.step_count, 1000);  // scripted scenarios run to the time limit
}

TEST(EpisodeRunner, ActuationDelayShiftsTheCommandByOneStep) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  EpisodeConditions cond = SampleConditions(config, 5, true);
  cond.initial << 0.5, 0, 0, 0, 0, 0;
  cond.time_limit_s = 0.2;
  const Controller push_x = [](const Sensed&, const MpcSolution&, double) { return Action(1, 0, 0); };
  const EpisodeResult now = runner.Run(cond, push_x, true);
  cond.actuation_delay = true;
  const EpisodeResult delayed = runner.Run(cond, push_x, true);
  EXPECT_GT(now.steps[0].nozzle_open.sum(), 0.0);
  EXPECT_EQ(delayed.steps[0].nozzle_open.sum(), 0.0);
  EXPECT_GT(delayed.steps[1].nozzle_open.sum(), 0.0);
}

// Training to hold: a platform that rests inside the range ends its episode only after train_hold_s there; one that
// drifts out of the range after meeting the criteria ends it as a failure, when exit_ends asks for it.
TEST(EpisodeRunner, TrainingToHoldEndsAfterTheHoldOrOnLeavingTheRange) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  EpisodeConditions cond = SampleConditions(config, 3, true);
  cond.pushes.clear();
  cond.time_limit_s = 20;
  cond.initial << 0.03, 0, 0, 0, 0, 0;  // at rest inside the 0.05 m range
  EpisodeResult touch = runner.Run(cond, ZeroController(), false);
  EXPECT_EQ(touch.step_count, 1);  // the paper's episodes end when they first meet the criteria
  EXPECT_TRUE(touch.success);
  cond.hold_s = 2;
  const EpisodeResult hold = runner.Run(cond, ZeroController(), false);
  EXPECT_EQ(hold.step_count, 21);  // met at 0.1 s, then 2 s within the range
  EXPECT_TRUE(hold.success);
  EXPECT_FALSE(hold.exited);
  EXPECT_NEAR(hold.reach_time_s, 0.1, 1e-9);

  cond.initial << 0.028, 0, 0.05, 0, 0, 0;  // meets the criteria, then drifts out at 0.05 m/s: past 0.05 m at 0.44 s
  const EpisodeResult drift = runner.Run(cond, ZeroController(), false);
  EXPECT_EQ(drift.step_count, 200);  // never held 2 s: to the time limit
  EXPECT_FALSE(drift.held);
  EXPECT_NEAR(drift.reach_speed_mps, 0.05, 1e-9);
  EXPECT_NEAR(drift.exit_time_s, 0.5, 1e-9);
  cond.exit_ends = true;
  const EpisodeResult exited = runner.Run(cond, ZeroController(), false);
  EXPECT_TRUE(exited.exited);
  EXPECT_FALSE(exited.success);
  EXPECT_EQ(exited.step_count, 5);
}

// A push too soft to break the criteria still carries the platform out of the range: that excursion is the push's,
// and the recovery after it is what held judges.
TEST(EpisodeRunner, ASoftPushStartsARecoveryToo) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  EpisodeConditions cond = SampleConditions(config, 4, false);
  cond.initial = State::Zero();
  cond.time_limit_s = 60;
  cond.end_on_success = false;
  cond.pushes = {Push{10.0, Eigen::Vector2d(0.09, 0), 0}};  // below the 0.1 m/s of the criteria
  const EpisodeResult r = runner.Run(cond, MpcController(config), true);
  double farthest = 0;
  for (const StepRecord& s : r.steps) farthest = std::max(farthest, s.state.head<2>().norm());
  EXPECT_GT(farthest, config.success().position_m()) << "the push carries the platform out of the range";
  EXPECT_TRUE(r.reached);
  EXPECT_LT(r.final_position_error_m, config.success().position_m());
  EXPECT_TRUE(r.held) << "exit at " << r.exit_time_s << " s";
}

TEST(TrajectoryCsv, HasAHeaderAndOneRowPerStep) {
  const auto config = NominalConfig();
  EpisodeRunner runner(config);
  EpisodeConditions cond = SampleConditions(config, 2, true);
  cond.time_limit_s = 1.0;
  cond.end_on_success = false;
  const EpisodeResult r = runner.Run(cond, MpcController(config), true);
  const std::string csv = TrajectoryCsv(r);
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 11);
  EXPECT_EQ(csv.rfind("time_s,x,y,vx,vy,theta,omega,Fx,Fy,M,n0", 0), 0u);
  const std::string first_row = csv.substr(csv.find('\n') + 1, csv.find('\n', csv.find('\n') + 1) - csv.find('\n') - 1);
  EXPECT_EQ(std::count(first_row.begin(), first_row.end(), ','), 26);
  EXPECT_NE(csv.find(",pushed,load_Fx,load_Fy,load_M\n"), std::string::npos);
}

}  // namespace
}  // namespace zerog
