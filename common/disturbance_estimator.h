// The disturbance estimator: a Kalman filter on the nominal model that turns motion-capture poses and the
// commanded wrench into the state and a constant unknown load (floor tilt, nozzle bias). The rollout workers
// and the edge agent both run this class, at the pose rate, so that the policy learns on what the agent computes.
//
// Per lab axis a in {x, y, theta}, with nominal mass (or inertia) m_a, state z = [position, rate, disturbance]:
//   position' = rate,  rate' = (u_a + d_a) / m_a,  d_a' = white noise
// where u is the commanded body-frame wrench rotated into the lab frame by the estimated attitude at the
// previous pose. Between poses u is held; the filter is discretized exactly for the elapsed time
// (protos/policy.proto spells out the matrices). The attitude's innovation is wrapped to (-pi, pi].
#pragma once

#include <Eigen/Core>
#include <array>

#include "common/state.h"
#include "experiment.pb.h"

namespace zerog {

class DisturbanceEstimator {
 public:
  // Nominal mass and inertia from config.platform, noise levels from config.estimator (which must be valid).
  explicit DisturbanceEstimator(const pb::ExperimentConfig& config);

  // Forgets everything: the next pose starts the filter again.
  void Reset();
  // The body-frame wrench commanded from time_s on (held until the next call). Poses before time_s predict with
  // the previous command; a pose interval that spans time_s is predicted in two pieces. A command dated at or
  // before the last pose is in force from that pose on; one dated at or before a pending command replaces it
  // (the later call wins). A non-finite time or wrench is ignored (counted in ignored_commands()).
  void Command(double time_s, const Wrench& wrench_body);
  // One pose (lab frame, m and rad) measured at time_s, later than the previous pose: predicts to time_s, then
  // corrects. The first pose after a Reset initializes the filter at rest with no disturbance. A pose not later
  // than the previous one, or with a non-finite value, is ignored: the estimate stays as it was.
  void AddPose(double time_s, double x, double y, double theta);

  bool ready() const { return poses_ > 0; }
  // The estimate at the last pose's time: [x, y, vx, vy, theta, omega], theta wrapped to (-pi, pi].
  State state() const;
  // The estimated disturbance: lab-frame force (N) and torque (N m).
  Disturbance disturbance() const;
  // What the controller cancels: the disturbance plus the integral correction (EstimatorParams.integral_gain).
  Disturbance load() const { return disturbance() + correction_; }
  const Disturbance& correction() const { return correction_; }
  // Standard deviations of the estimate's disturbance (N, N, N m), from the filter's covariance.
  Disturbance disturbance_std() const;
  double last_pose_time_s() const { return last_time_s_; }
  // Poses taken since the Reset, and the log-likelihood of the last later one's innovations (sum over the axes of
  // -(y^2 / S + ln(2 pi S)) / 2; 0 for a first pose).
  long pose_count() const { return poses_; }
  double log_likelihood() const;

  // Poses ignored so far (not later than the previous pose, or not finite), and commands ignored (not finite).
  long ignored_poses() const { return ignored_poses_; }
  long ignored_commands() const { return ignored_commands_; }
  // Pushes seen since the Reset (one per axis that jumped).
  long jumps() const { return jumps_; }

  // Commands dated after the last pose that one pose interval can hold; a further one replaces the last.
  static constexpr int kMaxPendingCommands = 16;

 private:
  using Vec3 = Eigen::Vector3d;
  using Mat3 = Eigen::Matrix3d;
  struct Axis {
    double mass = 1, r = 0, q_rate = 0, q_drift = 0, p0_rate = 0, p0_drift = 0;  // mass or inertia; variances
    Vec3 z = Vec3::Zero();  // [position, rate, disturbance]; theta unwrapped
    Mat3 p = Mat3::Zero();
    double jump_rate = 0;  // the rate's standard deviation added at a push (EstimatorParams.jump_*)
    double rise = 0, fall = 0;  // the CUSUMs g+ and g- of the normalized innovation
    double before_rise = 0, before_fall = 0;  // the disturbance when each was last 0
  };
  struct PendingCommand {
    double time_s;
    Wrench wrench_body;
  };
  // Advances every axis by dt under the command in force, rotated by the attitude (cos, sin) of the last pose.
  void Predict(double dt, double cos_theta, double sin_theta);
  void Correct(Axis& axis, double innovation);
  // After a correction with this normalized innovation: a push (EstimatorParams.jump_*) or not.
  void WatchForJump(Axis& axis, double normalized_innovation);

  Axis axes_[3];
  Wrench command_body_ = Wrench::Zero();  // in force at the last pose
  std::array<PendingCommand, kMaxPendingCommands> pending_{};  // dated after the last pose, in time order
  int pending_count_ = 0;
  double last_time_s_ = 0;
  long poses_ = 0;
  Disturbance correction_ = Disturbance::Zero();
  Eigen::Vector3d integral_gain_ = Eigen::Vector3d::Zero(), integral_limit_ = Eigen::Vector3d::Zero();
  double zone_m_ = 0, zone_rad_ = 0, zone_mps_ = 0, zone_radps_ = 0;
  double jump_slack_ = 0, jump_threshold_ = 0;
  long jumps_ = 0;
  // Of the last later pose, per axis: the innovation's variance S (0: none yet) and the normalized innovation, from
  // which log_likelihood() is computed only when asked (the nozzle monitor asks; the plain estimator does not).
  Vec3 innovation_variance_ = Vec3::Zero(), normalized_innovation_ = Vec3::Zero();
  long ignored_poses_ = 0, ignored_commands_ = 0;
};

}  // namespace zerog
