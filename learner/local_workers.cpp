#include "learner/local_workers.h"

#include <unistd.h>

#include <chrono>
#include <climits>
#include <cstdio>
#include <stdexcept>

#include "common/observation.h"
#include "common/shared_batch.h"
#include "common/uncertainty.h"
#include "learner/learner_server.h"
#include "worker/rollout_worker.h"

namespace zerog::learner {
namespace {

using Clock = std::chrono::steady_clock;

constexpr double kPollS = 0.05;                        // between looks at should_stop() and the workers' processes
constexpr double kReportS = 10;                        // a batch waiting this long says what it waits for
constexpr std::uint64_t kPolicyCapacity = 4u << 20;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// A serialized Trajectory of `steps` steps: (observation + 5) floats per step in packed fields, the final
// observation, the reward terms and the scalars with their tags (at most 256 bytes).
std::uint64_t SlotBytes(std::uint64_t steps, int observation_size) {
  return steps * (static_cast<std::uint64_t>(observation_size) + 5) * 4 + 256;
}

void Log(const char* format, const std::string& a, const std::string& b = "", const std::string& c = "") {
  std::printf(format, a.c_str(), b.c_str(), c.c_str());
  std::printf("\n");
  std::fflush(stdout);
}

}  // namespace

std::string LocalWorkerCounters::BriefReport() const {
  return "local workers joined " + std::to_string(joined) + ", ended " + std::to_string(ended) +
         ", episodes run by the learner " + std::to_string(learner_episodes) + ", invalid episodes " +
         std::to_string(invalid);
}

class LocalWorkers::Impl {
 public:
  Impl(const pb::ExperimentConfig& config, unsigned workers, std::function<bool()> should_stop)
      : config_(config), expected_(workers), should_stop_(std::move(should_stop)),
        rollout_(config, kTrainingSeedStream) {
    if (workers < 1 || workers > 65536) throw std::invalid_argument("local workers: " + std::to_string(workers) +
                                                                    ", expected 1..65536");
    max_steps_ = TrainingStepLimit(config_);
    if (max_steps_ < 1 || max_steps_ > kMaxEpisodeSteps)
      throw std::invalid_argument("local workers: success.train_time_limit_s / control_period_s = " +
                                  std::to_string(max_steps_) + " steps, expected 1.." +
                                  std::to_string(kMaxEpisodeSteps));
    const std::uint64_t episodes = std::max<std::uint64_t>(1, config_.ppo().episodes_per_batch());
    if (episodes > 1'000'000)
      throw std::invalid_argument("local workers: ppo.episodes_per_batch = " + std::to_string(episodes) +
                                  ", expected at most 1000000");
    SharedBatchRegion::Sizes sizes;
    sizes.max_workers = workers;
    sizes.max_episodes = static_cast<std::uint32_t>(episodes);
    // A snapshot of the networks (at most 10-128-64-3 and 10-128-64-8-1) is under 200 KB; only what is written
    // takes memory.
    sizes.policy_capacity = kPolicyCapacity;
    sizes.slot_capacity = SlotBytes(max_steps_, ObservationSize(config_.observation()));
    region_ = std::make_unique<SharedBatchRegion>(SharedBatchRegion::Create(sizes, config_.SerializeAsString()));
    watches_.resize(workers);
  }

  ~Impl() {
    Shutdown();
    for (auto& w : watches_)
      if (w.fd >= 0) close(w.fd);
  }

  const std::string& name() const { return region_->name(); }
  const LocalWorkerCounters& counters() const { return counters_; }

  std::string Describe() const {
    return std::to_string(expected_) + " local worker" + (expected_ == 1 ? "" : "s") + " over shared memory " + name();
  }

  int WaitForWorkers(int count, double timeout_s) {
    const auto start = Clock::now();
    SharedBatchHeader& h = region_->header();
    while (Live() < count && Seconds(Clock::now() - start) < timeout_s && !(should_stop_ && should_stop_())) {
      FutexWait(h.finished, h.finished.load(std::memory_order_acquire), kPollS);  // a joining worker wakes it
      ScanWorkers();
    }
    return Live();
  }

