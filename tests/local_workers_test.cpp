// The learner's shared-memory batch (learner/local_workers.h, common/shared_batch.h) with real zerog-worker
// processes on the tiny config. Every batch is compared with a RolloutWorker's episodes byte for byte; every wait
// is bounded, and every process a test starts is gone at its end.
#include <fcntl.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <chrono>
#include <climits>
#include <cstring>
#include <future>
#include <memory>
#include <regex>
#include <thread>

#include "common/config.h"
#include "common/shared_batch.h"
#include "learner/local_workers.h"
#include "learner/ppo_learner.h"
#include "tests/child_process.h"
#include "tests/test_util.h"
#include "worker/rollout_worker.h"

namespace zerog {
namespace {

using Clock = std::chrono::steady_clock;
using Process = testing::ChildProcess;
using testing::TempDir;
using testing::TinyConfig;

std::unique_ptr<Process> Attach(const std::string& name, const std::string& log) {
  return std::make_unique<Process>(std::vector<std::string>{ZEROG_WORKER_BIN, "--attach", name}, log);
}

// The batch as one RolloutWorker in this process runs it (the worker tag aside: it names who ran it).
void ExpectSameAsOneRolloutWorker(const pb::ExperimentConfig& config, const pb::PolicySnapshot& policy,
                                  std::uint64_t first, const std::vector<pb::Trajectory>& batch) {
  worker::RolloutWorker reference(config, 0);
  ASSERT_TRUE(reference.SetPolicy(policy).ok());
  for (std::size_t i = 0; i < batch.size(); ++i) {
    pb::Trajectory expected = reference.RunTrainingEpisode(first + i);
    expected.set_worker(batch[i].worker());
    EXPECT_EQ(batch[i].SerializeAsString(), expected.SerializeAsString()) << "episode " << first + i;
  }
}

bool NameExists(const std::string& name) {
  const int fd = shm_open(name.c_str(), O_RDONLY, 0);
  if (fd >= 0) close(fd);
  return fd >= 0;
}

TEST(LocalWorkers, TwoWorkerProcessesCollectTheSameBatchesAsOneRolloutWorker) {
  const std::string dir = TempDir("local_two");
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  learner::PpoLearner learner(learner::OptionsFromConfig(config, "test"));
  const pb::PolicySnapshot first_policy = learner.Snapshot();
  learner::LocalWorkers local(config, 2, nullptr);
  const std::string name = local.name();
  EXPECT_TRUE(NameExists(name));
  auto a = Attach(name, dir + "/a.log"), b = Attach(name, dir + "/b.log");
  ASSERT_EQ(local.WaitForWorkers(2, 60), 2);
  EXPECT_FALSE(NameExists(name));  // unlinked once both joined: no one else can attach

  const int count = static_cast<int>(config.ppo().episodes_per_batch());
  std::vector<pb::Trajectory> batch;
  ASSERT_TRUE(local.Collect(first_policy, 0, count, &batch));
  ASSERT_EQ(batch.size(), static_cast<std::size_t>(count));
  ExpectSameAsOneRolloutWorker(config, first_policy, 0, batch);
  // A second batch with another policy and a shorter range reuses the slots.
  ASSERT_TRUE(learner.Update(batch).updated);
  const pb::PolicySnapshot second_policy = learner.Snapshot();
  ASSERT_NE(second_policy.policy_version(), first_policy.policy_version());
  ASSERT_TRUE(local.Collect(second_policy, count, count - 3, &batch));
  ASSERT_EQ(batch.size(), static_cast<std::size_t>(count - 3));
  ExpectSameAsOneRolloutWorker(config, second_policy, count, batch);
  for (const auto& t : batch) EXPECT_TRUE(t.worker() == 1 || t.worker() == 2) << t.worker();

  EXPECT_EQ(local.counters().joined, 2u);
  EXPECT_EQ(local.counters().learner_episodes, 0u) << local.counters().BriefReport();
  EXPECT_EQ(local.counters().invalid, 0u);
  local.Shutdown();
  EXPECT_EQ(a->Wait(30), 0) << a->log();
  EXPECT_EQ(b->Wait(30), 0) << b->log();
  EXPECT_NE(a->log().find("joined " + name + " as local worker"), std::string::npos) << a->log();
}

// A worker that dies holding episodes: two it owns, one it claimed without owning yet, one it wrote as garbage, and
// a real one it wrote but died before counting. The learner keeps the real one, runs the other four itself (and,
// with no worker left, the rest of the batch), and the batch is the same bytes. A worker started afterwards takes
// the dead one's place and runs the next batch alone.
TEST(LocalWorkers, AWorkerThatDiesHoldingEpisodesLeavesThemToTheLearner) {
  const std::string dir = TempDir("local_dies");
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  const pb::PolicySnapshot policy = learner::PpoLearner(learner::OptionsFromConfig(config, "test")).Snapshot();
  learner::LocalWorkers local(config, 2, nullptr);  // two places: the name stays for the second worker
  const int count = static_cast<int>(config.ppo().episodes_per_batch());
  ASSERT_GE(count, 6);

  int ready[2];
  ASSERT_EQ(pipe(ready), 0);
  const pid_t child = fork();
  ASSERT_GE(child, 0);
  if (child == 0) {  // a hand-written worker that claims its episodes through the region as zerog-worker does
    close(ready[0]);
    SharedBatchRegion region = SharedBatchRegion::Attach(local.name());
    SharedBatchHeader& h = region.header();
    std::int32_t free = 0;
    if (!region.worker(0).pid.compare_exchange_strong(free, getpid())) _exit(3);
    while (h.generation.load() == 0) FutexWait(h.generation, 0, 0.1);
    const std::uint32_t g = h.generation.load();
    worker::RolloutWorker rollout(config, 0);
    if (!rollout.SetPolicy(policy).ok()) _exit(7);
    for (std::uint32_t i = 0; i < 5; ++i) {
      std::uint64_t c = h.claim.load();
      if ((c >> 32) != g || !h.claim.compare_exchange_strong(c, c + 1)) _exit(4);
      SharedEpisodeEntry& e = region.episode(static_cast<std::uint32_t>(c));
      if (i == 2) continue;  // claimed, not owned: the worker died between the two steps
      std::uint64_t unclaimed = std::uint64_t{g} << 32;
      if (!e.owner.compare_exchange_strong(unclaimed, unclaimed | 1)) _exit(5);
      if (i == 3) {  // written, but not a Trajectory
        std::memcpy(region.slot(static_cast<std::uint32_t>(c)), "\xff\xff\xff\xff\xff", 5);
        e.bytes = 5;
        e.written.store(g);
        h.finished.fetch_add(1);
      }
      if (i == 4) {  // a real episode, written; the worker dies before it counts it in `finished`
        const std::string bytes = rollout.RunTrainingEpisode(c & 0xffffffffu).SerializeAsString();
        if (bytes.size() > h.slot_capacity) _exit(8);
        std::memcpy(region.slot(static_cast<std::uint32_t>(c)), bytes.data(), bytes.size());
        e.bytes = static_cast<std::uint32_t>(bytes.size());
        e.written.store(g);
      }
    }
    if (write(ready[1], "x", 1) != 1) _exit(6);
    pause();
    _exit(0);
  }
  close(ready[1]);
  ASSERT_EQ(local.WaitForWorkers(1, 60), 1);
  std::vector<pb::Trajectory> batch;
  auto collecting = std::async(std::launch::async, [&] { return local.Collect(policy, 0, count, &batch); });
  char x = 0;
  ASSERT_EQ(read(ready[0], &x, 1), 1);
  close(ready[0]);
  ASSERT_EQ(kill(child, SIGKILL), 0);
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child);
  ASSERT_EQ(collecting.wait_for(std::chrono::seconds(60)), std::future_status::ready);
  ASSERT_TRUE(collecting.get());
  ASSERT_EQ(batch.size(), static_cast<std::size_t>(count));
  ExpectSameAsOneRolloutWorker(config, policy, 0, batch);
  EXPECT_EQ(local.counters().ended, 1u);
  EXPECT_EQ(local.counters().invalid, 1u) << local.counters().BriefReport();
  EXPECT_EQ(local.counters().learner_episodes, static_cast<std::uint64_t>(count - 1)) << local.counters().BriefReport();
  EXPECT_EQ(batch[4].worker(), 1u);  // the dead worker's written episode, kept

