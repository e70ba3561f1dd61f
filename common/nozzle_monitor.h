// Which nozzle, if any, gives no thrust: a bank of disturbance estimators, one per hypothesis (all nozzles work;
// nozzle k is dead; with estimator.failed_nozzle_weak_scale, nozzle k is weak), fed the same poses and each the
// wrench its hypothesis expects from the commanded duties. The log-likelihoods of their innovations, summed with a
// forgetting time, choose: a dead nozzle is named once its evidence passes the threshold and every weak
// hypothesis's (a weak nozzle's bias also fits a dead neighbour, worse than its own weakness does). A valve that
// never opens does not heal, so no nozzle is un-named until Reset, but another dead nozzle takes the name when its
// evidence passes the named one's by the threshold. The controller flies on the named hypothesis's estimate and
// allocates without that nozzle. The rollout workers and the edge agent both run this class; protos/policy.proto
// spells it out. Without estimator.failed_nozzle_evidence it is the plain disturbance estimator.
#pragma once

#include <array>
#include <vector>

#include "common/disturbance_estimator.h"
#include "common/thrusters.h"
#include "experiment.pb.h"

namespace zerog {

class NozzleMonitor {
 public:
  // config.estimator must be valid and enabled.
  explicit NozzleMonitor(const pb::ExperimentConfig& config);

  void Reset();
  // The duties commanded from time_s on (DisturbanceEstimator::Command for each hypothesis's wrench).
  void Command(double time_s, const NozzleDuty& duty);
  void AddPose(double time_s, double x, double y, double theta);

  // The dead nozzle found (0..7), or -1.
  int failed_nozzle() const { return failed_; }
  // The estimate of the hypothesis in force.
  const DisturbanceEstimator& estimator() const { return filters_[failed_ + 1]; }
  // Log-likelihood ratio of "nozzle k is dead" against "all work" (nats).
  double evidence(int k) const { return evidence_[k]; }

 private:
  ThrusterLayout layout_;
  // [0]: all work; [1 + k]: nozzle k dead; [1 + 8 + k]: nozzle k weak (only [0] without the test)
  std::vector<DisturbanceEstimator> filters_;
  std::array<double, kNozzleCount> evidence_{}, weak_evidence_{};
  double threshold_ = 0, memory_s_ = 0, weak_scale_ = 0;
  int failed_ = -1;
};

}  // namespace zerog
