// Loading and validating the experiment config (protos/experiment.proto, text format).
#pragma once

#include <stdexcept>
#include <string>

#include "common/status.h"
#include "experiment.pb.h"

namespace zerog {

// Thrown for a config that cannot be used; what() names the file, the field, the value and what is allowed.
class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Reads and validates a text-format config file. Unknown fields, syntax errors and invalid values throw.
pb::ExperimentConfig LoadConfig(const std::string& path);

// Same for text already in memory; `source` names it in errors.
pb::ExperimentConfig ParseConfig(const std::string& text, const std::string& source);

// Checks every field; the first invalid one comes back as the error "field: value: expected".
Status ValidateConfig(const pb::ExperimentConfig& config);

// The ppo section alone, by the same rules (the learner checks its options with it).
Status ValidatePpoParams(const pb::PpoParams& ppo);

// The config as text format (resolved config in a run folder) and a stable hash of it.
std::string ConfigToText(const pb::ExperimentConfig& config);
std::string ConfigHash(const pb::ExperimentConfig& config);

}  // namespace zerog
