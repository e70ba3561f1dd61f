#include "common/shared_batch.h"

#include <fcntl.h>
#include <linux/futex.h>
#include <poll.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <ctime>
#include <limits>
#include <new>
#include <random>
#include <stdexcept>

namespace zerog {
namespace {

constexpr char kMagic[8] = {'z', 'e', 'r', 'o', 'g', '-', 's', 'b'};
constexpr std::uint64_t kMaxRegionBytes = std::uint64_t{64} << 30;  // sparse: only what is written takes memory

static_assert(std::atomic<std::uint32_t>::is_always_lock_free && std::atomic<std::uint64_t>::is_always_lock_free &&
              std::atomic<std::int32_t>::is_always_lock_free);

std::uint64_t Align(std::uint64_t n) { return (n + 63) / 64 * 64; }

std::string Errno(const std::string& what) { return what + ": " + std::strerror(errno); }

// The parts' offsets in order (header, workers, episodes, config, policy, slots, end), or 0 past the bound.
std::uint64_t PartOffset(std::uint64_t max_workers, std::uint64_t max_episodes, std::uint64_t config_bytes,
                         std::uint64_t policy_capacity, std::uint64_t slot_capacity, int part) {
  const long double sizes[] = {static_cast<long double>(Align(sizeof(SharedBatchHeader))),
                               static_cast<long double>(Align(max_workers * sizeof(SharedWorkerEntry))),
                               static_cast<long double>(Align(max_episodes * sizeof(SharedEpisodeEntry))),
                               static_cast<long double>(Align(config_bytes)),
                               static_cast<long double>(Align(policy_capacity)),
                               static_cast<long double>(max_episodes) * static_cast<long double>(Align(slot_capacity))};
  long double offset = 0;
  for (int p = 0; p < part; ++p) offset += sizes[p];
  return offset > static_cast<long double>(kMaxRegionBytes) ? 0 : static_cast<std::uint64_t>(offset);
}

}  // namespace

void SharedBatchRegion::LocateParts() {
  const SharedBatchHeader& h = header();
  const auto at = [&](int part) {
    return PartOffset(h.max_workers, h.max_episodes, h.config_bytes, h.policy_capacity, h.slot_capacity, part);
  };
  workers_ = at(1);
  episodes_ = at(2);
  config_ = at(3);
  policy_ = at(4);
  slots_ = at(5);
  slot_stride_ = Align(h.slot_capacity);
}

SharedBatchRegion SharedBatchRegion::Create(const Sizes& sizes, std::string_view config) {
  if (sizes.max_workers < 1 || sizes.max_episodes < 1 || sizes.policy_capacity < 1 || sizes.slot_capacity < 1 ||
      sizes.slot_capacity >= kOversized)
    throw std::invalid_argument("shared batch: every size must be at least 1 (and a slot under 4 GiB)");
  const std::uint64_t total = PartOffset(sizes.max_workers, sizes.max_episodes, config.size(), sizes.policy_capacity,
                                         sizes.slot_capacity, 6);
  if (total == 0)
    throw std::runtime_error("shared batch: " + std::to_string(sizes.max_episodes) + " episode slots of " +
                             std::to_string(sizes.slot_capacity) + " bytes need more than the 64 GiB a region may " +
                             "have; use --transport tcp");
  SharedBatchRegion r;
  std::random_device random;
  char name[64];
  std::snprintf(name, sizeof name, "/zerog-%d-%08x", static_cast<int>(getpid()), random());
  r.name_ = name;
  const int fd = shm_open(name, O_RDWR | O_CREAT | O_EXCL, 0600);
  if (fd < 0) throw std::runtime_error(Errno("shm_open " + r.name_ + " (is /dev/shm mounted?)"));
  r.owner_ = true;
  if (ftruncate(fd, static_cast<off_t>(total)) != 0) {
    const std::string e = Errno("ftruncate " + r.name_ + " to " + std::to_string(total) + " bytes");
    close(fd);
    throw std::runtime_error(e);  // r's destructor unlinks the name
  }
  void* base = mmap(nullptr, total, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
  close(fd);
  if (base == MAP_FAILED) throw std::runtime_error(Errno("mmap " + r.name_));
  r.base_ = static_cast<char*>(base);
  r.bytes_ = total;
  auto* h = new (r.base_) SharedBatchHeader{};  // the region is zero-filled: every atomic starts at 0
  std::memcpy(h->magic, kMagic, sizeof kMagic);
  h->layout = kSharedBatchLayout;
  h->max_workers = sizes.max_workers;
  h->max_episodes = sizes.max_episodes;
  h->learner_pid = static_cast<std::int32_t>(getpid());
  h->region_bytes = total;
  h->config_bytes = config.size();
  h->policy_capacity = sizes.policy_capacity;
  h->slot_capacity = sizes.slot_capacity;
  r.LocateParts();
  for (std::uint32_t k = 0; k < sizes.max_workers; ++k) new (&r.worker(k)) SharedWorkerEntry{};
  for (std::uint32_t i = 0; i < sizes.max_episodes; ++i) new (&r.episode(i)) SharedEpisodeEntry{};
  std::memcpy(r.base_ + r.config_, config.data(), config.size());
  return r;
}

SharedBatchRegion SharedBatchRegion::Attach(const std::string& name) {
  if (name.size() < 2 || name[0] != '/' || name.find('/', 1) != std::string::npos || name.size() > 255)
    throw std::runtime_error("shared batch '" + name + "': expected a name like /zerog-PID-XXXXXXXX, as the learner " +
                             "printed it");
  SharedBatchRegion r;
  r.name_ = name;
  const int fd = shm_open(name.c_str(), O_RDWR, 0);
  if (fd < 0)
    throw std::runtime_error(Errno("shared batch " + name + ": cannot open it (the learner unlinks it once its " +
                                   "workers joined, and removes it when it ends)"));
  struct stat st {};
  if (fstat(fd, &st) != 0) {
    const std::string e = Errno("fstat " + name);
    close(fd);
    throw std::runtime_error(e);
  }
  const auto size = static_cast<std::uint64_t>(st.st_size);
  if (size < sizeof(SharedBatchHeader)) {
    close(fd);
    throw std::runtime_error("shared batch " + name + ": " + std::to_string(size) +
                             " bytes, too small for a zerog region's header");
  }
  void* base = mmap(nullptr, size, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
  close(fd);
  if (base == MAP_FAILED) throw std::runtime_error(Errno("mmap " + name));
  r.base_ = static_cast<char*>(base);
  r.bytes_ = size;
  const SharedBatchHeader& h = r.header();
  if (std::memcmp(h.magic, kMagic, sizeof kMagic) != 0)
    throw std::runtime_error("shared batch " + name + ": not a zerog learner's region (no 'zerog-sb' mark)");
  if (h.layout != kSharedBatchLayout)
    throw std::runtime_error("shared batch " + name + ": layout " + std::to_string(h.layout) + ", this worker reads " +
                             std::to_string(kSharedBatchLayout) + " (run the learner and workers of one build)");
  const std::uint64_t expected =
      PartOffset(h.max_workers, h.max_episodes, h.config_bytes, h.policy_capacity, h.slot_capacity, 6);
  if (h.max_workers < 1 || h.max_episodes < 1 || h.slot_capacity < 1 || h.slot_capacity >= kOversized ||
      expected == 0 || expected != size || h.region_bytes != size)
    throw std::runtime_error("shared batch " + name + ": its sizes (" + std::to_string(h.max_workers) + " workers, " +
                             std::to_string(h.max_episodes) + " slots of " + std::to_string(h.slot_capacity) +
                             " bytes) do not add up to its " + std::to_string(size) + " bytes");
  r.LocateParts();
  return r;
}

SharedBatchRegion::SharedBatchRegion(SharedBatchRegion&& o) noexcept
    : name_(std::move(o.name_)), base_(o.base_), bytes_(o.bytes_), owner_(o.owner_), workers_(o.workers_),
      episodes_(o.episodes_), config_(o.config_), policy_(o.policy_), slots_(o.slots_), slot_stride_(o.slot_stride_) {
  o.base_ = nullptr;
  o.bytes_ = 0;
  o.owner_ = false;
}

SharedBatchRegion::~SharedBatchRegion() {
  if (base_ != nullptr) munmap(base_, bytes_);
  Unlink();
}

void SharedBatchRegion::Unlink() {
  if (owner_) shm_unlink(name_.c_str());
  owner_ = false;
}

SharedWorkerEntry& SharedBatchRegion::worker(std::uint32_t k) const {
  return reinterpret_cast<SharedWorkerEntry*>(base_ + workers_)[k];
}
SharedEpisodeEntry& SharedBatchRegion::episode(std::uint32_t i) const {
  return reinterpret_cast<SharedEpisodeEntry*>(base_ + episodes_)[i];
}
std::string_view SharedBatchRegion::config() const {
  return {base_ + config_, static_cast<std::size_t>(header().config_bytes)};
}
char* SharedBatchRegion::policy() const { return base_ + policy_; }
char* SharedBatchRegion::slot(std::uint32_t i) const { return base_ + slots_ + std::uint64_t{i} * slot_stride_; }

void FutexWait(std::atomic<std::uint32_t>& word, std::uint32_t expected, double timeout_s) {
  const double s = std::max(0.0, timeout_s);
  timespec ts{static_cast<time_t>(s), static_cast<long>((s - std::floor(s)) * 1e9)};
  syscall(SYS_futex, reinterpret_cast<std::uint32_t*>(&word), FUTEX_WAIT, expected, &ts, nullptr, 0);
}

void FutexWake(std::atomic<std::uint32_t>& word, int count) {
  syscall(SYS_futex, reinterpret_cast<std::uint32_t*>(&word), FUTEX_WAKE, count, nullptr, nullptr, 0);
}

int OpenProcessWatch(int pid) { return static_cast<int>(syscall(SYS_pidfd_open, pid, 0)); }

bool ProcessEnded(int watch) {
  pollfd p{watch, POLLIN, 0};
  return poll(&p, 1, 0) > 0;
}

std::string HowProcessEnded(int watch) {
#ifndef P_PIDFD
  constexpr idtype_t P_PIDFD = static_cast<idtype_t>(3);
#endif
  siginfo_t info{};
  if (watch < 0 || waitid(P_PIDFD, static_cast<id_t>(watch), &info, WEXITED | WNOHANG) != 0 || info.si_pid == 0)
    return "ended";
  if (info.si_code == CLD_KILLED || info.si_code == CLD_DUMPED)
    return "was killed by signal " + std::to_string(info.si_status) + " (" + strsignal(info.si_status) + ")";
  return "ended with exit code " + std::to_string(info.si_status);
}

}  // namespace zerog
