// Pulse-width pulse-frequency modulators, one channel per nozzle: a first-order filter on the error between
// the commanded duty and the valve's state, followed by a Schmitt trigger that opens the valve when the
// filter output reaches u_on and closes it when it falls to u_off.
//   Tm f' = Km (r - y) - f,   y: 0 -> 1 when f >= u_on,  1 -> 0 when f <= u_off.
// Stepped exactly (zero-order hold on r - y) at the modulation rate.
#pragma once

#include <array>
#include <cstdint>

#include "common/state.h"
#include "experiment.pb.h"

namespace zerog {

class PwpfModulator {
 public:
  explicit PwpfModulator(const pb::PwpfParams& params);

  // Advances every channel by one modulation period with commanded duties r (clamped to [0, 1]).
  // Returns the valve states after the step as a bit mask (bit i = nozzle i open).
  std::uint8_t Step(const NozzleDuty& r);

  void Reset();
  std::uint8_t valves() const { return valves_; }
  double period_s() const { return period_s_; }

  // Closed-form static curve of one channel for a constant command r: on-time, off-time (s) and duty of
  // the limit cycle (0 below the dead zone r < u_on / km; 1 in saturation).
  struct PulseTimes {
    double on_s, off_s, duty;
  };
  static PulseTimes StaticPulse(const pb::PwpfParams& params, double r);

 private:
  double decay_;      // exp(-period / Tm)
  double gain_;       // Km (1 - decay)
  double u_on_, u_off_, period_s_;
  double keep_open_;  // smallest f that keeps an open valve open (just above u_off)
  std::array<double, kNozzleCount> filter_{};
  std::array<double, kNozzleCount> open_{};  // valve states as 0/1, so that Step is branch-free
  std::uint8_t valves_ = 0;
};

}  // namespace zerog
