// FNV-1a, 64 bit: the checksum of policy snapshots (PolicySnapshot.weights_checksum), learner checkpoints and
// configs (ConfigHash). Not for security: it catches corruption, not tampering (DDS carries a SHA-256 for that).
#pragma once

#include <cstdint>
#include <string_view>

namespace zerog {

inline constexpr std::uint64_t kFnvOffsetBasis = 0xcbf29ce484222325ull;
inline constexpr std::uint64_t kFnvPrime = 0x100000001b3ull;

// Folds the bytes into the running hash h (the offset basis for a fresh one).
constexpr std::uint64_t Fnv1a(std::string_view bytes, std::uint64_t h = kFnvOffsetBasis) {
  for (unsigned char c : bytes) h = (h ^ c) * kFnvPrime;
  return h;
}

}  // namespace zerog
