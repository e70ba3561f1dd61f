// System identification (common/sysid/system_id.h): random true platforms recovered from the excitation recorded with
// motion-capture noise, bad recordings refused with clear errors, unexcited parameters reported unobservable, and
// the CLI from recording to a training run centred on the calibration.
#include <google/protobuf/text_format.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "common/sysid/calibration.h"
#include "common/sysid/excitation.h"
#include "common/platform.h"
#include "common/sysid/system_id.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

// Delay tolerance: 1 ms, 5 of the fit's standard deviations on this excitation (0.2 ms each, printed by the
// tests; the sum of the two delays is known better than their difference) and a quarter of a 240 Hz pose interval.
constexpr double kDelayToleranceS = 0.001;
// A slow-opening, fast-closing valve within the literature's range: each pulse 5 ms short.
constexpr double kSlowOpenS = 0.006, kFastCloseS = 0.001;

// A platform unlike the nominal one: mass and inertia -20..+25 %, tilt up to 0.2 deg in any direction, nozzles at
// 80..105 % of their thrust.
PlatformTruth RandomTruth(const pb::ExperimentConfig& config, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0, 1);
  PlatformTruth t = PlatformTruth::Nominal(config);
  t.mass_kg *= 0.8 + 0.45 * u(rng);
  t.inertia_kgm2 *= 0.8 + 0.45 * u(rng);
  const double beta = DegToRad(0.2 * u(rng)), dir = 2 * std::numbers::pi * u(rng);
  t.tilt_accel_mps2 = kGravityMps2 * std::sin(beta) * Eigen::Vector2d(std::cos(dir), std::sin(dir));
  for (double& s : t.force_scale) s = 0.8 + 0.25 * u(rng);
  return t;
}

EpisodeConditions Recorded(const PlatformTruth& truth, std::uint64_t seed) {
  EpisodeConditions c;
  c.truth = truth;
  c.position_noise_m = 0.001;          // the paper config's motion capture
  c.attitude_noise_rad = DegToRad(0.1);
  c.noise_seed = seed;
  return c;
}

// The excitation recorded with its valve commands (as zerog simulate --scenario sysid writes them), or, with
// timed = false, only the poses' n0..n7 (an old-style log).
sysid::Recording Record(const pb::ExperimentConfig& config, const PlatformTruth& truth, std::uint64_t seed,
                          double rate_hz = 240, bool timed = true) {
  sysid::Recording r;
  r.source = "sim" + std::to_string(seed);
  r.samples = RecordExcitation(config, Recorded(truth, seed), rate_hz, timed ? &r.events : nullptr);
  if (timed) r.events_source = r.source + ".valves.csv";
  return r;
}

// The tilt as lab-frame angles in degrees (the calibration's convention).
Eigen::Vector2d TiltDeg(const PlatformTruth& t) {
  return {RadToDeg(std::asin(t.tilt_accel_mps2.x() / kGravityMps2)),
          RadToDeg(std::asin(t.tilt_accel_mps2.y() / kGravityMps2))};
}

TEST(SystemId, RecoversTwentyRandomPlatformsWithinTolerance) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(20240601);
  std::normal_distribution<double> scale_noise(0, 0.005);  // a kitchen scale: 5 g
  double worst_mass = 0, worst_inertia = 0, worst_tilt = 0, worst_scale = 0, total_fit_s = 0;
  for (int k = 0; k < 20; ++k) {
    const PlatformTruth truth = RandomTruth(config, rng);
    sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
    options.weighed_mass_kg = truth.mass_kg + scale_noise(rng);
    const auto fit = sysid::Fit({Record(config, truth, 100 + k)}, config, options);
    ASSERT_TRUE(fit.ok) << "platform " << k << ": " << fit.message;
    total_fit_s += fit.fit_seconds;
    const auto& c = fit.calibration;
    const double mass_err = std::abs(c.mass_kg().value() / truth.mass_kg - 1);
    const double inertia_err = std::abs(c.inertia_kgm2().value() / truth.inertia_kgm2 - 1);
    const Eigen::Vector2d tilt_true = TiltDeg(truth);
    const double tilt_err = (Eigen::Vector2d(c.tilt_x_deg().value(), c.tilt_y_deg().value()) - tilt_true).norm();
    const double tilt_tol = std::max(0.01, 0.05 * tilt_true.norm());
    EXPECT_LE(mass_err, 0.02) << "platform " << k;
    EXPECT_LE(inertia_err, 0.02) << "platform " << k;
    EXPECT_LE(tilt_err, tilt_tol) << "platform " << k << " tilt " << tilt_true.transpose();
    for (int i = 0; i < kNozzleCount; ++i) {
      const double e = std::abs(c.force_scale(i).value() / truth.force_scale[i] - 1);
      EXPECT_LE(e, 0.03) << "platform " << k << " nozzle " << i;
      worst_scale = std::max(worst_scale, e);
    }
    worst_mass = std::max(worst_mass, mass_err);
    worst_inertia = std::max(worst_inertia, inertia_err);
    worst_tilt = std::max(worst_tilt, tilt_err / tilt_tol);
    // The reported deviations are honest: the errors stay within a few of them.
    EXPECT_LE(std::abs(c.inertia_kgm2().value() - truth.inertia_kgm2), 5 * c.inertia_kgm2().std_dev() + 1e-6);
  }
  std::printf("worst errors over 20 platforms: mass %.3f %%, inertia %.3f %%, tilt %.2f of tolerance, "
              "nozzle scale %.3f %%; mean fit %.3f s\n",
              100 * worst_mass, 100 * worst_inertia, worst_tilt, 100 * worst_scale, total_fit_s / 20);
}

