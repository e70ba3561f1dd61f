// deploy/slurm/train.sbatch on a real Slurm: each test brings up a private single-node cluster on loopback
// (slurmctld, slurmd, munged: deploy/slurm/local-cluster.sh), submits with sbatch --wait, and stops the
// daemons at its end. Needs root, as slurmd does; skipped otherwise.
#include <signal.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <gtest/gtest.h>
#include <zmq.h>
#include <zmq.hpp>

#include <cerrno>
#include <cstring>
#include <cstdlib>
#include <filesystem>
#include <regex>
#include <set>
#include <string>
#include <chrono>
#include <functional>
#include <thread>

#include "tests/test_util.h"

namespace zerog {
namespace {

namespace fs = std::filesystem;
using testing::ReadText;
using testing::Shell;
using testing::TempDir;
using testing::TinyConfig;

const std::string kScripts = std::string(ZEROG_SOURCE_DIR) + "/deploy/slurm";

// The pids of running processes whose command line mentions `text`.
std::set<pid_t> ProcessesMentioning(const std::string& text) {
  std::set<pid_t> found;
  for (const auto& entry : fs::directory_iterator("/proc")) {
    const std::string name = entry.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    std::string cmdline = ReadText(entry.path() / "cmdline");
    for (char& c : cmdline)
      if (c == '\0') c = ' ';
    const pid_t pid = std::stoi(name);
    if (pid != getpid() && cmdline.find(text) != std::string::npos) found.insert(pid);
  }
  return found;
}

// The worker processes the learner saw join, from its "joined (index N, host H, pid P" lines.
std::set<int> JoinedPids(const std::string& log) {
  std::set<int> pids;
  const std::regex re("joined \\(index [0-9]+, host \\S+, pid ([0-9]+)");
  for (auto it = std::sregex_iterator(log.begin(), log.end(), re); it != std::sregex_iterator(); ++it)
    pids.insert(std::stoi((*it)[1]));
  return pids;
}

// A TCP port that nobody listens on at 127.0.0.1 now: bind to port 0 and read what the kernel chose.
int FreeTcpPort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof address;
  const bool ok = fd >= 0 && ::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof address) == 0 &&
                  ::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) == 0;
  if (fd >= 0) ::close(fd);
  return ok ? ntohs(address.sin_port) : 20000 + ::getpid() % 20000;
}

class SlurmCluster : public ::testing::Test {
 protected:
  void SetUp() override {
    if (geteuid() != 0) GTEST_SKIP() << "slurmd needs root; run the tests as root (CI does)";
    dir_ = TempDir(::testing::UnitTest::GetInstance()->current_test_info()->name());
    const auto up = Shell(kScripts + "/local-cluster.sh start " + dir_ + "/cluster");
    ASSERT_EQ(up.code, 0) << up.out;
    started_ = true;
    for (const char* daemon : {"munged", "slurmctld", "slurmd"}) {
      const std::string pid = ReadText(dir_ + "/cluster/" + daemon + ".pid");
      ASSERT_FALSE(pid.empty()) << daemon << " wrote no pid file";
      daemons_.insert(std::stoi(pid));
    }
    setenv("SLURM_CONF", (dir_ + "/cluster/slurm.conf").c_str(), 1);
    setenv("ZEROG_BIN", fs::path(ZEROG_LEARNER_BIN).parent_path().c_str(), 1);
  }
  void TearDown() override {
    if (!started_) return;
    const auto down = Shell(kScripts + "/local-cluster.sh stop " + dir_ + "/cluster");
    EXPECT_EQ(down.code, 0) << down.out;
    // Every daemon and every job process this test started is gone.
    for (pid_t pid : daemons_) EXPECT_TRUE(kill(pid, 0) == -1 && errno == ESRCH) << "daemon " << pid << " still runs";
    EXPECT_EQ(ProcessesMentioning(dir_), std::set<pid_t>{}) << "left behind";
    unsetenv("SLURM_CONF");
  }

