#include "common/platform.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include "common/pwpf.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

// Duty that keeps exactly the nozzles of `mask` open for the whole step (r = 1 saturates the PWPF).
NozzleDuty Open(std::initializer_list<int> nozzles) {
  NozzleDuty d = NozzleDuty::Zero();
  for (int i : nozzles) d[i] = 1.0;
  return d;
}

TEST(PlatformSim, CoastsInAStraightLineWithoutThrust) {
  const auto config = testing::PaperConfig();
  PlatformSim sim(config, PlatformTruth::Nominal(config));
  State s0;
  s0 << 0.1, -0.2, 0.05, -0.03, 0.3, 0.02;
  sim.Reset(s0);
  for (int k = 0; k < 50; ++k) sim.Step(NozzleDuty::Zero());
  const double t = 5.0;
  EXPECT_NEAR(sim.state()[kX], 0.1 + 0.05 * t, 1e-12);
  EXPECT_NEAR(sim.state()[kY], -0.2 - 0.03 * t, 1e-12);
  EXPECT_NEAR(sim.state()[kTheta], 0.3 + 0.02 * t, 1e-12);
  EXPECT_NEAR(sim.state()[kOmega], 0.02, 1e-15);
  EXPECT_EQ(sim.nozzle_seconds(), 0.0);
}

TEST(PlatformSim, TiltAcceleratesLikeAConstantForceDoubleIntegrator) {
  const auto config = testing::PaperConfig();
  PlatformTruth truth = PlatformTruth::Nominal(config);
  truth.tilt_accel_mps2 = {0.01, -0.02};
  PlatformSim sim(config, truth);
  sim.Reset(State::Zero());
  for (int k = 0; k < 30; ++k) sim.Step(NozzleDuty::Zero());
  const double t = 3.0;
  EXPECT_NEAR(sim.state()[kX], 0.5 * 0.01 * t * t, 1e-12);
  EXPECT_NEAR(sim.state()[kY], -0.5 * 0.02 * t * t, 1e-12);
  EXPECT_NEAR(sim.state()[kVx], 0.01 * t, 1e-12);
}

TEST(PlatformSim, PureForcePairMatchesClosedFormAtFixedAttitude) {
  const auto config = testing::PaperConfig();
  const ThrusterLayout layout(config.thrusters());
  // A torque-free pair found from the layout itself: the open nozzles' torques cancel.
  int a = -1, b = -1;
  for (int i = 0; i < kNozzleCount && a < 0; ++i)
    for (int j = i + 1; j < kNozzleCount; ++j) {
      const Wrench w = layout.NozzleWrench(i) + layout.NozzleWrench(j);
      if (std::abs(w[2]) < 1e-12 && w.head<2>().norm() > 1.0) {
        a = i, b = j;
        break;
      }
    }
  ASSERT_GE(a, 0);
  const Wrench w = layout.NozzleWrench(a) + layout.NozzleWrench(b);
  PlatformSim sim(config, PlatformTruth::Nominal(config));
  State s0 = State::Zero();
  s0[kTheta] = 0.7;  // the body force is rotated into the lab frame by theta
  sim.Reset(s0);
  for (int k = 0; k < 20; ++k) sim.Step(Open({a, b}));
  const double t = 2.0, m = config.platform().mass_kg();
  const Eigen::Vector2d f_lab = Eigen::Rotation2Dd(0.7) * w.head<2>();
  // The PWPF needs its filter to reach u_on before the first pulse; measure that delay from the sim itself.
  EXPECT_NEAR(sim.state()[kVx] * m, f_lab.x() * sim.nozzle_seconds() / 2, 1e-9);
  EXPECT_NEAR(sim.state()[kVy] * m, f_lab.y() * sim.nozzle_seconds() / 2, 1e-9);
  EXPECT_NEAR(sim.state()[kTheta], 0.7, 1e-12);
  EXPECT_GT(sim.nozzle_seconds(), 2 * (t - 0.1));  // open nearly all the time at full command
}

TEST(PlatformSim, PureTorqueSpinsUpAtTorqueOverInertia) {
  const auto config = testing::PaperConfig();
  const ThrusterLayout layout(config.thrusters());
  // All nozzles with positive torque: forces cancel, torque adds.
  std::vector<int> positive;
  for (int i = 0; i < kNozzleCount; ++i)
    if (layout.NozzleWrench(i)[2] > 0) positive.push_back(i);
  ASSERT_EQ(positive.size(), 4u);
  Wrench w = Wrench::Zero();
  NozzleDuty duty = NozzleDuty::Zero();
  for (int i : positive) w += layout.NozzleWrench(i), duty[i] = 1.0;
  ASSERT_LT(w.head<2>().norm(), 1e-12);
  PlatformSim sim(config, PlatformTruth::Nominal(config));
  sim.Reset(State::Zero());
  for (int k = 0; k < 10; ++k) sim.Step(duty);
  const double on_time = sim.nozzle_seconds() / 4;  // each of the four nozzles was open this long
  EXPECT_NEAR(sim.state()[kOmega], w[2] / config.platform().inertia_kgm2() * on_time, 1e-9);
  EXPECT_NEAR(sim.state()[kX], 0.0, 1e-12);
}

