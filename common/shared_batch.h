// The batch that a learner shares with the rollout workers on its own host (`zerog train --workers N`): a POSIX
// shared-memory region in place of ZeroMQ messages. A batch then costs two kinds of wake-up (the learner's post,
// the last episode's), where messages cost four per chunk through the I/O threads, on the cores the episodes need.
//
// Protocol (kSharedBatchLayout; all atomics are lock-free, so address-free across processes):
//   - The learner creates the region (0600, O_EXCL) and writes the serialized ExperimentConfig into it.
//   - A worker joins by taking a free `workers` entry (CAS of its pid on 0), wakes `finished` (the learner may be
//     waiting for its workers) and waits on `generation`.
//   - Post (learner): policy bytes, range, every owner[i] = (g << 32), finished = 0, claim = (g << 32), then
//     generation = g; every waiting worker is woken.
//   - A worker copies the policy (and drops it if `generation` moved meanwhile), then claims episode indices by CAS
//     on `claim` = (g << 32) | next index, below count, and owner[i] from (g << 32) to (g << 32) | (entry + 1).
//     It writes the serialized Trajectory into slot i, bytes[i], then written[i] = g (release), then adds 1 to
//     `finished`; the one that makes it `count` wakes the learner, and so does one that finds nothing left to claim
//     (the learner takes the written episodes while the last ones run). The batch is done when every episode is
//     written or run by the learner: `finished` only wakes it (a worker may die between writing and counting).
//   - Each owner holds the generation, so a worker late from an older batch can never take a newer one's episode.
//   - The learner watches each entry's process (a pidfd). When one ends, every episode of the batch not written
//     whose owner is that worker, or nobody yet (claimed, below `claim`), is taken over (owner CAS to
//     kLearnerOwner) and run by the learner; a worker whose owner CAS then fails skips that episode. A written
//     episode the learner cannot take (does not parse, fails validation, oversized: bytes[i] = kOversized) is run
//     again by the learner too. With no worker left, the learner claims and runs the rest itself.
//   - Shutdown: `shutdown` = 1 and a new generation.
// Only processes that can open the name (the same user) take part; the learner unlinks it once its workers joined.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace zerog {

inline constexpr std::uint32_t kSharedBatchLayout = 1;
inline constexpr std::uint32_t kLearnerOwner = 0xffffffffu;
inline constexpr std::uint32_t kOversized = 0xffffffffu;

struct SharedBatchHeader {
  char magic[8];                    // "zerog-sb"
  std::uint32_t layout;             // kSharedBatchLayout
  std::uint32_t max_workers;
  std::uint32_t max_episodes;       // episode slots: the config's episodes per batch
  std::int32_t learner_pid;
  std::uint64_t region_bytes;
  std::uint64_t config_bytes;
  std::uint64_t policy_capacity;
  std::uint64_t slot_capacity;
  // The posted batch: written before `generation` changes, read after.
  std::uint64_t policy_bytes;
  std::uint64_t first_episode;
  std::uint32_t count;
  alignas(64) std::atomic<std::uint32_t> generation;  // futex word of the workers
  std::atomic<std::uint32_t> shutdown;
  alignas(64) std::atomic<std::uint64_t> claim;
  alignas(64) std::atomic<std::uint32_t> finished;    // futex word of the learner
};

struct SharedWorkerEntry {
  std::atomic<std::int32_t> pid;    // 0: free
  std::atomic<std::uint32_t> episodes;
};

struct SharedEpisodeEntry {
  std::atomic<std::uint64_t> owner;    // (generation << 32) | (worker entry + 1, or kLearnerOwner; 0: unclaimed)
  std::atomic<std::uint32_t> written;  // the generation whose episode slot i holds
  std::uint32_t bytes;                 // serialized size, or kOversized
};

// The mapping of a region; move-only, unmapped on destruction (and unlinked, when this process created it and
// has not unlinked it yet).
class SharedBatchRegion {
 public:
  struct Sizes {
    std::uint32_t max_workers = 1;
    std::uint32_t max_episodes = 1;
    std::uint64_t policy_capacity = 0;
    std::uint64_t slot_capacity = 0;
  };
  // Learner: a new region named /zerog-<pid>-<random>. Throws std::runtime_error naming the call and errno.
  static SharedBatchRegion Create(const Sizes& sizes, std::string_view config);
  // Worker: maps `name`. Throws std::runtime_error naming what is wrong: missing, not a zerog region, another
  // layout version, sizes that do not fit the region.
  static SharedBatchRegion Attach(const std::string& name);

  SharedBatchRegion(SharedBatchRegion&& other) noexcept;
  SharedBatchRegion& operator=(SharedBatchRegion&&) = delete;
  SharedBatchRegion(const SharedBatchRegion&) = delete;
  SharedBatchRegion& operator=(const SharedBatchRegion&) = delete;
  ~SharedBatchRegion();

  const std::string& name() const { return name_; }
  void Unlink();  // no one else can attach; the memory lives as long as a mapping does

  SharedBatchHeader& header() const { return *reinterpret_cast<SharedBatchHeader*>(base_); }
  SharedWorkerEntry& worker(std::uint32_t k) const;
  SharedEpisodeEntry& episode(std::uint32_t i) const;
  std::string_view config() const;
  char* policy() const;
  char* slot(std::uint32_t i) const;

 private:
  SharedBatchRegion() = default;
  void LocateParts();  // the parts' offsets, from a header known to be valid

  std::string name_;
  char* base_ = nullptr;
  std::size_t bytes_ = 0;
  bool owner_ = false;  // created here and not unlinked yet
  std::uint64_t workers_ = 0, episodes_ = 0, config_ = 0, policy_ = 0, slots_ = 0, slot_stride_ = 0;
};

// futex(2) on a shared word: sleeps while *word == expected, at most timeout_s; wakes up to `count` sleepers.
void FutexWait(std::atomic<std::uint32_t>& word, std::uint32_t expected, double timeout_s);
void FutexWake(std::atomic<std::uint32_t>& word, int count);

// pidfd_open(2): a descriptor that turns readable when the process ends; -1 when it has already ended.
int OpenProcessWatch(int pid);
bool ProcessEnded(int watch);  // true once the process behind OpenProcessWatch's descriptor has ended
// For an ended child of this process: reaps it and says how it ended ("was killed by signal 9 (Killed)", "ended with
// exit code 1"); for any other process, "ended".
std::string HowProcessEnded(int watch);

}  // namespace zerog
