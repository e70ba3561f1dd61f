// The experiment config as text (zerog train/simulate/eval --config, and the run folder's resolved config):
// ParseConfig either throws ConfigError or returns a config that prints and reads back as the same config.
#include <cstdio>

#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fuzz::QuietProtobuf();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  pb::ExperimentConfig config;
  try {
    config = ParseConfig(fuzz::Text(data, size), "fuzz.pbtxt");
  } catch (const ConfigError&) {
    return 0;
  }
  pb::ExperimentConfig back;
  try {
    back = ParseConfig(ConfigToText(config), "resolved.pbtxt");
  } catch (const ConfigError& e) {
    std::fprintf(stderr, "%s\n", e.what());
    fuzz::Broken("an accepted config does not read back from its own text");
  }
  if (ConfigHash(back) != ConfigHash(config)) fuzz::Broken("an accepted config reads back as a different config");
  return 0;
}
