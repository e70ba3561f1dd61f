// zerog train / eval / plot as a user runs them, on a tiny config so that each run takes a second or two.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <regex>
#include <set>
#include <sstream>

#include "common/config.h"
#include "common/episode.h"
#include "common/files.h"
#include "common/policy.h"
#include "common/uncertainty.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

using testing::ReadText;
using testing::TempDir;
using testing::TinyConfig;
using testing::WriteText;
using testing::Zerog;

int Lines(const std::string& path) {
  const std::string t = ReadText(path);
  return static_cast<int>(std::count(t.begin(), t.end(), '\n'));
}

// A program whose stdout and stderr go to a pipe of one page that the test reads. While the test does not read,
// the program (and its children) can print at most that page more before they block on their next line: a gate
// that holds a run at a known point whatever the machine's speed.
class GatedProcess {
 public:
  explicit GatedProcess(const std::vector<std::string>& argv) {
    int fds[2];
    if (pipe2(fds, O_CLOEXEC) != 0) return;
    pipe_bytes_ = fcntl(fds[1], F_SETPIPE_SZ, 4096);
    pid_ = fork();
    if (pid_ == 0) {
      dup2(fds[1], 1);
      dup2(fds[1], 2);
      std::vector<char*> args;
      for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
      args.push_back(nullptr);
      execv(args[0], args.data());
      _exit(127);
    }
    close(fds[1]);
    read_ = fds[0];
  }
  ~GatedProcess() {
    if (pid_ > 0 && !reaped_) {
      kill(pid_, SIGKILL);
      waitpid(pid_, nullptr, 0);
    }
    if (read_ >= 0) close(read_);
  }
  int pipe_bytes() const { return pipe_bytes_; }
  const std::string& output() const { return output_; }

  // Reads one byte at a time (nothing past the line is taken out of the pipe) until the output holds `text` at
  // the end of a line; false at the end of the output. Each read waits at most `hang_s` (a hang guard).
  bool ReadLineWith(const std::string& text, double hang_s = 120) {
    std::size_t line_start = output_.rfind('\n') == std::string::npos ? 0 : output_.rfind('\n') + 1;
    for (char c; ReadByte(&c, hang_s);) {
      output_ += c;
      if (c != '\n') continue;
      if (output_.find(text, line_start) != std::string::npos) return true;
      line_start = output_.size();
    }
    return false;
  }
  // Everything until every writer has closed the pipe, then the exit code (-SIGNAL when killed).
  int Finish(double hang_s = 120) {
    for (char c; ReadByte(&c, hang_s);) output_ += c;
    int status = 0;
    waitpid(pid_, &status, 0);
    reaped_ = true;
    return WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
  }

 private:
  bool ReadByte(char* c, double hang_s) {
    pollfd p{read_, POLLIN, 0};
    if (poll(&p, 1, static_cast<int>(hang_s * 1000)) <= 0) return false;
    return read(read_, c, 1) == 1;
  }
  pid_t pid_ = -1;
  int read_ = -1, pipe_bytes_ = -1;
  bool reaped_ = false;
  std::string output_;
};

bool Gone(pid_t pid) { return kill(pid, 0) == -1 && errno == ESRCH; }

// The update numbers of metrics.csv's rows, in order.
std::vector<int> MetricsUpdates(const std::string& path) {
  std::istringstream in(ReadText(path));
  std::string line;
  std::getline(in, line);  // header
  std::vector<int> updates;
  while (std::getline(in, line)) updates.push_back(std::stoi(line.substr(0, line.find(','))));
  return updates;
}

