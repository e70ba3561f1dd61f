// A deployed policy: loads a PolicySnapshot (protos/policy.proto), checks it, and maps a platform state
// to the Gaussian mean action. Stands alone (no learner code), for workers and the edge agent.
//
// Not thread-safe: evaluation uses preallocated scratch vectors, so that a control tick never allocates.
// Give each thread its own Policy.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "common/observation.h"
#include "common/status.h"
#include "policy.pb.h"

namespace zerog {

constexpr std::uint32_t kPolicyFormatVersion = 1;

// The FNV-1a checksum that PolicySnapshot.weights_checksum documents.
std::uint64_t PolicyChecksum(const pb::PolicySnapshot& snapshot);

// Every check Policy::Load makes: format version, observation fields, layer shapes, finite values, checksum.
Status ValidatePolicySnapshot(const pb::PolicySnapshot& snapshot);
// The observation kind a snapshot's observation_fields name (the snapshot must be valid).
pb::ObservationKind SnapshotObservationKind(const pb::PolicySnapshot& snapshot);

class Policy {
 public:
  Policy() = default;

  // Replaces the current policy with `snapshot` if it is valid; otherwise keeps the current one.
  Status Load(const pb::PolicySnapshot& snapshot);
  bool loaded() const { return !layers_.empty(); }

  // The Gaussian mean for a raw observation of the policy's kind (not clipped to [-1, 1]); zero when nothing is
  // loaded or the observation has another size.
  Eigen::Vector3f Mean(const Observation& raw_observation);
  // The policy's law for a state estimate [x, y, vx, vy, theta, omega] and disturbance estimate: the mean on its
  // observation of them plus the feedforward, not yet clipped (training, eval and the edge agent all fly this).
  Eigen::Vector3d UnclippedAction(const State& state, const Disturbance& disturbance);
  // clip(UnclippedAction, -1, 1): the normalized wrench command.
  Eigen::Vector3d Act(const State& state, const Disturbance& disturbance = Disturbance::Zero());

  // What the policy adds to its action when its training_config has estimator.feedforward: minus the disturbance
  // in the body frame, over action_scale (the clip to [-1, 1] comes after the sum); zero otherwise.
  Eigen::Vector3d Feedforward(const State& state, const Disturbance& disturbance) const;

  pb::ObservationKind observation_kind() const { return kind_; }
  const Eigen::Vector3f& log_std() const { return log_std_; }
  const Eigen::Vector3f& action_scale() const { return action_scale_; }
  std::uint64_t policy_version() const { return policy_version_; }

 private:
  struct Layer {
    Eigen::MatrixXf weight;  // out x in
    Eigen::VectorXf bias;
    Eigen::VectorXf output;  // scratch
  };
  std::vector<Layer> layers_;
  pb::ObservationKind kind_ = pb::PAPER_STATE;
  bool feedforward_ = false;
  Observation obs_mean_ = Observation::Zero(kPaperObservationSize);
  Observation obs_std_ = Observation::Ones(kPaperObservationSize);
  float obs_clip_ = 10.0f;
  Eigen::VectorXf input_ = Eigen::VectorXf::Zero(kPaperObservationSize);
  Eigen::Vector3f log_std_ = Eigen::Vector3f::Zero();
  Eigen::Vector3f action_scale_ = Eigen::Vector3f::Ones();
  std::uint64_t policy_version_ = 0;
};

// policy.pb files: a plain serialized PolicySnapshot, written atomically. ReadPolicy also validates it.
Status WritePolicy(const std::string& path, const pb::PolicySnapshot& snapshot);
Status ReadPolicy(const std::string& path, pb::PolicySnapshot* snapshot);
// ReadPolicy's checks on bytes already read from `path` (the bytes checked are the bytes sent).
Status ParsePolicy(const std::string& bytes, const std::string& path, pb::PolicySnapshot* snapshot);

}  // namespace zerog
