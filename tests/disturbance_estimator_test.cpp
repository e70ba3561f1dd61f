#include "common/disturbance_estimator.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <iomanip>
#include <limits>
#include <numeric>
#include <random>
#include <sstream>
#include <vector>

#include "common/nozzle_monitor.h"
#include "common/platform.h"
#include "common/pwpf.h"
#include "common/thrusters.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

constexpr double kPi = std::numbers::pi;

// The nominal platform with the estimator on, at the lab's motion capture: 240 Hz, 1 mm and 0.1 deg; the noise
// levels are the ones suggested for the lab (tilt found in 1-2 s, 1 mN of noise on it).
pb::ExperimentConfig EstimatorConfig() {
  auto config = testing::NominalConfig();
  auto* e = config.mutable_estimator();
  e->set_enabled(true);
  e->set_pose_rate_hz(240);
  e->set_position_noise_m(0.001);
  e->set_attitude_noise_deg(0.1);
  e->set_force_noise_n(0.02);
  e->set_torque_noise_nm(0.002);
  e->set_force_drift_n(0.005);
  e->set_torque_drift_nm(0.0005);
  e->set_initial_force_n(0.5);
  e->set_initial_torque_nm(0.1);
  return config;
}

Eigen::Vector2d Rotate(double theta, double fx, double fy) {
  return {std::cos(theta) * fx - std::sin(theta) * fy, std::sin(theta) * fx + std::cos(theta) * fy};
}

// Noisy poses of a true state, as the motion capture reports them.
class MotionCapture {
 public:
  // noisy = false: the exact pose (the filter still assumes the configured noise).
  MotionCapture(const pb::ExperimentConfig& config, std::uint64_t seed, bool noisy = true)
      : rng_(seed),
        position_(0, noisy ? config.estimator().position_noise_m() : 0.0),
        attitude_(0, noisy ? DegToRad(config.estimator().attitude_noise_deg()) : 0.0) {}
  Eigen::Vector3d Pose(const State& s) {
    return {s[kX] + position_(rng_), s[kY] + position_(rng_), WrapAngle(s[kTheta] + attitude_(rng_))};
  }

 private:
  std::mt19937_64 rng_;
  std::normal_distribution<double> position_, attitude_;
};

// The lab: the platform simulator driven through the real nozzle chain (allocation, then PWPF at pwpf.rate_hz
// switching the valves), poses at estimator.pose_rate_hz with noise, starting pose_phase_s after the valves'
// clock, and a controller that commands every control period from the estimate. Time runs on an integer
// clock of 4 lcm(PWPF rate, pose rate) ticks per second, so that the three clocks' order is exact.
class Lab {
 public:
  // The body-frame wrench the controller commands at a control time, from the estimator.
  using Controller = std::function<Wrench(const DisturbanceEstimator&)>;
  // Called after every pose with the pose's time, the true state and the pose (lab frame).
  using Observer = std::function<void(double, const State&, const Eigen::Vector3d&)>;

  Lab(const pb::ExperimentConfig& config, const PlatformTruth& truth, std::uint64_t seed, int pose_phase_ticks = 0)
      : sim_(config, truth),
        pwpf_(config.pwpf()),
        layout_(config.thrusters()),
        estimator_(config),
        capture_(config, seed),
        valve_rate_(static_cast<long>(config.pwpf().rate_hz())),
        pose_rate_(static_cast<long>(config.estimator().pose_rate_hz())),
        ticks_per_s_(4 * std::lcm(valve_rate_, pose_rate_)),
        control_ticks_(std::lround(config.control_period_s() * ticks_per_s_)),
        pose_phase_(pose_phase_ticks) {}

  void Reset(const State& s) {
    sim_.Reset(s);
    pwpf_.Reset();
    estimator_.Reset();
    tick_ = 0;
    duty_.setZero();
  }

  // Runs for duration_s from the current time.
  void Run(double duration_s, const Controller& controller, const Observer& observer = {}) {
    const long end = tick_ + std::lround(duration_s * ticks_per_s_);
    const long valve_ticks = ticks_per_s_ / valve_rate_, pose_ticks = ticks_per_s_ / pose_rate_;
    std::uint8_t valves = pwpf_.valves();
    while (tick_ < end) {
      if (tick_ % control_ticks_ == 0) {
        const Wrench w = estimator_.ready() ? controller(estimator_) : Wrench::Zero();
        estimator_.Command(Seconds(tick_), w);
        duty_ = layout_.Allocate(w);
      }
      if (tick_ % valve_ticks == 0) valves = pwpf_.Step(duty_);
      const long next_valve = (tick_ / valve_ticks + 1) * valve_ticks;
      const long next_control = (tick_ / control_ticks_ + 1) * control_ticks_;
      const long next_pose = NextPose(pose_ticks);
      const long next = std::min({next_valve, next_control, next_pose, end});
      sim_.HoldValves(valves, static_cast<double>(next - tick_) / ticks_per_s_);
      tick_ = next;
      if ((tick_ - pose_phase_) % pose_ticks == 0 && tick_ >= pose_phase_) {
        const Eigen::Vector3d pose = capture_.Pose(sim_.state());
        estimator_.AddPose(Seconds(tick_), pose[0], pose[1], pose[2]);
        if (observer) observer(Seconds(tick_), sim_.state(), pose);
      }
    }
  }

  // A hand's push: lab-frame velocity and rate change now.
  void Kick(const Eigen::Vector2d& dv_mps, double dw_radps) { sim_.Kick(dv_mps, dw_radps); }

  const DisturbanceEstimator& estimator() const { return estimator_; }
  const State& truth() const { return sim_.state(); }

 private:
  double Seconds(long tick) const { return static_cast<double>(tick) / ticks_per_s_; }
  long NextPose(long pose_ticks) const {
    if (tick_ < pose_phase_) return pose_phase_;
    return pose_phase_ + ((tick_ - pose_phase_) / pose_ticks + 1) * pose_ticks;
  }

