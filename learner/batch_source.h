// Where a training session's batches come from: rollout threads in this process (zerog train), or rollout worker
// processes over ZeroMQ (zerog-learner, learner_server.h). The session's loop is the same for both.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "policy.pb.h"
#include "trajectory.pb.h"
#include "worker/rollout_worker.h"

namespace zerog::learner {

class BatchSource {
 public:
  virtual ~BatchSource() = default;
  // What collects the episodes, for the "training ..." line ("4 rollout threads").
  virtual std::string Describe() const = 0;
  // Training episodes [first, first + count) acted by `policy` into *batch (resized to count, sorted by index).
  // False when stopped before the batch was complete.
  virtual bool Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
                       std::vector<pb::Trajectory>* batch) = 0;
};

// Rollout threads in this process, one RolloutWorker each. Every episode depends only on its index, so the batch
// is the same for any thread count, and the same as the worker processes'.
class RolloutThreads final : public BatchSource {
 public:
  RolloutThreads(const pb::ExperimentConfig& config, unsigned threads);
  std::string Describe() const override;
  bool Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
               std::vector<pb::Trajectory>* batch) override;

 private:
  std::vector<worker::RolloutWorker> workers_;
};

}  // namespace zerog::learner