  void Shutdown() {
    if (shut_down_) return;
    shut_down_ = true;
    SharedBatchHeader& h = region_->header();
    h.shutdown.store(1, std::memory_order_release);
    h.generation.store(++generation_, std::memory_order_release);
    FutexWake(h.generation, INT_MAX);
  }

  bool Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count, std::vector<pb::Trajectory>* batch) {
    SharedBatchHeader& h = region_->header();
    if (count < 0 || static_cast<std::uint64_t>(count) > h.max_episodes)
      throw std::invalid_argument("local workers: a batch of " + std::to_string(count) + " episodes, the region holds " +
                                  std::to_string(h.max_episodes));
    const std::string bytes = policy.SerializeAsString();
    if (bytes.size() > h.policy_capacity)
      throw std::runtime_error("local workers: a policy of " + std::to_string(bytes.size()) + " bytes, the region holds " +
                               std::to_string(h.policy_capacity));
    batch->resize(count);
    batch_ = batch;
    here_.assign(count, false);
    taken_.assign(count, false);
    refused_.assign(count, std::string());
    policy_ = &policy;
    policy_installed_ = false;
    first_ = first;
    count_ = static_cast<std::uint32_t>(count);
    if (count == 0) return true;

    const std::uint32_t g = ++generation_;
    std::memcpy(region_->policy(), bytes.data(), bytes.size());
    h.policy_bytes = bytes.size();
    h.first_episode = first;
    h.count = count_;
    for (std::uint32_t i = 0; i < count_; ++i)
      region_->episode(i).owner.store(std::uint64_t{g} << 32, std::memory_order_relaxed);
    h.finished.store(0, std::memory_order_relaxed);
    h.claim.store(std::uint64_t{g} << 32, std::memory_order_relaxed);
    h.generation.store(g, std::memory_order_release);
    FutexWake(h.generation, INT_MAX);

    // Done when every episode is taken or run here. `finished` only wakes the learner: a worker that died between
    // writing an episode and counting it leaves it one short. It is read before the look, so that an episode
    // written after the look changes it and the wait returns at once.
    auto last_change = Clock::now();
    std::uint32_t last_left = count_;
    for (;;) {
      const std::uint32_t f = h.finished.load(std::memory_order_acquire);
      TakeWritten(g);
      const std::uint32_t left = Left();
      if (left == 0) break;
      if (left != last_left) last_left = left, last_change = Clock::now();
      FutexWait(h.finished, f, kPollS);
      if (should_stop_ && should_stop_()) return false;
      ScanWorkers();
      if (Live() == 0) RunUnclaimed(g);
      if (Seconds(Clock::now() - last_change) >= kReportS) {
        Log("learner: batch at episode %s: %s of its episodes still running on local workers, none finished for 10 s "
            "(a stopped worker holds its episode until it ends)",
            std::to_string(first), std::to_string(left));
        last_change = Clock::now();
      }
    }
    RunRefused();
    return true;
  }

 private:
  struct Watch {
    std::int32_t pid = 0;
    int fd = -1;
  };

  // Episodes of the batch neither taken from a slot nor run here.
  std::uint32_t Left() const {
    std::uint32_t n = 0;
    for (std::uint32_t i = 0; i < count_; ++i) n += !here_[i] && !taken_[i];
    return n;
  }

  int Live() const {
    int n = 0;
    for (const auto& w : watches_) n += w.pid != 0;
    return n;
  }

