#include "worker/local_worker.h"

#include <unistd.h>

#include <cstdio>
#include <stdexcept>

#include "common/shared_batch.h"
#include "common/uncertainty.h"
#include "distributed.pb.h"
#include "worker/rollout_worker.h"

namespace zerog::worker {
namespace {

constexpr double kWaitS = 0.1;  // between looks at should_stop() and at the learner's process

// The next unclaimed index of generation g below count, or false when there is none.
bool ClaimIndex(SharedBatchHeader& h, std::uint32_t g, std::uint32_t count, std::uint32_t* index) {
  std::uint64_t c = h.claim.load(std::memory_order_acquire);
  while ((c >> 32) == g && (c & 0xffffffffu) < count) {
    if (h.claim.compare_exchange_weak(c, c + 1, std::memory_order_acq_rel)) {
      *index = static_cast<std::uint32_t>(c & 0xffffffffu);
      return true;
    }
  }
  return false;
}

}  // namespace

ClientSummary RunLocalWorker(const std::string& region_name, const std::function<bool()>& should_stop) {
  ClientSummary summary;
  int learner = -1;  // its process's pidfd
  const auto done = [&](int code, std::string message) {
    if (learner >= 0) close(learner);
    summary.exit_code = code;
    summary.message = std::move(message);
    if (code == 1) std::fprintf(stderr, "zerog-worker: %s\n", summary.message.c_str());
    return summary;
  };
  SharedBatchRegion region = SharedBatchRegion::Attach(region_name);
  SharedBatchHeader& h = region.header();
  const std::string where = "shared batch " + region_name;

  pb::Welcome welcome;  // the config as a Welcome would carry it, to hold it to the same bounds
  const std::string_view config = region.config();
  if (!welcome.mutable_config()->ParseFromArray(config.data(), static_cast<int>(config.size())))
    throw std::runtime_error(where + ": its config does not parse as a zerog.pb.ExperimentConfig");
  if (const Status s = ValidateWelcome(welcome); !s.ok()) throw std::runtime_error(where + ": its config: " + s.message());
  learner = OpenProcessWatch(h.learner_pid);
  if (learner < 0)
    throw std::runtime_error(where + ": its learner (pid " + std::to_string(h.learner_pid) + ") has ended");

  std::uint32_t entry = h.max_workers;
  for (std::uint32_t k = 0; k < h.max_workers && entry == h.max_workers; ++k) {
    std::int32_t free = 0;
    if (region.worker(k).pid.compare_exchange_strong(free, static_cast<std::int32_t>(getpid()))) entry = k;
  }
  if (entry == h.max_workers)
    throw std::runtime_error(where + ": all " + std::to_string(h.max_workers) + " worker places are taken");
  FutexWake(h.finished, 1);  // a learner waiting for its workers looks at once
  const std::uint64_t tag = entry + 1;
  RolloutWorker rollout(welcome.config(), kTrainingSeedStream);
  std::printf("worker: joined %s as local worker %u (pid %d)\n", region_name.c_str(), entry + 1,
              static_cast<int>(getpid()));
  std::fflush(stdout);

  std::uint32_t seen = 0;  // generation 0: nothing posted yet
  std::string policy_bytes;
  pb::PolicySnapshot snapshot;
  pb::Trajectory trajectory;
  for (;;) {
    if (should_stop && should_stop()) return done(130, "stopped");
    const std::uint32_t g = h.generation.load(std::memory_order_acquire);
    if (h.shutdown.load(std::memory_order_acquire) != 0) return done(0, "learner said Shutdown");
    if (g == seen) {
      FutexWait(h.generation, g, kWaitS);
      if (ProcessEnded(learner))
        return done(1, "the learner (pid " + std::to_string(h.learner_pid) + ") has ended");
      continue;
    }
    seen = g;
    const std::uint64_t first = h.first_episode, bytes = h.policy_bytes;
    const std::uint32_t count = h.count;
    if (count > h.max_episodes || bytes > h.policy_capacity) {
      if (h.generation.load(std::memory_order_acquire) != g) continue;
      return done(1, where + ": batch " + std::to_string(g) + " holds " + std::to_string(count) + " episodes and a " +
                         std::to_string(bytes) + "-byte policy, expected at most " + std::to_string(h.max_episodes) +
                         " and " + std::to_string(h.policy_capacity));
    }
    policy_bytes.assign(region.policy(), bytes);
    if (h.generation.load(std::memory_order_acquire) != g) continue;  // a newer batch overwrote it meanwhile
    if (!snapshot.ParseFromString(policy_bytes))
      return done(1, where + ": batch " + std::to_string(g) + "'s policy does not parse as a PolicySnapshot");
    if (const Status s = rollout.SetPolicy(snapshot); !s.ok())
      return done(1, where + ": batch " + std::to_string(g) + "'s policy: " + s.message());

    std::uint32_t i = 0;
    while (ClaimIndex(h, g, count, &i)) {
      SharedEpisodeEntry& e = region.episode(i);
      std::uint64_t unclaimed = std::uint64_t{g} << 32;
      if (!e.owner.compare_exchange_strong(unclaimed, unclaimed | tag, std::memory_order_acq_rel))
        continue;  // the learner took it over
      rollout.RunTrainingEpisode(first + i, &trajectory);
      const std::size_t size = trajectory.ByteSizeLong();
      if (size <= h.slot_capacity) {
        trajectory.SerializeWithCachedSizesToArray(reinterpret_cast<std::uint8_t*>(region.slot(i)));
        e.bytes = static_cast<std::uint32_t>(size);
      } else {
        e.bytes = kOversized;
      }
      e.written.store(g, std::memory_order_release);
      region.worker(entry).episodes.fetch_add(1, std::memory_order_relaxed);
      ++summary.episodes;
      if (h.finished.fetch_add(1, std::memory_order_acq_rel) + 1 == count) FutexWake(h.finished, 1);
      if (should_stop && should_stop()) return done(130, "stopped");
    }
    FutexWake(h.finished, 1);  // nothing left to claim: the learner takes what is written while the rest runs
  }
}

}  // namespace zerog::worker