  PlatformSim sim_;
  PwpfModulator pwpf_;
  ThrusterLayout layout_;
  DisturbanceEstimator estimator_;
  MotionCapture capture_;
  long valve_rate_, pose_rate_, ticks_per_s_, control_ticks_, pose_phase_;
  long tick_ = 0;
  NozzleDuty duty_ = NozzleDuty::Zero();
};

// Holds the platform at the origin with a PD law on the estimate (about 1 rad/s), clamped to the limits.
Wrench HoldAtOrigin(const pb::ExperimentConfig& config, const DisturbanceEstimator& e) {
  const State s = e.state();
  const double m = config.platform().mass_kg(), j = config.platform().inertia_kgm2();
  const double fx = -m * s[kX] - 1.4 * m * s[kVx], fy = -m * s[kY] - 1.4 * m * s[kVy];
  const double torque = -j * s[kTheta] - 1.4 * j * s[kOmega];
  const Eigen::Vector2d body = Rotate(-s[kTheta], fx, fy);
  const double f = config.limits().force_n(), t = config.limits().torque_nm();
  return {std::clamp(body.x(), -f, f), std::clamp(body.y(), -f, f), std::clamp(torque, -t, t)};
}

// The filter's own model as the truth: lab-frame force and torque held over each piece, integrated exactly.
struct ModelTruth {
  double mass, inertia;
  Disturbance load = Disturbance::Zero();
  State s = State::Zero();
  // h seconds under the body-frame wrench, rotated by the attitude at the start (exact while omega = 0).
  void Advance(double h, const Wrench& body) {
    const Eigen::Vector2d f = Rotate(s[kTheta], body[0], body[1]);
    const double ax = (f.x() + load[0]) / mass, ay = (f.y() + load[1]) / mass, alpha = (body[2] + load[2]) / inertia;
    AdvanceSubstep(ax, ay, alpha, h, s[kX], s[kY], s[kVx], s[kVy], s[kTheta], s[kOmega]);
  }
};

struct Summary {
  double mean = 0, std = 0;
};
Summary Summarize(const std::vector<double>& v) {
  Summary s;
  for (double x : v) s.mean += x / v.size();
  for (double x : v) s.std += (x - s.mean) * (x - s.mean) / v.size();
  s.std = std::sqrt(s.std);
  return s;
}

// --- Disturbances on the simulator -----------------------------------------------------------------------

// 0.3 deg of tilt towards 40 deg, the platform held at the origin through the PWPF: the estimated force is the
// slope's m g sin(beta), in its direction, once a few seconds of poses have come in.
TEST(DisturbanceEstimator, FindsTheFloorTiltOnTheSimulatorThroughThePwpf) {
  const auto config = EstimatorConfig();
  PlatformTruth truth = PlatformTruth::Nominal(config);
  const double beta = DegToRad(0.3), direction = DegToRad(40);
  truth.tilt_accel_mps2 = kGravityMps2 * std::sin(beta) * Eigen::Vector2d(std::cos(direction), std::sin(direction));
  const Eigen::Vector2d slope_force = truth.mass_kg * truth.tilt_accel_mps2;
  Lab lab(config, truth, 11);
  State s0 = State::Zero();
  s0[kTheta] = DegToRad(20);
  lab.Reset(s0);
  const auto hold = [&](const DisturbanceEstimator& e) { return HoldAtOrigin(config, e); };
  lab.Run(3.0, hold);
  const Eigen::Vector2d at_3s = lab.estimator().disturbance().head<2>();
  std::vector<double> fx, fy, magnitude, angle;
  lab.Run(12.0, hold, [&](double, const State&, const Eigen::Vector3d&) {
    const Disturbance d = lab.estimator().disturbance();
    fx.push_back(d[0]);
    fy.push_back(d[1]);
    magnitude.push_back(d.head<2>().norm());
    angle.push_back(std::atan2(d[1], d[0]));
  });
  const Summary mx = Summarize(fx), my = Summarize(fy), mm = Summarize(magnitude), ma = Summarize(angle);
  std::cout << "slope force " << slope_force.norm() << " N at 40 deg; estimate at 3 s " << at_3s.norm() << " N at "
            << RadToDeg(std::atan2(at_3s.y(), at_3s.x())) << " deg; from 3 to 15 s: |F| " << mm.mean << " N, std Fx "
            << mx.std << " N, Fy " << my.std << " N, direction " << RadToDeg(ma.mean) << " deg\n";
  EXPECT_NEAR(at_3s.norm(), slope_force.norm(), 0.05 * slope_force.norm());
  EXPECT_NEAR(mm.mean, slope_force.norm(), 0.03 * slope_force.norm());
  EXPECT_NEAR(RadToDeg(ma.mean), 40.0, 2.0);
  EXPECT_LT(std::hypot(mx.std, my.std), 0.05 * slope_force.norm());
  // The filter's own account of its uncertainty covers the spread it shows.
  const Disturbance sd = lab.estimator().disturbance_std();
  EXPECT_GT(sd[0], 0.5 * mx.std);
}

