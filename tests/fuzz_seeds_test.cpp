// The fuzz targets' seeds (tests/fuzz/corpus) are inputs the parsers accept: a seed that a format change has made
// invalid would start the fuzzer from the error path only. (Crashes that make fuzz finds are added here too.)
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>

#include "common/sysid/calibration.h"
#include "common/config.h"
#include "common/state_csv.h"
#include "deploy/edge/policy_message.h"
#include "deploy/edge/ros2.h"
#include "deploy/edge/telemetry_log.h"
#include "distributed.pb.h"
#include "learner/ppo_learner.h"
#include "common/sysid/system_id.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

namespace fs = std::filesystem;

std::vector<std::string> Seeds(const std::string& target) {
  std::vector<std::string> paths;
  for (const auto& e : fs::directory_iterator(std::string(ZEROG_SOURCE_DIR) + "/tests/fuzz/corpus/" + target))
    paths.push_back(e.path().string());
  EXPECT_FALSE(paths.empty()) << target;
  return paths;
}

TEST(FuzzSeeds, TextSeedsAreAccepted) {
  for (const auto& path : Seeds("config")) EXPECT_NO_THROW(LoadConfig(path)) << path;
  for (const auto& path : Seeds("calibration")) {
    pb::Calibration c;
    const Status status = ReadCalibration(path, &c);
    EXPECT_TRUE(status.ok()) << status.message();
  }
  for (const auto& path : Seeds("states_csv")) {
    std::vector<State> states;
    const Status status = ParseStates(testing::ReadText(path), path, &states);
    EXPECT_TRUE(status.ok()) << status.message();
  }
  for (const auto& path : Seeds("recording_csv")) {
    sysid::Recording r;
    const Status status = sysid::ReadRecording(path, &r);
    EXPECT_TRUE(status.ok()) << status.message();
  }
  for (const auto& path : Seeds("telemetry_log")) EXPECT_NO_THROW(edge::EpisodeFromTelemetryLog(path, 0.1)) << path;
  for (const auto& path : Seeds("edge_config")) {
    pb::EdgeConfig c;
    const Status status = edge::ReadEdgeConfig(path, &c);
    EXPECT_TRUE(status.ok()) << status.message();
  }
}

TEST(FuzzSeeds, MessageSeedsAreAccepted) {
  const auto config = testing::PaperConfig();
  for (const auto& path : Seeds("learner_envelope")) {
    pb::Envelope e;
    ASSERT_TRUE(e.ParseFromString(testing::ReadText(path))) << path;
    EXPECT_EQ(e.protocol_version(), pb::PROTOCOL_V1) << path;
    if (e.has_trajectory()) {
      const Status status = learner::ValidateTrajectory(e.trajectory(), config.ppo(), kPaperObservationSize);
      EXPECT_TRUE(status.ok()) << status.message();
    }
    for (const pb::Trajectory& t : e.delivery().trajectory()) {
      const Status status = learner::ValidateTrajectory(t, config.ppo(), kPaperObservationSize);
      EXPECT_TRUE(status.ok()) << path << ": " << status.message();
    }
  }
  for (const auto& path : Seeds("worker_message")) {
    const std::string bytes = testing::ReadText(path);  // flags byte, then the frame
    ASSERT_GE(bytes.size(), 1u) << path;
    pb::Envelope e;
    ASSERT_TRUE(e.ParseFromString(bytes.substr(1))) << path;
    EXPECT_EQ(e.protocol_version(), pb::PROTOCOL_V1) << path;
    if (e.has_welcome()) {
      const Status status = ValidateConfig(e.welcome().config());
      EXPECT_TRUE(status.ok()) << status.message();
      EXPECT_TRUE(ValidatePolicySnapshot(e.welcome().policy()).ok()) << path;
    }
    if (e.has_policy()) {
      EXPECT_TRUE(ValidatePolicySnapshot(e.policy().policy()).ok()) << path;
    }
  }
  for (const auto& path : Seeds("edge_policy")) {
    std::string bytes = testing::ReadText(path);  // flags, version, SHA-256, snapshot
    ASSERT_GT(bytes.size(), 41u) << path;
    std::uint64_t version = 0;
    std::memcpy(&version, bytes.data() + 1, sizeof version);
    edge::Sha256Digest sha{};
    std::memcpy(sha.data(), bytes.data() + 9, sha.size());
    std::string snapshot = bytes.substr(41);
    pb::PolicySnapshot out;
    const Status s = edge::VerifyPolicyMessage(edge::PolicyMessageOver(snapshot, version, sha), &out);
    EXPECT_TRUE(s.ok()) << path << ": " << s.message();
  }
}

}  // namespace
}  // namespace zerog