// Without weighing, mass and inertia are the effective values seen through nominal thrust: thrust / mass and
// thrust / inertia, which are what the motion determines, come out right.
TEST(SystemId, WithoutWeighingRecoversThrustOverMassAndInertia) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(7);
  for (int k = 0; k < 3; ++k) {
    const PlatformTruth truth = RandomTruth(config, rng);
    const auto fit = sysid::Fit({Record(config, truth, 300 + k)}, config, sysid::FitOptionsFromConfig(config));
    ASSERT_TRUE(fit.ok) << fit.message;
    const auto& c = fit.calibration;
    EXPECT_NE(c.anchor().find("mean nozzle scale"), std::string::npos);
    for (int i = 0; i < kNozzleCount; ++i) {
      const double est = c.force_scale(i).value() / c.mass_kg().value(), tru = truth.force_scale[i] / truth.mass_kg;
      EXPECT_NEAR(est / tru, 1, 0.03) << "nozzle " << i;
      EXPECT_NEAR((c.force_scale(i).value() / c.inertia_kgm2().value()) /
                      (truth.force_scale[i] / truth.inertia_kgm2), 1, 0.03);
    }
  }
}

// Motion-capture dropouts and reflections: 1 % of the poses thrown 5 cm and 5 degrees off. The robust loss keeps
// the estimates within the same tolerances.
TEST(SystemId, OutliersDoNotPullTheFit) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(99);
  const PlatformTruth truth = RandomTruth(config, rng);
  sysid::Recording r = Record(config, truth, 42);
  std::uniform_int_distribution<std::size_t> pick(0, r.samples.size() - 1);
  for (int k = 0; k < static_cast<int>(r.samples.size()) / 100; ++k) {
    PoseSample& s = r.samples[pick(rng)];
    s.x += 0.05;
    s.theta -= DegToRad(5);
  }
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.weighed_mass_kg = truth.mass_kg;
  const auto fit = sysid::Fit({r}, config, options);
  ASSERT_TRUE(fit.ok) << fit.message;
  EXPECT_NEAR(fit.calibration.inertia_kgm2().value() / truth.inertia_kgm2, 1, 0.02);
  for (int i = 0; i < kNozzleCount; ++i)
    EXPECT_NEAR(fit.calibration.force_scale(i).value() / truth.force_scale[i], 1, 0.03) << "nozzle " << i;
  const Eigen::Vector2d tilt_true = TiltDeg(truth);
  EXPECT_LE((Eigen::Vector2d(fit.calibration.tilt_x_deg().value(), fit.calibration.tilt_y_deg().value()) - tilt_true)
                .norm(),
            std::max(0.01, 0.05 * tilt_true.norm()));
}

// A nozzle that never produces thrust is measured as such (scale 0), not called unobservable.
TEST(SystemId, FailedNozzleIsMeasuredAsZero) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(5);
  PlatformTruth truth = RandomTruth(config, rng);
  truth.failed_nozzle = 2;
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.weighed_mass_kg = truth.mass_kg;
  const auto fit = sysid::Fit({Record(config, truth, 8)}, config, options);
  ASSERT_TRUE(fit.ok) << fit.message;
  EXPECT_NEAR(fit.calibration.force_scale(2).value(), 0, 0.03);
  EXPECT_NEAR(fit.calibration.force_scale(3).value() / truth.force_scale[3], 1, 0.03);
  auto applied = config;
  Status status = ApplyCalibration(fit.calibration, &applied);
  ASSERT_TRUE(status.ok()) << status.message();
  status = ValidateConfig(applied);
  ASSERT_TRUE(status.ok()) << status.message();
}