TEST(ZerogTrain, KilledLearnerIsNamedAndTheSameCommandResumesToTheSamePolicy) {
  const std::string dir = TempDir("train_killed"), run = dir + "/run", config = TinyConfig(dir);
  const int updates = 50;  // batches of 10 episodes
  const std::vector<std::string> command = {ZEROG_CLI, "train", "--config", config, "--out", run,
                                            "--episodes", std::to_string(10 * updates), "--workers", "2",
                                            "--transport", "tcp"};  // a learner process of its own
  GatedProcess train(command);
  // A progress line is over 128 bytes: with the test not reading, the run gets at most 32 updates past the line
  // it waits for, so the kill lands before the end (asserted below: no "done").
  ASSERT_EQ(train.pipe_bytes(), 4096);
  ASSERT_TRUE(train.ReadLineWith("zerog train: learner pid")) << train.output();
  std::smatch m;
  const std::string started = train.output();
  ASSERT_TRUE(std::regex_search(started, m, std::regex("learner pid ([0-9]+), workers 1\\.\\.2 pid ([0-9]+) ([0-9]+)")))
      << started;
  const pid_t learner = std::stoi(m[1]);
  const std::vector<pid_t> workers = {std::stoi(m[2]), std::stoi(m[3])};
  ASSERT_TRUE(train.ReadLineWith("update    2 ")) << train.output();
  ASSERT_EQ(kill(learner, SIGKILL), 0);
  const int code = train.Finish();
  const std::string out = train.output();

  EXPECT_EQ(code, 4) << out;  // kTrainChildDied: not 2 (usage), not 1
  EXPECT_EQ(out.find("done:"), std::string::npos) << out;
  EXPECT_NE(out.find("the learner (pid " + std::to_string(learner) + ") was killed by signal 9 (Killed)"),
            std::string::npos)
      << out;
  EXPECT_NE(out.find(run + " keeps the last checkpoint: run the same command again to resume"), std::string::npos)
      << out;
  EXPECT_EQ(out.find("ended (exit code 130)"), std::string::npos) << out;  // the workers zerog train stopped itself
  for (pid_t w : workers) EXPECT_TRUE(Gone(w)) << w;
  EXPECT_TRUE(Gone(learner));
  const std::vector<int> before = MetricsUpdates(run + "/metrics.csv");
  ASSERT_GE(before.size(), 2u);
  EXPECT_LT(before.size(), static_cast<std::size_t>(updates));

  // The same command again: resumes from the checkpoint and ends like a run that was never interrupted.
  std::string line;
  for (std::size_t i = 1; i < command.size(); ++i) line += " " + command[i];
  const auto resumed = testing::Shell(command[0] + line);
  ASSERT_EQ(resumed.code, 0) << resumed.out;
  EXPECT_NE(resumed.out.find("resuming " + run + " at update "), std::string::npos) << resumed.out;
  const auto straight = Zerog("train --config " + config + " --out " + dir + "/straight --episodes " +
                              std::to_string(10 * updates) + " --threads 2");
  ASSERT_EQ(straight.code, 0) << straight.out;
  const std::string resumed_policy = ReadText(run + "/last_policy.pb");
  EXPECT_FALSE(resumed_policy.empty());
  EXPECT_TRUE(resumed_policy == ReadText(dir + "/straight/last_policy.pb"));  // byte for byte
  std::vector<int> expected(updates);
  for (int u = 0; u < updates; ++u) expected[u] = u + 1;
  EXPECT_EQ(MetricsUpdates(run + "/metrics.csv"), expected);  // every update once, in order
}

TEST(ZerogTrain, WritesTheRunFolderAndPrintsProgress) {
  const std::string dir = TempDir("train"), run = dir + "/run";
  const auto r = Zerog("train --config " + TinyConfig(dir) + " --out " + run + " --episodes 30 --seed 4 --threads 2");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("update    3  episodes     30/30"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("steps/s"), std::string::npos);
  EXPECT_NE(r.out.find("eta"), std::string::npos);
  for (const char* f : {"config.pbtxt", "checkpoint.pb", "metrics.csv", "policy.pb", "last_policy.pb", "reward.png"})
    EXPECT_TRUE(std::filesystem::exists(run + "/" + f)) << f;
  EXPECT_EQ(Lines(run + "/metrics.csv"), 4);  // header + 3 updates
  pb::PolicySnapshot snapshot;
  const Status s = ReadPolicy(run + "/last_policy.pb", &snapshot);
  ASSERT_TRUE(s.ok()) << s.message();
  EXPECT_EQ(snapshot.policy_version(), 3u);
  EXPECT_EQ(snapshot.summary().episodes(), 30u);
}