  // sbatch from the repository root (train.sbatch's paths are relative to the submit folder); the job id. The
  // learner's port is a free one: every private cluster numbers its jobs from 1, and train.sbatch's default port
  // follows the job id, so two suites on one machine would both ask for 20001.
  std::string SubmitJob(const std::string& sbatch_args, const std::string& script_args) {
    std::filesystem::remove(dir_ + "/job.out");  // the log is this job's alone
    const auto submitted = Shell("cd " + std::string(ZEROG_SOURCE_DIR) + " && ZEROG_PORT=" +
                                 std::to_string(FreeTcpPort()) + " sbatch --parsable --overcommit -o " + dir_ +
                                 "/job.out " + sbatch_args + " " + kScripts + "/train.sbatch " + script_args);
    EXPECT_EQ(submitted.code, 0) << submitted.out;
    return submitted.out.substr(0, submitted.out.find_first_of(";\n"));
  }

  // The job's end, polled every 0.1 s (sbatch --wait polls every few seconds); its exit code. The 10 minutes only
  // guard a hang.
  int WaitJob(const std::string& job) {
    const std::regex state("JobState=(\\w+) .*ExitCode=(\\d+):");
    for (const auto guard = std::chrono::steady_clock::now() + std::chrono::minutes(10);
         std::chrono::steady_clock::now() < guard;) {
      const std::string info = Shell("scontrol show job -o " + job).out;
      std::smatch m;
      if (std::regex_search(info, m, state) && m[1] != "PENDING" && m[1] != "RUNNING" && m[1] != "CONFIGURING" &&
          m[1] != "COMPLETING")
        return std::stoi(m[2]);
      usleep(100000);
    }
    ADD_FAILURE() << "job " << job << " did not end within 10 minutes";
    Shell("scancel " + job);
    return -1;
  }

  int Submit(const std::string& sbatch_args, const std::string& script_args) {
    return WaitJob(SubmitJob(sbatch_args, script_args));
  }

  // Waits (every 0.1 s, at most `guard_s`: a hang guard) until the job's log holds `text`.
  bool WaitForLog(const std::string& text, double guard_s = 300) {
    const auto guard = std::chrono::steady_clock::now() + std::chrono::duration<double>(guard_s);
    while (ReadText(dir_ + "/job.out").find(text) == std::string::npos) {
      if (std::chrono::steady_clock::now() > guard) return false;
      usleep(100000);
    }
    return true;
  }

  std::string dir_;
  bool started_ = false;
  std::set<pid_t> daemons_;
};

TEST_F(SlurmCluster, SbatchRunsTheLearnerAndTheOtherTasksAsWorkers) {
  const std::string config = TinyConfig(dir_);
  // (--wait-timeout: the first batch waits for both workers however slowly a loaded machine starts them.)
  const int code = Submit("-n 3", config + " " + dir_ + "/run -- --episodes 30 --wait-timeout 600");
  const std::string log = ReadText(dir_ + "/job.out");
  ASSERT_EQ(code, 0) << log;
  EXPECT_NE(log.find("learner on zerog-node (127.0.0.1:"), std::string::npos) << log;
  EXPECT_NE(log.find("(CURVE, 1 authorized worker keys)"), std::string::npos) << log;  // by default
  EXPECT_FALSE(fs::exists(dir_ + "/run/curve")) << "the job's keys outlive it";
  // 3 tasks: one learner step and two worker processes, both of which joined (one dropped by a loaded machine
  // and joining again is still one process).
  EXPECT_EQ(JoinedPids(log).size(), 2u) << log;
  EXPECT_NE(log.find("update    3  episodes     30/30"), std::string::npos) << log;
  EXPECT_NE(log.find("train.sbatch: learner exited with 0"), std::string::npos) << log;
  EXPECT_TRUE(fs::exists(dir_ + "/run/policy.pb"));
  EXPECT_TRUE(fs::exists(dir_ + "/run/checkpoint.pb"));
  // Submitted again with a larger budget, the job resumes the run folder.
  ASSERT_EQ(Submit("-n 3", config + " " + dir_ + "/run -- --episodes 40 --wait-timeout 600"), 0)
      << ReadText(dir_ + "/job.out");
  const std::string again = ReadText(dir_ + "/job.out");
  EXPECT_NE(again.find("resuming " + dir_ + "/run at update 3, episode 30"), std::string::npos) << again;
  EXPECT_NE(again.find("update    4  episodes     40/40"), std::string::npos) << again;
  // The same policy as in one process: the batch does not depend on where the episodes ran.
  const auto local = testing::Zerog("train --config " + config + " --out " + dir_ + "/local --episodes 40");
  ASSERT_EQ(local.code, 0) << local.out;
  EXPECT_EQ(ReadText(dir_ + "/run/last_policy.pb"), ReadText(dir_ + "/local/last_policy.pb"));
}

