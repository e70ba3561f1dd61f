#include "common/config.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "common/files.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

std::string PaperText() {
  std::string text, error;
  EXPECT_TRUE(ReadFile(testing::PaperConfigPath(), &text, &error)) << error;
  return text;
}

// Replaces the first occurrence of `from` in the paper config and parses the result.
std::string ParseError(const std::string& from, const std::string& to) {
  std::string text = PaperText();
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  text.replace(at, from.size(), to);
  try {
    ParseConfig(text, "edited.pbtxt");
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}

TEST(Config, PaperConfigLoadsAndValidates) {
  const auto config = testing::PaperConfig();
  EXPECT_EQ(config.name(), "paper");
  EXPECT_DOUBLE_EQ(config.ppo().gamma(), 0.98);
  EXPECT_EQ(config.mpc().horizon_steps(), 100u);
  std::string error;
  EXPECT_TRUE(ValidateConfig(config, &error)) << error;
}

TEST(Config, UnknownFieldIsAnErrorWithItsLine) {
  const std::string e = ParseError("seed: 1", "seed: 1\nsped: 3");
  EXPECT_NE(e.find("edited.pbtxt"), std::string::npos) << e;
  EXPECT_NE(e.find("sped"), std::string::npos) << e;
  EXPECT_NE(e.find("line"), std::string::npos) << e;
}

TEST(Config, SyntaxErrorIsReported) {
  const std::string e = ParseError("mass_kg: 5.32", "mass_kg: five");
  EXPECT_NE(e.find("line"), std::string::npos) << e;
}

TEST(Config, NonPositiveMassNamesFieldValueAndExpectation) {
  const std::string e = ParseError("mass_kg: 5.32", "mass_kg: -1");
  EXPECT_NE(e.find("platform.mass_kg: -1: expected a finite value > 0"), std::string::npos) << e;
}

TEST(Config, MissingFieldReadsAsZeroAndIsRejected) {
  const std::string e = ParseError("inertia_kgm2: 0.25", "");
  EXPECT_NE(e.find("platform.inertia_kgm2: 0"), std::string::npos) << e;
}

TEST(Config, UnrealizableWrenchBoxIsRejected) {
  const std::string e = ParseError("limits {\n  force_n: 1.0", "limits {\n  force_n: 1.6");
  EXPECT_NE(e.find("limits"), std::string::npos) << e;
  EXPECT_NE(e.find("realize"), std::string::npos) << e;
}

TEST(Config, ModulationRateMustDivideTheControlPeriod) {
  const std::string e = ParseError("rate_hz: 1000", "rate_hz: 1234.5");
  EXPECT_NE(e.find("pwpf.rate_hz: 1234.5"), std::string::npos) << e;
}

TEST(Config, SchmittThresholdsMustBeOrdered) {
  const std::string e = ParseError("u_off: 0.02", "u_off: 0.3");
  EXPECT_NE(e.find("pwpf.u_off: 0.3: expected a value in [0, u_on)"), std::string::npos) << e;
}

TEST(Config, WrongNumberOfWeightsIsRejected) {
  const std::string e = ParseError("state_weight: [1, 1, 100, 100, 1, 100]", "state_weight: [1, 1, 100]");
  EXPECT_NE(e.find("mpc.state_weight: 3 values: expected 6 values"), std::string::npos) << e;
}

TEST(Config, UnsetEnumIsRejected) {
  const std::string e = ParseError("reference: MPC", "");
  EXPECT_NE(e.find("reward.reference"), std::string::npos) << e;
}

TEST(Config, GammaOutsideUnitIntervalIsRejected) {
  const std::string e = ParseError("gamma: 0.98", "gamma: 1.5");
  EXPECT_NE(e.find("ppo.gamma: 1.5"), std::string::npos) << e;
}

TEST(Config, PushWindowMustBeOrdered) {
  const std::string e = ParseError("earliest_s: 5 latest_s: 30", "earliest_s: 40 latest_s: 30");
  EXPECT_NE(e.find("uncertainty.pushes.latest_s: 30"), std::string::npos) << e;
}

TEST(Config, MissingFileNamesThePath) {
  try {
    LoadConfig("/nonexistent/zerog.pbtxt");
    FAIL() << "no error";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/zerog.pbtxt"), std::string::npos);
  }
}

TEST(Config, HashIsStableAndChangesWithAnyField) {
  auto a = testing::PaperConfig();
  auto b = testing::PaperConfig();
  EXPECT_EQ(ConfigHash(a), ConfigHash(b));
  b.mutable_reward()->set_scale(0.002);
  EXPECT_NE(ConfigHash(a), ConfigHash(b));
}

TEST(Config, TextRoundTripGivesTheSameConfig) {
  const auto a = testing::PaperConfig();
  const auto b = ParseConfig(ConfigToText(a), "roundtrip");
  EXPECT_EQ(ConfigHash(a), ConfigHash(b));
}

TEST(Config, PpoOnlyConfigDiffersOnlyInTheReference) {
  const auto a = testing::PaperConfig();
  auto b = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper-ppo-only.pbtxt");
  EXPECT_EQ(b.reward().reference(), pb::RewardParams::ZERO);
  b.mutable_reward()->set_reference(pb::RewardParams::MPC);
  b.set_name(a.name());
  EXPECT_EQ(ConfigHash(a), ConfigHash(b));
}

}  // namespace
}  // namespace zerog

namespace zerog {
namespace {

TEST(Config, EveryShippedConfigLoads) {
  int count = 0;
  for (const auto& entry : std::filesystem::directory_iterator(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs")) {
    if (entry.path().extension() != ".pbtxt") continue;
    EXPECT_NO_THROW(LoadConfig(entry.path().string())) << entry.path();
    ++count;
  }
  EXPECT_GE(count, 3);
}

}  // namespace
}  // namespace zerog
