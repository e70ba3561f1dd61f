// The worker's side of a learner's message (worker/worker_client.cpp, Drain/OnWelcome/OnPolicy/OnAssignment): one
// frame that must parse as a protocol 1 Envelope; a Welcome must pass ValidateWelcome (ValidateConfig and the
// worker's physical bounds) and its policy, like a PolicyUpdate's, RolloutWorker::SetPolicy (Policy::Load); an
// Assignment must pass AssignmentBoundViolation before the worker queues its range.
//
// Input: one flags byte, then the frame. Flag 1 reseals each policy's weights_checksum first, as a learner
// does, so that the fuzzer gets past the checksum to the shapes and values behind it.
#include <cmath>
#include <memory>

#include "common/policy.h"
#include "distributed.pb.h"
#include "tests/fuzz/fuzz_util.h"
#include "worker/rollout_worker.h"
#include "worker/worker_client.h"

using namespace zerog;

namespace {

// An accepted policy is evaluated at once (finite weights may still overflow: the edge agent's safety catches
// a non-finite output, so only memory errors count here).
void Act(Policy& policy) {
  const Eigen::Matrix<double, 6, 1> states[] = {Eigen::Matrix<double, 6, 1>::Zero(),
                                                 (Eigen::Matrix<double, 6, 1>() << 1, -1, 0.2, 0.1, 3, -0.5).finished()};
  for (const auto& s : states) (void)policy.Act(s);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fuzz::QuietProtobuf();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const bool reseal = data[0] & 1;
  pb::Envelope e;
  if (!e.ParseFromArray(data + 1, static_cast<int>(size - 1)) || e.protocol_version() != pb::PROTOCOL_V1) return 0;
  if (reseal && e.has_welcome())
    e.mutable_welcome()->mutable_policy()->set_weights_checksum(PolicyChecksum(e.welcome().policy()));
  if (reseal && e.has_policy())
    e.mutable_policy()->mutable_policy()->set_weights_checksum(PolicyChecksum(e.policy().policy()));

  switch (e.body_case()) {
    case pb::Envelope::kWelcome: {
      const pb::Welcome& w = e.welcome();
      if (const Status valid = worker::ValidateWelcome(w); !valid.ok()) {
        if (valid.message().empty()) fuzz::Broken("a refused config without an error");
        return 0;
      }
      const auto& c = w.config();
      if (!(c.success().train_time_limit_s() / c.control_period_s() <= 1e6) ||
          !(c.success().test_time_limit_s() / c.control_period_s() <= 1e6))
        fuzz::Broken("a Welcome accepted with more steps per episode than a worker can hold");
      worker::RolloutWorker fresh(w.config(), 0);
      const Status s = fresh.SetPolicy(w.policy());
      if (s.ok() != ValidatePolicySnapshot(w.policy()).ok()) fuzz::Broken("SetPolicy and ValidatePolicySnapshot differ");
      if (s.ok() && fresh.policy_version() != w.policy().policy_version()) fuzz::Broken("the wrong policy version");
      break;
    }
    case pb::Envelope::kPolicy: {
      Policy policy;
      const Status s = policy.Load(e.policy().policy());
      if (!s.ok()) {
        if (s.message().empty()) fuzz::Broken("a refused policy without an error");
        if (policy.loaded()) fuzz::Broken("a refused policy loaded");
        return 0;
      }
      Act(policy);
      break;
    }
    case pb::Envelope::kAssignment: {
      const pb::Assignment& a = e.assignment();
      for (const std::uint64_t queued : {std::uint64_t{0}, std::uint64_t{799}}) {
        const std::string why = worker::AssignmentBoundViolation(a, 200, queued);
        if (!why.empty()) continue;
        if (a.episode_count() > 200 || a.first_episode() > UINT64_MAX - a.episode_count() ||
            queued + a.episode_count() > 800)
          fuzz::Broken("an Assignment past the worker's bounds accepted");
      }
      break;
    }
    case pb::Envelope::kReject:
      (void)pb::RejectReason_Name(e.reject().reason());
      break;
    default:
      break;
  }
  return 0;
}
