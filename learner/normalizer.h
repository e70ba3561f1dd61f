// Running mean and standard deviation of observations (Welford, merged batch by batch in double),
// used to normalize the policy's and critic's inputs. cos/sin of theta are passed through unscaled.
#pragma once

#include <Eigen/Core>

#include "common/observation.h"

namespace zerog::learner {

class RunningNormalizer {
 public:
  using Stats = Eigen::VectorXd;

  // size: the observation's (ObservationSize of the config's kind).
  explicit RunningNormalizer(int size = kPaperObservationSize, float clip = 10.0f)
      : clip_(clip), mean_(Stats::Zero(size)), m2_(Stats::Zero(size)) {}
  int size() const { return static_cast<int>(mean_.size()); }

  // Merges the statistics of a batch of raw observations (size() x n).
  void Update(const Eigen::Ref<const Eigen::MatrixXf>& observations);

  // (raw - mean) / std, clipped to +-clip. in and out may be the same matrix.
  void Normalize(const Eigen::Ref<const Eigen::MatrixXf>& raw, Eigen::Ref<Eigen::MatrixXf> out) const;
  Observation Normalize(const Observation& raw) const;

  // What the policy applies: mean 0 and std 1 for the unnormalized fields and before any data.
  Observation mean() const;
  Observation std() const;
  float clip() const { return clip_; }

  // The accumulators, for checkpoints.
  double count() const { return count_; }
  const Stats& running_mean() const { return mean_; }
  const Stats& running_m2() const { return m2_; }
  // The sizes must be size().
  void Restore(double count, const Stats& mean, const Stats& m2);

 private:
  float clip_;
  double count_ = 0.0;
  Stats mean_;
  Stats m2_;  // sum of squared deviations from the mean
};

}  // namespace zerog::learner