// A hand's push on a tilted floor, held through the PWPF: without the jump test the filter reads the velocity
// jump as a load and the controller then pushes the wrong way for seconds; with it the load stays what it was.
TEST(DisturbanceEstimator, APushMovesTheVelocityNotTheLoad) {
  auto config = EstimatorConfig();
  PlatformTruth truth = PlatformTruth::Nominal(config);
  truth.tilt_accel_mps2 = kGravityMps2 * std::sin(DegToRad(0.2)) * Eigen::Vector2d(1, 0);
  const auto largest_change = [&](bool watch, long* jumps_before, long* jumps) {
    auto c = config;
    if (watch) {
      c.mutable_estimator()->set_jump_slack(1);
      c.mutable_estimator()->set_jump_threshold(8);
      c.mutable_estimator()->set_jump_rate_mps(0.2);
      c.mutable_estimator()->set_jump_rate_degps(20);
    }
    Lab lab(c, truth, 13);
    lab.Reset(State::Zero());
    const auto hold = [&](const DisturbanceEstimator& e) { return HoldAtOrigin(c, e); };
    lab.Run(10.0, hold);
    *jumps_before = lab.estimator().jumps();
    const Disturbance before = lab.estimator().disturbance();
    lab.Kick(Eigen::Vector2d(0.08, -0.05), DegToRad(8));
    Eigen::Vector3d largest = Eigen::Vector3d::Zero();
    lab.Run(3.0, hold, [&](double, const State&, const Eigen::Vector3d&) {
      largest = largest.cwiseMax((lab.estimator().disturbance() - before).cwiseAbs());
    });
    *jumps = lab.estimator().jumps();
    return largest;
  };
  long plain_before = 0, plain_jumps = 0, before = 0, jumps = 0;
  const Eigen::Vector3d plain = largest_change(false, &plain_before, &plain_jumps);
  const Eigen::Vector3d watched = largest_change(true, &before, &jumps);
  std::cout << "largest change of the load in the 3 s after the push (N, N, N m): without the jump test "
            << plain.transpose() << ", with it " << watched.transpose() << " (" << jumps << " jumps)\n";
  EXPECT_EQ(plain_jumps, 0);
  EXPECT_EQ(before, 0) << "no push in 10 s of holding through the PWPF";
  EXPECT_GE(jumps, 3) << "x, y and theta each jumped";
  EXPECT_GT(plain.head<2>().maxCoeff(), 0.05);
  EXPECT_LT(watched.head<2>().maxCoeff(), plain.head<2>().maxCoeff() / 3);
  EXPECT_LT(watched[2], plain[2] / 3);
}

// No tilt, the platform held through the PWPF: whatever the nozzles are commanded, the estimate stays near zero.
TEST(DisturbanceEstimator, CommandsThroughThePwpfAreNotTakenForADisturbance) {
  const auto config = EstimatorConfig();
  const PlatformTruth truth = PlatformTruth::Nominal(config);
  Lab lab(config, truth, 12, /*pose_phase_ticks=*/31);  // poses off the control clock: every command splits
  State s0 = State::Zero();
  s0 << 0.3, -0.2, 0.05, 0.02, DegToRad(30), DegToRad(3);
  lab.Reset(s0);
  const auto hold = [&](const DisturbanceEstimator& e) { return HoldAtOrigin(config, e); };
  lab.Run(3.0, hold);
  double largest_force = 0, largest_torque = 0;
  lab.Run(12.0, hold, [&](double, const State&, const Eigen::Vector3d&) {
    const Disturbance d = lab.estimator().disturbance();
    largest_force = std::max(largest_force, d.head<2>().norm());
    largest_torque = std::max(largest_torque, std::abs(d[2]));
  });
  std::cout << "largest |F| " << largest_force << " N, |M| " << largest_torque << " N m from 3 to 15 s\n";
  // A tenth of the 0.3 deg slope's force; a quarter of the weak nozzle's torque bias FindsAConstantTorqueBias finds.
  EXPECT_LT(largest_force, 0.027);
  EXPECT_LT(largest_torque, 0.005);
}

// The velocity estimate beside a finite difference of the same noisy poses, on the simulator.
TEST(DisturbanceEstimator, EstimatesVelocitiesFarBetterThanDifferencingPoses) {
  const auto config = EstimatorConfig();
  PlatformTruth truth = PlatformTruth::Nominal(config);
  truth.tilt_accel_mps2 = {0.004, -0.003};
  Lab lab(config, truth, 13);
  State s0 = State::Zero();
  s0 << -0.4, 0.3, 0.08, -0.05, DegToRad(-60), DegToRad(4);
  lab.Reset(s0);
  const auto hold = [&](const DisturbanceEstimator& e) { return HoldAtOrigin(config, e); };
  lab.Run(1.0, hold);
  double filter_v = 0, filter_w = 0, diff_v = 0, diff_w = 0;
  int n = 0;
  double last_t = -1;
  Eigen::Vector3d last_pose;
  lab.Run(10.0, hold, [&](double t, const State& s, const Eigen::Vector3d& pose) {
    const State e = lab.estimator().state();
    if (last_t >= 0) {
      const double dt = t - last_t;
      const Eigen::Vector2d dv((pose[0] - last_pose[0]) / dt - s[kVx], (pose[1] - last_pose[1]) / dt - s[kVy]);
      const double dw = WrapAngle(pose[2] - last_pose[2]) / dt - s[kOmega];
      diff_v += dv.squaredNorm();
      diff_w += dw * dw;
      filter_v += Eigen::Vector2d(e[kVx] - s[kVx], e[kVy] - s[kVy]).squaredNorm();
      filter_w += (e[kOmega] - s[kOmega]) * (e[kOmega] - s[kOmega]);
      ++n;
    }
    last_t = t;
    last_pose = pose;
  });
  const double rms_v = std::sqrt(filter_v / n), rms_w = std::sqrt(filter_w / n);
  const double rms_dv = std::sqrt(diff_v / n), rms_dw = std::sqrt(diff_w / n);
  std::cout << "velocity error rms: filter " << rms_v << " m/s, difference " << rms_dv << " m/s; rate: filter "
            << RadToDeg(rms_w) << " deg/s, difference " << RadToDeg(rms_dw) << " deg/s\n";
  EXPECT_LT(rms_v, 0.02 * rms_dv);
  EXPECT_LT(rms_w, 0.02 * rms_dw);
  // Well inside the success criteria (0.1 m/s, 1 deg/s): a twentieth and a fifth of them.
  EXPECT_LT(rms_v, config.success().velocity_mps() / 20);
  EXPECT_LT(RadToDeg(rms_w), config.success().rate_degps() / 5);
}

// --- Disturbances on the filter's own model -------------------------------------------------------------

// Poses at 240 Hz of a model truth under a sequence of body-frame commands, each taking effect at its time.
struct ModelRun {
  std::vector<double> times;
  std::vector<State> truth;
  std::vector<State> estimate;
  std::vector<Disturbance> load;
  Disturbance load_std;  // the filter's own, at the end
};