TEST(SystemId, TwoRecordingsFitTogether) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(11);
  const PlatformTruth truth = RandomTruth(config, rng);
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.weighed_mass_kg = truth.mass_kg;
  const auto fit = sysid::Fit({Record(config, truth, 1, 120), Record(config, truth, 2, 120)}, config, options);
  ASSERT_TRUE(fit.ok) << fit.message;
  EXPECT_NEAR(fit.calibration.inertia_kgm2().value() / truth.inertia_kgm2, 1, 0.02);
  EXPECT_EQ(fit.calibration.source_logs_size(), 2);
}

// --- valve timing ----------------------------------------------------------------------------------------------

PlatformTruth WithDelays(PlatformTruth t, double open_s, double close_s) {
  t.open_delay_s.fill(open_s);
  t.close_delay_s.fill(close_s);
  return t;
}

// Valves that open 4 ms and close 2 ms after the command (small solenoid valves): the fit recovers both delays
// and keeps every other tolerance.
TEST(SystemIdValves, RecoversKnownDelaysAndTheThrust) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(404);
  double worst_open = 0, worst_close = 0, worst_scale = 0, worst_sigmas = 0;
  for (int k = 0; k < 4; ++k) {
    const PlatformTruth truth = WithDelays(RandomTruth(config, rng), 0.004, 0.002);
    sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
    options.weighed_mass_kg = truth.mass_kg;
    const auto fit = sysid::Fit({Record(config, truth, 500 + k)}, config, options);
    ASSERT_TRUE(fit.ok) << "platform " << k << ": " << fit.message;
    const auto& c = fit.calibration;
    ASSERT_TRUE(c.has_valve_open_delay_s());
    const double open_err = std::abs(c.valve_open_delay_s().value() - 0.004);
    const double close_err = std::abs(c.valve_close_delay_s().value() - 0.002);
    EXPECT_LE(open_err, kDelayToleranceS) << "platform " << k;
    EXPECT_LE(close_err, kDelayToleranceS) << "platform " << k;
    EXPECT_NEAR(c.inertia_kgm2().value() / truth.inertia_kgm2, 1, 0.02) << "platform " << k;
    for (int i = 0; i < kNozzleCount; ++i) {
      const double e = std::abs(c.force_scale(i).value() / truth.force_scale[i] - 1);
      EXPECT_LE(e, 0.03) << "platform " << k << " nozzle " << i;
      worst_scale = std::max(worst_scale, e);
    }
    worst_open = std::max(worst_open, open_err);
    worst_close = std::max(worst_close, close_err);
    worst_sigmas = std::max({worst_sigmas, open_err / c.valve_open_delay_s().std_dev(),
                             close_err / c.valve_close_delay_s().std_dev()});
    std::printf("platform %d: open %.3f +- %.3f ms, close %.3f +- %.3f ms, fit %.2f s\n", k,
                1e3 * c.valve_open_delay_s().value(), 1e3 * c.valve_open_delay_s().std_dev(),
                1e3 * c.valve_close_delay_s().value(), 1e3 * c.valve_close_delay_s().std_dev(), fit.fit_seconds);
  }
  std::printf("worst errors over 4 platforms with 4 / 2 ms valves: open %.3f ms, close %.3f ms (%.1f sigma), "
              "nozzle scale %.3f %%\n", 1e3 * worst_open, 1e3 * worst_close, worst_sigmas, 100 * worst_scale);
}

// The same platform fitted as if the valves switched when commanded: the thrust comes out short by the pulses'
// shortening, so the delay matters.
TEST(SystemIdValves, IgnoringTheDelaysMisfitsTheThrust) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(405);
  const PlatformTruth truth = WithDelays(RandomTruth(config, rng), kSlowOpenS, kFastCloseS);
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.weighed_mass_kg = truth.mass_kg;
  const sysid::Recording recording = Record(config, truth, 600);
  const auto with = sysid::Fit({recording}, config, options);
  options.fit_valve_delays = false;
  const auto without = sysid::Fit({recording}, config, options);
  ASSERT_TRUE(with.ok) << with.message;
  double worst_with = 0, worst_without = 0;
  if (without.ok) {
    for (int i = 0; i < kNozzleCount; ++i) {
      worst_with = std::max(worst_with, std::abs(with.calibration.force_scale(i).value() / truth.force_scale[i] - 1));
      worst_without =
          std::max(worst_without, std::abs(without.calibration.force_scale(i).value() / truth.force_scale[i] - 1));
    }
    std::printf("valves %.0f / %.0f ms: worst nozzle scale error %.2f %% with the delays fitted, %.2f %% without; "
                "attitude residual %.4f / %.4f deg\n", 1e3 * kSlowOpenS, 1e3 * kFastCloseS, 100 * worst_with,
                100 * worst_without, with.calibration.residual_attitude_deg(),
                without.calibration.residual_attitude_deg());
    EXPECT_LE(worst_with, 0.03);
    EXPECT_GT(worst_without, 0.03);
    EXPECT_GT(without.calibration.residual_attitude_deg(), with.calibration.residual_attitude_deg());
    EXPECT_NE(without.calibration.valve_timing().find("not fitted"), std::string::npos);
  } else {
    std::printf("without the delays: %s\n", without.message.c_str());
  }
}

