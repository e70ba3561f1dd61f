#include "learner/normalizer.h"

#include <algorithm>
#include <cmath>

namespace zerog::learner {

namespace {
// A field that never varies (e.g. a constant observation in a test) must not blow up the inputs.
constexpr double kMinStd = 1e-4;
}  // namespace

void RunningNormalizer::Update(const Eigen::Ref<const Eigen::MatrixXf>& observations) {
  const double n = static_cast<double>(observations.cols());
  if (n == 0) return;
  Stats batch_mean = Stats::Zero(size());
  for (Eigen::Index j = 0; j < observations.cols(); ++j) batch_mean += observations.col(j).cast<double>();
  batch_mean /= n;
  Stats batch_m2 = Stats::Zero(size());
  for (Eigen::Index j = 0; j < observations.cols(); ++j)
    batch_m2 += (observations.col(j).cast<double>() - batch_mean).array().square().matrix();
  // Chan et al.'s parallel merge of two (count, mean, M2) summaries.
  const double total = count_ + n;
  const Stats delta = batch_mean - mean_;
  mean_ += delta * (n / total);
  m2_ += batch_m2 + delta.array().square().matrix() * (count_ * n / total);
  count_ = total;
}

Observation RunningNormalizer::mean() const {
  Observation m = Observation::Zero(size());
  if (count_ < 1) return m;
  for (int i = 0; i < size(); ++i)
    if (IsNormalized(i)) m[i] = static_cast<float>(mean_[i]);
  return m;
}

Observation RunningNormalizer::std() const {
  Observation s = Observation::Ones(size());
  if (count_ < 2) return s;
  for (int i = 0; i < size(); ++i)
    if (IsNormalized(i)) s[i] = static_cast<float>(std::max(std::sqrt(m2_[i] / count_), kMinStd));
  return s;
}

void RunningNormalizer::Normalize(const Eigen::Ref<const Eigen::MatrixXf>& raw,
                                  Eigen::Ref<Eigen::MatrixXf> out) const {
  const Observation m = mean();
  const Observation s = std();
  for (Eigen::Index j = 0; j < raw.cols(); ++j)
    out.col(j) = ((raw.col(j) - m).cwiseQuotient(s)).cwiseMax(-clip_).cwiseMin(clip_);
}

Observation RunningNormalizer::Normalize(const Observation& raw) const {
  return ((raw - mean()).cwiseQuotient(std())).cwiseMax(-clip_).cwiseMin(clip_);
}

void RunningNormalizer::Restore(double count, const Stats& mean, const Stats& m2) {
  count_ = count;
  mean_ = mean;
  m2_ = m2;
}

}  // namespace zerog::learner
