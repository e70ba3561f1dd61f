// deploy/slurm/train.sbatch on a real Slurm: each test brings up a private single-node cluster on loopback
// (slurmctld, slurmd, munged: deploy/slurm/local-cluster.sh), submits with sbatch --wait, and stops the
// daemons at its end. Needs root, as slurmd does; skipped otherwise.
#include <signal.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cerrno>
#include <cstdlib>
#include <filesystem>
#include <regex>
#include <set>
#include <string>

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

  // sbatch from the repository root (train.sbatch's paths are relative to the submit folder), then the job's
  // end, polled every 0.1 s (sbatch --wait polls every few seconds). Returns the job's exit code.
  int Submit(const std::string& sbatch_args, const std::string& script_args) {
    std::filesystem::remove(dir_ + "/job.out");  // the log is this job's alone
    const auto submitted = Shell("cd " + std::string(ZEROG_SOURCE_DIR) + " && sbatch --parsable --overcommit -o " +
                                 dir_ + "/job.out " + sbatch_args + " " + kScripts + "/train.sbatch " + script_args);
    EXPECT_EQ(submitted.code, 0) << submitted.out;
    const std::string job = submitted.out.substr(0, submitted.out.find_first_of(";\n"));
    const std::regex state("JobState=(\\w+) .*ExitCode=(\\d+):");
    for (int i = 0; i < 1200; ++i) {
      const std::string info = Shell("scontrol show job -o " + job).out;
      std::smatch m;
      if (std::regex_search(info, m, state) && m[1] != "PENDING" && m[1] != "RUNNING" && m[1] != "CONFIGURING" &&
          m[1] != "COMPLETING")
        return std::stoi(m[2]);
      usleep(100000);
    }
    ADD_FAILURE() << "job " << job << " did not end within 120 s";
    Shell("scancel " + job);
    return -1;
  }

  std::string dir_;
  bool started_ = false;
  std::set<pid_t> daemons_;
};

TEST_F(SlurmCluster, SbatchRunsTheLearnerAndTheOtherTasksAsWorkers) {
  const std::string config = TinyConfig(dir_);
  const int code = Submit("-n 3", config + " " + dir_ + "/run -- --episodes 30");
  const std::string log = ReadText(dir_ + "/job.out");
  ASSERT_EQ(code, 0) << log;
  EXPECT_NE(log.find("learner on zerog-node (127.0.0.1:"), std::string::npos) << log;
  // 3 tasks: one learner step and two workers, both of which joined and ran episodes.
  const std::regex joined("learner: worker \\S+ joined");
  EXPECT_EQ(std::distance(std::sregex_iterator(log.begin(), log.end(), joined), std::sregex_iterator()), 2) << log;
  EXPECT_NE(log.find("update    3  episodes     30/30"), std::string::npos) << log;
  EXPECT_NE(log.find("train.sbatch: learner exited with 0"), std::string::npos) << log;
  EXPECT_TRUE(fs::exists(dir_ + "/run/policy.pb"));
  EXPECT_TRUE(fs::exists(dir_ + "/run/checkpoint.pb"));
  // Submitted again with a larger budget, the job resumes the run folder.
  ASSERT_EQ(Submit("-n 3", config + " " + dir_ + "/run -- --episodes 40"), 0) << ReadText(dir_ + "/job.out");
  const std::string again = ReadText(dir_ + "/job.out");
  EXPECT_NE(again.find("resuming " + dir_ + "/run at update 3, episode 30"), std::string::npos) << again;
  EXPECT_NE(again.find("update    4  episodes     40/40"), std::string::npos) << again;
  // The same policy as in one process: the batch does not depend on where the episodes ran.
  const auto local = testing::Zerog("train --config " + config + " --out " + dir_ + "/local --episodes 40");
  ASSERT_EQ(local.code, 0) << local.out;
  EXPECT_EQ(ReadText(dir_ + "/run/last_policy.pb"), ReadText(dir_ + "/local/last_policy.pb"));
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