TEST(ZerogTrain, SameSeedSameResultWhateverTheThreadCount) {
  const std::string dir = TempDir("train_seed");
  const std::string config = TinyConfig(dir);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + dir + "/a --episodes 20 --threads 1").code, 0);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + dir + "/b --episodes 20 --threads 2").code, 0);
  pb::PolicySnapshot a, b;
  ASSERT_TRUE(ReadPolicy(dir + "/a/last_policy.pb", &a).ok());
  ASSERT_TRUE(ReadPolicy(dir + "/b/last_policy.pb", &b).ok());
  EXPECT_EQ(a.weights_checksum(), b.weights_checksum());
}

TEST(ZerogTrain, ResumesFromItsCheckpointWithTheSameCounters) {
  const std::string dir = TempDir("train_resume"), run = dir + "/run";
  const std::string config = TinyConfig(dir);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + run + " --episodes 20").code, 0);
  const auto r = Zerog("train --config " + config + " --out " + run + " --episodes 40");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("resuming " + run + " at update 2, episode 20"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("update    4  episodes     40/40"), std::string::npos) << r.out;
  EXPECT_EQ(Lines(run + "/metrics.csv"), 5);
  // Resumed in two sessions == trained in one.
  ASSERT_EQ(Zerog("train --config " + config + " --out " + dir + "/straight --episodes 40").code, 0);
  pb::PolicySnapshot resumed, straight;
  ASSERT_TRUE(ReadPolicy(run + "/last_policy.pb", &resumed).ok());
  ASSERT_TRUE(ReadPolicy(dir + "/straight/last_policy.pb", &straight).ok());
  EXPECT_EQ(resumed.weights_checksum(), straight.weights_checksum());
}

// A run folder written before metrics.csv had its samples and update_gflops columns resumes with every earlier row
// kept, padded with empty cells for the columns it lacked.
TEST(ZerogTrain, ResumingAFolderWithTheOlderMetricsKeepsItsRows) {
  const std::string dir = TempDir("train_resume_old_metrics"), run = dir + "/run";
  const std::string config = TinyConfig(dir);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + run + " --episodes 20").code, 0);
  // Cut the last two columns, as the older version wrote the file.
  std::string text;
  ASSERT_TRUE(ReadFile(run + "/metrics.csv", &text).ok());
  std::istringstream in(text);
  std::string older, line;
  std::vector<std::string> old_rows;
  while (std::getline(in, line)) {
    for (int k = 0; k < 2; ++k) line.erase(line.rfind(','));
    older += line + "\n";
    old_rows.push_back(line);
  }
  ASSERT_EQ(old_rows.size(), 3u);
  ASSERT_NE(old_rows[0].find("eval_s"), std::string::npos);
  ASSERT_EQ(old_rows[0].find("samples"), std::string::npos);
  ASSERT_TRUE(WriteFileAtomically(run + "/metrics.csv", older).ok());
  const auto r = Zerog("train --config " + config + " --out " + run + " --episodes 40");
  ASSERT_EQ(r.code, 0) << r.out;
  ASSERT_TRUE(ReadFile(run + "/metrics.csv", &text).ok());
  EXPECT_NE(text.find(",samples,update_gflops\n"), std::string::npos) << text;
  EXPECT_NE(text.find(old_rows[1] + ",,\n"), std::string::npos) << text;
  EXPECT_NE(text.find(old_rows[2] + ",,\n"), std::string::npos) << text;
  EXPECT_EQ(Lines(run + "/metrics.csv"), 5);
}

