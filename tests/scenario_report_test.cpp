// What counts as a recovery from a push (common/scenario_report.h): back to the stabilization condition, then
// the errors remain within the range until the next push, as the paper's four-disturbance experiment reads.
#include <gtest/gtest.h>

#include <functional>

#include "common/config.h"
#include "common/scenario_report.h"
#include "tests/test_util.h"

namespace zerog::cli {
namespace {

class Recovery : public ::testing::Test {
 protected:
  Recovery() : criteria_(LoadConfig(testing::PaperConfigPath()).success()) {
    cond_.pushes = {Push{1.0, Eigen::Vector2d(0.2, 0), 0}, Push{3.0, Eigen::Vector2d(0.2, 0), 0}};
  }

  // A recorded episode of 5 s at 10 Hz, stabilized at the origin except where `state_at` says otherwise.
  EpisodeResult Episode(const std::function<State(double)>& state_at) const {
    EpisodeResult r;
    for (int k = 0; k < 50; ++k) r.steps.push_back(StepRecord{.time_s = 0.1 * k, .state = state_at(0.1 * k)});
    r.duration_s = 5.0;
    r.final_state = state_at(5.0);
    return r;
  }

  // Knocked out of the criteria by the first push (the steps 1.1-1.5 s), `then` elsewhere.
  EpisodeResult FirstPushThen(const std::function<State(double)>& then) const {
    return Episode([&](double t) { return t > 1.05 && t < 1.55 ? Offset(0.2) : then(t); });
  }

  static State Offset(double x_m, double omega_degps = 0) {
    State s = State::Zero();
    s[kX] = x_m;
    s[kOmega] = DegToRad(omega_degps);
    return s;
  }

  pb::SuccessCriteria criteria_;
  EpisodeConditions cond_;
};

TEST_F(Recovery, BackAndHeldIsRecoveredWithTheTimeToReturn) {
  // Out of the criteria at the steps 1.1-1.5 s after the first push, 3.1-3.8 s after the second.
  const auto r = Episode([](double t) {
    return (t > 1.05 && t < 1.55) || (t > 3.05 && t < 3.85) ? Offset(0.2) : Offset(0.01);
  });
  const auto p = Recoveries(r, cond_, criteria_);
  ASSERT_EQ(p.size(), 2u);
  EXPECT_TRUE(p[0].recovered);
  EXPECT_NEAR(p[0].return_time_s, 0.6, 1e-9);
  EXPECT_TRUE(p[1].recovered);
  EXPECT_NEAR(p[1].return_time_s, 0.9, 1e-9);
  EXPECT_NEAR(p[1].position_error_m, 0.01, 1e-12);
}

TEST_F(Recovery, PushesScriptedAfterTheEndOfAShortenedFlightAreLeftOut) {
  cond_.pushes.push_back(Push{5.0, Eigen::Vector2d(0.2, 0), 0});  // at the flight's end: it never happened
  cond_.pushes.push_back(Push{8.0, Eigen::Vector2d(0.2, 0), 0});
  const auto p = Recoveries(FirstPushThen([](double) { return Offset(0.01); }), cond_, criteria_);
  ASSERT_EQ(p.size(), 2u);
  EXPECT_TRUE(p[1].recovered);
  EXPECT_DOUBLE_EQ(p[1].window_end_s, 5.0);  // the second push's window runs to the end of the flight
}

TEST_F(Recovery, ARateBlipAtTheEndOfTheWindowIsStillWithinTheRange) {
  // 1.2 deg/s (over the 1 deg/s criterion) at the last step before the second push: still in the range.
  const auto r = FirstPushThen([](double t) { return Offset(0.01, t > 2.85 && t < 2.95 ? 1.2 : 0.0); });
  const auto p = Recoveries(r, cond_, criteria_);
  EXPECT_TRUE(p[0].recovered);
  EXPECT_NEAR(p[0].return_time_s, 0.6, 1e-9);
}

TEST_F(Recovery, TheReturnCountsOnceTheErrorsStayInTheRange) {
  // Slowed under the speed criterion at 1.6 s while still inside 0.05 m, then drifted out until 2.5 s.
  const auto r = FirstPushThen([](double t) { return t > 2.05 && t < 2.45 ? Offset(0.06) : Offset(0.01); });
  const auto p = Recoveries(r, cond_, criteria_);
  EXPECT_TRUE(p[0].recovered);
  EXPECT_NEAR(p[0].return_time_s, 1.5, 1e-9);
}

TEST_F(Recovery, OutsideTheRangeAtTheEndIsNotRecovered) {
  const auto r = FirstPushThen([](double t) { return t > 2.45 && t < 3.0 ? Offset(0.06) : Offset(0.01); });
  const auto p = Recoveries(r, cond_, criteria_);
  EXPECT_FALSE(p[0].recovered);
  EXPECT_FALSE(p[0].in_range_at_end);
  EXPECT_NEAR(p[0].position_error_m, 0.06, 1e-12);
  EXPECT_TRUE(p[1].recovered);
  // The first window ends at the second push.
  EXPECT_NE(RecoveryLine(1, p[0]).find("outside the range at the end)  not back by 3.0 s (2.0 s after the push)"),
            std::string::npos)
      << RecoveryLine(1, p[0]);
}

TEST_F(Recovery, NeverBackIsNotRecoveredEvenInsideTheRange) {
  // Within 0.05 m after the second push but drifting at 2 deg/s: never back to the stabilization condition.
  const auto r = Episode([](double t) { return t > 3.05 ? Offset(0.02, 2.0) : Offset(0.01); });
  const auto p = Recoveries(r, cond_, criteria_);
  EXPECT_TRUE(p[0].recovered);
  EXPECT_FALSE(p[1].recovered);
  EXPECT_TRUE(p[1].in_range_at_end);
  EXPECT_LT(p[1].return_time_s, 0);
  // The printed line says how long the window ran without the return, not a time of -1.
  EXPECT_EQ(RecoveryLine(2, p[1]),
            "push 2 at   3.0 s: NOT recovered (never back to the stabilization condition)  not back by 5.0 s (2.0 s "
            "after the push)  position error 0.0200 m  attitude error 0.00 deg");
  EXPECT_EQ(RecoveryLine(1, p[0]).find("push 1 at   1.0 s: recovered  back after 0.0 s  position"), 0u)
      << RecoveryLine(1, p[0]);
}

TEST_F(Recovery, APushSeenLateCountsFromWhenItShows) {
  // The samples of the first 0.3 s after the push still look stabilized (as an estimated velocity lags).
  const auto r = Episode([](double t) { return t > 1.35 && t < 1.85 ? Offset(0.2) : Offset(0.01); });
  const auto p = Recoveries(r, cond_, criteria_);
  EXPECT_TRUE(p[0].recovered);
  EXPECT_NEAR(p[0].return_time_s, 0.9, 1e-9);
}

TEST_F(Recovery, APushThatNeverShowsIsRecoveredAtOnce) {
  const auto p = Recoveries(Episode([](double) { return Offset(0.01); }), cond_, criteria_);
  EXPECT_TRUE(p[0].recovered && p[1].recovered);
  EXPECT_EQ(p[0].return_time_s, 0);
}

}  // namespace
}  // namespace zerog::cli
