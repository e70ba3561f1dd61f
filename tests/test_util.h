// Helpers shared by the tests: the default config and a config edited in text form.
#pragma once

#include <string>

#include "common/config.h"

namespace zerog::testing {

inline std::string PaperConfigPath() { return std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt"; }
inline pb::ExperimentConfig PaperConfig() { return LoadConfig(PaperConfigPath()); }

}  // namespace zerog::testing