// The largest |load| per axis from from_s on.
Eigen::Vector3d LargestLoad(const ModelRun& run, double from_s) {
  Eigen::Vector3d worst = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < run.times.size(); ++i)
    if (run.times[i] >= from_s) worst = worst.cwiseMax(run.load[i].cwiseAbs());
  return worst;
}

// Commands `command(k)` at k * period + command_phase_s; poses at j / 240 s. With dated_late, the estimator
// is told each command at the first pose after it instead (the wrong timing, to show what it costs).
ModelRun RunModel(const pb::ExperimentConfig& config, ModelTruth truth, double duration_s, double period_s,
                  double command_phase_s, const std::function<Wrench(int)>& command, std::uint64_t seed,
                  bool dated_late = false, bool noisy = true) {
  DisturbanceEstimator est(config);
  MotionCapture capture(config, seed, noisy);
  ModelRun run;
  const double pose_dt = 1.0 / config.estimator().pose_rate_hz();
  int k = 0;
  double t = 0;
  Wrench in_force = Wrench::Zero();
  for (int j = 0; j * pose_dt <= duration_s; ++j) {
    const double pose_t = j * pose_dt;
    // The truth advances to the pose through every command change before it.
    while (k * period_s + command_phase_s <= pose_t) {
      const double tc = k * period_s + command_phase_s;
      truth.Advance(tc - t, in_force);
      t = tc;
      in_force = command(k);
      est.Command(dated_late ? pose_t : tc, in_force);
      ++k;
    }
    truth.Advance(pose_t - t, in_force);
    t = pose_t;
    const Eigen::Vector3d pose = capture.Pose(truth.s);
    est.AddPose(pose_t, pose[0], pose[1], pose[2]);
    run.times.push_back(pose_t);
    run.truth.push_back(truth.s);
    run.estimate.push_back(est.state());
    run.load.push_back(est.disturbance());
  }
  run.load_std = est.disturbance_std();
  return run;
}

ModelTruth NominalTruth(const pb::ExperimentConfig& config) {
  return {config.platform().mass_kg(), config.platform().inertia_kgm2()};
}

// The integral correction is for an offset the platform holds, not for its passage: coasting back through the
// zone after a push at 2 cm/s, it winds up without the speed zone, and with it stays 0 until the platform rests.
TEST(DisturbanceEstimator, TheIntegralWaitsUntilThePlatformHasStopped) {
  const auto correction_x = [](double zone_mps, const State& start) {
    auto config = EstimatorConfig();
    auto* e = config.mutable_estimator();
    e->set_integral_gain(0.2);
    e->set_integral_limit_n(0.3);
    e->set_integral_zone_m(0.1);
    e->set_integral_zone_deg(5);
    e->set_integral_zone_mps(zone_mps);
    DisturbanceEstimator est(config);
    MotionCapture capture(config, 41);
    ModelTruth truth = NominalTruth(config);
    truth.s = start;
    for (int j = 0; j <= 6 * 240; ++j) {
      if (j > 0) truth.Advance(1.0 / 240, Wrench::Zero());
      const Eigen::Vector3d pose = capture.Pose(truth.s);
      est.AddPose(j / 240.0, pose[0], pose[1], pose[2]);
    }
    return est.load()[0] - est.disturbance()[0];
  };
  State coasting = State::Zero();
  coasting[kX] = 0.08;
  coasting[kVx] = -0.02;  // from 8 cm to -4 cm in 6 s
  State resting = State::Zero();
  resting[kX] = 0.02;
  const double wound = correction_x(0, coasting), waited = correction_x(0.005, coasting);
  const double at_rest = correction_x(0.005, resting);
  std::cout << "integral correction after 6 s: coasting " << wound << " N (no speed zone), " << waited
            << " N (0.005 m/s); at rest 2 cm off " << at_rest << " N\n";
  EXPECT_GT(std::abs(wound), 0.01);
  EXPECT_LT(std::abs(waited), 0.1 * std::abs(wound));
  EXPECT_GT(at_rest, 0.8 * 0.2 * 0.02 * 6);  // c' = k x from the first poses on
}

TEST(DisturbanceEstimator, FindsAConstantTorqueBias) {
  const auto config = EstimatorConfig();
  ModelTruth truth = NominalTruth(config);
  truth.load << 0.0, 0.0, 0.02;  // a weak nozzle's bias: 2 % of one nozzle's torque
  // Torque commands that swing the attitude back and forth, changing every 0.1 s between poses.
  const auto command = [](int k) { return Wrench(0, 0, 0.05 * std::sin(0.3 * k)); };
  const ModelRun run = RunModel(config, truth, 10.0, 0.1, 0.0017, command, 21);
  std::vector<double> late;
  for (std::size_t i = 0; i < run.times.size(); ++i)
    if (run.times[i] >= 4) late.push_back(run.load[i][2]);
  const Summary m = Summarize(late);
  std::cout << "torque bias 0.02 N m: estimate from 4 to 10 s " << m.mean << " +- " << m.std << " N m\n";
  EXPECT_NEAR(m.mean, 0.02, 0.001);
  EXPECT_LT(m.std, 0.001);
  const Eigen::Vector3d worst = LargestLoad(run, 4);
  EXPECT_LT(worst[0], 4 * run.load_std[0]);
  EXPECT_LT(worst[1], 4 * run.load_std[1]);
}

