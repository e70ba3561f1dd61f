// Distributed training as a user runs it: real zerog-learner and zerog-worker processes over real sockets on
// 127.0.0.1, on the tiny config. Every wait is bounded, and every process a test starts is gone at its end.
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>
#include <zmq.hpp>

#include <algorithm>
#include <cerrno>
#include <atomic>
#include <chrono>
#include <cmath>
#include <functional>
#include <regex>
#include <set>
#include <thread>
#include <tuple>

#include "common/config.h"
#include "common/curve_keys.h"
#include "common/policy.h"
#include "distributed.pb.h"
#include "learner/learner_server.h"
#include "learner/ppo_learner.h"
#include "tests/test_util.h"
#include "worker/rollout_worker.h"

namespace zerog {
namespace {

using Clock = std::chrono::steady_clock;
using testing::ReadText;
using testing::TempDir;
using testing::TinyConfig;

// Polls `done` every 20 ms for at most `seconds`.
bool WaitFor(const std::function<bool()>& done, double seconds) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(seconds);
  while (Clock::now() < deadline) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return done();
}

bool Gone(pid_t pid) { return kill(pid, 0) == -1 && errno == ESRCH; }

using Process = testing::ChildProcess;

bool LogHas(const Process& p, const std::string& text) { return p.log().find(text) != std::string::npos; }

// The port from the learner's "listening on tcp://127.0.0.1:PORT" line; empty until it is printed.
std::string Endpoint(const Process& learner) {
  std::smatch m;
  const std::string log = learner.log();
  if (std::regex_search(log, m, std::regex("listening on (tcp://127\\.0\\.0\\.1:[0-9]+)"))) return m[1];
  return "";
}

std::unique_ptr<Process> StartLearner(const std::string& config, const std::string& run, int episodes,
                                      const std::string& log, const std::string& bind = "tcp://127.0.0.1:0",
                                      const std::vector<std::string>& extra = {}) {
  std::vector<std::string> argv = {ZEROG_LEARNER_BIN, "--config", config, "--out", run, "--bind", bind,
                                   "--episodes", std::to_string(episodes), "--worker-timeout", "1"};
  argv.insert(argv.end(), extra.begin(), extra.end());
  return std::make_unique<Process>(argv, log);
}

std::unique_ptr<Process> StartWorker(const std::string& endpoint, const std::string& log,
                                     const std::vector<std::string>& extra = {}) {
  std::vector<std::string> argv = {ZEROG_WORKER_BIN, "--connect", endpoint, "--give-up", "30"};
  argv.insert(argv.end(), extra.begin(), extra.end());
  return std::make_unique<Process>(argv, log);
}

std::uint64_t Checksum(const std::string& policy) {
  pb::PolicySnapshot s;
  const Status status = ReadPolicy(policy, &s);
  EXPECT_TRUE(status.ok()) << status.message();
  return s.weights_checksum();
}

// The in-process run with the same config and episodes: what every distributed run must reproduce.
std::uint64_t InProcessChecksum(const std::string& dir, const std::string& config, int episodes) {
  const auto r = testing::Zerog("train --config " + config + " --out " + dir + "/in_process --episodes " +
                                std::to_string(episodes) + " --threads 2");
  EXPECT_EQ(r.code, 0) << r.out;
  return Checksum(dir + "/in_process/last_policy.pb");
}

struct Cluster {
  std::unique_ptr<Process> learner;
  std::vector<std::unique_ptr<Process>> workers;
  std::string endpoint;
};

Cluster StartCluster(const std::string& dir, const std::string& config, int episodes, int workers,
                     const std::vector<std::string>& learner_extra = {}) {
  Cluster c;
  c.learner = StartLearner(config, dir + "/run", episodes, dir + "/learner.log", "tcp://127.0.0.1:0", learner_extra);
  EXPECT_TRUE(WaitFor([&] { return !Endpoint(*c.learner).empty(); }, 20)) << c.learner->log();
  c.endpoint = Endpoint(*c.learner);
  for (int i = 0; i < workers; ++i)
    c.workers.push_back(StartWorker(c.endpoint, dir + "/worker" + std::to_string(i) + ".log"));
  return c;
}

// The learner ends with 0, every worker with 0 after the Shutdown, and none of them is left.
void ExpectCleanEnd(Cluster& c) {
  const auto code = c.learner->Wait(120);
  ASSERT_TRUE(code.has_value()) << "learner still running:\n" << c.learner->log();
  EXPECT_EQ(*code, 0) << c.learner->log();
  for (auto& w : c.workers) {
    const auto wc = w->Wait(15);
    ASSERT_TRUE(wc.has_value()) << w->log();
    EXPECT_EQ(*wc, 0) << w->log();
  }
  EXPECT_TRUE(Gone(c.learner->pid()));
  for (auto& w : c.workers) EXPECT_TRUE(Gone(w->pid()));
}

TEST(DistributedTraining, LearnerAndTwoWorkersCompleteARun) {
  const std::string dir = TempDir("dist_run");
  Cluster c = StartCluster(dir, TinyConfig(dir), 30, 2);
  ExpectCleanEnd(c);
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("update    3  episodes     30/30"), std::string::npos) << log;
  EXPECT_NE(log.find("joined (index 0"), std::string::npos) << log;
  EXPECT_NE(log.find("joined (index 1"), std::string::npos) << log;
  for (const char* f : {"config.pbtxt", "checkpoint.pb", "metrics.csv", "policy.pb", "last_policy.pb"})
    EXPECT_TRUE(std::filesystem::exists(dir + "/run/" + f)) << f;
  EXPECT_NE(c.workers[0]->log().find("learner said Shutdown"), std::string::npos) << c.workers[0]->log();
}

TEST(DistributedTraining, SameSeedSamePolicyWhateverTheWorkerCountAndAsInProcess) {
  const std::string dir = TempDir("dist_seed");
  const std::string config = TinyConfig(dir);
  const std::uint64_t reference = InProcessChecksum(dir, config, 30);
  for (int workers : {1, 2, 3}) {
    const std::string sub = dir + "/w" + std::to_string(workers);
    std::filesystem::create_directories(sub);
    Cluster c = StartCluster(sub, config, 30, workers);
    ExpectCleanEnd(c);
    EXPECT_EQ(Checksum(sub + "/run/last_policy.pb"), reference) << workers << " workers";
  }
}