// An old log with only n0..n7: the fit runs as before and says that it did not fit the delays.
TEST(SystemIdValves, WithoutValveEventsTheDelaysAreNotFitted) {
  const auto config = testing::PaperConfig();
  std::mt19937_64 rng(406);
  const PlatformTruth truth = RandomTruth(config, rng);
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.weighed_mass_kg = truth.mass_kg;
  const auto fit = sysid::Fit({Record(config, truth, 700, 240, /*timed=*/false)}, config, options);
  ASSERT_TRUE(fit.ok) << fit.message;
  EXPECT_FALSE(fit.calibration.has_valve_open_delay_s());
  EXPECT_NE(fit.calibration.valve_timing().find("not fitted: no valve events"), std::string::npos);
  EXPECT_NEAR(fit.calibration.inertia_kgm2().value() / truth.inertia_kgm2, 1, 0.02);
}

// --- bad input ---------------------------------------------------------------------------------------------

std::string ParseError(const std::string& text) {
  sysid::Recording r;
  const Status status = sysid::ParseRecording(text, "log.csv", &r);
  EXPECT_FALSE(status.ok());
  return status.message();
}

std::string GoodRows(int count) {
  std::string text;
  for (int k = 0; k < count; ++k) text += std::to_string(k * 0.01) + ",0,0,0,0,0,0,0,0,0,0,0\n";
  return text;
}

const char* const kHeader = "time_s,x,y,theta,n0,n1,n2,n3,n4,n5,n6,n7\n";

TEST(SystemIdRecording, EmptyFileIsRefused) {
  EXPECT_EQ(ParseError(""), "log.csv: empty: expected a header row naming time_s, x, y, theta, n0..n7, then rows of "
                            "numbers");
  EXPECT_NE(ParseError(kHeader).find("0 pose rows: expected at least 10"), std::string::npos);
}

TEST(SystemIdRecording, MissingColumnIsNamed) {
  EXPECT_NE(ParseError("time_s,x,y,theta,n0,n1,n2,n4,n5,n6,n7\n").find("no column 'n3'"), std::string::npos);
}

TEST(SystemIdRecording, TruncatedRowNamesItsLine) {
  const std::string e = ParseError(kHeader + GoodRows(12) + "0.5,0.1,0.2\n");
  EXPECT_EQ(e, "log.csv:14: truncated row: 3 of 12 columns");
}

TEST(SystemIdRecording, NonMonotonicTimeIsRefused) {
  const std::string e = ParseError(kHeader + GoodRows(12) + "0.05,0,0,0,0,0,0,0,0,0,0,0\n");
  EXPECT_NE(e.find("log.csv:14: column 'time_s': 0.05 after 0.11: expected strictly increasing time"),
            std::string::npos)
      << e;
}

TEST(SystemIdRecording, NanAndOutOfRangeCellsAreRefused) {
  EXPECT_EQ(ParseError(kHeader + GoodRows(3) + "0.5,nan,0,0,0,0,0,0,0,0,0,0\n"),
            "log.csv:5: column 'x': 'nan': expected a finite number");
  EXPECT_EQ(ParseError(kHeader + GoodRows(3) + "0.5,0,0,0,0,0,1.5,0,0,0,0,0\n"),
            "log.csv:5: column 'n2': '1.5': expected a fraction in [0, 1]");
}

TEST(SystemIdRecording, ExtraColumnsAndAnyOrderAreAccepted) {
  sysid::Recording r;
  std::string text = "pushed,n7,n6,n5,n4,n3,n2,n1,n0,theta,y,x,time_s\n";
  for (int k = 0; k < 10; ++k) text += "0,0,0,0,0,0,0,0,1," + std::to_string(0.1 * k) + ",2,3," + std::to_string(k) + "\n";
  const Status status = sysid::ParseRecording(text, "t.csv", &r);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_EQ(r.samples[4].time_s, 4);
  EXPECT_EQ(r.samples[4].x, 3);
  EXPECT_EQ(r.samples[4].open[0], 1);
}