  auto next = Attach(local.name(), dir + "/next.log");
  ASSERT_EQ(local.WaitForWorkers(1, 60), 1) << next->log();
  ASSERT_TRUE(local.Collect(policy, count, count, &batch));
  ExpectSameAsOneRolloutWorker(config, policy, count, batch);
  EXPECT_EQ(local.counters().learner_episodes, static_cast<std::uint64_t>(count - 1)) << local.counters().BriefReport();
  EXPECT_EQ(local.counters().joined, 2u);
  local.Shutdown();
  EXPECT_EQ(next->Wait(30), 0) << next->log();
}

// A worker outlives its learner by at most its poll interval, and says why it ended.
TEST(LocalWorkers, AWorkerEndsWithItsLearner) {
  const std::string dir = TempDir("local_learner_dies");
  Process learner_process({ZEROG_LEARNER_BIN, "--config", TinyConfig(dir), "--out", dir + "/run", "--local-workers",
                           "1", "--episodes", "100000"},
                          dir + "/learner.log");
  std::smatch m;
  std::string log;
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  while (!std::regex_search(log, m, std::regex("shared batch (/zerog-[0-9a-f-]+) for 1 local workers")) &&
         Clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    log = learner_process.log();
  }
  ASSERT_FALSE(m.empty()) << log;
  const std::string name = m[1];
  auto w = Attach(name, dir + "/worker.log");
  while (learner_process.log().find("update    2 ") == std::string::npos && Clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_NE(learner_process.log().find("update    2 "), std::string::npos) << learner_process.log();
  learner_process.Kill(SIGKILL);
  EXPECT_EQ(learner_process.Wait(30), -SIGKILL);
  EXPECT_EQ(w->Wait(30), 1) << w->log();
  EXPECT_NE(w->log().find("the learner (pid " + std::to_string(learner_process.pid()) + ") has ended"),
            std::string::npos)
      << w->log();
  shm_unlink(name.c_str());  // a killed learner leaves its name (zerog train removes it)
}

// What a worker is given to attach to, when it is not a region it can take: one line naming it, exit code 2.
TEST(LocalWorkers, AWorkerRefusesWhatIsNotALearnersRegion) {
  const std::string dir = TempDir("local_bad_region");
  const auto attach = [&](const std::string& name) {
    return testing::Shell(std::string(ZEROG_WORKER_BIN) + " --attach '" + name + "'");
  };
  struct Case {
    std::string name;
    std::function<void(const std::string&)> make;
    std::string expected;
  };
  const std::string prefix = "/zerog-test-" + std::to_string(getpid());
  const auto raw = [](const std::string& name, const std::string& bytes) {
    const int fd = shm_open(name.c_str(), O_RDWR | O_CREAT | O_TRUNC, 0600);
    ASSERT_GE(fd, 0);
    ASSERT_EQ(write(fd, bytes.data(), bytes.size()), static_cast<ssize_t>(bytes.size()));
    close(fd);
  };
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  std::vector<std::unique_ptr<learner::LocalWorkers>> kept;
  // A real region with one header field changed.
  const auto edited = [&](const std::function<void(SharedBatchRegion&)>& edit) {
    kept.push_back(std::make_unique<learner::LocalWorkers>(config, 1, nullptr));
    SharedBatchRegion region = SharedBatchRegion::Attach(kept.back()->name());
    edit(region);
    return kept.back()->name();
  };
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"no-slash", "expected a name like /zerog-PID-XXXXXXXX"},
      {prefix + "-missing", "cannot open it"},
      {(raw(prefix + "-short", "zerog"), prefix + "-short"), "too small for a zerog region's header"},
      {(raw(prefix + "-other", std::string(4096, 'x')), prefix + "-other"), "not a zerog learner's region"},
      {edited([](SharedBatchRegion& r) { r.header().layout = 7; }), "layout 7, this worker reads 1"},
      {edited([](SharedBatchRegion& r) { r.header().max_episodes = 1u << 30; }), "do not add up"},
      {edited([](SharedBatchRegion& r) { std::memset(const_cast<char*>(r.config().data()), 0xff, 8); }),
       "its config does not parse"},
  };
  for (const auto& [name, expected] : cases) {
    const auto r = attach(name);
    EXPECT_EQ(r.code, 2) << name << ": " << r.out;
    EXPECT_NE(r.out.find(expected), std::string::npos) << name << ": " << r.out;
    EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1) << r.out;
  }
  shm_unlink((prefix + "-short").c_str());
  shm_unlink((prefix + "-other").c_str());

  // Every place taken: the next worker is refused.
  kept.push_back(std::make_unique<learner::LocalWorkers>(config, 1, nullptr));
  SharedBatchRegion region = SharedBatchRegion::Attach(kept.back()->name());
  region.worker(0).pid.store(getpid());
  const auto full = attach(kept.back()->name());
  EXPECT_EQ(full.code, 2) << full.out;
  EXPECT_NE(full.out.find("all 1 worker places are taken"), std::string::npos) << full.out;
  // And --attach beside a socket's option.
  const auto both = testing::Shell(std::string(ZEROG_WORKER_BIN) + " --attach /x --connect tcp://127.0.0.1:1");
  EXPECT_EQ(both.code, 2) << both.out;
  EXPECT_NE(both.out.find("--attach and --connect: choose one"), std::string::npos) << both.out;
}

}  // namespace
}  // namespace zerog
