#include "common/pwpf.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "common/config.h"
#include "experiment.pb.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

// Coarse gains with long pulses (tens of ms: tens of periods at 1 kHz), so that the sampled modulator can be held
// to the continuous closed form within a small discretization error. Not paper.pbtxt's gains: those are
// PaperParams() below, with pulses under a millisecond.
pb::PwpfParams CoarseParams(double rate_hz = 1000) {
  pb::PwpfParams p;
  p.set_rate_hz(rate_hz);
  p.set_km(4.0);
  p.set_tm_s(0.1);
  p.set_u_on(0.2);
  p.set_u_off(0.1);
  return p;
}

// deploy/configs/paper.pbtxt's modulator, at `rate_hz` (its own 1 kHz when 0).
pb::PwpfParams PaperParams(double rate_hz = 0) {
  pb::PwpfParams p = testing::PaperConfig().pwpf();
  if (rate_hz > 0) p.set_rate_hz(rate_hz);
  return p;
}

NozzleDuty All(double r) { return NozzleDuty::Constant(r); }

// Steady-state statistics of channel 0 for a constant command, after `settle_s`.
struct Measured {
  double duty;
  std::vector<double> on_s, off_s;  // complete pulses and gaps
};

Measured Simulate(const pb::PwpfParams& params, double r, double settle_s, double measure_s) {
  PwpfModulator pwpf(params);
  const double period = pwpf.period_s();
  const long settle = std::lround(settle_s / period), steps = std::lround(measure_s / period);
  for (long n = 0; n < settle; ++n) pwpf.Step(All(r));
  Measured m{0, {}, {}};
  long on_count = 0, run = 0;
  bool state = pwpf.valves() & 1, seen_edge = false;
  for (long n = 0; n < steps; ++n) {
    const bool open = pwpf.Step(All(r)) & 1;
    on_count += open;
    if (open != state) {
      if (seen_edge) (state ? m.on_s : m.off_s).push_back(run * period);
      seen_edge = true;
      state = open;
      run = 0;
    }
    ++run;
  }
  m.duty = static_cast<double>(on_count) / steps;
  return m;
}

TEST(PwpfStaticPulse, MatchesTheClosedFormAtCoarseGains) {
  // r = 0.5: off 0.1 ln(1.9/1.8), on 0.1 ln(2.2/2.1).
  const auto p = PwpfModulator::StaticPulse(CoarseParams(), 0.5);
  EXPECT_NEAR(p.off_s, 0.1 * std::log(1.9 / 1.8), 1e-15);
  EXPECT_NEAR(p.on_s, 0.1 * std::log(2.2 / 2.1), 1e-15);
  EXPECT_NEAR(p.duty, p.on_s / (p.on_s + p.off_s), 1e-15);
}

TEST(PwpfStaticPulse, HasADeadZoneAndSaturation) {
  const auto params = CoarseParams();
  EXPECT_EQ(PwpfModulator::StaticPulse(params, 0.0).duty, 0.0);
  EXPECT_EQ(PwpfModulator::StaticPulse(params, 0.05).duty, 0.0);  // km r = u_on
  EXPECT_TRUE(std::isinf(PwpfModulator::StaticPulse(params, 0.04).off_s));
  EXPECT_GT(PwpfModulator::StaticPulse(params, 0.051).duty, 0.0);
  // With u_off > 0 a full command still pulses: f falls toward km (r - 1) = 0 and crosses u_off.
  EXPECT_LT(PwpfModulator::StaticPulse(params, 1.0).duty, 1.0);
  auto saturating = params;
  saturating.set_u_off(-0.05);
  const auto sat = PwpfModulator::StaticPulse(saturating, 1.0);
  EXPECT_EQ(sat.duty, 1.0);
  EXPECT_TRUE(std::isinf(sat.on_s));
  // Saturation starts at km (r - 1) = u_off, r = 1 + u_off / km = 0.9875.
  EXPECT_EQ(PwpfModulator::StaticPulse(saturating, 0.9875).duty, 1.0);
  EXPECT_LT(PwpfModulator::StaticPulse(saturating, 0.98).duty, 1.0);
}

TEST(PwpfStaticPulse, DutyIsMonotoneInTheCommand) {
  const auto params = CoarseParams();
  double last = -1;
  for (int i = 0; i <= 1000; ++i) {
    const double d = PwpfModulator::StaticPulse(params, i / 1000.0).duty;
    EXPECT_GE(d, last) << "r = " << i / 1000.0;
    last = d;
  }
}

TEST(PwpfModulator, NeverFiresInTheDeadZone) {
  const auto params = CoarseParams();
  PwpfModulator pwpf(params);
  const double r = 0.999 * params.u_on() / params.km();
  for (int n = 0; n < 100000; ++n) ASSERT_EQ(pwpf.Step(All(r)), 0) << "step " << n;
}

