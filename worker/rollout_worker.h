// The rollout worker's episode runner: samples an episode's uncertainty, flies the current policy through
// the nozzle chain (sampled actions for training, the mean for testing), with the MPC reference and the
// reward at every step, and reports the episode as a pb::Trajectory tagged with the acting policy version.
//
//   inputs:  pb::PolicySnapshot (SetPolicy), episode indices
//   outputs: pb::Trajectory (RunTrainingEpisode), EpisodeResult (RunTestEpisode)
//   params:  pb::ExperimentConfig, worker index; seeds = run seed + worker index + episode index
#pragma once

#include <cstdint>
#include <random>

#include "common/episode.h"
#include "common/policy.h"
#include "experiment.pb.h"
#include "trajectory.pb.h"

namespace zerog::worker {

class RolloutWorker {
 public:
  // Training episodes draw from seed_stream (common/uncertainty.h: kTrainingSeedStream for the learner's).
  RolloutWorker(const pb::ExperimentConfig& config, std::uint32_t seed_stream);

  // Installs a policy; an invalid snapshot is refused and the current policy kept.
  Status SetPolicy(const pb::PolicySnapshot& snapshot);
  bool has_policy() const { return policy_.loaded(); }
  std::uint64_t policy_version() const { return policy_.policy_version(); }

  // One training episode (60 s limit, Gaussian exploration), drawn from the episode's seed, written in one pass
  // into *out (cleared first; a reused message keeps its buffers).
  void RunTrainingEpisode(std::uint64_t episode_index, pb::Trajectory* out);
  pb::Trajectory RunTrainingEpisode(std::uint64_t episode_index);

  // One test episode with the deterministic mean action.
  EpisodeResult RunTestEpisode(const EpisodeConditions& conditions, bool record);


 private:
  pb::ExperimentConfig config_;
  std::uint32_t seed_stream_;
  EpisodeRunner runner_;
  Policy policy_;
};

}  // namespace zerog::worker
