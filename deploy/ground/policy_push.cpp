// The policy push publishes the policy (reliable, transient-local: an agent that starts later still gets it while
// this publisher lives) and waits for the agent's status for exactly these bytes.
#include "deploy/ground/policy_push.h"

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <optional>
#include <thread>

#include "common/files.h"
#include "common/policy.h"
#include "common/args.h"
#include "deploy/edge/dds.h"
#include "deploy/edge/policy_message.h"
#include "deploy/edge/program_options.h"

namespace zerog::ground {

using cli::Args;
using cli::UsageError;
using cli::StopRequested;

int PushPolicyFile(const std::string& path, const edge::DdsOptions& dds, double timeout_s, bool hold, bool check) {
  std::string bytes;
  if (const Status s = ReadFile(path, &bytes); !s.ok()) throw UsageError(s.message());
  std::uint64_t version = 0;
  pb::PolicySnapshot snapshot;
  if (!check) {
    // For testing the agent's own checks: the bytes go out as they are.
    if (snapshot.ParseFromString(bytes)) version = snapshot.policy_version();
  } else {
    const Status s = ParsePolicy(bytes, path, &snapshot);
    if (!s.ok()) throw UsageError(s.message() + " (not sent; --no-check sends it anyway)");
    version = snapshot.policy_version();
  }
  const edge::Sha256Digest sha = edge::Sha256(bytes.data(), bytes.size());

  edge::Participant participant(dds);
  const auto denied = [&](const edge::DdsError& e) {
    return edge::DdsError(std::string(e.what()) +
                          (dds.security_dir.empty() ? "" : " (identity '" + dds.identity +
                                                               "' has no permission to publish policies)"));
  };
  std::optional<edge::Topic> policy_topic;
  edge::Entity writer;
  try {
    policy_topic.emplace(participant, edge::TopicKind::kPolicy);
    writer = edge::CreateWriter(participant, *policy_topic);
  } catch (const edge::DdsError& e) {
    throw denied(e);
  }
  const edge::Topic status_topic(participant, edge::TopicKind::kPolicyStatus);
  const edge::Entity reader = edge::CreateReader(participant, status_topic);
  edge::DataWaiter waiter(participant, {reader.get()});
  const zerog_dds_Policy message = edge::PolicyMessageOver(bytes, version, sha);
  edge::Check(dds_write(writer.get(), &message), "DDS write policy");
  std::fprintf(stderr, "zerog: published %s: version %llu, %zu bytes, sha256 %s; waiting for the agent\n",
               path.c_str(), static_cast<unsigned long long>(version), bytes.size(), edge::Hex(sha).c_str());

  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  int code = -1;
  while (code < 0 && !StopRequested() && std::chrono::steady_clock::now() < deadline) {
    waiter.WaitUntil(dds_time() + DDS_MSECS(100));
    edge::TakeAll<zerog_dds_PolicyStatus>(reader.get(), [&](const zerog_dds_PolicyStatus& s, const dds_sample_info_t&) {
      if (s.version != version || std::memcmp(s.sha256, sha.data(), sha.size()) != 0) return;  // another push's
      if (s.accepted) {
        std::printf("active: version %llu on the platform\n", static_cast<unsigned long long>(s.active_version));
        code = 0;
      } else {
        std::printf("rejected: %s (the platform keeps flying version %llu)\n", s.reason,
                    static_cast<unsigned long long>(s.active_version));
        code = 1;
      }
    });
  }
  std::fflush(stdout);
  if (code < 0) {
    std::fprintf(stderr, "zerog: no answer from an edge agent on domain %u within %g s\n", dds.domain, timeout_s);
    return 3;
  }
  // Serve the policy to agents that start later, until stopped.
  while (hold && !StopRequested()) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  return code;
}

struct PolicyFilePublisher::Impl {
  Impl(std::string p, const edge::DdsOptions& dds)
      : path(std::move(p)), participant(dds), topic(participant, edge::TopicKind::kPolicy),
        writer(edge::CreateWriter(participant, topic)), thread([this] { Run(); }) {}
  ~Impl() {
    stop = true;
    thread.join();
  }
  void Run() {
    std::string last;
    while (!stop) {
      std::string bytes;
      pb::PolicySnapshot snapshot;
      // One read: the snapshot sent is the one checked, even when training replaces the file meanwhile.
      if (ReadFile(path, &bytes).ok() && bytes != last && ParsePolicy(bytes, path, &snapshot).ok()) {
        const auto message = edge::PolicyMessageOver(bytes, snapshot.policy_version(), edge::Sha256(bytes.data(), bytes.size()));
        if (dds_write(writer.get(), &message) >= 0) {
          std::fprintf(stderr, "published policy version %llu over DDS\n",
                       static_cast<unsigned long long>(snapshot.policy_version()));
          last = std::move(bytes);
        }
      }
      for (int i = 0; i < 10 && !stop; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  std::string path;
  edge::Participant participant;
  edge::Topic topic;
  edge::Entity writer;
  std::atomic<bool> stop{false};
  std::thread thread;
};

PolicyFilePublisher::PolicyFilePublisher(std::string path, const edge::DdsOptions& dds)
    : impl_(std::make_unique<Impl>(std::move(path), dds)) {}
PolicyFilePublisher::~PolicyFilePublisher() = default;

PolicyPublication::PolicyPublication(const Args& args, std::string policy_path) : path_(std::move(policy_path)) {
  if (const auto domain = args.Get("publish-domain")) {
    std::vector<std::string> dds_args = {"--domain", *domain};
    for (const char* name : {"network", "interface", "security", "identity"})
      if (const auto v = args.Get(name)) dds_args.insert(dds_args.end(), {std::string("--") + name, *v});
    dds_ = edge::DdsFromArgs(Args(dds_args, edge::kDdsOptionNames, {}), "ground");
  } else if (args.Has("publish-every") || args.Get("publish-timeout") || args.Get("security") || args.Get("network") ||
             args.Get("interface")) {
    throw UsageError("--publish-every, --publish-timeout, --network, --interface and --security need --publish-domain D");
  }
  timeout_s_ = args.GetNumber("publish-timeout", 30, 0.1, 86400);
  if (dds_ && args.Has("publish-every")) every_.emplace(path_, *dds_);
}

int PolicyPublication::Finish() {
  every_.reset();
  if (!dds_) return 0;
  return PushPolicyFile(path_, *dds_, timeout_s_, /*hold=*/false, /*check=*/true);
}

}  // namespace zerog::ground
