// zerog-edge's check of a policy pushed over DDS (deploy/edge/edge_agent.cpp): VerifyPolicyMessage (SHA-256,
// parse, ValidatePolicySnapshot, version), then Policy::Load into the candidate, CheckFlightCompatibility against
// the paper config, then the control loop's Wrench. A message that passes VerifyPolicyMessage must load; a
// snapshot the paper agent flies must scale its action by the paper's limits.
//
// Input: flags (1 byte), version (8 bytes, little-endian), SHA-256 as sent (32 bytes), then the snapshot bytes.
// Flag 1: the true SHA-256 of the bytes is sent instead; flag 2: the snapshot is parsed, its weights_checksum
// resealed and the bytes re-serialized; flag 4: the version sent is the snapshot's. Without them the fuzzer
// would rarely get past the checksums to the shapes and values behind them.
#include <algorithm>
#include <cmath>
#include <cstring>

#include "deploy/edge/policy_message.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fuzz::QuietProtobuf();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  constexpr std::size_t kHead = 1 + 8 + 32;
  if (size < kHead) return 0;
  const std::uint8_t flags = data[0];
  std::uint64_t version = 0;
  std::memcpy(&version, data + 1, sizeof version);
  edge::Sha256Digest sha{};
  std::memcpy(sha.data(), data + 9, sha.size());
  std::string bytes(reinterpret_cast<const char*>(data + kHead), size - kHead);

  pb::PolicySnapshot parsed;
  const bool parses = parsed.ParseFromString(bytes);
  if ((flags & 2) && parses) {
    parsed.set_weights_checksum(PolicyChecksum(parsed));
    bytes = parsed.SerializeAsString();
  }
  if ((flags & 4) && parses) version = parsed.policy_version();
  if (flags & 1) sha = edge::Sha256(bytes.data(), bytes.size());

  const zerog_dds_Policy message = edge::PolicyMessageOver(bytes, version, sha);
  pb::PolicySnapshot snapshot;
  const Status verdict = edge::VerifyPolicyMessage(message, &snapshot);
  if (!verdict.ok()) {
    if (verdict.message().empty()) fuzz::Broken("a refused policy message without a reason");
    return 0;
  }
  if (snapshot.policy_version() != version) fuzz::Broken("an accepted snapshot of another version");
  Policy candidate;
  if (!candidate.Load(snapshot).ok()) fuzz::Broken("a verified policy does not load");
  const pb::ExperimentConfig& agent = fuzz::PaperConfig();
  const Status fits = edge::CheckFlightCompatibility(snapshot, agent);
  if (!fits.ok() && fits.message().empty()) fuzz::Broken("an incompatible policy refused without a reason");
  const auto near = [](double a, double b) { return std::abs(a - b) <= 1e-6 * std::max(std::abs(a), std::abs(b)); };
  if (fits.ok() && !(near(snapshot.action_scale(0), agent.limits().force_n()) &&
                     near(snapshot.action_scale(1), agent.limits().force_n()) &&
                     near(snapshot.action_scale(2), agent.limits().torque_nm())))
    fuzz::Broken("a policy for other wrench limits accepted");
  const Eigen::Matrix<double, 6, 1> states[] = {Eigen::Matrix<double, 6, 1>::Zero(),
                                                 (Eigen::Matrix<double, 6, 1>() << 0.5, -0.3, 0.1, 0, 1.2, -0.2).finished()};
  for (const auto& s : states) (void)candidate.Act(s);
  return 0;
}
