// The rollout workers on the learner's own host as a training session's batch source (zerog-learner
// --local-workers N, which `zerog train --workers N` runs): one shared-memory batch (common/shared_batch.h) that
// the workers (zerog-worker --attach NAME) take episodes from one at a time, as the threads of one process would.
//
//   region:  /zerog-<pid>-<random> (0600), created here, unlinked once N workers joined, removed at the end
//   inputs:  each episode a worker wrote, parsed and held to ValidatePeerTrajectory (learner_server.h) as soon as the
//            learner wakes (a worker that finds nothing left to claim wakes it), so that most of a batch is parsed
//            while its last episodes still run
//   outputs: the batch sorted by index; a log line on stdout when a worker joins or ends, and when the learner
//            runs episodes itself: those of a worker that ended before writing them, and any it wrote that the
//            learner cannot take. So the batch never depends on the workers, only on the episode indices.
//   params:  the config (slots: its episodes per batch, of its time limit's steps), N
// A worker that stops without ending (SIGSTOP) holds its episode until it ends: the learner says so every 10 s.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "experiment.pb.h"
#include "learner/batch_source.h"
#include "policy.pb.h"
#include "trajectory.pb.h"

namespace zerog::learner {

struct LocalWorkerCounters {
  std::uint64_t joined = 0;
  std::uint64_t ended = 0;              // processes that ended while the learner ran
  std::uint64_t learner_episodes = 0;   // run by the learner: left by an ended worker, or not taken from one
  std::uint64_t invalid = 0;            // written but not taken (unparseable, invalid, oversized, another episode)
  std::string BriefReport() const;      // "local workers joined 2, ended 0, ..."
};

class LocalWorkers final : public BatchSource {
 public:
  // Throws std::invalid_argument for a config beyond the bounds (as LearnerServer), std::runtime_error when the
  // region cannot be made (naming the call and why).
  LocalWorkers(const pb::ExperimentConfig& config, unsigned workers, std::function<bool()> should_stop);
  ~LocalWorkers() override;  // tells the workers to exit
  LocalWorkers(const LocalWorkers&) = delete;
  LocalWorkers& operator=(const LocalWorkers&) = delete;

  const std::string& name() const;  // what zerog-worker --attach takes
  // Until `count` workers have joined, timeout_s has passed or should_stop() turns true; returns how many joined.
  int WaitForWorkers(int count, double timeout_s);
  void Shutdown();
  const LocalWorkerCounters& counters() const;

  std::string Describe() const override;
  bool Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
               std::vector<pb::Trajectory>* batch) override;

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace zerog::learner