// Large commands that change between poses, 1.7 ms after one. On exact poses of the filter's own model, the split
// at the command's time explains every pose: the load stays zero to rounding, while the same commands dated at the
// next pose leave a load. On noisy poses the load stays within the filter's own uncertainty.
TEST(DisturbanceEstimator, ACommandBetweenPosesIsNotTakenForADisturbance) {
  const auto config = EstimatorConfig();
  ModelTruth truth = NominalTruth(config);
  truth.s[kTheta] = DegToRad(30);
  const auto sign = [](int k) { return k % 2 == 0 ? 1.0 : -1.0; };  // alternating: the platform stays near
  const auto force = [&](int k) { return Wrench(0.8 * sign(k), -0.6 * sign(k), 0); };
  const auto torque = [&](int k) { return Wrench(0, 0, 0.3 * sign(k)); };
  for (const auto& command : {std::function<Wrench(int)>(force), std::function<Wrench(int)>(torque)}) {
    const Eigen::Vector3d split = LargestLoad(RunModel(config, truth, 10.0, 0.1, 0.0017, command, 22, false, false), 0);
    const Eigen::Vector3d late = LargestLoad(RunModel(config, truth, 10.0, 0.1, 0.0017, command, 22, true, false), 0);
    std::cout << "exact poses, largest load: split at the command " << split.transpose() << "; dated at the next pose "
              << late.transpose() << "\n";
    EXPECT_LT(split.maxCoeff(), 1e-9) << split.transpose();
    EXPECT_GT(late.maxCoeff(), 1e-4) << late.transpose();
  }
  const auto both = [&](int k) { return Wrench(force(k) + torque(k)); };
  const ModelRun noisy = RunModel(config, truth, 10.0, 0.1, 0.0017, both, 22);
  const Eigen::Vector3d worst = LargestLoad(noisy, 2);
  std::cout << "noisy poses, largest load from 2 s: " << worst.transpose() << " (filter std "
            << noisy.load_std.transpose() << ")\n";
  EXPECT_TRUE((worst.array() < 4 * noisy.load_std.array()).all()) << worst.transpose();
}

// At theta = 90 deg a body-frame push along x moves the platform along lab y: the filter rotates the command by
// its attitude estimate, so the push is explained by the command and not by a load (a command taken unrotated
// would leave a 0.5 N load).
TEST(DisturbanceEstimator, RotatesTheBodyFrameCommandIntoTheLabFrame) {
  const auto config = EstimatorConfig();
  ModelTruth truth = NominalTruth(config);
  truth.s[kTheta] = kPi / 2;
  const auto command = [](int) { return Wrench(0.5, 0, 0); };
  const ModelRun exact = RunModel(config, truth, 4.0, 0.1, 0.0, command, 23, false, false);
  const State& s = exact.truth.back();
  ASSERT_GT(s[kVy], 0.3);  // the truth itself: pushed along +y
  EXPECT_NEAR(s[kVx], 0, 1e-9);
  EXPECT_LT(LargestLoad(exact, 0).maxCoeff(), 1e-9) << LargestLoad(exact, 0).transpose();
  EXPECT_NEAR(exact.estimate.back()[kVy], s[kVy], 1e-9);
  const ModelRun noisy = RunModel(config, truth, 4.0, 0.1, 0.0, command, 23);
  const Eigen::Vector3d worst = LargestLoad(noisy, 1);
  EXPECT_TRUE((worst.array() < 4 * noisy.load_std.array()).all()) << worst.transpose();
  EXPECT_NEAR(noisy.estimate.back()[kVy], s[kVy], 0.005);
  EXPECT_NEAR(noisy.estimate.back()[kVx], s[kVx], 0.005);
}

// Spinning at 1 rad/s through +-pi: the attitude estimate follows across the wrap and is reported in (-pi, pi].
TEST(DisturbanceEstimator, FollowsTheAttitudeAcrossPlusMinusPi) {
  const auto config = EstimatorConfig();
  ModelTruth truth = NominalTruth(config);
  truth.s[kTheta] = 3.0;
  truth.s[kOmega] = 1.0;
  DisturbanceEstimator est(config);
  MotionCapture capture(config, 24);
  double worst = 0, worst_rate = 0;
  for (int j = 0; j <= 240 * 8; ++j) {
    if (j > 0) truth.Advance(1.0 / 240, Wrench::Zero());
    const Eigen::Vector3d pose = capture.Pose(truth.s);
    est.AddPose(j / 240.0, pose[0], pose[1], pose[2]);
    const State e = est.state();
    ASSERT_GT(e[kTheta], -kPi);
    ASSERT_LE(e[kTheta], kPi);
    if (j >= 240 * 2) {
      worst = std::max(worst, std::abs(WrapAngle(e[kTheta] - truth.s[kTheta])));
      worst_rate = std::max(worst_rate, std::abs(e[kOmega] - truth.s[kOmega]));
    }
  }
  EXPECT_LT(RadToDeg(worst), 0.2);
  EXPECT_LT(RadToDeg(worst_rate), 1.0);
  EXPECT_LT(std::abs(est.disturbance()[2]), 0.005);
}

// --- Bad input ------------------------------------------------------------------------------------------

TEST(DisturbanceEstimator, IgnoresLateRepeatedAndNonFinitePoses) {
  const auto config = EstimatorConfig();
  DisturbanceEstimator est(config);
  EXPECT_FALSE(est.ready());
  est.Command(0, Wrench(0.2, 0.1, 0.01));
  for (int j = 0; j < 100; ++j) est.AddPose(j / 240.0, 0.001 * j, -0.0005 * j, 0.002 * j);
  ASSERT_TRUE(est.ready());
  const State s = est.state();
  const Disturbance d = est.disturbance(), sd = est.disturbance_std();
  const double t = est.last_pose_time_s();
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  est.AddPose(t, 1, 1, 1);                  // the same time again
  est.AddPose(t - 0.5, 1, 1, 1);            // earlier
  est.AddPose(t + 0.01, nan, 0, 0);
  est.AddPose(t + 0.01, 0, inf, 0);
  est.AddPose(t + 0.01, 0, 0, -inf);
  est.AddPose(nan, 0, 0, 0);
  est.Command(t + 0.001, Wrench(nan, 0, 0));  // ignored too: the command before stays in force
  est.Command(inf, Wrench(1, 0, 0));
  EXPECT_EQ(est.ignored_poses(), 6);
  EXPECT_EQ(est.ignored_commands(), 2);
  EXPECT_EQ(est.state(), s);
  EXPECT_EQ(est.disturbance(), d);
  EXPECT_EQ(est.disturbance_std(), sd);
  EXPECT_EQ(est.last_pose_time_s(), t);
  // A filter that never saw the bad input agrees exactly with this one on the next good pose.
  DisturbanceEstimator clean(config);
  clean.Command(0, Wrench(0.2, 0.1, 0.01));
  for (int j = 0; j < 100; ++j) clean.AddPose(j / 240.0, 0.001 * j, -0.0005 * j, 0.002 * j);
  est.AddPose(t + 1 / 240.0, 0.1, -0.05, 0.2);
  clean.AddPose(t + 1 / 240.0, 0.1, -0.05, 0.2);
  EXPECT_EQ(est.state(), clean.state());
  EXPECT_EQ(est.disturbance(), clean.disturbance());
  EXPECT_TRUE(est.state().allFinite());
  // Reset starts again from the next pose.
  est.Reset();
  EXPECT_FALSE(est.ready());
  est.AddPose(0.5, 1, 2, 3);
  EXPECT_EQ(est.state(), (State() << 1, 2, 0, 0, 3, 0).finished());
  EXPECT_EQ(est.disturbance(), Disturbance::Zero());
}

