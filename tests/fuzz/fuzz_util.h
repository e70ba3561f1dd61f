// What the fuzz targets share: the paper config and quiet protobuf logging (a parse error per input would
// drown libFuzzer's own output).
#pragma once

#include <google/protobuf/stubs/logging.h>

#include <cstddef>
#include <cstdint>
#include <string>

#include "common/config.h"

namespace zerog::fuzz {

inline void QuietProtobuf() { google::protobuf::SetLogHandler(nullptr); }

inline const pb::ExperimentConfig& PaperConfig() {
  static const pb::ExperimentConfig config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  return config;
}

inline std::string Text(const std::uint8_t* data, std::size_t size) {
  return std::string(reinterpret_cast<const char*>(data), size);
}

// A broken promise of the code under test: libFuzzer records the input as a crash.
[[noreturn]] inline void Broken(const char* what) {
  std::fprintf(stderr, "fuzz: %s\n", what);
  __builtin_trap();
}

}  // namespace zerog::fuzz