TEST(PlatformSim, FailedNozzleNeverPushes) {
  const auto config = testing::PaperConfig();
  PlatformTruth truth = PlatformTruth::Nominal(config);
  truth.failed_nozzle = 3;
  PlatformSim sim(config, truth);
  sim.Reset(State::Zero());
  for (int k = 0; k < 10; ++k) sim.Step(Open({3}));
  EXPECT_EQ(sim.state().segment<2>(kVx).norm(), 0.0);
  EXPECT_EQ(sim.state()[kOmega], 0.0);
}

TEST(PlatformSim, ForceScaleScalesTheImpulse) {
  const auto config = testing::PaperConfig();
  PlatformTruth half = PlatformTruth::Nominal(config);
  half.force_scale.fill(0.5);
  PlatformSim full_sim(config, PlatformTruth::Nominal(config)), half_sim(config, half);
  full_sim.Reset(State::Zero());
  half_sim.Reset(State::Zero());
  for (int k = 0; k < 5; ++k) full_sim.Step(Open({0})), half_sim.Step(Open({0}));
  EXPECT_NEAR(half_sim.state()[kOmega], 0.5 * full_sim.state()[kOmega], 1e-12);
  EXPECT_GT(std::abs(full_sim.state()[kOmega]), 0.0);
}

TEST(PlatformSim, KickChangesVelocityAtOnce) {
  const auto config = testing::PaperConfig();
  PlatformSim sim(config, PlatformTruth::Nominal(config));
  sim.Reset(State::Zero());
  sim.Kick({0.1, -0.2}, 0.3);
  EXPECT_DOUBLE_EQ(sim.state()[kVx], 0.1);
  EXPECT_DOUBLE_EQ(sim.state()[kVy], -0.2);
  EXPECT_DOUBLE_EQ(sim.state()[kOmega], 0.3);
}

TEST(PlatformSim, AttitudeStaysWrapped) {
  const auto config = testing::PaperConfig();
  PlatformSim sim(config, PlatformTruth::Nominal(config));
  State s0 = State::Zero();
  s0[kOmega] = 3.0;
  sim.Reset(s0);
  for (int k = 0; k < 100; ++k) {
    sim.Step(NozzleDuty::Zero());
    ASSERT_GT(sim.state()[kTheta], -std::numbers::pi);
    ASSERT_LE(sim.state()[kTheta], std::numbers::pi);
  }
  EXPECT_NEAR(sim.state()[kTheta], WrapAngle(30.0), 1e-9);
}

// --- valve timing ---------------------------------------------------------------------------------------------

// A torque-free pair from the layout: its thrust never turns the platform, so the motion is closed form.
std::pair<int, int> PureForcePair(const ThrusterLayout& layout) {
  for (int i = 0; i < kNozzleCount; ++i)
    for (int j = i + 1; j < kNozzleCount; ++j) {
      const Wrench w = layout.NozzleWrench(i) + layout.NozzleWrench(j);
      if (std::abs(w[2]) < 1e-12 && w.head<2>().norm() > 1.0) return {i, j};
    }
  return {-1, -1};
}

// Commanded open at 0 for 0.1 s: the thrust runs from open_delay to 0.1 + close_delay, exactly as an ideal
// valve commanded over that window.
TEST(PlatformSimValves, DelaysShiftTheThrustAndChangeThePulseWidth) {
  const auto config = testing::PaperConfig();
  PlatformTruth delayed = PlatformTruth::Nominal(config);
  delayed.open_delay_s.fill(0.004);
  delayed.close_delay_s.fill(0.0015);
  PlatformSim sim(config, delayed), ideal(config, PlatformTruth::Nominal(config));
  State s0 = State::Zero();
  s0[kOmega] = 0.1;
  sim.Reset(s0);
  ideal.Reset(s0);
  sim.HoldValves(0b1, 0.1);
  sim.HoldValves(0, 0.3);
  ideal.HoldValves(0, 0.004);
  ideal.HoldValves(0b1, 0.0975);
  ideal.HoldValves(0, 0.2985);
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(sim.state()[k], ideal.state()[k], 1e-9) << "state " << k;
  EXPECT_GT(std::abs(sim.state()[kOmega] - s0[kOmega]), 0.01);  // the nozzle did fire
  EXPECT_NEAR(sim.nozzle_seconds(), 0.0975, 1e-12);
  EXPECT_NEAR(sim.time_s(), 0.4, 1e-12);
}

