// The simulated platform: eq. (7)-(8) driven by the nozzle chain (allocation -> PWPF -> valves) under the
// episode's true parameters, which the MPC never sees.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "common/pwpf.h"
#include "common/state.h"
#include "common/thrusters.h"
#include "experiment.pb.h"

namespace zerog {

// What the platform really is in one episode.
struct PlatformTruth {
  double mass_kg = 0;
  double inertia_kgm2 = 0;
  Eigen::Vector2d tilt_accel_mps2 = Eigen::Vector2d::Zero();  // lab frame, g sin(beta) along the slope
  std::array<double, kNozzleCount> force_scale{1, 1, 1, 1, 1, 1, 1, 1};
  std::array<double, kNozzleCount> misalignment_rad{};  // thrust direction rotated about the nozzle
  int failed_nozzle = -1;                               // never opens; -1 = none
  // Solenoid valve timing: thrust starts open_delay_s after the command to open and stops close_delay_s after
  // the command to close. A pulse commanded shorter than open - close delay never opens the valve.
  std::array<double, kNozzleCount> open_delay_s{};
  std::array<double, kNozzleCount> close_delay_s{};

  bool HasValveDelays() const;

  static PlatformTruth Nominal(const pb::ExperimentConfig& config);
};

// The platform's motion over one sub-step of h seconds under constant lab-frame acceleration (ax, ay) and
// angular acceleration alpha: exact for constant inputs. The simulator and the system identification's model
// (with Ceres' Jets for T) both step with it, so that the fit sees the same physics.
template <typename T>
inline void AdvanceSubstep(const T& ax, const T& ay, const T& alpha, double h, T& x, T& y, T& vx, T& vy, T& theta,
                           T& w) {
  const double hh = 0.5 * h * h;
  x += vx * h + ax * hh;
  y += vy * h + ay * hh;
  vx += ax * h;
  vy += ay * h;
  theta += w * h + alpha * hh;
  w += alpha * h;
}

// The motion capture's view of a Step: the pose at the end of each sub-step where a pose falls due, every
// period_s from the first due time (so a 240 Hz stream lands on the 1 kHz sub-step grid, stamped exactly).
struct PoseStream {
  struct Pose {
    double time_s, x, y, theta;  // since Reset; theta unwrapped within the step
  };
  double period_s = 0;  // 0: no poses
  double next_s = 0;    // when the next pose falls due
  std::vector<Pose> poses;  // this Step's, cleared by each Step (capacity kept)
};

class PlatformSim {
 public:
  PlatformSim(const pb::ExperimentConfig& config, const PlatformTruth& truth);

  void Reset(const State& s);
  // One control period: the PWPF modulators turn the duties into valve switching at the modulation rate,
  // and the open nozzles' wrench drives the platform (exact for constant orientation; the rotation of the
  // thrust is taken at each sub-step's midpoint). Returns the fraction of the period each nozzle was open.
  NozzleDuty Step(const NozzleDuty& duty, PoseStream* poses = nullptr);
  // Valve patterns are commands: with the truth's valve delays the thrust follows each change late (the
  // returned fractions are the commanded ones; nozzle_seconds counts the thrust).
  // Holds the valve pattern (bit i = nozzle i open) for duration_s, bypassing the PWPF: how the system
  // identification excitation (common/sysid/excitation.h) plays whole periods. Same sub-step physics as Step.
  void HoldValves(std::uint8_t valves, double duration_s);
  // One modulation period with the valves as given instead of the internal PWPF: the platform driven by
  // valve commands from outside (zerog-platform-sim).
  void StepValves(std::uint8_t valves) { HoldValves(valves, h_); }
  double modulation_period_s() const { return h_; }
  // An impulsive push: lab-frame velocity and angular-velocity change.
  void Kick(const Eigen::Vector2d& dv_mps, double dw_radps);

  const State& state() const { return state_; }
  double nozzle_seconds() const { return nozzle_seconds_; }  // total open time of all nozzles
  int substeps() const { return substeps_; }
  double time_s() const { return time_s_; }  // since Reset

 private:
  // A valve's thrust switching on or off at time_s, the command's time plus its delay.
  struct Transition {
    double time_s;
    std::uint8_t bit;
    bool open;
  };
  // The valves with delays: schedules the thrust changes of a new command, then advances h seconds through
  // the thrust pattern, split where a change falls inside. Orientation relative to (c0, s0), as in Step.
  void Command(std::uint8_t valves);
  NozzleDuty StepDelayed(const NozzleDuty& duty, PoseStream* poses);
  void AdvanceDelayed(double h, double c0, double s0, double& x, double& y, double& vx, double& vy, double& turned,
                      double& w);

  std::array<Wrench, 256> wrench_of_valves_;  // body-frame wrench of every valve pattern, true nozzles
  PwpfModulator pwpf_;
  State state_ = State::Zero();
  Eigen::Vector2d tilt_;
  double inv_mass_, inv_inertia_, h_;
  int substeps_;
  double nozzle_seconds_ = 0;
  double time_s_ = 0;
  bool delayed_ = false;
  std::array<double, kNozzleCount> open_delay_s_{}, close_delay_s_{};
  std::uint8_t commanded_ = 0, thrusting_ = 0;  // the last command; the valves producing thrust now
  std::vector<Transition> pending_;             // sorted by time
};

}  // namespace zerog