  // Notices workers that joined and processes that ended; an ended worker's episodes are run here.
  void ScanWorkers() {
    for (std::uint32_t k = 0; k < watches_.size(); ++k) {
      Watch& w = watches_[k];
      const std::int32_t pid = region_->worker(k).pid.load(std::memory_order_acquire);
      if (pid != 0 && w.pid == 0) {
        w = {pid, OpenProcessWatch(pid)};
        ++counters_.joined;
        Log("learner: local worker %s joined (pid %s)", std::to_string(k + 1), std::to_string(pid));
        if (static_cast<unsigned>(Live()) >= expected_) region_->Unlink();
      }
      if (w.pid != 0 && (w.fd < 0 || ProcessEnded(w.fd))) {
        const std::uint64_t ran = TakeOver(k);
        std::printf("learner: local worker %u (pid %d) %s%s\n", k + 1, w.pid, HowProcessEnded(w.fd).c_str(),
                    ran == 0 ? "" : ("; the learner ran its " + std::to_string(ran) + " unfinished episodes").c_str());
        std::fflush(stdout);
        if (w.fd >= 0) close(w.fd);
        w = {};
        ++counters_.ended;
        region_->worker(k).pid.store(0, std::memory_order_release);  // the place is free again
      }
    }
  }

  // Runs every episode of the current batch not written whose owner is worker entry k, or nobody yet (a claim
  // whose owner was not set: the ended worker's, or a live one's that then skips it).
  std::uint64_t TakeOver(std::uint32_t k) {
    if (count_ == 0 || shut_down_) return 0;
    const std::uint32_t g = generation_;
    SharedBatchHeader& h = region_->header();
    const std::uint64_t claimed = std::min<std::uint64_t>(h.claim.load(std::memory_order_acquire) & 0xffffffffu,
                                                          count_);
    std::uint64_t ran = 0;
    for (std::uint32_t i = 0; i < claimed; ++i) {
      SharedEpisodeEntry& e = region_->episode(i);
      if (here_[i] || e.written.load(std::memory_order_acquire) == g) continue;
      for (const std::uint64_t from : {std::uint64_t{g} << 32, (std::uint64_t{g} << 32) | (k + 1)}) {
        std::uint64_t expected = from;
        if (e.owner.compare_exchange_strong(expected, (std::uint64_t{g} << 32) | kLearnerOwner,
                                            std::memory_order_acq_rel)) {
          RunHere(i);
          h.finished.fetch_add(1, std::memory_order_acq_rel);
          ++ran;
          break;
        }
      }
    }
    return ran;
  }

  // No worker is left: the learner claims and runs the rest of the batch itself.
  void RunUnclaimed(std::uint32_t g) {
    SharedBatchHeader& h = region_->header();
    std::uint64_t c = h.claim.load(std::memory_order_acquire);
    if ((c >> 32) != g || (c & 0xffffffffu) >= count_) return;
    Log("learner: %s", "no local worker is left; the learner runs the rest of the batch");
    while ((c >> 32) == g && (c & 0xffffffffu) < count_) {
      if (!h.claim.compare_exchange_weak(c, c + 1, std::memory_order_acq_rel)) continue;
      const auto i = static_cast<std::uint32_t>(c & 0xffffffffu);
      std::uint64_t expected = std::uint64_t{g} << 32;
      if (region_->episode(i).owner.compare_exchange_strong(expected, expected | kLearnerOwner)) {
        RunHere(i);
        h.finished.fetch_add(1, std::memory_order_acq_rel);
      }
      c = h.claim.load(std::memory_order_acquire);
      if (should_stop_ && should_stop_()) return;
    }
  }

  void RunHere(std::uint32_t i) {
    if (!policy_installed_) {
      if (const Status s = rollout_.SetPolicy(*policy_); !s.ok())
        throw std::runtime_error("learner produced an invalid policy: " + s.message());
      policy_installed_ = true;
    }
    rollout_.RunTrainingEpisode(first_ + i, &(*batch_)[i]);
    here_[i] = true;
    ++counters_.learner_episodes;
  }