// ppo.overlap_collection: the same bytes twice (here with 1 and with 2 threads), other bytes than on-policy, and
// the episode budget spent exactly even when it is no whole number of batches.
TEST(TrainCliOverlap, OverlappedRunIsTheSameEveryTimeAndNotTheOnPolicyRun) {
  const std::string dir = TempDir("train_overlap");
  const std::string plain = TinyConfig(dir);
  const std::string overlap =
      TinyConfig(dir, "overlap.pbtxt", "eval_episodes: 4", "eval_episodes: 4\n  overlap_collection: true");
  const auto a = Zerog("train --config " + overlap + " --out " + dir + "/a --episodes 35 --threads 1");
  ASSERT_EQ(a.code, 0) << a.out;
  EXPECT_NE(a.out.find("the next batch collected during each update"), std::string::npos) << a.out;
  EXPECT_NE(a.out.find("update    4  episodes     35/35"), std::string::npos) << a.out;
  EXPECT_NE(a.out.find("time: waiting for collection"), std::string::npos) << a.out;
  ASSERT_EQ(Zerog("train --config " + overlap + " --out " + dir + "/b --episodes 35 --threads 2").code, 0);
  ASSERT_EQ(Zerog("train --config " + plain + " --out " + dir + "/c --episodes 35 --threads 2").code, 0);
  EXPECT_EQ(Lines(dir + "/a/metrics.csv"), 5);  // header + 4 updates (10, 10, 10, 5 episodes)
  const std::string bytes_a = ReadText(dir + "/a/last_policy.pb"), bytes_b = ReadText(dir + "/b/last_policy.pb");
  ASSERT_FALSE(bytes_a.empty());
  EXPECT_TRUE(bytes_a == bytes_b);
  EXPECT_TRUE(ReadText(dir + "/a/checkpoint.pb") == ReadText(dir + "/b/checkpoint.pb"));
  pb::PolicySnapshot overlapped, on_policy;
  ASSERT_TRUE(ReadPolicy(dir + "/a/last_policy.pb", &overlapped).ok());
  ASSERT_TRUE(ReadPolicy(dir + "/c/last_policy.pb", &on_policy).ok());
  EXPECT_EQ(overlapped.summary().episodes(), 35u);
  EXPECT_EQ(on_policy.summary().episodes(), 35u);
  EXPECT_NE(overlapped.weights_checksum(), on_policy.weights_checksum());
}

TEST(ZerogTrain, RefusesToResumeWithAnotherConfigNamingTheField) {
  const std::string dir = TempDir("train_other"), run = dir + "/run";
  ASSERT_EQ(Zerog("train --config " + TinyConfig(dir) + " --out " + run + " --episodes 10").code, 0);
  const std::string other = TinyConfig(dir, "other.pbtxt", "gamma: 0.98", "gamma: 0.9");
  const auto r = Zerog("train --config " + other + " --out " + run + " --episodes 20");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("refusing to resume"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("ppo.gamma"), std::string::npos) << r.out;
  EXPECT_EQ(Lines(run + "/metrics.csv"), 2);  // nothing written
}

TEST(ZerogTrain, CorruptCheckpointIsAClearErrorAndIsNotOverwritten) {
  const std::string dir = TempDir("train_corrupt"), run = dir + "/run";
  const std::string config = TinyConfig(dir);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + run + " --episodes 10").code, 0);
  std::string bytes = ReadText(run + "/checkpoint.pb");
  bytes.resize(bytes.size() / 2);
  WriteText(run, "checkpoint.pb", bytes);
  const auto r = Zerog("train --config " + config + " --out " + run + " --episodes 20");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("checkpoint.pb"), std::string::npos) << r.out;
  EXPECT_EQ(ReadText(run + "/checkpoint.pb"), bytes);
}