std::string EventsError(const std::string& text) {
  std::vector<ValveEvent> events;
  const Status status = sysid::ParseValveEvents(text, "log.valves.csv", &events);
  EXPECT_FALSE(status.ok());
  return status.message();
}

TEST(SystemIdRecording, BadValveEventsNameFileLineAndWhatWasExpected) {
  const std::string head = "time_s,nozzle,open\n0.1,0,1\n0.2,0,0\n";
  EXPECT_EQ(EventsError(head + "0.15,1,1\n"),
            "log.valves.csv:4: column 'time_s': '0.15': expected events in time order (the event before is at 0.2 s)");
  EXPECT_EQ(EventsError(head + "0.3,8,1\n"), "log.valves.csv:4: column 'nozzle': '8': expected a nozzle 0..7");
  EXPECT_EQ(EventsError(head + "0.3,-1,1\n"), "log.valves.csv:4: column 'nozzle': '-1': expected a nozzle 0..7");
  EXPECT_EQ(EventsError(head + "0.3,2.5,1\n"), "log.valves.csv:4: column 'nozzle': '2.5': expected a nozzle 0..7");
  EXPECT_EQ(EventsError(head + "nan,1,1\n"), "log.valves.csv:4: column 'time_s': 'nan': expected a finite number");
  EXPECT_EQ(EventsError(head + "inf,1,1\n"), "log.valves.csv:4: column 'time_s': 'inf': expected a finite number");
  EXPECT_EQ(EventsError(head + "0.3,1,2\n"), "log.valves.csv:4: column 'open': '2': expected 0 (closed) or 1 (open)");
  EXPECT_EQ(EventsError("time_s,open\n"),
            "log.valves.csv:1: header has no column 'nozzle': expected a header row naming time_s, nozzle, open (by "
            "name, any order)");
  // Switches at the same time are one command: accepted.
  std::vector<ValveEvent> events;
  const Status status = sysid::ParseValveEvents(head + "0.2,1,1\n0.2,2,1\n", "ok.csv", &events);
  ASSERT_TRUE(status.ok()) << status.message();
  ASSERT_EQ(events.size(), 4u);
  EXPECT_EQ(events[3].nozzle, 2);
  EXPECT_TRUE(events[3].open);
}

// --- observability -------------------------------------------------------------------------------------------

// Plays `valves_at(period)` on the nominal platform at 240 Hz with motion-capture noise; timed: with the valve
// events.
template <typename F>
sysid::Recording Play(const pb::ExperimentConfig& config, F valves_at, bool timed = false) {
  PlatformTruth truth = PlatformTruth::Nominal(config);
  truth.tilt_accel_mps2 = {0.01, -0.005};
  PlatformSim sim(config, truth);
  sim.Reset(State::Zero());
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0, 1);
  sysid::Recording r;
  r.source = "played";
  std::uint8_t before = 0;
  for (int p = 0; p < 300; ++p) {
    const std::uint8_t v = valves_at(p);
    for (int i = 0; timed && i < kNozzleCount; ++i)
      if (((v ^ before) >> i) & 1) r.events.push_back({p * 0.1, i, static_cast<bool>((v >> i) & 1)});
    before = v;
    for (int k = 0; k < 24; ++k) {
      PoseSample s;
      s.time_s = (p * 24 + k) / 240.0;
      s.x = sim.state()[kX] + 0.001 * n(rng);
      s.y = sim.state()[kY] + 0.001 * n(rng);
      s.theta = sim.state()[kTheta] + DegToRad(0.1) * n(rng);
      for (int i = 0; i < kNozzleCount; ++i) s.open[i] = (v >> i) & 1;
      r.samples.push_back(s);
      sim.HoldValves(v, 1.0 / 240);
    }
  }
  if (timed) r.events_source = "played.valves.csv";
  return r;
}

TEST(SystemIdObservability, NoExcitationIsReportedNotEstimated) {
  const auto config = testing::PaperConfig();
  const auto fit = sysid::Fit({Play(config, [](int) { return 0; })}, config, sysid::FitOptionsFromConfig(config));
  EXPECT_FALSE(fit.ok);
  EXPECT_NE(fit.message.find("mass_kg, inertia_kgm2 and force_scale[0..7] are not observable: no nozzle was open"),
            std::string::npos)
      << fit.message;
  EXPECT_EQ(fit.calibration.force_scale_size(), 0);
}