TEST(PwpfModulator, StaysOnInSaturation) {
  auto params = CoarseParams();
  params.set_u_off(-0.05);  // km (r - 1) = 0 >= u_off at r = 1
  PwpfModulator pwpf(params);
  int n = 0;
  while (pwpf.Step(All(1.0)) != 0xff) ASSERT_LT(++n, 1000);
  for (n = 0; n < 100000; ++n) ASSERT_EQ(pwpf.Step(All(1.0)), 0xff) << "step " << n;
}

// Discretization bound: a switch is seen at the first sample past the threshold, so a phase is late by
// less than one period, and it starts past the other threshold by less than one period of the previous
// phase's slope, which costs up to (that slope / this phase's slope) periods more. Never shorter.
struct Bounds {
  double on_extra, off_extra;
};
Bounds DiscretizationBounds(const pb::PwpfParams& p, double r, double period) {
  const double km = p.km();
  // |f'| Tm at each threshold, while on (falling toward km (r - 1)) and while off (rising toward km r).
  const double on_slope_at_off = p.u_off() - km * (r - 1);
  const double off_slope_at_off = km * r - p.u_off();
  const double off_slope_at_on = km * r - p.u_on();
  const double on_slope_at_on = p.u_on() - km * (r - 1);
  return {period * (1 + off_slope_at_on / on_slope_at_on) * 1.05,
          period * (1 + on_slope_at_off / off_slope_at_off) * 1.05};
}

TEST(PwpfModulator, LimitCycleMatchesStaticPulseAt100kHz) {
  const auto params = CoarseParams(100e3);
  const double period = 1e-5;
  for (double r : {0.06, 0.1, 0.3, 0.5, 0.8, 0.95, 1.0}) {
    const auto expected = PwpfModulator::StaticPulse(params, r);
    const Measured m = Simulate(params, r, 1.0, 20.0);
    ASSERT_GT(m.on_s.size(), 10u) << "r = " << r;
    const Bounds b = DiscretizationBounds(params, r, period);
    for (double on : m.on_s) {
      ASSERT_GE(on, expected.on_s - 1e-12) << "r = " << r;
      ASSERT_LE(on, expected.on_s + b.on_extra) << "r = " << r;
    }
    for (double off : m.off_s) {
      ASSERT_GE(off, expected.off_s - 1e-12) << "r = " << r;
      ASSERT_LE(off, expected.off_s + b.off_extra) << "r = " << r;
    }
    const double cycle = expected.on_s + expected.off_s;
    EXPECT_NEAR(m.duty, expected.duty, (b.on_extra + b.off_extra) / cycle) << "r = " << r;
  }
}

TEST(PwpfModulator, MeanDutyOver10sMatchesTheClosedFormAtCoarseGains) {
  const auto params = CoarseParams();
  double last = -1;
  for (int i = 0; i <= 100; ++i) {
    const double r = i / 100.0;
    const double expected = PwpfModulator::StaticPulse(params, r).duty;
    const double duty = Simulate(params, r, 0.0, 10.0).duty;
    EXPECT_NEAR(duty, expected, 0.01) << "r = " << r;
    EXPECT_GE(duty, last) << "r = " << r;
    last = duty;
  }
}

TEST(PwpfModulator, ChannelsAreIndependentAndBitIIsNozzleI) {
  const auto params = CoarseParams();
  NozzleDuty r;
  r << 0.0, 0.1, 0.2, 0.35, 0.5, 0.65, 0.8, 1.0;
  PwpfModulator mixed(params);
  std::vector<PwpfModulator> single;
  for (int i = 0; i < kNozzleCount; ++i) single.emplace_back(params);
  int transitions = 0;
  std::uint8_t last = 0;
  for (int n = 0; n < 5000; ++n) {
    const std::uint8_t bits = mixed.Step(r);
    EXPECT_EQ(bits, mixed.valves());
    for (int i = 0; i < kNozzleCount; ++i)
      ASSERT_EQ((bits >> i) & 1, single[i].Step(All(r[i])) & 1) << "nozzle " << i << " step " << n;
    transitions += __builtin_popcount(bits ^ last);
    last = bits;
  }
  EXPECT_GT(transitions, 100);
}

TEST(PwpfModulator, ResetClearsTheState) {
  const auto params = CoarseParams();
  PwpfModulator used(params), fresh(params);
  for (int n = 0; n < 1234; ++n) used.Step(All(0.4));
  used.Reset();
  EXPECT_EQ(used.valves(), 0);
  for (int n = 0; n < 3000; ++n) ASSERT_EQ(used.Step(All(0.4)), fresh.Step(All(0.4))) << "step " << n;
}

TEST(PwpfModulator, ClampsTheCommandAndTreatsNaNAsZero) {
  const auto params = CoarseParams();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  PwpfModulator a(params), b(params);
  // Prime both so that a NaN that leaked into the filter would show.
  for (int n = 0; n < 500; ++n) ASSERT_EQ(a.Step(All(0.6)), b.Step(All(0.6)));
  NozzleDuty odd, clean;
  odd << nan, -0.5, 2.0, std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity(), 0.3,
      nan, 1.0;
  clean << 0.0, 0.0, 1.0, 1.0, 0.0, 0.3, 0.0, 1.0;
  for (int n = 0; n < 3000; ++n) ASSERT_EQ(a.Step(odd), b.Step(clean)) << "step " << n;
  // And the channels given NaN still work afterwards.
  for (int n = 0; n < 3000; ++n) ASSERT_EQ(a.Step(All(0.6)), b.Step(All(0.6))) << "step " << n;
}