TEST(ZerogEval, JsonSummaryOfTheScenarioHasEveryPush) {
  const std::string dir = TempDir("eval"), run = dir + "/run";
  ASSERT_EQ(Zerog("train --config " + TinyConfig(dir) + " --out " + run + " --episodes 10").code, 0);
  const auto r = Zerog("eval " + run + "/policy.pb --scenario paper-disturbance --out " + dir + "/eval --json --config " +
                       testing::PaperConfigPath());
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(r.out.rfind("{\"scenario\":\"paper-disturbance\",\"success_rate\":", 0), 0u) << r.out;
  std::size_t pushes = 0;
  for (auto at = r.out.find("\"recovered\":"); at != std::string::npos; at = r.out.find("\"recovered\":", at + 1)) ++pushes;
  EXPECT_EQ(pushes, 4u);
  EXPECT_NE(r.out.find("\"position_error_m\":"), std::string::npos);
  EXPECT_NE(r.out.find("\"attitude_error_deg\":"), std::string::npos);
  for (const char* f : {"trajectory.csv", "summary.json", "errors.png", "nozzles.png"})
    EXPECT_TRUE(std::filesystem::exists(dir + "/eval/" + f)) << f;
}

// The number after "key": in a one-line JSON object; NaN when missing.
double JsonNumber(const std::string& json, const std::string& key) {
  const auto at = json.find("\"" + key + "\":");
  return at == std::string::npos ? std::nan("") : std::atof(json.c_str() + at + key.size() + 3);
}

// The table `zerog eval --controller mpc --episodes N --seed S` prints is what those episodes did: the same N test
// episodes (seed stream: eval.cpp's test worker index 2^21), each to its time limit, run here through the library.
TEST(ZerogEval, MpcBaselineTableOnRandomEpisodes) {
  const std::string dir = TempDir("eval_mpc");
  struct Case {
    std::string path;
    pb::ExperimentConfig config;
  };
  const std::vector<Case> cases = {
      {testing::PaperConfigPath(), testing::PaperConfig()},
      {WriteText(dir, "nominal.pbtxt", ConfigToText(testing::NominalConfig())), testing::NominalConfig()}};
  for (const auto& [path, config] : cases) {
    const auto r = Zerog("eval --controller mpc --config " + path + " --episodes 20 --seed 3 --json");
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(JsonNumber(r.out, "episodes"), 20) << r.out;
    EpisodeRunner runner(config);
    const Controller mpc = MpcController(config);
    int reached = 0, held = 0;
    double mean_position = 0, nozzle = 0;
    for (int i = 0; i < 20; ++i) {
      EpisodeConditions cond = SampleConditions(config, EpisodeSeed(3, kTestSeedStream, i), false);
      cond.end_on_success = false;
      const EpisodeResult e = runner.Run(cond, mpc, false);
      reached += e.reached;
      held += e.held;
      mean_position += e.final_position_error_m / 20;
      nozzle += e.nozzle_seconds / 20;
    }
    EXPECT_NEAR(JsonNumber(r.out, "success_rate"), reached / 20.0, 1e-4) << path << ": " << r.out;
    EXPECT_NEAR(JsonNumber(r.out, "held_success_rate"), held / 20.0, 1e-4) << path << ": " << r.out;
    EXPECT_NEAR(JsonNumber(r.out, "mean_final_position_error_m"), mean_position, 1e-4) << r.out;
    EXPECT_NEAR(JsonNumber(r.out, "mean_nozzle_seconds"), nozzle, 0.01) << r.out;
    if (path != testing::PaperConfigPath()) {  // with its model right, the MPC stabilizes and holds every test start
      EXPECT_EQ(JsonNumber(r.out, "success_rate"), 1.0) << r.out;
      EXPECT_EQ(JsonNumber(r.out, "held_success_rate"), 1.0) << r.out;
    }
  }
}