TEST(SystemIdObservability, NozzleNeverFiredIsNamed) {
  const auto config = testing::PaperConfig();
  const Excitation excitation{ThrusterLayout(config.thrusters())};
  const auto fit = sysid::Fit({Play(config, [&](int p) { return excitation.Script(p * 0.1) & ~(1 << 5); })}, config,
                                sysid::FitOptionsFromConfig(config));
  EXPECT_FALSE(fit.ok);
  EXPECT_NE(fit.message.find("parameter force_scale[5] is not observable: nozzle 5 was open 0.00 s"), std::string::npos)
      << fit.message;
}

// Every pulse 0.2 s long: a valve that shortens each pulse looks exactly like a weaker nozzle.
TEST(SystemIdObservability, DelaysNeedPulsesOfTwoLengths) {
  const auto config = testing::PaperConfig();
  const auto one_length = [](int p) -> std::uint8_t {
    const int leader = (p / 16) % kNozzleCount, slot = p % 16;
    if (slot < 2) return 1 << leader;
    if (slot >= 7 && slot < 9) return 1 << (leader ^ 1);
    return 0;
  };
  const auto fit = sysid::Fit({Play(config, one_length, /*timed=*/true)}, config,
                                sysid::FitOptionsFromConfig(config));
  EXPECT_FALSE(fit.ok);
  EXPECT_NE(fit.message.find("parameters valve_open_delay_s, valve_close_delay_s are not observable: each nozzle's "
                             "commanded pulses differ in length by at most 0.000 s"),
            std::string::npos)
      << fit.message;
  // Without the delays the same recording fits.
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.fit_valve_delays = false;
  const auto plain = sysid::Fit({Play(config, one_length, /*timed=*/true)}, config, options);
  EXPECT_TRUE(plain.ok) << plain.message;
}

// Nozzles fired only in fixed torque-free pairs: each pair's total is seen, never how it splits between the two.
TEST(SystemIdObservability, NozzlesOnlyFiredInPairsAreNotObservable) {
  const auto config = testing::PaperConfig();
  const ThrusterLayout layout(config.thrusters());
  const auto fit = sysid::Fit({Play(config,
                                      [](int p) -> std::uint8_t {
                                        // Anchor k's nozzle 2k with the opposite anchor's 2(k+2)+1: pure force.
                                        const int k = (p / 8) % 2, phase = p % 8;
                                        if (phase == 0) return (1 << (2 * k)) | (1 << (2 * (k + 2) + 1));
                                        if (phase == 4) return (1 << (2 * k + 1)) | (1 << (2 * (k + 2)));
                                        return 0;
                                      })},
                                config, sysid::FitOptionsFromConfig(config));
  EXPECT_FALSE(fit.ok);
  EXPECT_NE(fit.message.find("are not observable: the recording cannot separate their effect"),
            std::string::npos)
      << fit.message;
  EXPECT_NE(fit.message.find("force_scale[0]"), std::string::npos) << fit.message;
  std::printf("%s\n", fit.message.c_str());
}

// --- the calibration applied to a config ---------------------------------------------------------------------

TEST(Calibration, CentresTheConfigOnTheEstimates) {
  auto config = testing::PaperConfig();
  pb::Calibration c;
  c.mutable_mass_kg()->set_value(6.5);
  c.mutable_mass_kg()->set_std_dev(0.01);
  c.mutable_inertia_kgm2()->set_value(0.2);
  c.mutable_inertia_kgm2()->set_std_dev(0.004);
  c.mutable_tilt_x_deg()->set_value(0.1);
  c.mutable_tilt_x_deg()->set_std_dev(0.001);
  c.mutable_tilt_y_deg()->set_value(-0.05);
  c.mutable_tilt_y_deg()->set_std_dev(0.001);
  for (int i = 0; i < kNozzleCount; ++i) {
    auto* e = c.add_force_scale();
    e->set_value(i == 3 ? 0.7 : 1.0);
    e->set_std_dev(0.002);
  }
  Status status = ApplyCalibration(c, &config);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_EQ(config.platform().mass_kg(), 6.5);
  EXPECT_EQ(config.platform().inertia_kgm2(), 0.2);
  EXPECT_NEAR(config.uncertainty().model_error().inertia_frac(), 0.06, 1e-12);  // 3 sigma = 6 %
  EXPECT_NEAR(config.uncertainty().model_error().mass_frac(), 0.01, 1e-12);     // the floor
  EXPECT_EQ(config.uncertainty().tilt().centre_x_deg(), 0.1);
  EXPECT_EQ(config.uncertainty().nozzles().force_scale_centre(3), 0.7);
  status = ValidateConfig(config);
  ASSERT_TRUE(status.ok()) << status.message();
  // Episodes drawn from it sit around the measured platform.
  for (int k = 0; k < 20; ++k) {
    const EpisodeConditions e = SampleConditions(config, k, true);
    EXPECT_NEAR(e.truth.mass_kg, 6.5, 6.5 * 0.0101);
    EXPECT_NEAR(e.truth.force_scale[3], 0.7, 0.7 * 0.021);
    EXPECT_NEAR(RadToDeg(std::asin(e.truth.tilt_accel_mps2.x() / kGravityMps2)), 0.1, 0.011);
  }
  c.mutable_mass_kg()->set_value(-1);
  status = ApplyCalibration(c, &config);
  EXPECT_FALSE(status.ok());
  EXPECT_EQ(status.message(), "mass_kg: -1: expected a finite value > 0");
}

