#include "common/disturbance_estimator.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>

namespace zerog {
namespace {

// Prior standard deviation of the rates at the first pose: a platform handed over nearly at rest.
constexpr double kInitialVelocityMps = 0.1;
constexpr double kInitialRateRadps = DegToRad(10);

void RequirePositive(const char* field, double value) {
  if (!(std::isfinite(value) && value > 0))
    throw std::invalid_argument(std::string("DisturbanceEstimator: ") + field + " = " + std::to_string(value) +
                                ": expected a finite value > 0");
}

}  // namespace

DisturbanceEstimator::DisturbanceEstimator(const pb::ExperimentConfig& config) {
  const auto& e = config.estimator();
  RequirePositive("platform.mass_kg", config.platform().mass_kg());
  RequirePositive("platform.inertia_kgm2", config.platform().inertia_kgm2());
  RequirePositive("estimator.position_noise_m", e.position_noise_m());
  RequirePositive("estimator.attitude_noise_deg", e.attitude_noise_deg());
  RequirePositive("estimator.force_noise_n", e.force_noise_n());
  RequirePositive("estimator.torque_noise_nm", e.torque_noise_nm());
  RequirePositive("estimator.force_drift_n", e.force_drift_n());
  RequirePositive("estimator.torque_drift_nm", e.torque_drift_nm());
  RequirePositive("estimator.initial_force_n", e.initial_force_n());
  RequirePositive("estimator.initial_torque_nm", e.initial_torque_nm());
  for (int a = 0; a < 2; ++a) {
    Axis& axis = axes_[a];
    axis.mass = config.platform().mass_kg();
    axis.r = e.position_noise_m() * e.position_noise_m();
    axis.q_rate = e.force_noise_n() * e.force_noise_n();
    axis.q_drift = e.force_drift_n() * e.force_drift_n();
    axis.p0_rate = kInitialVelocityMps * kInitialVelocityMps;
    axis.p0_drift = e.initial_force_n() * e.initial_force_n();
  }
  integral_gain_ = Eigen::Vector3d(e.integral_gain(), e.integral_gain(), e.integral_torque_gain());
  integral_limit_ = Eigen::Vector3d(e.integral_limit_n(), e.integral_limit_n(), e.integral_limit_nm());
  zone_m_ = e.integral_zone_m();
  zone_rad_ = DegToRad(e.integral_zone_deg());
  zone_mps_ = e.integral_zone_mps();
  zone_radps_ = DegToRad(e.integral_zone_degps());
  jump_slack_ = e.jump_slack();
  jump_threshold_ = e.jump_threshold();
  axes_[0].jump_rate = axes_[1].jump_rate = e.jump_rate_mps();
  axes_[2].jump_rate = DegToRad(e.jump_rate_degps());
  Axis& turn = axes_[2];
  turn.mass = config.platform().inertia_kgm2();
  turn.r = DegToRad(e.attitude_noise_deg()) * DegToRad(e.attitude_noise_deg());
  turn.q_rate = e.torque_noise_nm() * e.torque_noise_nm();
  turn.q_drift = e.torque_drift_nm() * e.torque_drift_nm();
  turn.p0_rate = kInitialRateRadps * kInitialRateRadps;
  turn.p0_drift = e.initial_torque_nm() * e.initial_torque_nm();
}

void DisturbanceEstimator::Reset() {
  for (Axis& axis : axes_) {
    axis.z.setZero();
    axis.p.setZero();
    axis.rise = axis.fall = axis.before_rise = axis.before_fall = 0;
  }
  command_body_.setZero();
  correction_.setZero();
  pending_count_ = 0;
  last_time_s_ = 0;
  poses_ = 0;
  ignored_poses_ = ignored_commands_ = 0;
  jumps_ = 0;
  innovation_variance_.setZero();
  normalized_innovation_.setZero();
}

void DisturbanceEstimator::Command(double time_s, const Wrench& wrench_body) {
  if (!std::isfinite(time_s) || !wrench_body.allFinite()) {
    ++ignored_commands_;
    return;
  }
  // The later call wins from its time on: pending commands dated at or after it are superseded.
  while (pending_count_ > 0 && pending_[pending_count_ - 1].time_s >= time_s) --pending_count_;
  if (ready() && time_s <= last_time_s_) {
    command_body_ = wrench_body;  // the past is not predicted again: in force from the last pose on
    return;
  }
  if (pending_count_ == kMaxPendingCommands) --pending_count_;
  pending_[pending_count_++] = {time_s, wrench_body};
}

void DisturbanceEstimator::AddPose(double time_s, double x, double y, double theta) {
  if (!std::isfinite(time_s) || !std::isfinite(x) || !std::isfinite(y) || !std::isfinite(theta) ||
      (ready() && time_s <= last_time_s_)) {
    ++ignored_poses_;
    return;
  }
  int applied = 0;  // pending commands that take effect at or before this pose
  if (!ready()) {
    while (applied < pending_count_ && pending_[applied].time_s <= time_s)
      command_body_ = pending_[applied++].wrench_body;
    const double pose[3] = {x, y, theta};
    for (int a = 0; a < 3; ++a) {
      Axis& axis = axes_[a];
      axis.z = Vec3(pose[a], 0, 0);
      axis.p = Vec3(axis.r, axis.p0_rate, axis.p0_drift).asDiagonal();
    }
  } else {
    // The attitude at the last pose rotates the command for the whole interval, every piece of it.
    const double c = std::cos(axes_[2].z[0]), s = std::sin(axes_[2].z[0]);
    double from = last_time_s_;
    while (applied < pending_count_ && pending_[applied].time_s <= time_s) {
      Predict(pending_[applied].time_s - from, c, s);
      from = pending_[applied].time_s;
      command_body_ = pending_[applied++].wrench_body;
    }
    Predict(time_s - from, c, s);
    const double innovations[3] = {x - axes_[0].z[0], y - axes_[1].z[0], WrapAngle(theta - axes_[2].z[0])};
    for (int a = 0; a < 3; ++a) {
      innovation_variance_[a] = axes_[a].p(0, 0) + axes_[a].r;
      normalized_innovation_[a] = innovations[a] / std::sqrt(innovation_variance_[a]);
      Correct(axes_[a], innovations[a]);
      WatchForJump(axes_[a], normalized_innovation_[a]);
    }
  }
  if (ready()) {
    // The integral correction, on the estimate (smoother than the pose), near the target only.
    const double dt = time_s - last_time_s_;
    const Vec3 at(axes_[0].z[0], axes_[1].z[0], WrapAngle(axes_[2].z[0]));
    const bool near = std::hypot(at[0], at[1]) <= zone_m_ && std::abs(at[2]) <= zone_rad_;
    const auto slow = [&] {
      return (zone_mps_ <= 0 || std::hypot(axes_[0].z[1], axes_[1].z[1]) <= zone_mps_) &&
             (zone_radps_ <= 0 || std::abs(axes_[2].z[1]) <= zone_radps_);
    };
    if (near && slow())
      correction_ = (correction_ + integral_gain_.cwiseProduct(at) * dt).cwiseMax(-integral_limit_).cwiseMin(integral_limit_);
  }
  for (int i = applied; i < pending_count_; ++i) pending_[i - applied] = pending_[i];
  pending_count_ -= applied;
  last_time_s_ = time_s;
  ++poses_;
}

// Exact discretization of  p' = r,  r' = (u + d + w_r) / m,  d' = w_d  over dt with u held (w_r, w_d white with
// PSDs q_rate, q_drift): F = exp(A dt), G = int exp(A s) B ds, and Q = int_0^dt exp(A s) L Qc L' exp(A s)' ds,
// where exp(A s) L = [[s/m, s^2/(2m)], [1/m, s/m], [0, 1]] (columns: w_r, w_d), integrated term by term.
void DisturbanceEstimator::Predict(double dt, double cos_theta, double sin_theta) {
  if (dt <= 0) return;
  const Wrench& b = command_body_;
  const double u[3] = {cos_theta * b[0] - sin_theta * b[1], sin_theta * b[0] + cos_theta * b[1], b[2]};
  const double dt2 = dt * dt, dt3 = dt2 * dt, dt4 = dt3 * dt, dt5 = dt4 * dt;
  for (int a = 0; a < 3; ++a) {
    Axis& axis = axes_[a];
    const double m = axis.mass, qr = axis.q_rate / (m * m), qd = axis.q_drift;
    Mat3 f;
    f << 1, dt, dt2 / (2 * m), 0, 1, dt / m, 0, 0, 1;
    const Vec3 g(dt2 / (2 * m), dt / m, 0);
    Mat3 q;
    q(0, 0) = qr * dt3 / 3 + qd * dt5 / (20 * m * m);
    q(0, 1) = qr * dt2 / 2 + qd * dt4 / (8 * m * m);
    q(0, 2) = qd * dt3 / (6 * m);
    q(1, 1) = qr * dt + qd * dt3 / (3 * m * m);
    q(1, 2) = qd * dt2 / (2 * m);
    q(2, 2) = qd * dt;
    q(1, 0) = q(0, 1);
    q(2, 0) = q(0, 2);
    q(2, 1) = q(1, 2);
    axis.z = f * axis.z + g * u[a];
    axis.p = f * axis.p * f.transpose() + q;
  }
}

// The position is measured: H = [1, 0, 0]. Joseph form, which keeps P symmetric and positive.
void DisturbanceEstimator::Correct(Axis& axis, double innovation) {
  const double s = axis.p(0, 0) + axis.r;
  const Vec3 k = axis.p.col(0) / s;
  Mat3 i_kh = Mat3::Identity();
  i_kh.col(0) -= k;
  axis.z += k * innovation;
  axis.p = i_kh * axis.p * i_kh.transpose() + (axis.r * k) * k.transpose();
}

void DisturbanceEstimator::WatchForJump(Axis& axis, double normalized) {
  if (jump_threshold_ <= 0) return;
  axis.rise = std::max(0.0, axis.rise + normalized - jump_slack_);
  axis.fall = std::max(0.0, axis.fall - normalized - jump_slack_);
  if (axis.rise > jump_threshold_ || axis.fall > jump_threshold_) {
    axis.z[2] = axis.rise > jump_threshold_ ? axis.before_rise : axis.before_fall;
    axis.p(1, 1) += axis.jump_rate * axis.jump_rate;
    axis.rise = axis.fall = 0;
    ++jumps_;
  }
  if (axis.rise == 0) axis.before_rise = axis.z[2];
  if (axis.fall == 0) axis.before_fall = axis.z[2];
}

double DisturbanceEstimator::log_likelihood() const {
  double sum = 0;
  for (int a = 0; a < 3; ++a)
    if (innovation_variance_[a] > 0)
      sum -= 0.5 * (normalized_innovation_[a] * normalized_innovation_[a] +
                    std::log(2 * std::numbers::pi * innovation_variance_[a]));
  return sum;
}

State DisturbanceEstimator::state() const {
  State s;
  s << axes_[0].z[0], axes_[1].z[0], axes_[0].z[1], axes_[1].z[1], WrapAngle(axes_[2].z[0]), axes_[2].z[1];
  return s;
}

Disturbance DisturbanceEstimator::disturbance() const {
  return Disturbance(axes_[0].z[2], axes_[1].z[2], axes_[2].z[2]);
}

Disturbance DisturbanceEstimator::disturbance_std() const {
  return Disturbance(std::sqrt(axes_[0].p(2, 2)), std::sqrt(axes_[1].p(2, 2)), std::sqrt(axes_[2].p(2, 2)));
}

}  // namespace zerog
