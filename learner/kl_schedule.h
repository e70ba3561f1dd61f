// Adaptive KL step control (Gaudet et al.): after each PPO update, a KL above 2 * target shrinks the
// learning rate and the clip range by a factor, a KL below target / 2 grows them, within bounds.
#pragma once

#include "experiment.pb.h"

namespace zerog::learner {

class KlAdaptiveSchedule {
 public:
  enum class Change { kNone, kShrunk, kGrown };

  explicit KlAdaptiveSchedule(const pb::PpoParams& params);

  Change Adapt(double measured_kl);

  double learning_rate() const { return lr_; }
  double clip() const { return clip_; }
  // For checkpoints; values are clamped to the bounds.
  void Restore(double learning_rate, double clip);

 private:
  double target_, factor_;
  double lr_min_, lr_max_, clip_min_, clip_max_;
  double lr_, clip_;
};

}  // namespace zerog::learner
