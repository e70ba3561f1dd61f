#include "common/platform.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <stdexcept>
#include <string>

namespace zerog {

PlatformTruth PlatformTruth::Nominal(const pb::ExperimentConfig& config) {
  PlatformTruth t;
  t.mass_kg = config.platform().mass_kg();
  t.inertia_kgm2 = config.platform().inertia_kgm2();
  return t;
}

bool PlatformTruth::HasValveDelays() const {
  for (int i = 0; i < kNozzleCount; ++i)
    if (open_delay_s[i] != 0 || close_delay_s[i] != 0) return true;
  return false;
}

PlatformSim::PlatformSim(const pb::ExperimentConfig& config, const PlatformTruth& truth)
    : pwpf_(config.pwpf()),
      tilt_(truth.tilt_accel_mps2),
      inv_mass_(1.0 / truth.mass_kg),
      inv_inertia_(1.0 / truth.inertia_kgm2),
      h_(1.0 / config.pwpf().rate_hz()),
      substeps_(static_cast<int>(std::lround(config.control_period_s() * config.pwpf().rate_hz()))),
      delayed_(truth.HasValveDelays()),
      open_delay_s_(truth.open_delay_s),
      close_delay_s_(truth.close_delay_s) {
  for (int i = 0; i < kNozzleCount; ++i)
    if (!(open_delay_s_[i] >= 0 && open_delay_s_[i] <= 1 && close_delay_s_[i] >= 0 && close_delay_s_[i] <= 1))
      throw std::invalid_argument("nozzle " + std::to_string(i) + " valve delays " + std::to_string(open_delay_s_[i]) +
                                  ", " + std::to_string(close_delay_s_[i]) + " s: expected 0..1 s");
  if (substeps_ < 1 || substeps_ > 255)
    throw std::invalid_argument("pwpf.rate_hz * control_period_s = " + std::to_string(substeps_) +
                                ": expected 1..255 modulation periods per control step");
  const ThrusterLayout layout(config.thrusters());
  std::array<Wrench, kNozzleCount> nozzle;
  for (int i = 0; i < kNozzleCount; ++i) {
    const Nozzle& n = layout.nozzles()[i];
    const double c = std::cos(truth.misalignment_rad[i]), s = std::sin(truth.misalignment_rad[i]);
    const Eigen::Vector2d f = n.force_n * truth.force_scale[i] *
                              Eigen::Vector2d(c * n.direction.x() - s * n.direction.y(),
                                              s * n.direction.x() + c * n.direction.y());
    const double torque = n.position_m.x() * f.y() - n.position_m.y() * f.x();
    nozzle[i] = i == truth.failed_nozzle ? Wrench::Zero() : Wrench(f.x(), f.y(), torque);
  }
  for (int mask = 0; mask < 256; ++mask) {
    Wrench w = Wrench::Zero();
    for (int i = 0; i < kNozzleCount; ++i)
      if (mask & (1 << i)) w += nozzle[i];
    wrench_of_valves_[mask] = w;
  }
}

void PlatformSim::Reset(const State& s) {
  state_ = s;
  state_[kTheta] = WrapAngle(s[kTheta]);
  pwpf_.Reset();
  nozzle_seconds_ = 0;
  time_s_ = 0;
  commanded_ = thrusting_ = 0;
  pending_.clear();
}

void PlatformSim::Kick(const Eigen::Vector2d& dv_mps, double dw_radps) {
  state_[kVx] += dv_mps.x();
  state_[kVy] += dv_mps.y();
  state_[kOmega] += dw_radps;
}

namespace {

// cos and sin of a small angle (|d| <= 0.2 rad within one control step): series to d^8, d^9, exact to rounding
// there, and several times cheaper than std::cos/std::sin, which a hundred sub-steps a step would pay.
inline void CosSinSmall(double d, double& c, double& s) {
  const double d2 = d * d;
  c = 1.0 - d2 * (1.0 / 2 - d2 * (1.0 / 24 - d2 * (1.0 / 720 - d2 / 40320)));
  s = d * (1.0 - d2 * (1.0 / 6 - d2 * (1.0 / 120 - d2 * (1.0 / 5040 - d2 / 362880))));
}

// Adds the body-frame thrust u, rotated B -> I at the sub-step's midpoint orientation, to the acceleration: the
// sub-step of length dt starts `turned` from theta0 (cos c0, sin c0) and turns at w with angular acceleration alpha.
inline void AddThrust(const Wrench& u, double c0, double s0, double turned, double w, double alpha, double dt,
                      double inv_mass, double& ax, double& ay) {
  double cd, sd;
  CosSinSmall(turned + 0.5 * w * dt + 0.125 * alpha * dt * dt, cd, sd);
  const double cm = c0 * cd - s0 * sd, sm = s0 * cd + c0 * sd;
  ax += (cm * u[0] - sm * u[1]) * inv_mass;
  ay += (sm * u[0] + cm * u[1]) * inv_mass;
}

// Byte i of kSpread[mask] is bit i of mask: adding these counts every nozzle's open sub-steps in one add.
constexpr std::array<std::uint64_t, 256> MakeSpread() {
  std::array<std::uint64_t, 256> t{};
  for (int m = 0; m < 256; ++m)
    for (int i = 0; i < kNozzleCount; ++i)
      if (m & (1 << i)) t[m] |= std::uint64_t{1} << (8 * i);
  return t;
}
constexpr std::array<std::uint64_t, 256> kSpread = MakeSpread();

}  // namespace

namespace {
void SamplePose(PoseStream* poses, double t, double x, double y, double theta) {
  if (!poses || !(poses->period_s > 0) || t < poses->next_s - 1e-9) return;
  poses->poses.push_back({t, x, y, theta});
  while (poses->next_s <= t + 1e-9) poses->next_s += poses->period_s;
}
}  // namespace

NozzleDuty PlatformSim::Step(const NozzleDuty& duty, PoseStream* poses) {
  if (poses) poses->poses.clear();
  if (delayed_) return StepDelayed(duty, poses);
  const double t0 = time_s_;
  double x = state_[kX], y = state_[kY], vx = state_[kVx], vy = state_[kVy], w = state_[kOmega];
  const double theta0 = state_[kTheta];
  const double c0 = std::cos(theta0), s0 = std::sin(theta0);
  double turned = 0;  // theta - theta0
  std::uint64_t open_count = 0;  // 8 byte counters, <= 255 sub-steps per step (checked at construction)
  const double h = h_;
  for (int k = 0; k < substeps_; ++k) {
    const std::uint8_t valves = pwpf_.Step(duty);
    open_count += kSpread[valves];
    const Wrench& u = wrench_of_valves_[valves];
    const double alpha = u[2] * inv_inertia_;
    double ax = tilt_.x(), ay = tilt_.y();
    if (valves != 0) AddThrust(u, c0, s0, turned, w, alpha, h, inv_mass_, ax, ay);
    AdvanceSubstep(ax, ay, alpha, h, x, y, vx, vy, turned, w);
    if (poses) SamplePose(poses, t0 + (k + 1) * h, x, y, theta0 + turned);
  }
  state_ << x, y, vx, vy, WrapAngle(theta0 + turned), w;
  NozzleDuty open;
  int total = 0;
  for (int i = 0; i < kNozzleCount; ++i) {
    const int n = static_cast<int>((open_count >> (8 * i)) & 0xff);
    open[i] = static_cast<double>(n) / substeps_;
    total += n;
  }
  nozzle_seconds_ += total * h;
  time_s_ += substeps_ * h;
  return open;
}

// Step with valve delays: the same modulators, the thrust switched by Command/AdvanceDelayed (which count the
// thrust's time themselves). Kept apart so that the ideal valves' loop above stays as tight as it was.
NozzleDuty PlatformSim::StepDelayed(const NozzleDuty& duty, PoseStream* poses) {
  double x = state_[kX], y = state_[kY], vx = state_[kVx], vy = state_[kVy], w = state_[kOmega];
  const double theta0 = state_[kTheta];
  const double c0 = std::cos(theta0), s0 = std::sin(theta0);
  double turned = 0;
  std::uint64_t open_count = 0;
  for (int k = 0; k < substeps_; ++k) {
    const std::uint8_t valves = pwpf_.Step(duty);
    open_count += kSpread[valves];
    Command(valves);
    AdvanceDelayed(h_, c0, s0, x, y, vx, vy, turned, w);
    if (poses) SamplePose(poses, time_s_, x, y, theta0 + turned);  // AdvanceDelayed moved time_s_ on
  }
  state_ << x, y, vx, vy, WrapAngle(theta0 + turned), w;
  NozzleDuty open;
  for (int i = 0; i < kNozzleCount; ++i)
    open[i] = static_cast<double>((open_count >> (8 * i)) & 0xff) / substeps_;
  return open;
}

void PlatformSim::HoldValves(std::uint8_t valves, double duration_s) {
  const int n = std::max(1, static_cast<int>(std::ceil(duration_s / h_ - 1e-9)));
  const double h = duration_s / n;
  if (delayed_) {
    Command(valves);
    for (int k = 0; k < n; ++k) {
      double x = state_[kX], y = state_[kY], vx = state_[kVx], vy = state_[kVy], w = state_[kOmega], turned = 0;
      const double theta = state_[kTheta];
      AdvanceDelayed(h, std::cos(theta), std::sin(theta), x, y, vx, vy, turned, w);
      state_ << x, y, vx, vy, WrapAngle(theta + turned), w;
    }
    return;
  }
  time_s_ += duration_s;
  const Wrench& u = wrench_of_valves_[valves];
  const double alpha = u[2] * inv_inertia_;
  double x = state_[kX], y = state_[kY], vx = state_[kVx], vy = state_[kVy], w = state_[kOmega];
  double theta = state_[kTheta];
  for (int k = 0; k < n; ++k) {
    const double mid = theta + 0.5 * w * h + 0.125 * alpha * h * h;
    const double cm = std::cos(mid), sm = std::sin(mid);
    const double ax = tilt_.x() + (cm * u[0] - sm * u[1]) * inv_mass_;
    const double ay = tilt_.y() + (sm * u[0] + cm * u[1]) * inv_mass_;
    AdvanceSubstep(ax, ay, alpha, h, x, y, vx, vy, theta, w);
  }
  state_ << x, y, vx, vy, WrapAngle(theta), w;
  nozzle_seconds_ += std::popcount(valves) * duration_s;
}

void PlatformSim::Command(std::uint8_t valves) {
  std::uint8_t changed = valves ^ commanded_;
  commanded_ = valves;
  while (changed) {
    const int i = std::countr_zero(changed);
    changed &= changed - 1;
    const bool open = (valves >> i) & 1;
    const double at = time_s_ + (open ? open_delay_s_[i] : close_delay_s_[i]);
    // A command that overtakes the valve's pending change cancels it: a pulse too short to open the valve, or a
    // gap too short to close it.
    auto last = std::find_if(pending_.rbegin(), pending_.rend(), [&](const Transition& p) { return p.bit == i; });
    if (last != pending_.rend() && last->time_s >= at) {
      pending_.erase(std::next(last).base());
      continue;
    }
    const auto pos = std::upper_bound(pending_.begin(), pending_.end(), at,
                                      [](double t, const Transition& p) { return t < p.time_s; });
    pending_.insert(pos, Transition{at, static_cast<std::uint8_t>(i), open});
  }
}

void PlatformSim::AdvanceDelayed(double h, double c0, double s0, double& x, double& y, double& vx, double& vy,
                                 double& turned, double& w) {
  const double end = time_s_ + h;
  double t = time_s_;
  std::size_t applied = 0;
  for (;;) {
    for (; applied < pending_.size() && pending_[applied].time_s <= t; ++applied) {
      const std::uint8_t bit = static_cast<std::uint8_t>(1u << pending_[applied].bit);
      thrusting_ = pending_[applied].open ? (thrusting_ | bit) : (thrusting_ & ~bit);
    }
    const double until = applied < pending_.size() ? std::min(end, pending_[applied].time_s) : end;
    const double dt = until - t;
    if (dt > 0) {
      const Wrench& u = wrench_of_valves_[thrusting_];
      const double alpha = u[2] * inv_inertia_;
      double ax = tilt_.x(), ay = tilt_.y();
      if (thrusting_ != 0) {
        AddThrust(u, c0, s0, turned, w, alpha, dt, inv_mass_, ax, ay);
        nozzle_seconds_ += std::popcount(thrusting_) * dt;
      }
      AdvanceSubstep(ax, ay, alpha, dt, x, y, vx, vy, turned, w);
    }
    t = until;
    if (until >= end) break;
  }
  pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(applied));
  time_s_ = end;
}

}  // namespace zerog