  // Parses the episodes written since the last look (the learner takes each one as soon as it wakes, so that most
  // of a batch is parsed while its last episodes still run).
  void TakeWritten(std::uint32_t g) {
    const int observation_size = ObservationSize(config_.observation());
    const std::uint64_t capacity = region_->header().slot_capacity;
    for (std::uint32_t i = 0; i < count_; ++i) {
      if (here_[i] || taken_[i]) continue;
      const SharedEpisodeEntry& e = region_->episode(i);
      if (e.written.load(std::memory_order_acquire) != g) continue;
      taken_[i] = true;
      pb::Trajectory& t = (*batch_)[i];
      std::string& why = refused_[i];
      if (e.bytes == kOversized || e.bytes > capacity) {
        why = "larger than its slot (" + std::to_string(capacity) + " bytes)";
      } else if (!t.ParseFromArray(region_->slot(i), static_cast<int>(e.bytes))) {
        why = "does not parse as a Trajectory";
      } else if (const Status s = ValidatePeerTrajectory(t, config_.ppo(), max_steps_, observation_size); !s.ok()) {
        why = s.message();
      } else if (t.episode_index() != first_ + i || t.policy_version() != policy_->policy_version()) {
        why = "episode " + std::to_string(t.episode_index()) + " of policy " + std::to_string(t.policy_version()) +
              ", expected episode " + std::to_string(first_ + i) + " of policy " +
              std::to_string(policy_->policy_version());
      } else {
        t.set_worker(static_cast<std::uint32_t>(e.owner.load(std::memory_order_relaxed) & 0xffffffffu));
      }
    }
  }

  // Once every episode is finished: runs here each one the learner could not take.
  void RunRefused() {
    std::uint64_t n = 0;
    for (std::uint32_t i = 0; i < count_; ++i) {
      if (here_[i]) continue;
      if (refused_[i].empty()) continue;
      if (n++ == 0)
        Log("learner: episode %s from local worker %s: %s; the learner runs it", std::to_string(first_ + i),
            std::to_string(region_->episode(i).owner.load() & 0xffffffffu), refused_[i]);
      ++counters_.invalid;
      RunHere(i);
    }
    if (n > 1)
      Log("learner: %s more episodes of this batch were run by the learner for the same kind of reason",
          std::to_string(n - 1));
  }

  pb::ExperimentConfig config_;
  unsigned expected_;
  std::function<bool()> should_stop_;
  worker::RolloutWorker rollout_;  // the episodes the learner runs itself
  std::uint64_t max_steps_ = 0;
  std::unique_ptr<SharedBatchRegion> region_;
  std::vector<Watch> watches_;
  LocalWorkerCounters counters_;
  std::uint32_t generation_ = 0;
  bool shut_down_ = false;
  // The batch being collected.
  const pb::PolicySnapshot* policy_ = nullptr;
  bool policy_installed_ = false;
  std::uint64_t first_ = 0;
  std::uint32_t count_ = 0;
  std::vector<bool> here_;              // run by the learner
  std::vector<bool> taken_;             // parsed from its slot
  std::vector<std::string> refused_;    // why a taken one is not kept
  std::vector<pb::Trajectory>* batch_ = nullptr;
};

LocalWorkers::LocalWorkers(const pb::ExperimentConfig& config, unsigned workers, std::function<bool()> should_stop)
    : impl_(std::make_unique<Impl>(config, workers, std::move(should_stop))) {}
LocalWorkers::~LocalWorkers() = default;
const std::string& LocalWorkers::name() const { return impl_->name(); }
int LocalWorkers::WaitForWorkers(int count, double timeout_s) { return impl_->WaitForWorkers(count, timeout_s); }
void LocalWorkers::Shutdown() { impl_->Shutdown(); }
const LocalWorkerCounters& LocalWorkers::counters() const { return impl_->counters(); }
std::string LocalWorkers::Describe() const { return impl_->Describe(); }
bool LocalWorkers::Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
                           std::vector<pb::Trajectory>* batch) {
  return impl_->Collect(policy, first, count, batch);
}

}  // namespace zerog::learner
