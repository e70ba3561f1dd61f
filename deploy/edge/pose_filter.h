// The state estimate from motion-capture poses: a least-squares line through the poses of the last window
// (per axis, angle unwrapped), evaluated at the newest pose. Gives position and velocity without the lag of a
// moving average for constant velocity; the policy was trained on true velocities, so the noise matters.
#pragma once

#include <array>

#include "common/state.h"

namespace zerog::edge {

class PoseFilter {
 public:
  explicit PoseFilter(double window_s) : window_s_(window_s) {}
  void Add(double time_s, double x, double y, double theta);
  // False until two poses are in the window.
  bool Estimate(State* state) const;
  void Clear() { count_ = 0; }

 private:
  static constexpr int kCapacity = 256;  // 1 s at 240 Hz; the window is shorter
  struct Sample {
    double t, x, y, theta;
  };
  std::array<Sample, kCapacity> ring_{};
  int head_ = 0, count_ = 0;  // head_ = index of the newest
  double window_s_;
};

}  // namespace zerog::edge