TEST(DisturbanceEstimator, RefusesANonPositiveNoiseOrMassNamingTheField) {
  auto config = EstimatorConfig();
  config.mutable_estimator()->set_force_drift_n(0);
  try {
    DisturbanceEstimator est(config);
    FAIL() << "accepted force_drift_n = 0";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("estimator.force_drift_n"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("expected a finite value > 0"), std::string::npos) << e.what();
  }
  config = EstimatorConfig();
  config.mutable_platform()->set_inertia_kgm2(std::numeric_limits<double>::quiet_NaN());
  try {
    DisturbanceEstimator est(config);
    FAIL() << "accepted inertia NaN";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("platform.inertia_kgm2"), std::string::npos) << e.what();
  }
}

// --- An independent implementation ----------------------------------------------------------------------

// tests/peers/estimator_reference.py implements the filter from protos/policy.proto's text with numpy (matrix
// exponentials for F, G and Q instead of the closed form). Both run the same event stream: commands between
// poses (several in one interval, one dated in the past), a pose gap, bad poses, a spin through +-pi, a reset.
TEST(DisturbanceEstimator, AgreesWithTheReferenceWrittenFromPolicyProto) {
  auto config = EstimatorConfig();
  // The integral correction too: a zone that the drifting, spinning truth enters and leaves, a limit it reaches.
  auto* integral = config.mutable_estimator();
  integral->set_jump_slack(1);  // and the jump test, which the commands the truth does not follow trip often
  integral->set_jump_threshold(8);
  integral->set_jump_rate_mps(0.2);
  integral->set_jump_rate_degps(20);
  integral->set_integral_gain(0.1);
  integral->set_integral_torque_gain(0.05);
  integral->set_integral_limit_n(0.2);
  integral->set_integral_limit_nm(0.01);
  integral->set_integral_zone_m(0.8);
  integral->set_integral_zone_deg(90);
  integral->set_integral_zone_mps(0.17);  // and the speed zone, which the estimated speeds cross both ways
  integral->set_integral_zone_degps(46);
  const std::string dir = testing::TempDir("estimator_reference");
  std::ostringstream events;
  events << std::setprecision(17);
  const auto& e = config.estimator();
  events << "param,platform.mass_kg," << config.platform().mass_kg() << "\n"
         << "param,platform.inertia_kgm2," << config.platform().inertia_kgm2() << "\n"
         << "param,estimator.position_noise_m," << e.position_noise_m() << "\n"
         << "param,estimator.attitude_noise_deg," << e.attitude_noise_deg() << "\n"
         << "param,estimator.force_noise_n," << e.force_noise_n() << "\n"
         << "param,estimator.torque_noise_nm," << e.torque_noise_nm() << "\n"
         << "param,estimator.force_drift_n," << e.force_drift_n() << "\n"
         << "param,estimator.torque_drift_nm," << e.torque_drift_nm() << "\n"
         << "param,estimator.initial_force_n," << e.initial_force_n() << "\n"
         << "param,estimator.initial_torque_nm," << e.initial_torque_nm() << "\n"
         << "param,estimator.integral_gain," << e.integral_gain() << "\n"
         << "param,estimator.integral_torque_gain," << e.integral_torque_gain() << "\n"
         << "param,estimator.integral_limit_n," << e.integral_limit_n() << "\n"
         << "param,estimator.integral_limit_nm," << e.integral_limit_nm() << "\n"
         << "param,estimator.integral_zone_m," << e.integral_zone_m() << "\n"
         << "param,estimator.integral_zone_deg," << e.integral_zone_deg() << "\n"
         << "param,estimator.integral_zone_mps," << e.integral_zone_mps() << "\n"
         << "param,estimator.integral_zone_degps," << e.integral_zone_degps() << "\n"
         << "param,estimator.jump_slack," << e.jump_slack() << "\n"
         << "param,estimator.jump_threshold," << e.jump_threshold() << "\n"
         << "param,estimator.jump_rate_mps," << e.jump_rate_mps() << "\n"
         << "param,estimator.jump_rate_degps," << e.jump_rate_degps() << "\n";
  DisturbanceEstimator est(config);
  std::vector<std::array<double, 16>> ours;
  const auto command = [&](double t, const Wrench& w) {
    events << "command," << t << "," << w[0] << "," << w[1] << "," << w[2] << "\n";
    est.Command(t, w);
  };
  const auto pose = [&](double t, double x, double y, double theta) {
    events << "pose," << t << "," << x << "," << y << "," << theta << "\n";
    est.AddPose(t, x, y, theta);
    const State s = est.state();
    const Disturbance d = est.disturbance(), sd = est.disturbance_std(), load = est.load();
    ours.push_back({t, s[0], s[1], s[2], s[3], s[4], s[5], d[0], d[1], d[2], sd[0], sd[1], sd[2], load[0], load[1],
                    load[2]});
  };
  ModelTruth truth = NominalTruth(config);
  truth.load << 0.15, -0.1, 0.01;
  truth.s << 0.2, -0.1, 0.02, 0.01, 2.9, 0.6;
  MotionCapture capture(config, 31);
  std::mt19937_64 rng(32);
  std::uniform_real_distribution<double> unit(-1, 1), gap(0, 1.0 / 240);
  command(-0.05, Wrench(0.1, 0.2, 0.0));   // before the first pose: in force at it
  command(0.0005, Wrench(-0.3, 0.1, 0.02));  // after the first pose, before the second
  double t = 0;
  long jumps = 0;
  for (int j = 0; j < 1500; ++j) {
    const double pose_t = j / 240.0 + (j >= 700 ? 0.4 : 0.0);  // a 0.4 s gap in the poses
    truth.Advance(pose_t - t, Wrench::Zero());
    t = pose_t;
    const Eigen::Vector3d p = capture.Pose(truth.s);
    pose(pose_t, p[0], p[1], p[2]);
    if (j % 10 == 3) command(pose_t + gap(rng), Wrench(unit(rng), unit(rng), 0.3 * unit(rng)));
    if (j % 37 == 5) {  // two commands in one interval, then one dated before the last pose
      command(pose_t + 0.001, Wrench(unit(rng), unit(rng), 0.3 * unit(rng)));
      command(pose_t + 0.003, Wrench(unit(rng), unit(rng), 0.3 * unit(rng)));
    }
    if (j % 53 == 7) command(pose_t - 0.002, Wrench(unit(rng), unit(rng), 0.3 * unit(rng)));
    if (j % 41 == 9) {  // the later call, dated earlier, replaces the pending one
      command(pose_t + 0.002, Wrench(unit(rng), 0, 0));
      command(pose_t + 0.001, Wrench(0, 0, 0.1));
    }
    if (j == 300) pose(pose_t, p[0], p[1], p[2]);                    // repeated
    if (j == 301) pose(pose_t - 0.01, p[0], p[1], p[2]);             // late
    if (j == 302) pose(pose_t + 0.001, std::nan(""), p[1], p[2]);    // not finite
    if (j == 1000) {
      events << "reset\n";
      jumps += est.jumps();
      est.Reset();
    }
  }
  // The stream exercises the correction: the torque's reaches its limit; the force's grows and is then held
  // below its limit once the platform has left the zone.
  double largest_torque = 0;
  int held_rows = 0;
  for (std::size_t i = 1; i < ours.size(); ++i) {
    largest_torque = std::max(largest_torque, std::abs(ours[i][15] - ours[i][9]));
    const double cx = ours[i][13] - ours[i][7], previous = ours[i - 1][13] - ours[i - 1][7];
    if (cx != 0 && std::abs(cx - previous) < 1e-15 && std::abs(cx) < integral->integral_limit_n()) ++held_rows;
  }
  EXPECT_NEAR(largest_torque, integral->integral_limit_nm(), 1e-12);
  int near_fast = 0, near_slow = 0;  // within the position zone, faster or slower than the speed zone
  for (const auto& r : ours) {
    if (std::hypot(r[1], r[2]) > integral->integral_zone_m() || std::abs(r[5]) > DegToRad(integral->integral_zone_deg()))
      continue;
    const bool slow = std::hypot(r[3], r[4]) <= integral->integral_zone_mps() &&
                      std::abs(r[6]) <= DegToRad(integral->integral_zone_degps());
    ++(slow ? near_slow : near_fast);
  }
  EXPECT_GT(near_fast, 100) << "poses in the zone but too fast for the correction";
  EXPECT_GT(near_slow, 100) << "poses in the zone and slow enough";
  EXPECT_GT(held_rows, 100) << "rows with the force correction held outside the zone";
  jumps += est.jumps();
  EXPECT_GE(jumps, 5) << "the stream exercises the jump test";
  const std::string events_path = testing::WriteText(dir, "events.csv", events.str());
  const std::string out_path = dir + "/estimates.csv";
  const auto result = testing::Shell("/usr/bin/python3 " + std::string(ZEROG_SOURCE_DIR) +
                                     "/tests/peers/estimator_reference.py " + events_path + " > " + out_path);
  ASSERT_EQ(result.code, 0) << result.out;
  std::ifstream in(out_path);
  std::string line;
  std::size_t row = 0;
  double worst = 0;
  // Relative to the value, or to the quantity's scale where the value is smaller: 1 mm, 1 mm/s, 1 mrad, 1 mN.
  std::array<double, 16> floor;
  floor.fill(1e-3);
  floor[0] = 1;
  for (; std::getline(in, line); ++row) {
    ASSERT_LT(row, ours.size()) << line;
    std::stringstream fields(line);
    std::string field;
    for (int c = 0; c < 16; ++c) {
      ASSERT_TRUE(std::getline(fields, field, ',')) << line;
      const double theirs = std::stod(field), mine = ours[row][c];
      double diff = std::abs(theirs - mine);
      if (c == 5) diff = std::abs(WrapAngle(theirs - mine));
      const double relative = diff / std::max(std::abs(theirs), floor[c]);
      worst = std::max(worst, relative);
      ASSERT_LT(relative, 1e-9) << "row " << row << " column " << c << ": ours " << mine << ", reference " << theirs;
    }
  }
  EXPECT_EQ(row, ours.size());
  std::cout << row << " estimates, largest relative difference " << worst << "\n";
}

