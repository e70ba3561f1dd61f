#include "deploy/edge/policy_message.h"

#include <openssl/evp.h>

#include <cstring>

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
