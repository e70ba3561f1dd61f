// zerog train / eval / plot as a user runs them, on a tiny config so that each run takes a second or two.
#include <gtest/gtest.h>

#include <filesystem>

#include "common/policy.h"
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

TEST(ZerogEval, MpcBaselineTableOnRandomEpisodes) {
  const auto r = Zerog("eval --controller mpc --config " + testing::PaperConfigPath() + " --episodes 20 --seed 3 --json");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("\"episodes\":20,\"success_rate\":"), std::string::npos) << r.out;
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