// Measured valve delays: training draws every nozzle's delays around them, and as a truth every nozzle has them.
TEST(Calibration, MeasuredValveDelaysCentreTheValveTiming) {
  auto config = testing::PaperConfig();
  pb::Calibration c;
  c.mutable_mass_kg()->set_value(5.3);
  c.mutable_inertia_kgm2()->set_value(0.25);
  for (int i = 0; i < kNozzleCount; ++i) c.add_force_scale()->set_value(1.0);
  c.mutable_valve_open_delay_s()->set_value(0.004);
  c.mutable_valve_open_delay_s()->set_std_dev(0.0003);
  c.mutable_valve_close_delay_s()->set_value(0.0002);
  c.mutable_valve_close_delay_s()->set_std_dev(0.0001);
  Status status = ApplyCalibration(c, &config);
  ASSERT_TRUE(status.ok()) << status.message();
  status = ValidateConfig(config);
  ASSERT_TRUE(status.ok()) << status.message();
  const auto& v = config.uncertainty().valve_timing();
  EXPECT_TRUE(v.enabled());
  EXPECT_NEAR(v.min_open_delay_ms(), 3.1, 1e-9);  // 3 sigma = 0.9 ms
  EXPECT_NEAR(v.max_open_delay_ms(), 4.9, 1e-9);
  EXPECT_NEAR(v.min_close_delay_ms(), 0, 1e-12);   // the 0.5 ms floor, clipped at 0
  EXPECT_NEAR(v.max_close_delay_ms(), 0.7, 1e-9);
  const EpisodeConditions e = SampleConditions(config, 3, true);
  for (int i = 0; i < kNozzleCount; ++i) EXPECT_NEAR(e.truth.open_delay_s[i], 0.004, 0.0009 + 1e-12);
  const PlatformTruth truth = TruthFromCalibration(c);
  EXPECT_EQ(truth.open_delay_s[7], 0.004);
  EXPECT_EQ(truth.close_delay_s[0], 0.0002);
  c.mutable_valve_close_delay_s()->set_value(0.2);
  status = ValidateCalibration(c);
  EXPECT_FALSE(status.ok());
  EXPECT_EQ(status.message(), "valve_close_delay_s: 0.2: expected a value in [-0.05, 0.05] s");
  c.clear_valve_close_delay_s();
  status = ValidateCalibration(c);
  EXPECT_FALSE(status.ok());
  EXPECT_EQ(status.message(), "valve_open_delay_s, valve_close_delay_s: expected both or neither");
}

// --- the command line ------------------------------------------------------------------------------------------

