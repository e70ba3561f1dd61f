// Distributed training as a user runs it: real zerog-learner and zerog-worker processes over real sockets on
// 127.0.0.1, on the tiny config. Every wait is bounded, and every process a test starts is gone at its end.
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>
#include <zmq.hpp>

#include <cerrno>
#include <chrono>
#include <functional>
#include <regex>
#include <set>
#include <thread>

#include "common/curve_keys.h"
#include "common/policy.h"
#include "distributed.pb.h"
#include "tests/test_util.h"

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

TEST(DistributedTraining, KilledWorkerIsDroppedAndTheRunCompletesWithTheSamePolicy) {
  const std::string dir = TempDir("dist_kill_worker");
  const std::string config = TinyConfig(dir);
  const int episodes = 300;
  const std::uint64_t reference = InProcessChecksum(dir, config, episodes);
  Cluster c = StartCluster(dir, config, episodes, 2);
  ASSERT_TRUE(WaitFor([&] { return LogHas(*c.learner, "update    2 "); }, 60)) << c.learner->log();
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

// Sends one frame (or several) on a DEALER and returns the learner's answer (a Reject or a Welcome), if any
// comes within 5 s.
std::optional<pb::Envelope> Exchange(zmq::socket_t& s, const std::vector<std::string>& frames) {
  for (std::size_t i = 0; i < frames.size(); ++i)
    (void)s.send(zmq::buffer(frames[i]), i + 1 < frames.size() ? zmq::send_flags::sndmore : zmq::send_flags::none);
  zmq::pollitem_t items[] = {{s.handle(), 0, ZMQ_POLLIN, 0}};
  for (const auto deadline = Clock::now() + std::chrono::seconds(5); Clock::now() < deadline;) {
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
  // Joins properly, then sends an episode of the wrong shape and falls silent: rejected, then dropped.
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
  EXPECT_NE(log.find("worker intruder dropped"), std::string::npos) << log;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), reference);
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

// Pids of the workers the learner saw join, from its "joined (... pid N ...)" lines.
std::set<pid_t> WorkerPids(const std::string& log) {
  std::set<pid_t> pids;
  const std::regex re("joined \\(index [0-9]+, host \\S+, pid ([0-9]+)");
  for (auto it = std::sregex_iterator(log.begin(), log.end(), re); it != std::sregex_iterator(); ++it)
    pids.insert(std::stoi((*it)[1]));
  return pids;
}

TEST(DistributedTraining, ZerogTrainWithWorkersLeavesNoProcessBehind) {
  const std::string dir = TempDir("dist_cli");
  const std::string config = TinyConfig(dir);
  const auto r = testing::Zerog("train --config " + config + " --out " + dir + "/run --episodes 30 --workers 2");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("update    3  episodes     30/30"), std::string::npos) << r.out;
  const auto pids = WorkerPids(r.out);
  EXPECT_EQ(pids.size(), 2u) << r.out;
  for (pid_t pid : pids) EXPECT_TRUE(Gone(pid)) << pid;
  EXPECT_EQ(Checksum(dir + "/run/last_policy.pb"), InProcessChecksum(dir, config, 30));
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
    std::string secret, pub, error;
    ASSERT_TRUE(ReadCurveKey(dir + "/" + role + ".key", "secret key", &secret, &error)) << error;
    ASSERT_TRUE(ReadCurveKey(dir + "/" + role + ".pub", "public key", &pub, &error)) << error;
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
  ASSERT_TRUE(std::regex_search(log, m, std::regex("refused handshakes ([0-9]+)\n"))) << log;
  EXPECT_GE(std::stoi(m[1]), 1) << log;
  std::string bad_pub, error;
  ASSERT_TRUE(ReadCurveKey(bad + "/worker.pub", "public key", &bad_pub, &error)) << error;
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
