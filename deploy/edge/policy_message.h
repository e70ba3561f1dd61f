// The policy as it travels on DDS: a serialized PolicySnapshot with its version and SHA-256.
#pragma once

#include <array>
#include <cstdint>
#include <string>

#include "common/policy.h"
#include "edge_topics.h"
#include "experiment.pb.h"

namespace zerog::edge {

using Sha256Digest = std::array<std::uint8_t, 32>;

Sha256Digest Sha256(const void* data, std::size_t size);
std::string Hex(const Sha256Digest& digest);

// Checks a received message: SHA-256 of the bytes, the snapshot parses, every check of
// ValidatePolicySnapshot, and the message's version equals the snapshot's. On success fills `snapshot`.
Status VerifyPolicyMessage(const zerog_dds_Policy& message, pb::PolicySnapshot* snapshot);

// Whether this agent can fly the snapshot as it was trained: its action_scale equals the agent's wrench limits
// (and the agent's nozzles realize that box), and the flight fields of its training_config (control period,
// PWPF, nozzle layout, limits) equal the agent's. A snapshot without training_config must carry the agent's
// config_hash. The error names each field that differs, with both values.
Status CheckFlightCompatibility(const pb::PolicySnapshot& snapshot, const pb::ExperimentConfig& agent_config);

// A message that points into `bytes` (which must outlive it): version and checksum as given.
zerog_dds_Policy PolicyMessageOver(std::string& bytes, std::uint64_t version, const Sha256Digest& sha256);

}  // namespace zerog::edge
