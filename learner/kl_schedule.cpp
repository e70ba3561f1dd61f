#include "learner/kl_schedule.h"

#include <algorithm>

namespace zerog::learner {

namespace {
// Not std::clamp: that is undefined for lo > hi, and a schedule must not crash on a bad config.
double Clamp(double v, double lo, double hi) { return std::min(std::max(v, lo), hi); }
}  // namespace

KlAdaptiveSchedule::KlAdaptiveSchedule(const pb::PpoParams& p)
    : target_(p.kl_target()),
      factor_(p.kl_adapt_factor()),
      lr_min_(p.lr_min()),
      lr_max_(p.lr_max()),
      clip_min_(p.clip_min()),
      clip_max_(p.clip_max()),
      lr_(Clamp(p.lr_initial(), p.lr_min(), p.lr_max())),
      clip_(Clamp(p.clip_initial(), p.clip_min(), p.clip_max())) {}

KlAdaptiveSchedule::Change KlAdaptiveSchedule::Adapt(double kl) {
  Change change = Change::kNone;
  if (kl > 2.0 * target_) {
    lr_ /= factor_;
    clip_ /= factor_;
    change = Change::kShrunk;
  } else if (kl < 0.5 * target_) {
    lr_ *= factor_;
    clip_ *= factor_;
    change = Change::kGrown;
  }
  Restore(lr_, clip_);
  return change;
}

void KlAdaptiveSchedule::Restore(double learning_rate, double clip) {
  lr_ = Clamp(learning_rate, lr_min_, lr_max_);
  clip_ = Clamp(clip, clip_min_, clip_max_);
}

}  // namespace zerog::learner
