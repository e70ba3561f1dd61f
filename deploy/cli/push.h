// zerog push: sends a policy to the edge agent over DDS and waits for its answer (deploy/edge).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "deploy/edge/dds.h"

namespace zerog::cli {

// Exit code 0: active on the platform; 1: rejected (the reason on stderr); 3: no answer within --timeout;
// 2: usage or DDS errors.
int Push(const std::vector<std::string>& args);

// What Push does for one file, also for zerog train --publish-domain. `check`: validate before sending.
int PushPolicyFile(const std::string& path, const edge::DdsOptions& dds, double timeout_s, bool hold, bool check);

// Publishes the policy file again whenever it changes (checked every second), without waiting for answers:
// zerog train --publish-every. Stops with the object.
class PolicyFilePublisher {
 public:
  PolicyFilePublisher(std::string path, const edge::DdsOptions& dds);
  ~PolicyFilePublisher();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace zerog::cli
