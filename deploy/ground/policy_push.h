// The ground side of the policy topic: sends a policy file to the edge agent (deploy/edge) over DDS and waits for
// its answer. `zerog push`, `zerog train --publish-domain` and zerog-learner use it.
#pragma once

#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "common/args.h"
#include "deploy/edge/dds.h"

namespace zerog::ground {

// Exit code 0: active on the platform; 1: rejected (the reason on stderr); 3: no answer within timeout_s;
// 2: usage or DDS errors. `check`: validate before sending. `hold`: keep serving it until SIGINT/SIGTERM.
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

// How a training run (zerog train, zerog-learner) hands its policy to the edge agent:
//   --publish-domain D [--publish-every] [--publish-timeout S] [--network loopback|interface|environment]
//   [--interface ADDRESS|NAME] [--security DIR --identity NAME]   (the DDS options as DdsFromArgs reads them)
// The final policy.pb is always pushed (and its answer awaited) when the run ends; with --publish-every each new
// best policy is published as it is written.
inline const std::set<std::string> kPublishOptionNames = {"publish-domain", "publish-timeout", "network", "interface",
                                                          "security", "identity"};
inline const std::set<std::string> kPublishSwitchNames = {"publish-every"};

class PolicyPublication {
 public:
  // Does nothing without --publish-domain; the other options without it are a UsageError.
  PolicyPublication(const cli::Args& args, std::string policy_path);
  // Pushes the final policy and waits for the agent: PushPolicyFile's exit code, 0 when not publishing.
  int Finish();

 private:
  std::string path_;
  std::optional<edge::DdsOptions> dds_;
  double timeout_s_ = 30;
  std::optional<PolicyFilePublisher> every_;
};

}  // namespace zerog::ground
