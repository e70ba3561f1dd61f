// What the policy sees: the observation built from the platform state, shared by the learner, the workers
// and the edge agent so that all of them form it identically. Depends on nothing but Eigen.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <string_view>

namespace zerog {

constexpr int kObservationSize = 7;
constexpr int kActionSize = 3;  // normalized body-frame wrench [Fx, Fy, M] / limits

// [x, y, vx, vy, cos theta, sin theta, omega] (m, m/s, -, -, rad/s): the angle as cos/sin has no wrap.
using Observation = Eigen::Matrix<float, kObservationSize, 1>;

inline constexpr std::array<std::string_view, kObservationSize> kObservationNames = {
    "x", "y", "vx", "vy", "cos_theta", "sin_theta", "omega"};
inline constexpr std::string_view kObservationDescription =
    "[x, y, vx, vy, cos(theta), sin(theta), omega] from the lab-frame state [x, y, vx, vy, theta, omega] "
    "(m, m/s, rad, rad/s); theta as cos/sin";

// cos/sin are already of unit scale and are not normalized (mean 0, std 1 kept for them).
constexpr bool IsNormalized(int index) { return index != 4 && index != 5; }

inline Observation FromState(const Eigen::Matrix<double, 6, 1>& s) {
  Observation o;
  o << static_cast<float>(s[0]), static_cast<float>(s[1]), static_cast<float>(s[2]),
      static_cast<float>(s[3]), static_cast<float>(std::cos(s[4])), static_cast<float>(std::sin(s[4])),
      static_cast<float>(s[5]);
  return o;
}

}  // namespace zerog
