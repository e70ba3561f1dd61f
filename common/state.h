// The platform's state and wrench, as every room of zerog names them.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <numbers>

namespace zerog {

// s = [x, y, vx, vy, theta, omega] in the lab frame I (m, m/s, rad, rad/s).
using State = Eigen::Matrix<double, 6, 1>;
enum StateIndex : int { kX = 0, kY = 1, kVx = 2, kVy = 3, kTheta = 4, kOmega = 5 };

// u = [Fx, Fy, M]: force (N) and torque (N m), in the body frame B unless a name says lab frame.
using Wrench = Eigen::Vector3d;

// An unknown constant load on the platform besides its nozzles, [Fx, Fy, M]: a lab-frame force (N) and a yaw
// torque (N m). The floor's tilt is m g sin(beta) along the slope; weak or misaligned nozzles add a bias.
using Disturbance = Eigen::Vector3d;

// Normalized policy action: each component in [-1, 1], +-1 = the wrench limit.
using Action = Eigen::Vector3d;

// An action clipped into [-1, 1] per component (a NaN stays NaN).
inline Action ClipAction(const Action& a) { return a.cwiseMax(-1.0).cwiseMin(1.0); }

constexpr int kNozzleCount = 8;
using NozzleDuty = Eigen::Matrix<double, kNozzleCount, 1>;  // commanded duty in [0, 1] per nozzle

// Wraps an angle to (-pi, pi].
inline double WrapAngle(double a) {
  a = std::remainder(a, 2.0 * std::numbers::pi);
  return a <= -std::numbers::pi ? a + 2.0 * std::numbers::pi : a;
}

// Standard gravity: a floor tilted by beta accelerates the platform by kGravityMps2 * sin(beta).
constexpr double kGravityMps2 = 9.80665;

constexpr double DegToRad(double deg) { return deg * std::numbers::pi / 180.0; }
constexpr double RadToDeg(double rad) { return rad * 180.0 / std::numbers::pi; }

}  // namespace zerog
