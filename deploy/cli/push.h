// zerog push: sends a policy to the edge agent over DDS and waits for its answer (deploy/edge).
#pragma once

#include <string>
#include <vector>

namespace zerog::cli {

// Exit code 0: active on the platform; 1: rejected (the reason on stderr); 3: no answer within --timeout;
// 2: usage or DDS errors.
int Push(const std::vector<std::string>& args);

}  // namespace zerog::cli
