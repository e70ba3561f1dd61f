// The learner's side of a worker's message (learner/learner_server.cpp, Handle): one frame that must parse as
// a protocol 1 Envelope, and a Trajectory body, or a Delivery of them, each of which must pass
// ValidatePeerTrajectory before PPO takes it. A trajectory that passes must be one PPO can use: within the time
// limit's steps, the shapes it promises, every value finite.
#include <cmath>

#include "distributed.pb.h"
#include "learner/learner_server.h"
#include "learner/ppo_learner.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

namespace {

void CheckTrajectory(const pb::Trajectory& t) {
  for (const bool truncation : {false, true}) {
    pb::PpoParams params = fuzz::PaperConfig().ppo();
    params.set_success_is_truncation(truncation);
    const std::uint64_t max_steps = 600;  // the paper config: 60 s at 0.1 s
    if (const Status s = learner::ValidatePeerTrajectory(t, params, max_steps, kPaperObservationSize); !s.ok()) {
      if (s.message().empty()) fuzz::Broken("a refused trajectory without an error");
      continue;
    }
    const int steps = t.reward_size();
    if (static_cast<std::uint64_t>(steps) > max_steps) fuzz::Broken("an episode longer than the time limit accepted");
    if (steps == 0 || t.observation_size() != kPaperObservationSize * steps || t.action_size() != kActionSize * steps ||
        t.log_prob_size() != steps)
      fuzz::Broken("an accepted trajectory with inconsistent shapes");
    for (float v : t.reward())
      if (!std::isfinite(v)) fuzz::Broken("a non-finite reward accepted");
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fuzz::QuietProtobuf();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  pb::Envelope e;
  if (!e.ParseFromArray(data, static_cast<int>(size)) || e.protocol_version() != pb::PROTOCOL_V1) return 0;
  if (e.has_trajectory()) CheckTrajectory(e.trajectory());
  if (e.has_delivery())
    for (const pb::Trajectory& t : e.delivery().trajectory()) CheckTrajectory(t);  // each on its own
  return 0;
}
