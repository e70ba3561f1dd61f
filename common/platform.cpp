#include "common/platform.h"

#include <cmath>

namespace zerog {

PlatformTruth PlatformTruth::Nominal(const pb::ExperimentConfig& config) {
  PlatformTruth t;
  t.mass_kg = config.platform().mass_kg();
  t.inertia_kgm2 = config.platform().inertia_kgm2();
  return t;
}

PlatformSim::PlatformSim(const pb::ExperimentConfig& config, const PlatformTruth& truth)
    : pwpf_(config.pwpf()),
      tilt_(truth.tilt_accel_mps2),
      inv_mass_(1.0 / truth.mass_kg),
      inv_inertia_(1.0 / truth.inertia_kgm2),
      h_(1.0 / config.pwpf().rate_hz()),
      substeps_(static_cast<int>(std::lround(config.control_period_s() * config.pwpf().rate_hz()))) {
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
}

void PlatformSim::Kick(const Eigen::Vector2d& dv_mps, double dw_radps) {
  state_[kVx] += dv_mps.x();
  state_[kVy] += dv_mps.y();
  state_[kOmega] += dw_radps;
}

namespace {
// Rotates (c, s) by a small angle d (|d| << 1 inside one modulation period): 5th-order series, exact to
// rounding for the angles a sub-step sees, and far cheaper than sin/cos a hundred times a step.
inline void RotateSmall(double d, double& c, double& s) {
  const double d2 = d * d;
  const double cd = 1.0 - d2 * (0.5 - d2 / 24.0);
  const double sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 / 120.0));
  const double nc = c * cd - s * sd;
  s = s * cd + c * sd;
  c = nc;
}
}  // namespace

NozzleDuty PlatformSim::Step(const NozzleDuty& duty) {
  double x = state_[kX], y = state_[kY], vx = state_[kVx], vy = state_[kVy];
  double theta = state_[kTheta], w = state_[kOmega];
  double c = std::cos(theta), s = std::sin(theta);
  std::array<int, kNozzleCount> open_count{};
  const double h = h_, hh = 0.5 * h * h;
  for (int k = 0; k < substeps_; ++k) {
    const std::uint8_t valves = pwpf_.Step(duty);
    for (int i = 0; i < kNozzleCount; ++i) open_count[i] += (valves >> i) & 1;
    const Wrench& u = wrench_of_valves_[valves];
    const double alpha = u[2] * inv_inertia_;
    // Orientation at the sub-step's midpoint, for the thrust rotation B -> I.
    double cm = c, sm = s;
    RotateSmall(0.5 * w * h + 0.125 * alpha * h * h, cm, sm);
    const double ax = (cm * u[0] - sm * u[1]) * inv_mass_ + tilt_.x();
    const double ay = (sm * u[0] + cm * u[1]) * inv_mass_ + tilt_.y();
    x += vx * h + ax * hh;
    y += vy * h + ay * hh;
    vx += ax * h;
    vy += ay * h;
    const double dtheta = w * h + alpha * hh;
    theta += dtheta;
    RotateSmall(dtheta, c, s);
    w += alpha * h;
  }
  state_ << x, y, vx, vy, WrapAngle(theta), w;
  NozzleDuty open;
  int total = 0;
  for (int i = 0; i < kNozzleCount; ++i) {
    open[i] = static_cast<double>(open_count[i]) / substeps_;
    total += open_count[i];
  }
  nozzle_seconds_ += total * h;
  return open;
}

}  // namespace zerog
