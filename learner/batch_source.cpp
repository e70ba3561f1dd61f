#include "learner/batch_source.h"

#include <stdexcept>

#include "common/parallel.h"

namespace zerog::learner {

RolloutThreads::RolloutThreads(const pb::ExperimentConfig& config, unsigned threads) {
  for (unsigned t = 0; t < std::max(1u, threads); ++t) workers_.emplace_back(config, kTrainingSeedStream);
}

std::string RolloutThreads::Describe() const { return std::to_string(workers_.size()) + " rollout threads"; }

bool RolloutThreads::Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
                             std::vector<pb::Trajectory>* batch) {
  for (auto& w : workers_) {
    const Status s = w.SetPolicy(policy);
    if (!s.ok()) throw std::runtime_error("learner produced an invalid policy: " + s.message());
  }
  batch->resize(count);
  ParallelFor(count, static_cast<unsigned>(workers_.size()),
              [&](unsigned t, int i) { workers_[t].RunTrainingEpisode(first + i, &(*batch)[i]); });
  return true;
}

}  // namespace zerog::learner