// ppo.overlap_collection over worker processes: the learner collects on its own thread while it updates, and the
// policy is the in-process overlapped run's.
TEST(DistributedTraining, OverlappedCollectionGivesTheInProcessOverlappedPolicy) {
  const std::string dir = TempDir("dist_overlap");
  const std::string config =
      TinyConfig(dir, "overlap.pbtxt", "eval_episodes: 4", "eval_episodes: 4\n  overlap_collection: true");
  const std::uint64_t reference = InProcessChecksum(dir, config, 35);
  Cluster c = StartCluster(dir, config, 35, 2);
  ExpectCleanEnd(c);
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

TEST(DistributedTraining, KilledWorkerIsDroppedAndTheRunCompletesWithTheSamePolicy) {
  const std::string dir = TempDir("dist_kill_worker");
  const std::string config = TinyConfig(dir);
  const int episodes = 300;
  const std::uint64_t reference = InProcessChecksum(dir, config, episodes);
  // Without backup tasks the dead worker's episodes come back only when it is dropped for its silence. The first
  // batch starts only once both have joined and hands each a share, so a kill right after the second join is
  // mid-run on any machine: the run cannot end before the dead worker is dropped.
  Cluster c = StartCluster(dir, config, episodes, 2, {"--backup-factor", "0", "--wait-workers", "2"});
  const auto joined = [&] {
    const std::string log = c.learner->log();
    std::size_t n = 0;
    for (auto at = log.find(" joined ("); at != std::string::npos; at = log.find(" joined (", at + 1)) ++n;
    return n;
  };
  ASSERT_TRUE(WaitFor([&] { return joined() >= 2; }, 120)) << c.learner->log();
  c.workers[1]->Kill(SIGKILL);
  EXPECT_EQ(c.workers[1]->Wait(10), -SIGKILL);
  c.workers.pop_back();
  ExpectCleanEnd(c);
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("dropped: silent for"), std::string::npos) << log;
  EXPECT_NE(log.find("workers dropped 1"), std::string::npos) << log;
  EXPECT_NE(log.find("episodes    300/300"), std::string::npos) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

// Sends one frame (or several) on a DEALER and returns the learner's answer (a Reject or a Welcome). The learner
// answers every such message; 60 s only guards against a hang.
std::optional<pb::Envelope> Exchange(zmq::socket_t& s, const std::vector<std::string>& frames) {
  for (std::size_t i = 0; i < frames.size(); ++i)
    (void)s.send(zmq::buffer(frames[i]), i + 1 < frames.size() ? zmq::send_flags::sndmore : zmq::send_flags::none);
  zmq::pollitem_t items[] = {{s.handle(), 0, ZMQ_POLLIN, 0}};
  for (const auto deadline = Clock::now() + std::chrono::seconds(60); Clock::now() < deadline;) {
    zmq::poll(items, 1, std::chrono::milliseconds(100));
    if (!(items[0].revents & ZMQ_POLLIN)) continue;
    zmq::message_t m;
    if (!s.recv(m)) continue;
    pb::Envelope e;
    if (!e.ParseFromArray(m.data(), static_cast<int>(m.size()))) return std::nullopt;
    if (e.has_reject() || e.has_welcome()) return e;  // the answer; skip beats, assignments, policies

  }
  return std::nullopt;
}

std::string Serialized(pb::Envelope e, std::uint32_t version = pb::PROTOCOL_V1) {
  e.set_protocol_version(version);
  return e.SerializeAsString();
}

TEST(DistributedTraining, MalformedMessagesAreRejectedAndCountedAndTheRunCompletes) {
  const std::string dir = TempDir("dist_garbage");
  const std::string config = TinyConfig(dir);
  const std::uint64_t reference = InProcessChecksum(dir, config, 30);
  Cluster c = StartCluster(dir, config, 30, 0, {"--max-message-mib", "1"});
  zmq::context_t context;
  zmq::socket_t s(context, zmq::socket_type::dealer);
  s.set(zmq::sockopt::routing_id, std::string("intruder"));
  s.set(zmq::sockopt::linger, 0);
  s.connect(c.endpoint);

  auto r = Exchange(s, {"\xff\xfe garbage, not a protobuf \x01\x02"});
  ASSERT_TRUE(r && r->has_reject());
  EXPECT_EQ(r->reject().reason(), pb::MALFORMED);
  pb::Envelope hello;
  hello.mutable_hello()->set_worker_id("intruder");
  r = Exchange(s, {Serialized(hello, 7)});
  ASSERT_TRUE(r && r->has_reject());
  EXPECT_EQ(r->reject().reason(), pb::WRONG_PROTOCOL_VERSION);
  r = Exchange(s, {Serialized(hello), "second frame"});
  ASSERT_TRUE(r && r->has_reject());
  EXPECT_EQ(r->reject().reason(), pb::MALFORMED);
  r = Exchange(s, {std::string(1536 * 1024, 'x')});
  ASSERT_TRUE(r && r->has_reject());
  EXPECT_EQ(r->reject().reason(), pb::OVERSIZED);
  pb::Envelope beat;
  beat.mutable_heartbeat();
  r = Exchange(s, {Serialized(beat)});
  ASSERT_TRUE(r && r->has_reject());
  EXPECT_EQ(r->reject().reason(), pb::UNKNOWN_PEER);
  // Joins properly, then sends an episode of the wrong shape and falls silent: rejected, then its episodes run elsewhere.
  r = Exchange(s, {Serialized(hello)});
  ASSERT_TRUE(r && r->has_welcome());
  pb::Envelope bad;
  bad.mutable_trajectory()->set_episode_index(0);
  bad.mutable_trajectory()->add_observation(1.0f);
  bad.mutable_trajectory()->add_reward(1.0f);
  r = Exchange(s, {Serialized(bad)});
  ASSERT_TRUE(r && r->has_reject());
  EXPECT_EQ(r->reject().reason(), pb::INVALID_TRAJECTORY);

  c.workers.push_back(StartWorker(c.endpoint, dir + "/worker0.log"));
  ExpectCleanEnd(c);
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("counters: malformed 2, wrong version 1, oversized 1, invalid trajectories 1, unknown peer 1"),
            std::string::npos)
      << log;
  // Its episodes came back when it missed its deadline, or when it was dropped for silence, whichever first.
  EXPECT_TRUE(std::regex_search(log, std::regex("worker intruder (late|dropped)"))) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

// A peer (a thread here, over real TCP) answers each Assignment with one Delivery of real episodes; the first
// Delivery also holds two broken copies of its first episode. Each broken one is refused and counted, the peer
// is answered once with the first one's reason, and every real episode is kept as it was run.
using SendEnvelope = std::function<void(pb::Envelope)>;

// A peer over real TCP: says Hello as `name`, then hands every Envelope that comes to `handle` (with a way to
// answer) until `stop`.
void RunPeer(const std::string& endpoint, const std::string& name, const std::atomic<bool>& stop,
             const std::function<void(const pb::Envelope&, const SendEnvelope&)>& handle) {
  zmq::context_t context;
  zmq::socket_t s(context, zmq::socket_type::dealer);
  s.set(zmq::sockopt::routing_id, name);
  s.set(zmq::sockopt::linger, 0);
  s.connect(endpoint);
  const SendEnvelope send = [&](pb::Envelope e) {
    e.set_protocol_version(pb::PROTOCOL_V1);
    s.send(zmq::buffer(e.SerializeAsString()));
  };
  pb::Envelope hello;
  hello.mutable_hello()->set_worker_id(name);
  send(hello);
  zmq::pollitem_t items[] = {{s.handle(), 0, ZMQ_POLLIN, 0}};
  while (!stop) {
    zmq::poll(items, 1, std::chrono::milliseconds(20));
    zmq::message_t m;
    while (s.recv(m, zmq::recv_flags::dontwait)) {
      pb::Envelope e;
      if (e.ParseFromArray(m.data(), static_cast<int>(m.size()))) handle(e, send);
    }
  }
}

TEST(DistributedTraining, ADeliveryKeepsEachGoodEpisodeAndRefusesEachBadOneOnItsOwn) {
  const std::string dir = TempDir("dist_delivery");
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  const pb::PolicySnapshot policy = learner::PpoLearner(learner::OptionsFromConfig(config, "test")).Snapshot();
  learner::ServerOptions options;
  options.bind = "tcp://127.0.0.1:0";
  learner::LearnerServer server(config, options);
  ASSERT_GT(server.delivery_steps(), 0u);

  std::atomic<bool> stop{false};
  std::uint64_t welcomed_delivery_steps = 0;
  std::vector<pb::Reject> rejects;
  std::optional<worker::RolloutWorker> rollout;
  bool broken_sent = false;
  std::thread peer([&] {
    RunPeer(server.endpoint(), "delivering", stop, [&](const pb::Envelope& e, const SendEnvelope& send) {
      if (e.has_welcome()) {
        welcomed_delivery_steps = e.welcome().delivery_steps();
        rollout.emplace(e.welcome().config(), 0);
        (void)rollout->SetPolicy(e.welcome().policy());
      } else if (e.has_reject()) {
        rejects.push_back(e.reject());
      } else if (e.has_assignment() && rollout) {
        pb::Envelope d;
        for (std::uint32_t k = 0; k < e.assignment().episode_count(); ++k)
          rollout->RunTrainingEpisode(e.assignment().first_episode() + k, d.mutable_delivery()->add_trajectory());
        if (!broken_sent) {
          pb::Trajectory broken = d.delivery().trajectory(0);
          broken.set_observation(0, std::nanf(""));
          pb::Trajectory short_one = d.delivery().trajectory(0);
          short_one.mutable_reward()->RemoveLast();
          *d.mutable_delivery()->mutable_trajectory()->Add() = broken;
          d.mutable_delivery()->mutable_trajectory()->SwapElements(0, d.delivery().trajectory_size() - 1);
          *d.mutable_delivery()->mutable_trajectory()->Add() = short_one;
          broken_sent = true;
        }
        send(d);
      }
    });
  });
  const int count = static_cast<int>(config.ppo().episodes_per_batch());
  std::vector<pb::Trajectory> batch;
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  const bool complete =
      server.CollectBatch(policy, 0, count, &batch, [&] { return Clock::now() > deadline; });
  server.Shutdown("test over");
  stop = true;
  peer.join();
  ASSERT_TRUE(complete) << server.counters().BriefReport();

  EXPECT_EQ(welcomed_delivery_steps, server.delivery_steps());
  EXPECT_EQ(server.counters().invalid_trajectories, 2u) << server.counters().BriefReport();
  ASSERT_EQ(rejects.size(), 1u);
  EXPECT_EQ(rejects[0].reason(), pb::INVALID_TRAJECTORY);
  EXPECT_NE(rejects[0].detail().find("non-finite value in observation"), std::string::npos) << rejects[0].detail();
  worker::RolloutWorker reference(config, 0);
  ASSERT_TRUE(reference.SetPolicy(policy).ok());
  ASSERT_EQ(batch.size(), static_cast<std::size_t>(count));
  for (int i = 0; i < count; ++i) {
    pb::Trajectory expected = reference.RunTrainingEpisode(i);
    expected.set_worker(batch[i].worker());  // the learner's number for the peer
    EXPECT_EQ(batch[i].SerializeAsString(), expected.SerializeAsString()) << "episode " << i;
  }
}

// A peer over real TCP that runs its episodes with a real RolloutWorker. One that holds sits on what it is
// given until its first Release, answers it first with a Released of another version and one whose range
// overflows, then gives back half of what it holds (from the back of its last range, as a worker does), and
// from then on runs everything at once; one that does not hold runs each Assignment as it comes, so a
// Release finds it with nothing to give.
class ScriptedPeer {
 public:
  ScriptedPeer(const std::string& endpoint, const std::string& name, bool hold)
      : thread_([this, endpoint, name, hold] { Run(endpoint, name, hold); }) {}
  ~ScriptedPeer() { Stop(); }
  void Stop() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  // Read after Stop().
  std::vector<std::uint64_t> ran, released;
  int releases_asked = 0;

 private:
  void Run(const std::string& endpoint, const std::string& name, bool hold) {
    std::optional<worker::RolloutWorker> rollout;
    std::vector<std::uint64_t> held;
    RunPeer(endpoint, name, stop_, [&](const pb::Envelope& e, const SendEnvelope& send) {
      const auto run_held = [&] {
        pb::Envelope d;
        for (std::uint64_t k : held) rollout->RunTrainingEpisode(k, d.mutable_delivery()->add_trajectory());
        ran.insert(ran.end(), held.begin(), held.end());
        held.clear();
        if (d.delivery().trajectory_size() > 0) send(d);
      };
      if (e.has_welcome()) {
        rollout.emplace(e.welcome().config(), 0);
        (void)rollout->SetPolicy(e.welcome().policy());
      } else if (e.has_assignment() && rollout) {
        for (std::uint32_t k = 0; k < e.assignment().episode_count(); ++k)
          held.push_back(e.assignment().first_episode() + k);
        if (!hold || releases_asked > 0) run_held();
      } else if (e.has_release() && rollout) {
        if (hold && releases_asked == 0) {  // first two that must change nothing: another version, a wild range
          for (const auto& [version, first, count] :
               {std::tuple{e.release().policy_version() + 99, std::uint64_t{0}, std::uint64_t{5}},
                std::tuple{e.release().policy_version(), UINT64_MAX - 1, UINT64_MAX}}) {
            pb::Envelope bogus;
            bogus.mutable_released()->set_policy_version(version);
            bogus.mutable_released()->set_first_episode(first);
            bogus.mutable_released()->set_episode_count(count);
            send(bogus);
          }
        }
        ++releases_asked;
        std::size_t run = held.empty() ? 0 : 1;  // the last run of consecutive indices
        while (run < held.size() && held[held.size() - run - 1] + run == held.back()) ++run;
        const std::size_t n = std::min(held.size() / 2, run);
        released.insert(released.end(), held.end() - static_cast<std::ptrdiff_t>(n), held.end());
        pb::Envelope r;
        r.mutable_released()->set_policy_version(e.release().policy_version());
        r.mutable_released()->set_first_episode(n == 0 ? 0 : held[held.size() - n]);
        r.mutable_released()->set_episode_count(n);
        held.resize(held.size() - n);
        send(r);
        run_held();
      }
    });
  }

  std::atomic<bool> stop_{false};
  std::thread thread_;
};

// Work stealing: a peer sits on its episodes while the other runs dry; the learner asks the first to release
// some and hands what it gives back to the second. The batch is the same bytes as one run in one place.
TEST(DistributedTraining, AnIdleWorkerRunsWhatABusyOneReleases) {
  const std::string dir = TempDir("dist_release");
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  const pb::PolicySnapshot policy = learner::PpoLearner(learner::OptionsFromConfig(config, "test")).Snapshot();
  learner::ServerOptions options;
  options.bind = "tcp://127.0.0.1:0";
  options.backup_factor = 0;      // no deadline: only a Release takes the busy peer's episodes elsewhere
  options.worker_timeout_s = 60;  // the busy peer says nothing until it is asked
  learner::LearnerServer server(config, options);
  ScriptedPeer busy(server.endpoint(), "busy", /*hold=*/true);
  ScriptedPeer idle(server.endpoint(), "idle", /*hold=*/false);
  ASSERT_EQ(server.WaitForWorkers(policy, 2, 60, nullptr), 2);
  const int count = static_cast<int>(config.ppo().episodes_per_batch());
  std::vector<pb::Trajectory> batch;
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  const bool complete = server.CollectBatch(policy, 0, count, &batch, [&] { return Clock::now() > deadline; });
  server.Shutdown("test over");
  busy.Stop();
  idle.Stop();
  ASSERT_TRUE(complete) << server.counters().BriefReport();

  // Asked once: it had delivered nothing before, and owed nothing after.
  EXPECT_EQ(busy.releases_asked, 1);
  ASSERT_GE(busy.released.size(), 1u);
  EXPECT_TRUE(idle.released.empty());  // asked or not, it never had anything waiting
  EXPECT_EQ(server.counters().released_episodes, busy.released.size()) << server.counters().BriefReport();
  EXPECT_EQ(server.counters().backup_episodes + server.counters().reassigned_episodes, 0u);
  EXPECT_EQ(server.counters().duplicates, 0u);
  std::vector<int> runs(count, 0);
  for (std::uint64_t k : busy.ran) ++runs[k];
  for (std::uint64_t k : idle.ran) ++runs[k];
  for (std::uint64_t k : busy.released)
    EXPECT_NE(std::find(idle.ran.begin(), idle.ran.end(), k), idle.ran.end()) << "released episode " << k;
  worker::RolloutWorker reference(config, 0);
  ASSERT_TRUE(reference.SetPolicy(policy).ok());
  ASSERT_EQ(batch.size(), static_cast<std::size_t>(count));
  for (int i = 0; i < count; ++i) {
    EXPECT_EQ(runs[i], 1) << "episode " << i;
    pb::Trajectory expected = reference.RunTrainingEpisode(i);
    expected.set_worker(batch[i].worker());
    EXPECT_EQ(batch[i].SerializeAsString(), expected.SerializeAsString()) << "episode " << i;
  }
}

TEST(DistributedTraining, RestartedLearnerResumesFromItsCheckpointAndWorkersRejoin) {
  const std::string dir = TempDir("dist_restart");
  const std::string config = TinyConfig(dir);
  const int episodes = 300;
  const std::uint64_t reference = InProcessChecksum(dir, config, episodes);
  Cluster c = StartCluster(dir, config, episodes, 2);
  ASSERT_TRUE(WaitFor([&] { return LogHas(*c.learner, "update    3 "); }, 60)) << c.learner->log();
  c.learner->Kill(SIGKILL);
  ASSERT_EQ(c.learner->Wait(10), -SIGKILL);
  const pid_t first_learner = c.learner->pid();
  EXPECT_TRUE(Gone(first_learner));
  // The same command on the port it had.
  c.learner = StartLearner(config, dir + "/run", episodes, dir + "/learner2.log", c.endpoint);
  ExpectCleanEnd(c);
  const std::string log = c.learner->log();
  std::smatch m;
  ASSERT_TRUE(std::regex_search(log, m, std::regex("resuming \\S+ at update ([0-9]+)"))) << log;
  EXPECT_GE(std::stoi(m[1]), 3);
  EXPECT_NE(log.find("update   30  episodes    300/300"), std::string::npos) << log;
  EXPECT_NE(log.find("joined (index 1"), std::string::npos) << log;  // both workers came back
  EXPECT_NE(c.workers[0]->log().find("joining again"), std::string::npos) << c.workers[0]->log();
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

// Pids of the workers the learner saw join, from its "joined (... pid N ...)" lines (over TCP) or its "local worker
// K joined (pid N)" lines (over shared memory).
std::set<pid_t> WorkerPids(const std::string& log) {
  std::set<pid_t> pids;
  const std::regex re("joined \\((index [0-9]+, host \\S+, )?pid ([0-9]+)");
  for (auto it = std::sregex_iterator(log.begin(), log.end(), re); it != std::sregex_iterator(); ++it)
    pids.insert(std::stoi((*it)[2]));
  return pids;
}

TEST(DistributedTraining, ZerogTrainWithWorkersLeavesNoProcessBehindOverEitherTransport) {
  const std::string dir = TempDir("dist_cli");
  const std::string config = TinyConfig(dir);
  const std::uint64_t reference = InProcessChecksum(dir, config, 30);
  for (const std::string transport : {"shared-memory", "tcp"}) {
    const auto r = testing::Zerog("train --config " + config + " --out " + dir + "/" + transport +
                                  " --episodes 30 --workers 2 --transport " + transport);
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(r.out.find("update    3  episodes     30/30"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find(transport == "tcp" ? "rollout workers over tcp://" : "2 local workers over shared memory"),
              std::string::npos)
        << r.out;
    const auto pids = WorkerPids(r.out);
    EXPECT_EQ(pids.size(), 2u) << r.out;
    for (pid_t pid : pids) EXPECT_TRUE(Gone(pid)) << pid;
    EXPECT_EQ(Checksum(dir + "/" + transport + "/last_policy.pb"), reference) << transport;
  }
  std::smatch m;
  const std::string log = testing::Zerog("train --config " + config + " --out " + dir + "/again --episodes 10 "
                                         "--workers 1").out;
  ASSERT_TRUE(std::regex_search(log, m, std::regex("shared memory (/zerog-[0-9a-f-]+)"))) << log;
  EXPECT_NE(access(("/dev/shm" + std::string(m[1])).c_str(), F_OK), 0) << "left " << m[1];
  for (const auto& [args, expected] : std::vector<std::pair<std::string, std::string>>{
           {"--workers 2 --transport udp", "--transport: 'udp', expected shared-memory or tcp"},
           {"--workers 2 --transport shared-memory --curve-dir " + dir, "--curve-dir and --transport shared-memory"},
           {"--threads 2 --transport tcp", "--transport: only with --workers"}}) {
    const auto r = testing::Zerog("train --config " + config + " --out " + dir + "/bad " + args);
    EXPECT_EQ(r.code, 2) << args << ": " << r.out;
    EXPECT_NE(r.out.find(expected), std::string::npos) << args << ": " << r.out;
  }
}

// A worker killed in the middle of a run over shared memory: the run goes on with the other one and ends with the
// policy of the run in one process.
TEST(DistributedTraining, ZerogTrainOverSharedMemoryGoesOnWhenAWorkerIsKilled) {
  const std::string dir = TempDir("dist_shm_kill");
  const std::string config = TinyConfig(dir);
  const int episodes = 300;
  const std::uint64_t reference = InProcessChecksum(dir, config, episodes);
  Process train({ZEROG_CLI, "train", "--config", config, "--out", dir + "/run", "--episodes",
                 std::to_string(episodes), "--workers", "2"},
                dir + "/train.log");
  ASSERT_TRUE(WaitFor([&] { return LogHas(train, "update    2 "); }, 60)) << train.log();
  const auto pids = WorkerPids(train.log());
  ASSERT_EQ(pids.size(), 2u) << train.log();
  const pid_t victim = *pids.begin();
  ASSERT_EQ(kill(victim, SIGKILL), 0);
  const auto code = train.Wait(120);
  ASSERT_TRUE(code.has_value()) << train.log();
  const std::string log = train.log();
  EXPECT_EQ(*code, 0) << log;
  EXPECT_TRUE(std::regex_search(log, std::regex("learner: local worker [12] \\(pid " + std::to_string(victim) +
                                                 "\\) was killed by signal 9 \\(Killed\\)")))
      << log;
  EXPECT_NE(log.find("update   30  episodes    300/300"), std::string::npos) << log;
  EXPECT_NE(log.find("ended 1,"), std::string::npos) << log;
  for (pid_t pid : pids) EXPECT_TRUE(Gone(pid)) << pid;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

TEST(DistributedTraining, ZerogTrainStopsEveryProcessOnSigterm) {
  const std::string dir = TempDir("dist_sigterm");
  Process train({ZEROG_CLI, "train", "--config", TinyConfig(dir), "--out", dir + "/run", "--episodes", "100000",
                 "--workers", "2"},
                dir + "/train.log");
  ASSERT_TRUE(WaitFor([&] { return LogHas(train, "update    2 "); }, 60)) << train.log();
  train.Kill(SIGTERM);
  const auto code = train.Wait(30);
  ASSERT_TRUE(code.has_value()) << train.log();
  EXPECT_EQ(*code, 130) << train.log();
  const auto pids = WorkerPids(train.log());
  EXPECT_EQ(pids.size(), 2u) << train.log();
  for (pid_t pid : pids) EXPECT_TRUE(Gone(pid)) << pid;
  const std::string log = train.log();
  EXPECT_NE(log.find("stopped by a signal"), std::string::npos) << log;
}

// --- Stragglers, refusals and bounds --------------------------------------------------------------------

// tests/peers/zerog_peer.py: a pyzmq peer that speaks the protocol badly on purpose.
std::unique_ptr<Process> StartPeer(const std::vector<std::string>& args, const std::string& log) {
  std::vector<std::string> argv = {"/usr/bin/python3", std::string(ZEROG_SOURCE_DIR) + "/tests/peers/zerog_peer.py"};
  argv.insert(argv.end(), args.begin(), args.end());
  return std::make_unique<Process>(argv, log);
}

std::uint64_t CounterValue(const std::string& log, const std::string& name) {
  std::smatch m;
  if (!std::regex_search(log, m, std::regex(name + " ([0-9]+)"))) return 0;
  return std::stoull(m[1]);
}

// A stuck worker (heartbeats, never a trajectory) beside one real worker: at its deadline the learner hands its
// episodes to the real worker, and the policy is the one trained in one process.
TEST(DistributedStragglers, AStuckPeerBesideARealWorkerLeavesThePolicyAsInProcess) {
  const std::string dir = TempDir("dist_stuck");
  const std::string config = TinyConfig(dir);
  const int episodes = 60;
  const std::uint64_t reference = InProcessChecksum(dir, config, episodes);
  // A long worker timeout: only the deadline can hand the stuck peer's episodes over.
  Cluster c = StartCluster(dir, config, episodes, 0, {"--wait-workers", "2", "--worker-timeout", "10"});
  auto stuck = StartPeer({"silent", c.endpoint, "stuck"}, dir + "/stuck.log");
  ASSERT_TRUE(WaitFor([&] { return LogHas(*stuck, "welcomed"); }, 20)) << stuck->log();
  c.workers.push_back(StartWorker(c.endpoint, dir + "/worker0.log"));
  ExpectCleanEnd(c);
  EXPECT_EQ(stuck->Wait(15), 0) << stuck->log();
  std::smatch m;
  const std::string out = stuck->log();
  ASSERT_TRUE(std::regex_search(out, m, std::regex("assigned ([0-9]+) episodes"))) << out;
  EXPECT_GE(std::stoi(m[1]), 1) << out;  // it was given work that it never did
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("worker stuck late: no episode for"), std::string::npos) << log;
  EXPECT_GE(CounterValue(log, "backup episodes"), 1u) << log;
  EXPECT_EQ(CounterValue(log, "workers dropped"), 0u) << log;  // it was never silent
  EXPECT_NE(log.find("episodes     60/60"), std::string::npos) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

// A peer that dropped its episodes without a word but heartbeats honestly (nothing queued, every assignment
// received): with backup tasks off, its heartbeat alone has its episodes re-run on the real worker.
TEST(DistributedStragglers, APeerWhoseHeartbeatSaysItHoldsNothingHasItsEpisodesRunElsewhere) {
  const std::string dir = TempDir("dist_idle");
  const std::string config = TinyConfig(dir);
  const int episodes = 30;
  const std::uint64_t reference = InProcessChecksum(dir, config, episodes);
  Cluster c = StartCluster(dir, config, episodes, 0, {"--wait-workers", "2", "--backup-factor", "0", "--worker-timeout", "10"});
  auto idle = StartPeer({"idle", c.endpoint, "idle"}, dir + "/idle.log");
  ASSERT_TRUE(WaitFor([&] { return LogHas(*idle, "welcomed"); }, 20)) << idle->log();
  c.workers.push_back(StartWorker(c.endpoint, dir + "/worker0.log"));
  ExpectCleanEnd(c);
  EXPECT_EQ(idle->Wait(15), 0) << idle->log();
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("worker idle holds 0 queued episodes of policy version 0 after all"), std::string::npos) << log;
  EXPECT_EQ(CounterValue(log, "backup episodes"), 0u) << log;
  EXPECT_GE(CounterValue(log, "episodes reassigned"), 1u) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

// Sits between a worker and the learner and poisons one PolicyUpdate (a NaN weight): a real worker sees a
// real learner send a policy it must refuse.
class PoisoningProxy {
 public:
  PoisoningProxy(const std::string& learner, const std::string& worker_id, std::uint64_t poisoned_version)
      : front_(context_, zmq::socket_type::router), back_(context_, zmq::socket_type::dealer) {
    front_.set(zmq::sockopt::linger, 0);
    back_.set(zmq::sockopt::linger, 0);
    back_.set(zmq::sockopt::routing_id, worker_id);
    front_.bind("tcp://127.0.0.1:0");
    back_.connect(learner);
    endpoint_ = front_.get(zmq::sockopt::last_endpoint);
    thread_ = std::thread([this, poisoned_version] { Run(poisoned_version); });
  }
  ~PoisoningProxy() {
    stop_ = true;
    thread_.join();
  }
  const std::string& endpoint() const { return endpoint_; }
  int poisoned() const { return poisoned_; }

 private:
  void Run(std::uint64_t version) {
    std::string worker;
    while (!stop_) {
      zmq::pollitem_t items[] = {{front_.handle(), 0, ZMQ_POLLIN, 0}, {back_.handle(), 0, ZMQ_POLLIN, 0}};
      zmq::poll(items, 2, std::chrono::milliseconds(20));
      zmq::message_t id, m;
      while (front_.recv(id, zmq::recv_flags::dontwait)) {
        worker = id.to_string();
        if (front_.recv(m, zmq::recv_flags::dontwait)) (void)back_.send(m, zmq::send_flags::dontwait);
      }
      while (back_.recv(m, zmq::recv_flags::dontwait)) {
        pb::Envelope e;
        std::string bytes = m.to_string();
        if (e.ParseFromString(bytes) && e.has_policy() && e.policy().policy().policy_version() == version) {
          auto* p = e.mutable_policy()->mutable_policy();
          p->mutable_layers(0)->set_weight(3, std::nanf(""));
          p->set_weights_checksum(PolicyChecksum(*p));  // sealed: the NaN is what the worker finds
          bytes = e.SerializeAsString();
          ++poisoned_;
        }
        if (worker.empty()) continue;
        (void)front_.send(zmq::buffer(worker), zmq::send_flags::sndmore | zmq::send_flags::dontwait);
        (void)front_.send(zmq::buffer(bytes), zmq::send_flags::dontwait);
      }
    }
  }

  zmq::context_t context_;
  zmq::socket_t front_, back_;
  std::string endpoint_;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::atomic<int> poisoned_{0};
};

TEST(DistributedStragglers, AWorkerThatRefusesAPolicyTellsTheLearnerAndItsEpisodesRunElsewhere) {
  const std::string dir = TempDir("dist_refuse");
  const std::string config = TinyConfig(dir);
  const std::uint64_t reference = InProcessChecksum(dir, config, 30);
  // Without backup tasks only the Decline (or the heartbeat after it) brings the refused episodes back.
  Cluster c = StartCluster(dir, config, 30, 0, {"--wait-workers", "2", "--backup-factor", "0"});
  PoisoningProxy proxy(c.endpoint, "refuser", 2);
  c.workers.push_back(StartWorker(proxy.endpoint(), dir + "/refuser.log", {"--id", "refuser"}));
  c.workers.push_back(StartWorker(c.endpoint, dir + "/worker1.log"));
  ExpectCleanEnd(c);
  EXPECT_GE(proxy.poisoned(), 1);
  const std::string refuser = c.workers[0]->log();
  EXPECT_NE(refuser.find("refused policy version 2: "), std::string::npos) << refuser;
  EXPECT_NE(refuser.find("is not finite"), std::string::npos) << refuser;
  EXPECT_NE(refuser.find("(told the learner)"), std::string::npos) << refuser;
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("worker refuser declined policy version 2: "), std::string::npos) << log;
  EXPECT_NE(log.find("update    3  episodes     30/30"), std::string::npos) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

// Every bound a worker's message can cross, crossed by a pyzmq peer beside a real worker: each is answered
// with a Reject naming it, and the run completes with the in-process policy.
// One bound per test: a pyzmq peer beside a real worker sends one message past it and gets the Reject that names
// it; the run goes on to the policy of an in-process run. Every peer ends with a Decline of 2^64 - 1 episodes,
// the bound on counts: the learner intersects it with what the peer owes and re-runs those elsewhere.
struct PeerBound {
  std::string name;      // the peer's case
  std::string counter;   // the learner's counter that the message adds to
  // The learner's answer, given the longest episode the time limit allows.
  std::function<std::string(long steps)> answer;
};

void PrintTo(const PeerBound& bound, std::ostream* os) { *os << bound.name; }

class DistributedPeerBounds : public ::testing::TestWithParam<PeerBound> {};

TEST_P(DistributedPeerBounds, ThePeersMessageIsRejectedWithTheBoundAndTheRunGoesOn) {
  const PeerBound& bound = GetParam();
  const std::string dir = TempDir("dist_bound_" + bound.name);
  const std::string config = TinyConfig(dir);
  const pb::ExperimentConfig loaded = LoadConfig(config);
  const long steps = std::lround(loaded.success().train_time_limit_s() / loaded.control_period_s());
  const std::uint64_t reference = InProcessChecksum(dir, config, 30);
  // Without backup tasks (and with a long worker timeout) the first batch needs the peer's episodes until its
  // final Decline: the run is still on while it crosses the bound. It then heartbeats that it holds nothing.
  Cluster c = StartCluster(dir, config, 30, 0,
                           {"--max-message-mib", "1", "--max-workers", "2", "--wait-workers", "2", "--backup-factor", "0",
                            "--worker-timeout", "10"});
  c.workers.push_back(StartWorker(c.endpoint, dir + "/worker0.log"));
  auto peer = StartPeer(
      {"bounds", c.endpoint, "bad-peer", std::to_string(steps + 1), std::to_string(1536 * 1024), bound.name},
      dir + "/peer.log");
  ASSERT_EQ(peer->Wait(60), 0) << peer->log();
  const std::string out = peer->log();
  const std::string expected = bound.name + " " + bound.answer(steps);
  EXPECT_NE(out.find(expected), std::string::npos) << expected << "\n" << out;
  EXPECT_NE(out.find("done"), std::string::npos) << out;
  ExpectCleanEnd(c);
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("worker bad-peer declined episodes 0 +18446744073709551615 of policy version 0"),
            std::string::npos) << log;
  EXPECT_EQ(CounterValue(log, bound.counter), 1u) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
}

INSTANTIATE_TEST_SUITE_P(
    EveryBound, DistributedPeerBounds,
    ::testing::Values(
        PeerBound{"long-id", "out of bounds",
                  [](long) { return "OUT_OF_BOUNDS Hello.worker_id is 300 bytes and Hello.host 9, expected at most 255 each"; }},
        PeerBound{"long-host", "out of bounds",
                  [](long) { return "OUT_OF_BOUNDS Hello.worker_id is 8 bytes and Hello.host 1000, expected at most 255"; }},
        PeerBound{"too-many-workers", "out of bounds",
                  [](long) { return "OUT_OF_BOUNDS already 2 workers, expected at most 2 (--max-workers)"; }},
        PeerBound{"too-many-steps", "invalid trajectories",
                  [](long steps) {
                    return "INVALID_TRAJECTORY " + std::to_string(steps + 1) +
                           " steps, more than the time limit allows (" + std::to_string(steps) +
                           " = success.train_time_limit_s / control_period_s)";
                  }},
        PeerBound{"oversized", "oversized", [](long) { return "OVERSIZED message larger than 1048576 bytes"; }},
        PeerBound{"garbage", "malformed", [](long) { return "MALFORMED not a zerog.pb.Envelope"; }}),
    [](const ::testing::TestParamInfo<PeerBound>& info) {
      std::string name;
      for (char ch : info.param.name) name += ch == '-' ? '_' : ch;
      return name;
    });

TEST(DistributedBounds, LearnerOptionsAndConfigsOutsideTheBoundsAreOneLineAndExitCode2) {
  const std::string dir = TempDir("dist_bound_args");
  const std::string config = TinyConfig(dir);
  const std::string long_episodes =
      TinyConfig(dir, "long.pbtxt", "train_time_limit_s: 5", "train_time_limit_s: 1e9");
  struct Case {
    std::vector<std::string> extra;
    std::string config, expected;
  };
  const std::vector<Case> cases = {
      {{"--max-message-mib", "5000"}, config, "--max-message-mib: 5000, expected 1..1024"},
      {{"--max-message-mib", "0"}, config, "--max-message-mib: 0, expected 1..1024"},
      {{"--max-workers", "0"}, config, "--max-workers: 0, expected 1..65536"},
      {{"--backup-factor", "0.5"}, config, "backup_factor: expected 0 (no backup tasks) or 1..100"},
      {{"--backup-factor", "fast"}, config, "--backup-factor: 'fast', expected a number"},
      {{}, long_episodes, "success.train_time_limit_s / control_period_s = 10000000000 steps, expected 1..1000000"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    std::vector<std::string> argv = {ZEROG_LEARNER_BIN, "--config", cases[i].config, "--out",
                                     dir + "/run" + std::to_string(i), "--bind", "tcp://127.0.0.1:0"};
    argv.insert(argv.end(), cases[i].extra.begin(), cases[i].extra.end());
    Process p(argv, dir + "/case" + std::to_string(i) + ".log");
    const auto code = p.Wait(20);
    ASSERT_TRUE(code.has_value()) << i;
    EXPECT_EQ(*code, 2) << i << ": " << p.log();
    const std::string out = p.log();
    EXPECT_NE(out.find(cases[i].expected), std::string::npos) << i << ": " << out;
    EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << i << ": " << out;
  }
}

// A fake learner (a ROUTER in the test) sends a real zerog-worker what a broken or hostile learner could.
class FakeLearner {
 public:
  FakeLearner() : socket_(context_, zmq::socket_type::router) {
    socket_.set(zmq::sockopt::linger, 0);
    socket_.bind("tcp://127.0.0.1:0");
    endpoint_ = socket_.get(zmq::sockopt::last_endpoint);
  }
  const std::string& endpoint() const { return endpoint_; }
  void Send(pb::Envelope e) {
    e.set_protocol_version(pb::PROTOCOL_V1);
    (void)socket_.send(zmq::buffer(worker_), zmq::send_flags::sndmore);
    (void)socket_.send(zmq::buffer(e.SerializeAsString()), zmq::send_flags::none);
  }
  void Welcome(const pb::ExperimentConfig& config, const pb::PolicySnapshot& policy, std::uint64_t delivery_steps) {
    pb::Envelope e;
    e.mutable_welcome()->set_worker_index(0);
    *e.mutable_welcome()->mutable_config() = config;
    *e.mutable_welcome()->mutable_policy() = policy;
    e.mutable_welcome()->set_delivery_steps(delivery_steps);
    Send(e);
  }
  void Assign(std::uint64_t version, std::uint64_t first, std::uint32_t count) {
    pb::Envelope e;
    e.mutable_assignment()->set_policy_version(version);
    e.mutable_assignment()->set_first_episode(first);
    e.mutable_assignment()->set_episode_count(count);
    Send(e);
  }
  // The next message with the wanted body (others are skipped), within `seconds`.
  std::optional<pb::Envelope> Await(pb::Envelope::BodyCase body, double seconds = 20) {
    zmq::pollitem_t items[] = {{socket_.handle(), 0, ZMQ_POLLIN, 0}};
    for (const auto deadline = Clock::now() + std::chrono::duration<double>(seconds); Clock::now() < deadline;) {
      zmq::poll(items, 1, std::chrono::milliseconds(50));
      zmq::message_t id, m;
      while (socket_.recv(id, zmq::recv_flags::dontwait)) {
        worker_ = id.to_string();
        if (!socket_.recv(m, zmq::recv_flags::dontwait)) break;
        pb::Envelope e;
        if (e.ParseFromArray(m.data(), static_cast<int>(m.size())) && e.body_case() == body) return e;
      }
    }
    return std::nullopt;
  }

 private:
  zmq::context_t context_;
  zmq::socket_t socket_;
  std::string endpoint_, worker_;
};

TEST(DistributedBounds, AWorkerRefusesAbsurdWelcomesAndAssignmentsAndKeepsWorking) {
  const std::string dir = TempDir("worker_bounds");
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  const pb::PolicySnapshot policy = learner::PpoLearner(learner::OptionsFromConfig(config, "test")).Snapshot();
  FakeLearner fake;
  auto worker = StartWorker(fake.endpoint(), dir + "/worker.log", {"--id", "w"});
  ASSERT_TRUE(fake.Await(pb::Envelope::kHello));
  const auto welcome = [&](const std::function<void(pb::ExperimentConfig*)>& edit) {
    pb::Envelope e;
    e.mutable_welcome()->set_worker_index(0);
    *e.mutable_welcome()->mutable_config() = config;
    edit(e.mutable_welcome()->mutable_config());
    *e.mutable_welcome()->mutable_policy() = policy;
    e.mutable_welcome()->set_heartbeat_interval_s(0.2);
    fake.Send(e);
  };
  welcome([](pb::ExperimentConfig* c) { c->mutable_success()->set_train_time_limit_s(1e12); });
  ASSERT_TRUE(WaitFor([&] { return LogHas(*worker, "success.train_time_limit_s: 1e+12, expected (0, 86400] s"); }, 20))
      << worker->log();
  welcome([](pb::ExperimentConfig* c) {  // passes ValidateConfig (one modulation period per step)
    c->set_control_period_s(1e-9);
    c->mutable_pwpf()->set_rate_hz(1e9);
  });
  ASSERT_TRUE(WaitFor([&] { return LogHas(*worker, "control_period_s: 1e-09, expected 1e-4..10 s"); }, 20))
      << worker->log();
  welcome([](pb::ExperimentConfig*) {});
  ASSERT_TRUE(WaitFor([&] { return LogHas(*worker, "welcomed as worker 0"); }, 20)) << worker->log();

  const auto assign = [&](std::uint64_t version, std::uint64_t first, std::uint32_t count) {
    fake.Assign(version, first, count);
  };
  assign(0, 0, 0xffffffffu);  // 2^32 - 1 episodes
  auto d = fake.Await(pb::Envelope::kDecline);
  ASSERT_TRUE(d) << worker->log();
  EXPECT_EQ(d->decline().episode_count(), 0xffffffffu);
  EXPECT_EQ(d->decline().reason(), "episode_count 4294967295, expected at most 10 (ppo.episodes_per_batch)");
  assign(0, UINT64_MAX - 2, 5);
  d = fake.Await(pb::Envelope::kDecline);
  ASSERT_TRUE(d) << worker->log();
  EXPECT_NE(d->decline().reason().find("overflows 64 bits"), std::string::npos) << d->decline().reason();

  pb::Envelope update;
  *update.mutable_policy()->mutable_policy() = policy;
  auto* poisoned = update.mutable_policy()->mutable_policy();
  poisoned->set_policy_version(1);
  poisoned->mutable_layers(1)->set_bias(0, std::nanf(""));
  poisoned->set_weights_checksum(PolicyChecksum(*poisoned));
  fake.Send(update);
  d = fake.Await(pb::Envelope::kDecline);
  ASSERT_TRUE(d) << worker->log();
  EXPECT_EQ(d->decline().policy_version(), 1u);
  EXPECT_EQ(d->decline().episode_count(), 0u);
  EXPECT_NE(d->decline().reason().find("is not finite"), std::string::npos) << d->decline().reason();
  assign(1, 0, 2);
  d = fake.Await(pb::Envelope::kDecline);
  ASSERT_TRUE(d) << worker->log();
  EXPECT_EQ(d->decline().first_episode(), 0u);
  EXPECT_EQ(d->decline().episode_count(), 2u);
  EXPECT_NE(d->decline().reason().find("policy version 1 refused: "), std::string::npos) << d->decline().reason();

  // Still working with the policy it kept: one episode of version 0, then an honest heartbeat.
  assign(0, 7, 1);
  const auto t = fake.Await(pb::Envelope::kTrajectory);
  ASSERT_TRUE(t) << worker->log();
  EXPECT_EQ(t->trajectory().episode_index(), 7u);
  EXPECT_EQ(t->trajectory().policy_version(), 0u);
  const Status status = learner::ValidateTrajectory(t->trajectory(), config.ppo(), kPaperObservationSize);
  EXPECT_TRUE(status.ok()) << status.message();
  const auto beat = fake.Await(pb::Envelope::kHeartbeat);
  ASSERT_TRUE(beat) << worker->log();
  EXPECT_EQ(beat->heartbeat().assignments_received(), 4u);
  EXPECT_EQ(beat->heartbeat().queued_episodes(), 0u);
  EXPECT_EQ(beat->heartbeat().policy_version(), 0u);

  pb::Envelope shutdown;
  shutdown.mutable_shutdown()->set_reason("test over");
  fake.Send(shutdown);
  EXPECT_EQ(worker->Wait(15), 0) << worker->log();
  EXPECT_TRUE(Gone(worker->pid()));
}

// A learner that sets Welcome.delivery_steps gets an Assignment's episodes in one Delivery, or in several when
// they reach that many steps; one that does not (an older learner) gets one Trajectory message per episode.
TEST(DistributedBounds, AWorkerDeliversPerAssignmentOrPerDeliverySteps) {
  const std::string dir = TempDir("worker_delivery");
  const pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  const pb::PolicySnapshot policy = learner::PpoLearner(learner::OptionsFromConfig(config, "test")).Snapshot();
  FakeLearner fake;
  auto worker = StartWorker(fake.endpoint(), dir + "/worker.log", {"--id", "w"});
  ASSERT_TRUE(fake.Await(pb::Envelope::kHello));
  const auto welcome = [&](std::uint64_t delivery_steps) { fake.Welcome(config, policy, delivery_steps); };
  const auto assign = [&](std::uint64_t first, std::uint32_t count) { fake.Assign(0, first, count); };
  welcome(2'000'000);
  ASSERT_TRUE(WaitFor([&] { return LogHas(*worker, "delivery_steps: 2e+06, expected at most 1000000"); }, 20))
      << worker->log();

  welcome(1'000'000);  // more steps than 3 episodes have: one Delivery when the Assignment is done
  ASSERT_TRUE(WaitFor([&] { return LogHas(*worker, "welcomed as worker 0"); }, 20)) << worker->log();
  assign(3, 3);
  auto d = fake.Await(pb::Envelope::kDelivery);
  ASSERT_TRUE(d) << worker->log();
  ASSERT_EQ(d->delivery().trajectory_size(), 3);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(d->delivery().trajectory(i).episode_index(), 3u + i);
    const Status ok = learner::ValidateTrajectory(d->delivery().trajectory(i), config.ppo(), kPaperObservationSize);
    EXPECT_TRUE(ok.ok()) << ok.message();
  }

  welcome(1);  // every episode has a step: each is sent on its own
  ASSERT_TRUE(WaitFor([&] { return worker->log().find("welcomed as worker 0") != worker->log().rfind("welcomed as worker 0"); }, 20));
  assign(0, 2);
  for (std::uint64_t k : {0u, 1u}) {
    d = fake.Await(pb::Envelope::kDelivery);
    ASSERT_TRUE(d) << worker->log();
    ASSERT_EQ(d->delivery().trajectory_size(), 1);
    EXPECT_EQ(d->delivery().trajectory(0).episode_index(), k);
  }

  welcome(0);  // an older learner
  assign(9, 2);
  for (std::uint64_t k : {9u, 10u}) {
    const auto t = fake.Await(pb::Envelope::kTrajectory);
    ASSERT_TRUE(t) << worker->log();
    EXPECT_EQ(t->trajectory().episode_index(), k);
  }

  pb::Envelope shutdown;
  shutdown.mutable_shutdown()->set_reason("test over");
  fake.Send(shutdown);
  EXPECT_EQ(worker->Wait(15), 0) << worker->log();
}

// A Release is answered with up to half of the episodes not started, from the back of the queue (the last
// Assignment), and the worker never runs them; with nothing to give, or for another version, it answers none.
TEST(DistributedBounds, AWorkerAskedToReleaseGivesBackPartOfItsLastAssignmentAndNeverRunsIt) {
  const std::string dir = TempDir("worker_release");
  pb::ExperimentConfig config = LoadConfig(TinyConfig(dir));
  config.mutable_ppo()->set_episodes_per_batch(1000);  // room for 4 queued Assignments of 1000
  const pb::PolicySnapshot policy = learner::PpoLearner(learner::OptionsFromConfig(config, "test")).Snapshot();
  FakeLearner fake;
  auto worker = StartWorker(fake.endpoint(), dir + "/worker.log", {"--id", "w"});
  ASSERT_TRUE(fake.Await(pb::Envelope::kHello));
  fake.Welcome(config, policy, 1'000'000);  // one Delivery per Assignment
  const auto release = [&](std::uint64_t version) {
    pb::Envelope e;
    e.mutable_release()->set_policy_version(version);
    fake.Send(e);
    return fake.Await(pb::Envelope::kReleased);
  };
  auto r = release(0);  // nothing queued
  ASSERT_TRUE(r) << worker->log();
  EXPECT_EQ(r->released().episode_count(), 0u);

  for (std::uint64_t first : {0u, 1000u, 2000u, 3000u}) fake.Assign(0, first, 1000);
  r = release(7);  // a version it does not have
  ASSERT_TRUE(r) << worker->log();
  EXPECT_EQ(r->released().policy_version(), 7u);
  EXPECT_EQ(r->released().episode_count(), 0u);
  r = release(0);
  ASSERT_TRUE(r) << worker->log();
  // Half of what it had not started when the Release came, at most the last Assignment: a tail of [3000, 4000).
  const std::uint64_t given = r->released().episode_count();
  ASSERT_GE(given, 1u);
  ASSERT_LE(given, 1000u);
  EXPECT_EQ(r->released().first_episode() + given, 4000u);

  std::vector<int> runs(4000, 0);
  for (std::uint64_t seen = 0; seen < 4000 - given;) {
    const auto d = fake.Await(pb::Envelope::kDelivery);
    ASSERT_TRUE(d) << seen << " episodes delivered\n" << worker->log();
    for (const pb::Trajectory& t : d->delivery().trajectory()) {
      ASSERT_LT(t.episode_index(), 4000u);
      ++runs[t.episode_index()];
      ++seen;
    }
  }
  for (std::uint64_t k = 0; k < 4000; ++k) EXPECT_EQ(runs[k], k < 4000 - given ? 1 : 0) << "episode " << k;
  EXPECT_FALSE(fake.Await(pb::Envelope::kDelivery, 0.5)) << "a released episode was run";

  pb::Envelope shutdown;
  shutdown.mutable_shutdown()->set_reason("test over");
  fake.Send(shutdown);
  EXPECT_EQ(worker->Wait(15), 0) << worker->log();
}

// --- CURVE ------------------------------------------------------------------------------------------------

std::string Keygen(const std::string& dir) {
  const auto r = testing::Zerog("keygen --out " + dir);
  EXPECT_EQ(r.code, 0) << r.out;
  return dir;
}

// A worker's CURVE arguments: the learner's public key from `learner_keys`, its keypair from `own_keys`.
std::vector<std::string> WorkerCurve(const std::string& learner_keys, const std::string& own_keys) {
  return {"--curve-server-pub", learner_keys + "/learner.pub", "--curve-secret", own_keys + "/worker.key",
          "--curve-public", own_keys + "/worker.pub"};
}

TEST(DistributedCurve, KeygenWritesMatchingZ85KeypairsWithPrivateSecrets) {
  const std::string dir = Keygen(TempDir("curve_keygen") + "/keys");
  for (const char* role : {"learner", "worker"}) {
    std::string secret, pub;
    Status status = ReadCurveKey(dir + "/" + role + ".key", "secret key", &secret);
    ASSERT_TRUE(status.ok()) << status.message();
    status = ReadCurveKey(dir + "/" + role + ".pub", "public key", &pub);
    ASSERT_TRUE(status.ok()) << status.message();
    char derived[41] = {};
    ASSERT_EQ(zmq_curve_public(derived, secret.c_str()), 0);
    EXPECT_EQ(pub, derived) << role;
    struct stat st {};
    ASSERT_EQ(stat((dir + "/" + role + ".key").c_str(), &st), 0);
    EXPECT_EQ(st.st_mode & 0777, 0600u) << role;
    ASSERT_EQ(stat((dir + "/" + role + ".pub").c_str(), &st), 0);
    EXPECT_EQ(st.st_mode & 0777, 0644u) << role;
  }
  // Keys are never overwritten by accident.
  const auto again = testing::Zerog("keygen --out " + dir);
  EXPECT_EQ(again.code, 2) << again.out;
  EXPECT_NE(again.out.find(dir + "/learner.key: exists"), std::string::npos) << again.out;
}

TEST(DistributedCurve, AuthorizedWorkerCompletesTheRunAndAnotherKeyIsRefused) {
  const std::string dir = TempDir("curve_run");
  const std::string config = TinyConfig(dir);
  const std::string good = Keygen(dir + "/good"), bad = Keygen(dir + "/bad");
  const std::uint64_t reference = InProcessChecksum(dir, config, 30);
  Cluster c = StartCluster(dir, config, 30, 0,
                           {"--curve-secret", good + "/learner.key", "--curve-authorized", good + "/worker.pub"});
  ASSERT_TRUE(LogHas(*c.learner, "(CURVE, 1 authorized worker keys)")) << c.learner->log();
  // Another keypair (a valid one, just not listed): refused at the handshake, before any message.
  auto intruder = StartWorker(c.endpoint, dir + "/intruder.log", WorkerCurve(good, bad));
  ASSERT_TRUE(WaitFor([&] { return LogHas(*c.learner, "refused a CURVE handshake"); }, 20)) << c.learner->log();
  ASSERT_TRUE(WaitFor([&] { return LogHas(*intruder, "does not authorize this key"); }, 10)) << intruder->log();
  c.workers.push_back(StartWorker(c.endpoint, dir + "/worker0.log", WorkerCurve(good, good)));
  ExpectCleanEnd(c);
  const std::string log = c.learner->log();
  EXPECT_NE(log.find("update    3  episodes     30/30"), std::string::npos) << log;
  EXPECT_NE(log.find("workers joined 1,"), std::string::npos) << log;  // the intruder never joined
  std::smatch m;
  ASSERT_TRUE(std::regex_search(log, m, std::regex("refused handshakes ([0-9]+)"))) << log;
  EXPECT_GE(std::stoi(m[1]), 1) << log;
  std::string bad_pub;
  const Status status = ReadCurveKey(bad + "/worker.pub", "public key", &bad_pub);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_NE(log.find("public key " + bad_pub + " is not authorized"), std::string::npos) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
  // The intruder never got a Welcome and is still knocking: stopped like any worker.
  EXPECT_FALSE(LogHas(*intruder, "welcomed")) << intruder->log();
  intruder->Kill(SIGTERM);
  EXPECT_EQ(intruder->Wait(10), 130) << intruder->log();
  EXPECT_TRUE(Gone(intruder->pid()));
}

TEST(DistributedCurve, ZerogTrainWithCurveDirCompletes) {
  const std::string dir = TempDir("curve_cli");
  const std::string config = TinyConfig(dir);
  const std::string keys = Keygen(dir + "/keys");
  const auto r = testing::Zerog("train --config " + config + " --out " + dir + "/run --episodes 30 --workers 2 " +
                                "--curve-dir " + keys);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("(CURVE, 1 authorized worker keys)"), std::string::npos) << r.out;
  const auto pids = WorkerPids(r.out);
  EXPECT_EQ(pids.size(), 2u) << r.out;
  for (pid_t pid : pids) EXPECT_TRUE(Gone(pid)) << pid;
}

TEST(DistributedCurve, MalformedOrMissingKeyFilesGiveOneClearLineAndExitCode2) {
  const std::string dir = TempDir("curve_bad_keys");
  const std::string config = TinyConfig(dir);
  const std::string keys = Keygen(dir + "/keys");
  const std::string garbage = testing::WriteText(dir, "garbage.key", "# a comment\nnot a key at all\n");
  const std::string two = testing::WriteText(dir, "two.key", ReadText(keys + "/worker.pub") +
                                                                 ReadText(keys + "/learner.pub"));
  struct Case {
    std::vector<std::string> argv;
    std::string expected;
  };
  const std::vector<Case> cases = {
      {{ZEROG_LEARNER_BIN, "--config", config, "--out", dir + "/run", "--bind", "tcp://127.0.0.1:0",
        "--curve-secret", garbage, "--curve-authorized", keys},
       garbage + ":2: not a CURVE key (16 characters); expected one key per line, 40 Z85 characters"},
      {{ZEROG_LEARNER_BIN, "--config", config, "--out", dir + "/run", "--bind", "tcp://127.0.0.1:0",
        "--curve-secret", two, "--curve-authorized", keys},
       two + ": 2 keys, expected one secret key"},
      {{ZEROG_LEARNER_BIN, "--config", config, "--out", dir + "/run", "--bind", "tcp://127.0.0.1:0",
        "--curve-secret", keys + "/learner.key", "--curve-authorized", dir + "/missing"},
       "cannot open " + dir + "/missing"},
      {{ZEROG_LEARNER_BIN, "--config", config, "--out", dir + "/run", "--bind", "tcp://127.0.0.1:0",
        "--curve-secret", keys + "/learner.key"},
       "--curve-secret and --curve-authorized: give both"},
      {{ZEROG_WORKER_BIN, "--connect", "tcp://127.0.0.1:1", "--curve-server-pub", keys + "/learner.pub",
        "--curve-secret", dir + "/nope.key", "--curve-public", keys + "/worker.pub"},
       "cannot open " + dir + "/nope.key"},
      {{ZEROG_WORKER_BIN, "--connect", "tcp://127.0.0.1:1", "--curve-server-pub", keys + "/learner.pub",
        "--curve-secret", keys + "/worker.key", "--curve-public", keys + "/learner.pub"},
       keys + "/learner.pub: not the public key of the secret key in " + keys + "/worker.key"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const std::string log = dir + "/case" + std::to_string(i) + ".log";
    Process p(cases[i].argv, log);
    const auto code = p.Wait(20);
    ASSERT_TRUE(code.has_value()) << i;
    EXPECT_EQ(*code, 2) << i << ": " << p.log();
    const std::string out = p.log();
    EXPECT_NE(out.find(cases[i].expected), std::string::npos) << i << ": " << out;
    EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << i << ": " << out;
  }
}

}  // namespace
}  // namespace zerog
