#include "deploy/edge/policy_message.h"

#include <openssl/evp.h>

#include <cmath>
#include <cstring>
#include <functional>
#include <sstream>
#include <vector>

#include "common/config.h"
#include "common/thrusters.h"

namespace zerog::edge {

Sha256Digest Sha256(const void* data, std::size_t size) {
  Sha256Digest d{};
  unsigned int n = 0;
  EVP_Digest(data, size, d.data(), &n, EVP_sha256(), nullptr);
  return d;
}

std::string Hex(const Sha256Digest& digest) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::string s;
  for (std::uint8_t b : digest) {
    s += kHex[b >> 4];
    s += kHex[b & 15];
  }
  return s;
}

Status VerifyPolicyMessage(const zerog_dds_Policy& m, pb::PolicySnapshot* snapshot) {
  const Sha256Digest got = Sha256(m.snapshot._buffer, m.snapshot._length);
  if (std::memcmp(got.data(), m.sha256, got.size()) != 0)
    return Status::Error("checksum mismatch: SHA-256 of the " + std::to_string(m.snapshot._length) +
                         " bytes received is " + Hex(got) + ", the message says " +
                         Hex(*reinterpret_cast<const Sha256Digest*>(m.sha256)));
  pb::PolicySnapshot s;
  if (m.snapshot._length == 0 || !s.ParseFromArray(m.snapshot._buffer, static_cast<int>(m.snapshot._length)))
    return Status::Error("snapshot of " + std::to_string(m.snapshot._length) +
                         " bytes is not a PolicySnapshot (truncated or not protos/policy.proto)");
  if (Status v = ValidatePolicySnapshot(s); !v.ok()) return v;
  if (s.policy_version() != m.version)
    return Status::Error("message version " + std::to_string(m.version) + " differs from the snapshot's policy_version " +
                         std::to_string(s.policy_version()));
  *snapshot = std::move(s);
  return Status::Ok();
}

namespace {

std::string Num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

// Equal as the learner stored them: action_scale is float, the config double.
bool Same(double a, double b) { return std::abs(a - b) <= 1e-6 * std::max(std::abs(a), std::abs(b)); }

// The fields of a config that the flight uses: the rest (rewards, PPO, uncertainty) only shaped training.
struct FlightField {
  const char* name;
  std::function<double(const pb::ExperimentConfig&)> get;
};
const std::vector<FlightField>& FlightFields() {
  static const std::vector<FlightField> fields = {
      {"control_period_s", [](const pb::ExperimentConfig& c) { return c.control_period_s(); }},
      {"pwpf.rate_hz", [](const pb::ExperimentConfig& c) { return c.pwpf().rate_hz(); }},
      {"pwpf.km", [](const pb::ExperimentConfig& c) { return c.pwpf().km(); }},
      {"pwpf.tm_s", [](const pb::ExperimentConfig& c) { return c.pwpf().tm_s(); }},
      {"pwpf.u_on", [](const pb::ExperimentConfig& c) { return c.pwpf().u_on(); }},
      {"pwpf.u_off", [](const pb::ExperimentConfig& c) { return c.pwpf().u_off(); }},
      {"thrusters.nozzle_force_n", [](const pb::ExperimentConfig& c) { return c.thrusters().nozzle_force_n(); }},
      {"thrusters.anchor_radius_m", [](const pb::ExperimentConfig& c) { return c.thrusters().anchor_radius_m(); }},
      {"thrusters.first_anchor_deg", [](const pb::ExperimentConfig& c) { return c.thrusters().first_anchor_deg(); }},
      {"limits.force_n", [](const pb::ExperimentConfig& c) { return c.limits().force_n(); }},
      {"limits.torque_nm", [](const pb::ExperimentConfig& c) { return c.limits().torque_nm(); }},
  };
  return fields;
}

}  // namespace

Status CheckFlightCompatibility(const pb::PolicySnapshot& s, const pb::ExperimentConfig& agent) {
  // ValidatePolicySnapshot has checked that there are 3 finite, positive scales.
  const double force = agent.limits().force_n(), torque = agent.limits().torque_nm();
  const std::string scale = "action_scale [" + Num(s.action_scale(0)) + ", " + Num(s.action_scale(1)) + ", " +
                            Num(s.action_scale(2)) + "]";
  const std::string limits = "[" + Num(force) + ", " + Num(force) + ", " + Num(torque) + "]";
  if (!(s.action_scale(0) == s.action_scale(1)) ||
      !ThrusterLayout(agent.thrusters()).RealizesBox(s.action_scale(0), s.action_scale(2)))
    return Status::Error(scale + " exceeds what this platform's nozzles realize (" +
                         Num(agent.thrusters().nozzle_force_n()) + " N each; expected the agent's limits " + limits +
                         ")");
  if (!Same(s.action_scale(0), force) || !Same(s.action_scale(2), torque))
    return Status::Error(scale + " differs from this agent's wrench limits " + limits +
                         " (limits.force_n, limits.torque_nm): the policy was trained for other limits");
  // The learner hashes its config less the episode budget (a resumed run may raise it): so does the agent.
  pb::ExperimentConfig identity = agent;
  identity.mutable_ppo()->clear_total_episodes();
  const std::string agent_hash = ConfigHash(identity);
  if (!s.has_training_config()) {
    if (s.config_hash() == agent_hash) return Status::Ok();
    return Status::Error("config_hash '" + s.config_hash() + "' differs from this agent's '" + agent_hash +
                         "', and the snapshot has no training_config to compare the flight fields with");
  }
  std::string differing;
  for (const FlightField& f : FlightFields()) {
    const double trained = f.get(s.training_config()), here = f.get(agent);
    if (!Same(trained, here))
      differing += std::string(differing.empty() ? "" : ", ") + f.name + " " + Num(trained) + " (agent " + Num(here) + ")";
  }
  if (!differing.empty())
    return Status::Error("trained with a config this agent cannot fly as trained: " + differing);
  if (SnapshotObservationKind(s) == pb::STATE_AND_DISTURBANCE && !s.training_config().estimator().enabled())
    return Status::Error("observes a disturbance estimate, but its training_config has no estimator to compute it "
                         "(expected training_config.estimator.enabled)");
  return Status::Ok();
}

zerog_dds_Policy PolicyMessageOver(std::string& bytes, std::uint64_t version, const Sha256Digest& sha256) {
  zerog_dds_Policy m{};
  m.version = version;
  std::memcpy(m.sha256, sha256.data(), sha256.size());
  m.snapshot._buffer = reinterpret_cast<std::uint8_t*>(bytes.data());
  m.snapshot._length = m.snapshot._maximum = static_cast<std::uint32_t>(bytes.size());
  m.snapshot._release = false;
  return m;
}

}  // namespace zerog::edge