// Through the PWPF at the modulation rate (Step, the training path): the same as the modulator's commands played
// one modulation step at a time (StepValves), and every pulse 0.8 ms shorter than commanded
// (the modulator's shortest pulses are 1 ms: a larger difference would swallow them).
TEST(PlatformSimValves, StepDelaysTheModulatedThrust) {
  const auto config = testing::PaperConfig();
  const ThrusterLayout layout(config.thrusters());
  PlatformTruth delayed = PlatformTruth::Nominal(config);
  delayed.open_delay_s.fill(0.0035);
  delayed.close_delay_s.fill(0.0027);
  PlatformSim stepped(config, delayed), played(config, delayed);
  stepped.Reset(State::Zero());
  played.Reset(State::Zero());
  PwpfModulator pwpf(config.pwpf());
  const NozzleDuty duty = layout.Allocate(Wrench(0.4, -0.2, 0.05));
  const double h = stepped.modulation_period_s();
  std::uint8_t before = 0;
  std::array<int, kNozzleCount> run{};  // modulation steps since the nozzle's last switch
  int pulses = 0, shortest = 1 << 30;
  double commanded_s = 0;
  for (int k = 0; k < 30; ++k) {
    const NozzleDuty d = k < 20 ? duty : NozzleDuty::Zero();
    stepped.Step(d);
    for (int j = 0; j < stepped.substeps(); ++j) {
      const std::uint8_t v = pwpf.Step(d);
      played.StepValves(v);
      for (int i = 0; i < kNozzleCount; ++i) {
        const bool on = (v >> i) & 1, was = (before >> i) & 1;
        if (on != was) {
          if (k > 0 || j > 0) shortest = std::min(shortest, run[i]);
          run[i] = 0;
          pulses += on;
        }
        ++run[i];
        commanded_s += on * h;
      }
      before = v;
    }
  }
  ASSERT_EQ(before, 0);  // every pulse closed
  ASSERT_GT(pulses, 8);
  ASSERT_GT(shortest * h, 0.0008);  // no pulse or gap short enough to be swallowed
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(stepped.state()[k], played.state()[k], 1e-9) << "state " << k;
  EXPECT_NEAR(stepped.nozzle_seconds(), played.nozzle_seconds(), 1e-12);
  EXPECT_NEAR(stepped.nozzle_seconds(), commanded_s - pulses * 0.0008, 1e-9);
  EXPECT_GT(stepped.state().head<2>().norm(), 1e-3);
}

// A pulse shorter than the delays' difference never opens the valve; a gap shorter than it never closes it.
TEST(PlatformSimValves, TooShortPulsesAndGapsAreSwallowed) {
  const auto config = testing::PaperConfig();
  PlatformTruth slow_open = PlatformTruth::Nominal(config);
  slow_open.open_delay_s.fill(0.004);
  slow_open.close_delay_s.fill(0.001);
  PlatformSim sim(config, slow_open);
  sim.Reset(State::Zero());
  sim.HoldValves(0b1, 0.002);
  sim.HoldValves(0, 0.1);
  EXPECT_EQ(sim.state(), State::Zero());
  EXPECT_EQ(sim.nozzle_seconds(), 0.0);

  PlatformTruth slow_close = PlatformTruth::Nominal(config);
  slow_close.open_delay_s.fill(0.001);
  slow_close.close_delay_s.fill(0.004);
  PlatformSim gap(config, slow_close);
  gap.Reset(State::Zero());
  gap.HoldValves(0b1, 0.05);
  gap.HoldValves(0, 0.002);  // closing commanded, reopened before it took effect
  gap.HoldValves(0b1, 0.05);
  gap.HoldValves(0, 0.1);
  EXPECT_NEAR(gap.nozzle_seconds(), 0.102 - 0.001 + 0.004, 1e-12);  // one pulse, from 1 ms to 106 ms
}

TEST(PlatformSimValves, ImpossibleDelaysAreRefused) {
  const auto config = testing::PaperConfig();
  PlatformTruth t = PlatformTruth::Nominal(config);
  t.close_delay_s[6] = -0.001;
  EXPECT_THROW(PlatformSim(config, t), std::invalid_argument);
  t.close_delay_s[6] = std::nan("");
  EXPECT_THROW(PlatformSim(config, t), std::invalid_argument);
}

}  // namespace
}  // namespace zerog
