// zerog keygen: CURVE keypairs for distributed training over a shared network.
#pragma once

#include <string>
#include <vector>

namespace zerog::cli {

// zerog keygen --out DIR [--force]: DIR/learner.key, learner.pub, worker.key, worker.pub
// (format: common/curve_keys.h). Existing key files are kept unless --force.
int Keygen(const std::vector<std::string>& argv);

}  // namespace zerog::cli
