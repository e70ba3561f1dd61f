// What the policy sees: the observation built from the state estimate (and, for STATE_AND_DISTURBANCE, the
// estimated disturbance), shared by the learner, the workers and the edge agent so that all of them form it
// identically.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <span>
#include <string_view>

#include "common/state.h"
#include "experiment.pb.h"

namespace zerog {

constexpr int kPaperObservationSize = 7;
constexpr int kMaxObservationSize = 10;
constexpr int kActionSize = 3;  // normalized body-frame wrench [Fx, Fy, M] / limits

// Sized by the observation kind, stored inline (no allocation on the control thread).
using Observation = Eigen::Matrix<float, Eigen::Dynamic, 1, 0, kMaxObservationSize, 1>;

inline constexpr std::array<std::string_view, kMaxObservationSize> kObservationNames = {
    "x", "y", "vx", "vy", "cos_theta", "sin_theta", "omega", "disturbance_fx", "disturbance_fy", "disturbance_m"};

inline pb::ObservationKind Resolved(pb::ObservationKind kind) {
  return kind == pb::OBSERVATION_UNSPECIFIED ? pb::PAPER_STATE : kind;
}
inline int ObservationSize(pb::ObservationKind kind) {
  return Resolved(kind) == pb::STATE_AND_DISTURBANCE ? kMaxObservationSize : kPaperObservationSize;
}
inline std::span<const std::string_view> ObservationNames(pb::ObservationKind kind) {
  return std::span<const std::string_view>(kObservationNames).first(ObservationSize(kind));
}
inline std::string_view ObservationDescription(pb::ObservationKind kind) {
  return Resolved(kind) == pb::STATE_AND_DISTURBANCE
             ? "[x, y, vx, vy, cos(theta), sin(theta), omega, dFx, dFy, dM] from the state estimate [x, y, vx, vy, "
               "theta, omega] (m, m/s, rad, rad/s, lab frame) and the estimated disturbance: its lab-frame force "
               "rotated into the body frame by -theta (N) and its torque (N m); theta as cos/sin"
             : "[x, y, vx, vy, cos(theta), sin(theta), omega] from the lab-frame state [x, y, vx, vy, theta, omega] "
               "(m, m/s, rad, rad/s); theta as cos/sin";
}

// cos/sin are already of unit scale and are not normalized (mean 0, std 1 kept for them).
constexpr bool IsNormalized(int index) { return index != 4 && index != 5; }

// The paper's observation of a state.
inline Observation FromState(const State& s) {
  Observation o(kPaperObservationSize);
  o << static_cast<float>(s[kX]), static_cast<float>(s[kY]), static_cast<float>(s[kVx]),
      static_cast<float>(s[kVy]), static_cast<float>(std::cos(s[kTheta])), static_cast<float>(std::sin(s[kTheta])),
      static_cast<float>(s[kOmega]);
  return o;
}

// The observation of `kind` from the state estimate and the disturbance estimate. The force goes into the body
// frame: the frame of the wrench the policy commands, so that cancelling it is a linear map.
inline Observation Observe(pb::ObservationKind kind, const State& s, const Disturbance& d) {
  Observation o = FromState(s);
  if (Resolved(kind) != pb::STATE_AND_DISTURBANCE) return o;
  const double c = std::cos(s[kTheta]), sn = std::sin(s[kTheta]);
  o.conservativeResize(kMaxObservationSize);
  o[7] = static_cast<float>(c * d[0] + sn * d[1]);
  o[8] = static_cast<float>(-sn * d[0] + c * d[1]);
  o[9] = static_cast<float>(d[2]);
  return o;
}

}  // namespace zerog