// The mode bits of a file (e.g. 0700).
unsigned Mode(const std::string& path) {
  struct stat st {};
  return stat(path.c_str(), &st) == 0 ? st.st_mode & 07777 : 0xFFFF;
}

// A plain ZeroMQ DEALER (no CURVE), as any host on the network could open: true when its handshake with
// `endpoint` fails on the mechanism, the event ZeroMQ reports when a CURVE server meets a plain client.
bool PlainClientIsRefused(const std::string& endpoint, std::string* why) {
  zmq::context_t context;
  zmq::socket_t dealer(context, zmq::socket_type::dealer);
  dealer.set(zmq::sockopt::linger, 0);
  if (zmq_socket_monitor(dealer.handle(), "inproc://plain-probe", ZMQ_EVENT_ALL) != 0) {
    *why = "no monitor";
    return false;
  }
  zmq::socket_t monitor(context, zmq::socket_type::pair);
  monitor.connect("inproc://plain-probe");
  dealer.connect(endpoint);
  // Until the handshake ends one way or the other (60 s: a hang guard).
  for (const auto guard = std::chrono::steady_clock::now() + std::chrono::seconds(60);
       std::chrono::steady_clock::now() < guard;) {
    zmq::pollitem_t items[] = {{monitor.handle(), 0, ZMQ_POLLIN, 0}};
    zmq::poll(items, 1, std::chrono::milliseconds(500));
    if (!(items[0].revents & ZMQ_POLLIN)) continue;
    zmq::message_t event, address;
    if (!monitor.recv(event)) continue;
    if (event.more()) (void)monitor.recv(address);
    std::uint16_t id = 0;
    std::uint32_t value = 0;
    std::memcpy(&id, event.data(), 2);
    std::memcpy(&value, static_cast<const char*>(event.data()) + 2, 4);
    if (id == ZMQ_EVENT_HANDSHAKE_SUCCEEDED) {
      *why = "the handshake succeeded";
      return false;
    }
    if (id == ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL) {
      *why = "protocol error " + std::to_string(value);
      return value == ZMQ_PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH;
    }
    if (id == ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL || id == ZMQ_EVENT_HANDSHAKE_FAILED_AUTH) {
      *why = "handshake failed, event " + std::to_string(id);
      return true;
    }
  }
  *why = "no handshake event within 60 s";
  return false;
}

// By default the job makes its own CURVE keys in a private folder, runs learner and workers with them, and
// removes them at its end; a peer without keys does not get past the handshake. (Test names stay short: the
// cluster folder is named after the test, and munge's socket path must fit in 108 bytes.)
TEST_F(SlurmCluster, CurveByDefaultKeepsAPlainPeerOut) {
  const std::string run = dir_ + "/run", keys = run + "/curve";
  // One worker task, but the learner holds its first batch for two: the job waits for the test's own worker.
  const std::string job = SubmitJob("-n 2", TinyConfig(dir_) + " " + run +
                                                " -- --episodes 30 --wait-workers 2 --wait-timeout 600");
  ASSERT_TRUE(WaitForLog(" joined (index ")) << ReadText(dir_ + "/job.out");  // the job's worker joined
  const std::string log = ReadText(dir_ + "/job.out");
  EXPECT_NE(log.find("CURVE with this job's keys in " + keys + " (mode 0700"), std::string::npos) << log;
  EXPECT_NE(log.find("(CURVE, 1 authorized worker keys)"), std::string::npos) << log;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(log, m, std::regex("learner on zerog-node \\(127\\.0\\.0\\.1:([0-9]+)\\)"))) << log;
  const std::string endpoint = "tcp://127.0.0.1:" + std::string(m[1]);
  // The keys are private: the folder 0700, the secret keys 0600.
  EXPECT_EQ(Mode(keys), 0700u);
  EXPECT_EQ(Mode(keys + "/learner.key"), 0600u);
  EXPECT_EQ(Mode(keys + "/worker.key"), 0600u);
  // A peer without keys does not get past the handshake: no message reaches the learner.
  std::string why;
  EXPECT_TRUE(PlainClientIsRefused(endpoint, &why)) << why;
  // A worker with this job's keys joins, and the run completes.
  testing::ChildProcess worker({ZEROG_WORKER_BIN, "--connect", endpoint, "--curve-server-pub", keys + "/learner.pub",
                                "--curve-secret", keys + "/worker.key", "--curve-public", keys + "/worker.pub"},
                               dir_ + "/worker.log");
  ASSERT_EQ(WaitJob(job), 0) << ReadText(dir_ + "/job.out") << worker.log();
  const std::string end = ReadText(dir_ + "/job.out");
  EXPECT_NE(end.find("learner: 2 of 2 workers joined"), std::string::npos) << end;
  EXPECT_NE(end.find("update    3  episodes     30/30"), std::string::npos) << end;
  EXPECT_EQ(worker.Wait(60), 0) << worker.log();  // told to shut down with the job's own worker
  EXPECT_FALSE(fs::exists(keys)) << "the job's keys outlive it";
}