TEST(PwpfModulator, FirstPulseFromRestFollowsTheExactFilterResponse) {
  // From rest f(t) = km r (1 - exp(-t / Tm)) reaches u_on at t1 = -Tm ln(1 - u_on / (km r)); just above
  // the dead zone t1 is long, so a filter discretized with Euler instead of the exact step (Tm off by
  // half a percent at 1 kHz) would fire two periods early.
  const auto params = CoarseParams();
  for (double r : {0.0505, 0.07, 0.2}) {
    const double t1 = -params.tm_s() * std::log(1 - params.u_on() / (params.km() * r));
    const double steps = t1 * params.rate_hz();
    ASSERT_GT(std::abs(steps - std::round(steps)), 0.05) << "pick r away from a sample instant";
    PwpfModulator pwpf(params);
    int n = 1;
    while (pwpf.Step(All(r)) == 0) ++n;
    EXPECT_EQ(n, static_cast<int>(std::ceil(steps))) << "r = " << r;
  }
}

// --- paper.pbtxt's gains (km 8, Tm 0.1 s, u_on 0.05, u_off 0.02) -------------------------------------------

TEST(PwpfPaperGains, StaticPulseMatchesTheClosedForm) {
  const auto params = PaperParams();
  ASSERT_EQ(params.km(), 8.0);
  ASSERT_EQ(params.tm_s(), 0.1);
  ASSERT_EQ(params.u_on(), 0.05);
  ASSERT_EQ(params.u_off(), 0.02);
  // r = 0.5: off Tm ln((km r - u_off) / (km r - u_on)), on Tm ln((u_on - km (r - 1)) / (u_off - km (r - 1))).
  const auto p = PwpfModulator::StaticPulse(params, 0.5);
  EXPECT_NEAR(p.off_s, 0.1 * std::log(3.98 / 3.95), 1e-15);
  EXPECT_NEAR(p.on_s, 0.1 * std::log(4.05 / 4.02), 1e-15);
  // The dead zone ends at km r = u_on: r = 0.00625 (0.6 % duty, as paper.pbtxt says).
  EXPECT_EQ(PwpfModulator::StaticPulse(params, 0.0062).duty, 0.0);
  EXPECT_GT(PwpfModulator::StaticPulse(params, 0.0063).duty, 0.0);
}

TEST(PwpfPaperGains, NeverFiresInTheDeadZoneAt1kHz) {
  const auto params = PaperParams();
  ASSERT_EQ(params.rate_hz(), 1000.0);
  PwpfModulator pwpf(params);
  const double r = 0.999 * params.u_on() / params.km();
  for (int n = 0; n < 100000; ++n) ASSERT_EQ(pwpf.Step(All(r)), 0) << "step " << n;
}

TEST(PwpfPaperGains, LimitCycleMatchesStaticPulseAt1MHz) {
  // paper.pbtxt's pulses are under a millisecond at mid commands: sampled at 1 MHz, each phase is still tens of
  // samples, within the discretization bound of the closed form.
  const auto params = PaperParams(1e6);
  const double period = 1e-6;
  for (double r : {0.01, 0.1, 0.5, 0.9}) {
    const auto expected = PwpfModulator::StaticPulse(params, r);
    const Measured m = Simulate(params, r, 0.5, 2.0);
    ASSERT_GT(m.on_s.size(), 10u) << "r = " << r;
    const Bounds b = DiscretizationBounds(params, r, period);
    for (double on : m.on_s) {
      ASSERT_GE(on, expected.on_s - 1e-12) << "r = " << r;
      ASSERT_LE(on, expected.on_s + b.on_extra) << "r = " << r;
    }
    for (double off : m.off_s) {
      ASSERT_GE(off, expected.off_s - 1e-12) << "r = " << r;
      ASSERT_LE(off, expected.off_s + b.off_extra) << "r = " << r;
    }
  }
}

TEST(PwpfPaperGains, FirstPulseFromRestFollowsTheExactFilterResponseAt1kHz) {
  const auto params = PaperParams();
  for (double r : {0.0065, 0.009, 0.02}) {
    const double t1 = -params.tm_s() * std::log(1 - params.u_on() / (params.km() * r));
    const double steps = t1 * params.rate_hz();
    ASSERT_GT(std::abs(steps - std::round(steps)), 0.05) << "pick r away from a sample instant: " << steps;
    PwpfModulator pwpf(params);
    int n = 1;
    while (pwpf.Step(All(r)) == 0) ++n;
    EXPECT_EQ(n, static_cast<int>(std::ceil(steps))) << "r = " << r;
  }
}

TEST(PwpfModulator, PeriodIsOneOverRate) {
  EXPECT_DOUBLE_EQ(PwpfModulator(CoarseParams(1000)).period_s(), 1e-3);
}

}  // namespace
}  // namespace zerog