// Held is stricter than reached: after the last push the episode must reach the condition again and then stay in
// the range to the end; leaving the range without a push is final. The verdicts are what the trajectory shows.
TEST(EpisodeRunnerHeld, HeldMeansReachedAfterTheLastPushAndThenInRangeToTheEnd) {
  auto config = testing::NominalConfig();
  EpisodeRunner runner(config);
  EpisodeConditions cond = SampleConditions(config, 11, false);
  cond.end_on_success = false;
  cond.time_limit_s = 40;
  const Controller mpc = MpcController(config);
  const EpisodeResult held = runner.Run(cond, mpc, true);
  ASSERT_TRUE(held.reached);
  EXPECT_TRUE(held.held);
  const double range_m = config.success().position_m();
  auto worst_after = [](const EpisodeResult& r, double from_s) {
    double worst = 0;
    for (const StepRecord& s : r.steps)
      if (s.time_s >= from_s) worst = std::max(worst, s.state.head<2>().norm());
    return worst;
  };

  // Pushed hard after it stabilized: it leaves the range, comes back and holds to the end.
  EpisodeConditions pushed_cond = cond;
  pushed_cond.pushes = {{held.reach_time_s + 1.0, {0.3, 0.0}, 0.0}};
  const EpisodeResult pushed = runner.Run(pushed_cond, mpc, true);
  EXPECT_GT(worst_after(pushed, held.reach_time_s + 1.0), range_m);
  EXPECT_TRUE(pushed.success);
  EXPECT_TRUE(pushed.held);

  // The same push 1 s before the end: no time to come back.
  pushed_cond.pushes = {{cond.time_limit_s - 1.0, {0.3, 0.0}, 0.0}};
  const EpisodeResult late = runner.Run(pushed_cond, mpc, true);
  EXPECT_TRUE(late.reached);
  EXPECT_FALSE(late.held);

  // No push, but the controller lets go 1 s after it reached: it drifts out of the range, which is final.
  const double let_go_s = held.reach_time_s + 1.0;
  const Controller letting_go = [&](const Sensed& s, const MpcSolution& m, double t) -> Action {
    return t < let_go_s ? mpc(s, m, t) : Action(0.3, 0.0, 0.0);
  };
  const EpisodeResult lost = runner.Run(cond, letting_go, true);
  EXPECT_TRUE(lost.reached);
  EXPECT_GT(worst_after(lost, let_go_s), range_m);
  EXPECT_FALSE(lost.held);

  // Never controlled: never reached, so never held.
  const EpisodeResult drift = runner.Run(cond, ZeroController(), false);
  EXPECT_FALSE(drift.reached);
  EXPECT_FALSE(drift.held);
}

TEST(ZerogEval, CorruptOrMissingPolicyIsAClearError) {
  const std::string dir = TempDir("eval_bad");
  const std::string bad = WriteText(dir, "policy.pb", "this is not a policy");
  const auto r = Zerog("eval " + bad + " --episodes 3 --config " + testing::PaperConfigPath());
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("policy.pb"), std::string::npos) << r.out;
  const auto missing = Zerog("eval " + dir + "/none.pb --episodes 3 --config " + testing::PaperConfigPath());
  EXPECT_EQ(missing.code, 2);
  EXPECT_NE(missing.out.find("none.pb"), std::string::npos) << missing.out;
}

TEST(ZerogPlot, CompareDrawsTwoRunsAndRejectsAFolderWithoutMetrics) {
  const std::string dir = TempDir("plot");
  const std::string config = TinyConfig(dir);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + dir + "/a --episodes 10").code, 0);
  ASSERT_EQ(Zerog("train --config " + config + " --out " + dir + "/b --episodes 10 --seed 9").code, 0);
  const auto r = Zerog("plot compare " + dir + "/a " + dir + "/b --out " + dir + "/cmp.png");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_GT(std::filesystem::file_size(dir + "/cmp.png"), 1000u);
  const auto bad = Zerog("plot compare " + dir + "/a " + dir + "/nothing");
  EXPECT_EQ(bad.code, 2);
  EXPECT_NE(bad.out.find("nothing/metrics.csv"), std::string::npos) << bad.out;
}

}  // namespace
}  // namespace zerog