// ZEROG_CURVE=off: plain TCP, and then a plain peer does get through the handshake and a plain worker joins.
TEST_F(SlurmCluster, CurveOffRunsPlainTcp) {
  setenv("ZEROG_CURVE", "off", 1);
  const std::string job = SubmitJob("-n 2", TinyConfig(dir_) + " " + dir_ + "/run -- --episodes 20 --wait-workers 2 " +
                                                "--wait-timeout 600");
  unsetenv("ZEROG_CURVE");
  ASSERT_TRUE(WaitForLog(" joined (index ")) << ReadText(dir_ + "/job.out");
  const std::string log = ReadText(dir_ + "/job.out");
  EXPECT_NE(log.find("ZEROG_CURVE=off: plain TCP"), std::string::npos) << log;
  EXPECT_EQ(log.find("(CURVE"), std::string::npos) << log;
  EXPECT_FALSE(fs::exists(dir_ + "/run/curve"));
  std::smatch m;
  ASSERT_TRUE(std::regex_search(log, m, std::regex("learner on zerog-node \\(127\\.0\\.0\\.1:([0-9]+)\\)"))) << log;
  const std::string endpoint = "tcp://127.0.0.1:" + std::string(m[1]);
  std::string why;
  EXPECT_FALSE(PlainClientIsRefused(endpoint, &why)) << why;
  EXPECT_EQ(why, "the handshake succeeded");
  testing::ChildProcess worker({ZEROG_WORKER_BIN, "--connect", endpoint}, dir_ + "/worker.log");
  ASSERT_EQ(WaitJob(job), 0) << ReadText(dir_ + "/job.out") << worker.log();
  const std::string end = ReadText(dir_ + "/job.out");
  EXPECT_NE(end.find("learner: 2 of 2 workers joined"), std::string::npos) << end;
  EXPECT_NE(end.find("update    2  episodes     20/20"), std::string::npos) << end;
  EXPECT_EQ(worker.Wait(60), 0) << worker.log();
  // Anything else is refused with what is expected.
  setenv("ZEROG_CURVE", "maybe", 1);
  EXPECT_EQ(Submit("-n 2", TinyConfig(dir_) + " " + dir_ + "/run2"), 2);
  unsetenv("ZEROG_CURVE");
  const std::string bad = ReadText(dir_ + "/job.out");
  EXPECT_NE(bad.find("ZEROG_CURVE=maybe: expected on or off"), std::string::npos) << bad;
}

TEST_F(SlurmCluster, OneTaskIsRefusedWithTheReason) {
  EXPECT_EQ(Submit("-n 1", TinyConfig(dir_) + " " + dir_ + "/run"), 2);
  const std::string log = ReadText(dir_ + "/job.out");
  EXPECT_NE(log.find("1 task(s): need at least 2 (1 learner + workers)"), std::string::npos) << log;
  EXPECT_FALSE(fs::exists(dir_ + "/run"));
}

TEST_F(SlurmCluster, MissingConfigIsRefusedWithThePath) {
  EXPECT_EQ(Submit("-n 2", dir_ + "/nowhere.pbtxt"), 2);
  const std::string log = ReadText(dir_ + "/job.out");
  EXPECT_NE(log.find(dir_ + "/nowhere.pbtxt: no such config"), std::string::npos) << log;
}

}  // namespace
}  // namespace zerog
