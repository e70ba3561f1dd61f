// The PPO learner: clipped surrogate and value MSE (eqs. 3-5), GAE advantages
// (PpoParams.gae_lambda; the paper's eq. 2 is lambda = 1, the configs use 0.95), Adam, running observation normalization and adaptive KL step control.
//
//   inputs:  batches of pb::Trajectory (protos/trajectory.proto), via Update()
//   outputs: UpdateSummary per update; Snapshot() (protos/policy.proto) for workers, the edge agent and
//            policy.pb; checkpoints (protos/checkpoint.proto) that resume a run exactly
//   params:  pb::PpoParams (protos/experiment.proto), the run seed, the wrench limits
//
// The ratio in (3) is taken against each step's log_prob from the trajectory (the acting policy, which may
// lag a version behind). With ppo.overlap_collection (the batch acted by the policy one version before the
// update's) it is the decoupled objective (learner/ppo_loss.h): the ratio against the policy at the start of the
// update, each sample weighted by that policy's probability over the acting one's. The KL that drives the
// adaptation and the early stop is between the policy at the start of the update and after each epoch, on the
// batch. The normalizer is updated with the batch first, then frozen for the update (so even on-policy the
// policy at the start of the update is not exactly the acting one: the decoupled weights include that shift).
//
// The update's forward and backward passes run on options.threads threads (up to kMaxLearnerThreads) with the
// same result for any count (learner/actor_critic.h); Eigen itself stays single-threaded (no OpenMP). Not safe to call from
// several threads at once.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>

#include "experiment.pb.h"
#include "common/observation.h"
#include "common/status.h"
#include "policy.pb.h"
#include "trajectory.pb.h"

namespace zerog::learner {

struct LearnerOptions {
  pb::PpoParams ppo;
  std::uint64_t seed = 0;
  std::array<float, kActionSize> action_scale = {1, 1, 1};  // [force_n, force_n, torque_nm]
  std::string config_hash;
  std::optional<pb::ExperimentConfig> training_config;  // copied into every snapshot, so an agent can check it
  pb::ObservationKind observation = pb::PAPER_STATE;     // the networks' input (common/observation.h)
  unsigned threads = 1;  // for the update's passes; the result does not depend on it (actor_critic.h)
};

// Options from an experiment config (ppo, seed, wrench limits); config_hash as the caller computed it.
LearnerOptions OptionsFromConfig(const pb::ExperimentConfig& config, std::string config_hash);


// Whether the episode's advantages bootstrap V(final_observation): it was cut off by the time limit, or
// ended in success while params.success_is_truncation is set. Otherwise its terminal value is 0.
bool BootstrapsValue(const pb::Trajectory& trajectory, const pb::PpoParams& params);

// Checks one episode's shapes and values (and the final observation where it bootstraps); the error says what
// is wrong. observation_size: ObservationSize of the run's observation kind.
Status ValidateTrajectory(const pb::Trajectory& trajectory, const pb::PpoParams& params, int observation_size);

struct UpdateSummary {
  bool updated = false;        // false: no usable episode in the batch (see message)
  std::string message;         // why not, or the first rejected episode's problem
  double kl = 0;               // KL(old || new) on the batch after the last epoch
  double clip = 0;             // clip and learning rate after the KL adaptation
  double learning_rate = 0;
  int epochs = 0;              // epochs run (fewer than ppo.epochs after an early stop)
  bool early_stopped = false;
  double policy_loss = 0;      // means over the last epoch's minibatches
  double value_loss = 0;
  double clip_fraction = 0;
  double entropy = 0;          // of the Gaussian after the update
  double explained_variance = 0;  // of the returns by the critic before the update
  double mean_return = 0;      // undiscounted, per episode
  double success_rate = 0;
  std::int64_t samples = 0;
  int episodes = 0;
  int rejected_episodes = 0;   // malformed trajectories skipped
  double seconds = 0;          // wall time of the update
  std::string BriefReport() const;
};

class PpoLearner {
 public:
  // Throws std::invalid_argument naming the field when options.ppo is invalid.
  explicit PpoLearner(const LearnerOptions& options);
  ~PpoLearner();
  PpoLearner(PpoLearner&&) noexcept;
  PpoLearner& operator=(PpoLearner&&) noexcept;

  // One PPO update on a batch of episodes. Malformed episodes are skipped and counted, never fatal.
  UpdateSummary Update(std::span<const pb::Trajectory> batch);

  // The current policy, ready for Policy::Load (checksum set).
  pb::PolicySnapshot Snapshot() const;

  // Atomic write (temp + fsync + rename). Load restores every parameter, optimizer moment, counter and
  // the RNG; on failure it leaves the learner unchanged and the error names the file and the problem.
  // A checkpoint trained under another config_hash is refused (when both this learner's and its are set).
  Status SaveCheckpoint(const std::string& path) const;
  Status LoadCheckpoint(const std::string& path);

  // The actor's Gaussian mean for a raw observation (normalization included).
  Eigen::Vector3f ActorMean(const Observation& raw_observation);
  float Value(const Observation& raw_observation);

  double learning_rate() const;
  double clip() const;
  std::uint64_t update_count() const;
  std::uint64_t episode_count() const;
  std::uint64_t policy_version() const;
  const Eigen::VectorXf& actor_parameters() const;
  const Eigen::VectorXf& critic_parameters() const;
  const Eigen::VectorXf& log_std() const;

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace zerog::learner
