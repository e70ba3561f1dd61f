#include "common/nozzle_monitor.h"

#include <algorithm>
#include <cmath>

namespace zerog {

NozzleMonitor::NozzleMonitor(const pb::ExperimentConfig& config)
    : layout_(config.thrusters()),
      threshold_(config.estimator().failed_nozzle_evidence()),
      memory_s_(config.estimator().failed_nozzle_memory_s()),
      weak_scale_(config.estimator().failed_nozzle_weak_scale()) {
  const int hypotheses = threshold_ <= 0 ? 1 : weak_scale_ > 0 ? 2 * kNozzleCount + 1 : kNozzleCount + 1;
  filters_.assign(hypotheses, DisturbanceEstimator(config));
}

void NozzleMonitor::Reset() {
  for (DisturbanceEstimator& f : filters_) f.Reset();
  evidence_.fill(0);
  weak_evidence_.fill(0);
  failed_ = -1;
}

void NozzleMonitor::Command(double time_s, const NozzleDuty& duty) {
  const Wrench all = layout_.WrenchOf(duty);
  filters_[0].Command(time_s, all);
  if (filters_.size() == 1) return;
  for (int k = 0; k < kNozzleCount; ++k) {
    const Wrench nozzle = duty[k] * layout_.NozzleWrench(k);
    filters_[k + 1].Command(time_s, all - nozzle);
    if (weak_scale_ > 0) filters_[kNozzleCount + k + 1].Command(time_s, all - (1 - weak_scale_) * nozzle);
  }
}

void NozzleMonitor::AddPose(double time_s, double x, double y, double theta) {
  DisturbanceEstimator& all = filters_[0];
  const long before = all.pose_count();
  const double previous_s = all.last_pose_time_s();
  for (DisturbanceEstimator& f : filters_) f.AddPose(time_s, x, y, theta);
  // Only a correction of a later pose weighs: the first pose has no innovation, an ignored one changes nothing.
  if (filters_.size() == 1 || all.pose_count() == before || before == 0) return;
  const double forget = std::exp(-(time_s - previous_s) / memory_s_);
  const double all_likelihood = all.log_likelihood();
  double best_weak = -INFINITY;  // the largest weak hypothesis's evidence
  if (weak_scale_ > 0)
    for (int k = 0; k < kNozzleCount; ++k) {
      weak_evidence_[k] = forget * weak_evidence_[k] + filters_[kNozzleCount + k + 1].log_likelihood() - all_likelihood;
      best_weak = std::max(best_weak, weak_evidence_[k]);
    }
  for (int k = 0; k < kNozzleCount; ++k)
    evidence_[k] = forget * evidence_[k] + filters_[k + 1].log_likelihood() - all_likelihood;
  // Once one is named, another takes its place only by the threshold's margin over it: a dead nozzle beside a weak
  // one is sometimes named wrong, and flying on the wrong hypothesis would carry the platform away.
  const double bar = failed_ < 0 ? threshold_ : threshold_ + evidence_[failed_];
  int best = failed_;
  for (int k = 0; k < kNozzleCount; ++k)
    if (evidence_[k] > bar && evidence_[k] > best_weak && (best == failed_ || evidence_[k] > evidence_[best])) best = k;
  failed_ = best;
}

}  // namespace zerog