TEST(SystemIdCli, SimulateFitTrainEndToEnd) {
  const std::string dir = testing::TempDir("sysid_cli");
  auto run = testing::Zerog("simulate --config " + testing::PaperConfigPath() +
                            " --scenario sysid --seed 4 --pose-rate 240 --out " + dir);
  ASSERT_EQ(run.code, 0) << run.out;
  run = testing::Zerog("sysid " + dir + "/pose_log.csv --config " + testing::PaperConfigPath() + " --out " + dir +
                       "/calibration.pbtxt");
  ASSERT_EQ(run.code, 0) << run.out;
  EXPECT_NE(run.out.find("inertia_kgm2"), std::string::npos) << run.out;
  EXPECT_NE(run.out.find("valve commands from " + dir + "/pose_log.valves.csv"), std::string::npos) << run.out;
  EXPECT_NE(run.out.find("open_delay"), std::string::npos) << run.out;
  pb::Calibration c;
  ASSERT_TRUE(google::protobuf::TextFormat::ParseFromString(testing::ReadText(dir + "/calibration.pbtxt"), &c));
  EXPECT_EQ(c.force_scale_size(), kNozzleCount);
  EXPECT_GT(c.inertia_kgm2().std_dev(), 0);
  // The paper config's valves are ideal: the fitted delays are zero within a few deviations.
  ASSERT_TRUE(c.has_valve_open_delay_s());
  EXPECT_LE(std::abs(c.valve_open_delay_s().value()), std::max(kDelayToleranceS, 5 * c.valve_open_delay_s().std_dev()));
  EXPECT_LE(std::abs(c.valve_close_delay_s().value()), std::max(kDelayToleranceS, 5 * c.valve_close_delay_s().std_dev()));

  // Training with it: the run folder's config is the calibrated one, and resuming with it still matches.
  const std::string tiny = testing::TinyConfig(dir);
  const std::string train = "train --config " + tiny + " --calibration " + dir + "/calibration.pbtxt --episodes 10 "
                            "--threads 1 --out " + dir + "/run";
  run = testing::Zerog(train);
  ASSERT_EQ(run.code, 0) << run.out;
  const auto stored = LoadConfig(dir + "/run/config.pbtxt");
  EXPECT_NEAR(stored.platform().inertia_kgm2(), c.inertia_kgm2().value(), 1e-12);
  EXPECT_EQ(stored.uncertainty().nozzles().force_scale_centre_size(), kNozzleCount);
  run = testing::Zerog(train + " --episodes 20");
  EXPECT_EQ(run.code, 0) << run.out;
  run = testing::Zerog("train --config " + tiny + " --episodes 30 --threads 1 --out " + dir + "/run");
  EXPECT_EQ(run.code, 2) << run.out;  // the same folder without the calibration is another config

  // Evaluating on the measured platform.
  run = testing::Zerog("eval --controller mpc --config " + tiny + " --truth " + dir + "/calibration.pbtxt --episodes 4 --json");
  EXPECT_EQ(run.code, 0) << run.out;
  EXPECT_NE(run.out.find("success_rate"), std::string::npos) << run.out;
}

TEST(SystemIdCli, BadRecordingsExitTwoWithOneLine) {
  const std::string dir = testing::TempDir("sysid_bad");
  const std::string empty = testing::WriteText(dir, "empty.csv", "");
  auto run = testing::Zerog("sysid " + empty + " --config " + testing::PaperConfigPath() + " --out " + dir + "/c.pbtxt");
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.out.find("empty.csv: empty"), std::string::npos) << run.out;
  std::string text = kHeader;
  for (int k = 0; k < 50; ++k) text += std::to_string(k * 0.1) + ",0,0,0,0,0,0,0,0,0,0,0\n";
  const std::string still = testing::WriteText(dir, "still.csv", text);
  run = testing::Zerog("sysid " + still + " --config " + testing::PaperConfigPath() + " --out " + dir + "/c.pbtxt");
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.out.find("not observable"), std::string::npos) << run.out;
  EXPECT_EQ(std::count(run.out.begin(), run.out.end(), '\n'), 1) << run.out;  // one line
  EXPECT_FALSE(std::filesystem::exists(dir + "/c.pbtxt"));
  // zerog simulate's 10 Hz trajectory.csv is a recording too (columns by name, the others ignored).
  ASSERT_EQ(testing::Zerog("simulate --config " + testing::PaperConfigPath() + " --scenario random --out " + dir).code, 0);
  sysid::Recording r;
  const Status status = sysid::ReadRecording(dir + "/trajectory.csv", &r);
  EXPECT_TRUE(status.ok()) << status.message();
  // A log's events file beside it is read, and its errors name it and the line.
  std::string log = kHeader;
  for (int k = 0; k < 20; ++k) log += std::to_string(k * 0.1) + ",0,0,0,0,0,0,0,0,0,0,0\n";
  const std::string flight = testing::WriteText(dir, "flight.csv", log);
  testing::WriteText(dir, "flight.valves.csv", "time_s,nozzle,open\n0.5,3,1\n0.4,3,0\n");
  run = testing::Zerog("sysid " + flight + " --config " + testing::PaperConfigPath() + " --out " + dir + "/c.pbtxt");
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.out.find(dir + "/flight.valves.csv:3: column 'time_s': '0.4': expected events in time order"),
            std::string::npos)
      << run.out;
  run = testing::Zerog("sysid --config " + testing::PaperConfigPath() + " --out " + dir + "/c.pbtxt");
  EXPECT_EQ(run.code, 2);
  EXPECT_NE(run.out.find("expected one or more recordings"), std::string::npos) << run.out;
}

}  // namespace
}  // namespace zerog
