#include "common/config.h"

#include <gtest/gtest.h>

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <functional>

#include "common/files.h"
#include "deploy/edge/ros2.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

std::string PaperText() {
  std::string text;
  const Status status = ReadFile(testing::PaperConfigPath(), &text);
  EXPECT_TRUE(status.ok()) << status.message();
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
  const Status status = ValidateConfig(config);
  EXPECT_TRUE(status.ok()) << status.message();
}

TEST(Config, UnknownFieldIsAnErrorWithItsLine) {
  const std::string e = ParseError("seed: 1", "seed: 1\nsped: 3");
  EXPECT_NE(e.find("edited.pbtxt"), std::string::npos) << e;
  EXPECT_NE(e.find("sped"), std::string::npos) << e;
  EXPECT_NE(e.find("line"), std::string::npos) << e;
}

TEST(Config, SyntaxErrorIsReported) {
  // The file, the line and column of the bad value, the value and what was expected there.
  const std::string e = ParseError("mass_kg: 5.32", "mass_kg: five");
  const std::string text = PaperText();
  const int line = 1 + static_cast<int>(std::count(text.begin(), text.begin() + text.find("mass_kg: 5.32"), '\n'));
  EXPECT_NE(e.find("edited.pbtxt: line " + std::to_string(line) + ":"), std::string::npos) << e;
  EXPECT_NE(e.find("Expected double, got: five"), std::string::npos) << e;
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

TEST(Config, TrainingHoldMustFitTheTrainingTimeLimit) {
  const std::string e = ParseError("test_time_limit_s: 100", "test_time_limit_s: 100 train_hold_s: 90");
  EXPECT_NE(e.find("success.train_hold_s: 90"), std::string::npos) << e;
}

TEST(Config, TheDeadNozzleTestNeedsAMemory) {
  std::string text;
  const Status status = ReadFile(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-floor.pbtxt", &text);
  ASSERT_TRUE(status.ok()) << status.message();
  const std::string from = "failed_nozzle_memory_s: 5";
  ASSERT_NE(text.find(from), std::string::npos);
  text.replace(text.find(from), from.size(), "failed_nozzle_memory_s: 0");
  try {
    ParseConfig(text, "lab.pbtxt");
    ADD_FAILURE() << "accepted";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("estimator.failed_nozzle_memory_s: 0"), std::string::npos) << e.what();
  }
}

TEST(Config, MissingFileNamesThePath) {
  try {
    LoadConfig("/nonexistent/zerog.pbtxt");
    FAIL() << "no error";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/zerog.pbtxt"), std::string::npos);
  }
}

// Calls `visit` with a copy of `config` in which one set value (a scalar, or the first element of a repeated
// field) has been changed, once for every such value in the message tree; `path` names it.
void ForEachOneValueChange(const pb::ExperimentConfig& config,
                           const std::function<void(const pb::ExperimentConfig&, const std::string& path)>& visit) {
  using google::protobuf::FieldDescriptor;
  using google::protobuf::Message;
  // Walks `m` (inside `root`, reached from root's copy through `reach`) and changes each leaf in a fresh copy.
  std::function<void(const Message&, const std::function<Message*(pb::ExperimentConfig*)>&, const std::string&)> walk =
      [&](const Message& m, const std::function<Message*(pb::ExperimentConfig*)>& reach, const std::string& prefix) {
        std::vector<const FieldDescriptor*> fields;
        m.GetReflection()->ListFields(m, &fields);
        for (const FieldDescriptor* f : fields) {
          const std::string path = prefix + f->name();
          if (f->cpp_type() == FieldDescriptor::CPPTYPE_MESSAGE) {
            if (f->is_repeated()) {
              walk(m.GetReflection()->GetRepeatedMessage(m, f, 0),
                   [=](pb::ExperimentConfig* c) {
                     Message* parent = reach(c);
                     return parent->GetReflection()->MutableRepeatedMessage(parent, f, 0);
                   },
                   path + "[0].");
            } else {
              walk(m.GetReflection()->GetMessage(m, f),
                   [=](pb::ExperimentConfig* c) {
                     Message* parent = reach(c);
                     return parent->GetReflection()->MutableMessage(parent, f);
                   },
                   path + ".");
            }
            continue;
          }
          pb::ExperimentConfig changed = config;
          Message* target = reach(&changed);
          const auto* r = target->GetReflection();
          const bool rep = f->is_repeated();
          switch (f->cpp_type()) {
            case FieldDescriptor::CPPTYPE_DOUBLE:
              rep ? r->SetRepeatedDouble(target, f, 0, r->GetRepeatedDouble(*target, f, 0) + 1)
                  : r->SetDouble(target, f, r->GetDouble(*target, f) + 1);
              break;
            case FieldDescriptor::CPPTYPE_FLOAT:
              rep ? r->SetRepeatedFloat(target, f, 0, r->GetRepeatedFloat(*target, f, 0) + 1)
                  : r->SetFloat(target, f, r->GetFloat(*target, f) + 1);
              break;
            case FieldDescriptor::CPPTYPE_INT32:
              rep ? r->SetRepeatedInt32(target, f, 0, r->GetRepeatedInt32(*target, f, 0) + 1)
                  : r->SetInt32(target, f, r->GetInt32(*target, f) + 1);
              break;
            case FieldDescriptor::CPPTYPE_INT64:
              rep ? r->SetRepeatedInt64(target, f, 0, r->GetRepeatedInt64(*target, f, 0) + 1)
                  : r->SetInt64(target, f, r->GetInt64(*target, f) + 1);
              break;
            case FieldDescriptor::CPPTYPE_UINT32:
              rep ? r->SetRepeatedUInt32(target, f, 0, r->GetRepeatedUInt32(*target, f, 0) + 1)
                  : r->SetUInt32(target, f, r->GetUInt32(*target, f) + 1);
              break;
            case FieldDescriptor::CPPTYPE_UINT64:
              rep ? r->SetRepeatedUInt64(target, f, 0, r->GetRepeatedUInt64(*target, f, 0) + 1)
                  : r->SetUInt64(target, f, r->GetUInt64(*target, f) + 1);
              break;
            case FieldDescriptor::CPPTYPE_BOOL:
              rep ? r->SetRepeatedBool(target, f, 0, !r->GetRepeatedBool(*target, f, 0))
                  : r->SetBool(target, f, !r->GetBool(*target, f));
              break;
            case FieldDescriptor::CPPTYPE_ENUM: {
              const auto* e = f->enum_type();
              const int now = rep ? r->GetRepeatedEnumValue(*target, f, 0) : r->GetEnumValue(*target, f);
              const int other = e->value(0)->number() == now ? e->value(e->value_count() - 1)->number()
                                                             : e->value(0)->number();
              rep ? r->SetRepeatedEnumValue(target, f, 0, other) : r->SetEnumValue(target, f, other);
              break;
            }
            case FieldDescriptor::CPPTYPE_STRING:
              rep ? r->SetRepeatedString(target, f, 0, r->GetRepeatedString(*target, f, 0) + "x")
                  : r->SetString(target, f, r->GetString(*target, f) + "x");
              break;
            default: break;
          }
          visit(changed, path);
        }
      };
  walk(config, [](pb::ExperimentConfig* c) -> Message* { return c; }, "");
}

TEST(Config, HashIsStableAndChangesWithAnyField) {
  const auto a = testing::PaperConfig();
  EXPECT_EQ(ConfigHash(a), ConfigHash(testing::PaperConfig()));
  // Every value the paper config sets, changed one at a time, changes the hash (a resume would be refused).
  int changes = 0;
  ForEachOneValueChange(a, [&](const pb::ExperimentConfig& changed, const std::string& path) {
    EXPECT_NE(ConfigHash(changed), ConfigHash(a)) << path;
    ++changes;
  });
  EXPECT_GT(changes, 60);  // the walk reached the whole tree, not the top level alone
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

// Experiment configs, and the edge configs beside them (NAME-ros2.pbtxt, protos/edge_config.proto).
TEST(Config, EveryShippedConfigLoads) {
  int experiments = 0, edges = 0;
  for (const auto& entry : std::filesystem::directory_iterator(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs")) {
    const std::string name = entry.path().filename().string();
    if (entry.path().extension() != ".pbtxt") continue;
    if (name.ends_with("-ros2.pbtxt")) {
      pb::EdgeConfig edge;
      const Status read = edge::ReadEdgeConfig(entry.path().string(), &edge);
      EXPECT_TRUE(read.ok()) << read.message();
      ++edges;
    } else {
      EXPECT_NO_THROW(LoadConfig(entry.path().string())) << entry.path();
      ++experiments;
    }
  }
  EXPECT_GE(experiments, 3);
  EXPECT_GE(edges, 1);
}

}  // namespace
}  // namespace zerog