// The dead-nozzle monitor against a second implementation written from protos/policy.proto
// (tests/peers/nozzle_monitor_reference.py, on the reference filters above): the same nozzle named at every pose,
// the same evidence. The truth has a weak nozzle throughout and a dead one that changes halfway (no valve does
// that, but it makes the name move), under random firings.
TEST(NozzleMonitor, AgreesWithTheReferenceWrittenFromPolicyProto) {
  auto config = EstimatorConfig();
  auto* e = config.mutable_estimator();
  e->set_jump_slack(1);
  e->set_jump_threshold(8);
  e->set_jump_rate_mps(0.2);
  e->set_jump_rate_degps(20);
  e->set_failed_nozzle_evidence(150);
  e->set_failed_nozzle_memory_s(5);
  e->set_failed_nozzle_weak_scale(0.6);
  const ThrusterLayout layout(config.thrusters());
  std::ostringstream events;
  events << std::setprecision(17);
  for (const auto& [field, value] :
       std::vector<std::pair<std::string, double>>{{"platform.mass_kg", config.platform().mass_kg()},
                                                   {"platform.inertia_kgm2", config.platform().inertia_kgm2()},
                                                   {"position_noise_m", e->position_noise_m()},
                                                   {"attitude_noise_deg", e->attitude_noise_deg()},
                                                   {"force_noise_n", e->force_noise_n()},
                                                   {"torque_noise_nm", e->torque_noise_nm()},
                                                   {"force_drift_n", e->force_drift_n()},
                                                   {"torque_drift_nm", e->torque_drift_nm()},
                                                   {"initial_force_n", e->initial_force_n()},
                                                   {"initial_torque_nm", e->initial_torque_nm()},
                                                   {"jump_slack", e->jump_slack()},
                                                   {"jump_threshold", e->jump_threshold()},
                                                   {"jump_rate_mps", e->jump_rate_mps()},
                                                   {"jump_rate_degps", e->jump_rate_degps()},
                                                   {"failed_nozzle_evidence", e->failed_nozzle_evidence()},
                                                   {"failed_nozzle_memory_s", e->failed_nozzle_memory_s()},
                                                   {"failed_nozzle_weak_scale", e->failed_nozzle_weak_scale()}})
    events << "param," << (field.rfind("platform.", 0) == 0 ? "" : "estimator.") << field << "," << value << "\n";
  for (int k = 0; k < kNozzleCount; ++k) {
    const Wrench w = layout.NozzleWrench(k);
    events << "nozzle," << k << "," << w[0] << "," << w[1] << "," << w[2] << "\n";
  }
  NozzleMonitor monitor(config);
  ModelTruth truth = NominalTruth(config);
  truth.load << 0.05, -0.03, 0.002;
  MotionCapture capture(config, 41);
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> unit(0, 1);
  std::vector<std::array<double, 9>> ours;  // named, E_0..7 after each pose
  std::vector<int> names;                   // the nozzles named, in order
  // The truth: nozzle 0 at 60 %, nozzle 5 dead for the first 4 s, then nozzle 2 (named about 3 s and 10 s in).
  const auto realized = [&](NozzleDuty d, double time_s) {
    d[0] *= 0.6;
    d[time_s < 4 ? 5 : 2] = 0;
    return layout.WrenchOf(d);
  };
  constexpr double kRate = 240, kLag = 0.001;  // poses; a command comes kLag after the pose it follows
  NozzleDuty duty = NozzleDuty::Zero();
  for (int j = 0; j < 16 * 240; ++j) {
    const double pose_t = j / kRate;
    const NozzleDuty previous = duty;
    const bool commanding = j % 24 == 0;  // every 0.1 s
    if (commanding) {
      for (int k = 0; k < kNozzleCount; ++k) duty[k] = unit(rng) < 0.4 ? 0.2 + 0.8 * unit(rng) : 0.0;
      events << "duty," << pose_t + kLag;
      for (int k = 0; k < kNozzleCount; ++k) events << "," << duty[k];
      events << "\n";
      monitor.Command(pose_t + kLag, duty);
    }
    const Eigen::Vector3d p = capture.Pose(truth.s);
    events << "pose," << pose_t << "," << p[0] << "," << p[1] << "," << p[2] << "\n";
    monitor.AddPose(pose_t, p[0], p[1], p[2]);
    std::array<double, 9> row{static_cast<double>(monitor.failed_nozzle())};
    for (int k = 0; k < kNozzleCount; ++k) row[k + 1] = monitor.evidence(k);
    ours.push_back(row);
    if (monitor.failed_nozzle() >= 0 && (names.empty() || names.back() != monitor.failed_nozzle()))
      names.push_back(monitor.failed_nozzle());
    if (commanding) {
      truth.Advance(kLag, realized(previous, pose_t));
      truth.Advance(1 / kRate - kLag, realized(duty, pose_t));
    } else {
      truth.Advance(1 / kRate, realized(duty, pose_t));
    }
  }
  EXPECT_EQ(names, (std::vector<int>{5, 2})) << "the stream names the first dead nozzle, then the second";
  const std::string dir = testing::TempDir("nozzle_monitor_reference");
  const std::string events_path = testing::WriteText(dir, "events.csv", events.str());
  const std::string out_path = dir + "/names.csv";
  const auto result = testing::Shell("/usr/bin/python3 " + std::string(ZEROG_SOURCE_DIR) +
                                     "/tests/peers/nozzle_monitor_reference.py " + events_path + " > " + out_path);
  ASSERT_EQ(result.code, 0) << result.out;
  std::ifstream in(out_path);
  std::string line;
  std::size_t row = 0;
  double worst = 0;
  for (; std::getline(in, line); ++row) {
    ASSERT_LT(row, ours.size()) << line;
    std::stringstream fields(line);
    std::string field;
    ASSERT_TRUE(std::getline(fields, field, ',')) << line;  // the time
    for (int c = 0; c < 9; ++c) {
      ASSERT_TRUE(std::getline(fields, field, ',')) << line;
      const double theirs = std::stod(field), mine = ours[row][c];
      if (c == 0) {
        ASSERT_EQ(mine, theirs) << "pose " << row << ": we name " << mine << ", the reference " << theirs;
        continue;
      }
      const double relative = std::abs(theirs - mine) / std::max(std::abs(theirs), 1.0);  // nats
      worst = std::max(worst, relative);
      ASSERT_LT(relative, 1e-6) << "pose " << row << " E_" << c - 1 << ": ours " << mine << ", reference " << theirs;
    }
  }
  EXPECT_EQ(row, ours.size());
  std::cout << row << " poses, largest relative difference of the evidence " << worst << "\n";
}

}  // namespace
}  // namespace zerog
