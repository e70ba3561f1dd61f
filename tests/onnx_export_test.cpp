// zerog export --onnx against a real ONNX runtime: Debian's onnx checker accepts the model, and onnxruntime
// (onnxruntime-node, tests/peers/onnx_actions.js) gives the actions zerog act gives, on 500 random observations.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <numbers>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "common/config.h"
#include "common/policy.h"
#include "learner/ppo_learner.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

using testing::Shell;
using testing::Zerog;

// Rows of a CSV of numbers after its header.
std::vector<std::vector<double>> Rows(const std::string& csv) {
  std::vector<std::vector<double>> rows;
  std::istringstream in(csv);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    std::vector<double> row;
    std::istringstream cells(line);
    for (std::string cell; std::getline(cells, cell, ',');) row.push_back(std::stod(cell));
    rows.push_back(row);
  }
  return rows;
}

// 500 observations of the policy's fields: states over the floor and beyond the normalizer's clip, loads up to
// 0.5 N, so that some actions saturate.
std::string RandomObservations(const std::vector<std::string>& fields, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::ostringstream csv;
  csv.precision(9);
  for (std::size_t k = 0; k < fields.size(); ++k) csv << (k ? "," : "") << fields[k];
  csv << "\n";
  for (int i = 0; i < 500; ++i) {
    const double spread = i % 10 == 0 ? 40 : 3;  // every tenth row far outside the training range
    const double theta = std::numbers::pi * u(rng);
    const double values[] = {spread * u(rng), spread * u(rng), 0.5 * u(rng), 0.5 * u(rng), std::cos(theta),
                             std::sin(theta), u(rng), 0.5 * u(rng), 0.5 * u(rng), 0.05 * u(rng)};
    for (std::size_t k = 0; k < fields.size(); ++k) csv << (k ? "," : "") << values[k];
    csv << "\n";
  }
  return csv.str();
}

// The checks every exported policy must pass; returns the largest |onnxruntime - zerog act|. `saturates`: some
// actions must reach the clip (a policy whose output layer is large).
double ExportAndCompare(const std::string& dir, const std::string& policy, bool saturates) {
  const std::string model = dir + "/policy.onnx";
  const auto exported = Zerog("export " + policy + " --onnx " + model);
  EXPECT_EQ(exported.code, 0) << exported.out;
  EXPECT_NE(exported.out.find("opset 13"), std::string::npos) << exported.out;

  const auto checked = Shell("/usr/bin/python3 -c \"import onnx, sys; m = onnx.load(sys.argv[1]); "
                             "onnx.checker.check_model(m, full_check=True); "
                             "print([i.name for i in m.graph.input], [o.name for o in m.graph.output], "
                             "m.opset_import[0].version)\" " + model);
  EXPECT_EQ(checked.code, 0) << checked.out;
  EXPECT_NE(checked.out.find("['obs'] ['action'] 13"), std::string::npos) << checked.out;

  const auto fields_run = Zerog("act " + policy + " --fields");
  EXPECT_EQ(fields_run.code, 0) << fields_run.out;
  std::vector<std::string> fields;
  std::istringstream lines(fields_run.out);
  for (std::string f; std::getline(lines, f);) fields.push_back(f);
  const std::string observations = testing::WriteText(dir, "observations.csv", RandomObservations(fields, 7));

  const auto zerog_run = Zerog("act " + policy + " --observations " + observations);
  EXPECT_EQ(zerog_run.code, 0) << zerog_run.out;
  const std::string peers = std::string(ZEROG_SOURCE_DIR) + "/tests/peers";
  EXPECT_TRUE(std::filesystem::exists(peers + "/node_modules/onnxruntime-node"))
      << "onnxruntime-node is not installed in tests/peers: make test installs it (deploy/install-deps.sh)";
  const auto ort_run = Shell("node " + peers + "/onnx_actions.js " + model + " " + observations);
  EXPECT_EQ(ort_run.code, 0) << ort_run.out;

  const auto ours = Rows(zerog_run.out), theirs = Rows(ort_run.out);
  EXPECT_EQ(ours.size(), 500u);
  EXPECT_EQ(theirs.size(), ours.size());
  double worst = 0;
  int saturated = 0, distinct = 0;
  for (std::size_t i = 0; i < std::min(ours.size(), theirs.size()); ++i) {
    EXPECT_EQ(ours[i].size(), 3u);
    EXPECT_EQ(theirs[i].size(), 3u);
    for (std::size_t k = 0; k < 3 && k < ours[i].size() && k < theirs[i].size(); ++k) {
      worst = std::max(worst, std::abs(ours[i][k] - theirs[i][k]));
      EXPECT_LE(std::abs(ours[i][k]), 1.0);
      saturated += std::abs(ours[i][k]) == 1.0;
    }
    distinct += i > 0 && ours[i] != ours[i - 1];
  }
  EXPECT_GT(distinct, 400) << "the actions hardly vary: the comparison would prove little";
  if (saturates) EXPECT_GT(saturated, 100) << "too few actions reached the clip: the graph's Clip is hardly tested";
  return worst;
}

TEST(OnnxExport, OnnxruntimeActsAsZerogOnATrainedPolicy) {
  const std::string dir = testing::TempDir("onnx_trained");
  const auto trained = Zerog("train --config " + testing::TinyConfig(dir) + " --episodes 30 --out " + dir + "/run");
  ASSERT_EQ(trained.code, 0) << trained.out;
  const double worst = ExportAndCompare(dir, dir + "/run/policy.pb", /*saturates=*/false);
  EXPECT_LE(worst, 1e-5);
  std::printf("paper-kind policy: largest |onnxruntime - zerog act| over 500 observations: %.3g\n", worst);

  // --states gives the same actions as the observations of those states.
  const std::string states = testing::WriteText(dir, "states.csv", "x,y,vx,vy,theta,omega\n0.5,-1,0.1,0,0.3,0.02\n");
  const std::string observations = testing::WriteText(
      dir, "one.csv", "x,y,vx,vy,cos_theta,sin_theta,omega\n0.5,-1,0.1,0," + std::to_string(std::cos(0.3)) + "," +
                          std::to_string(std::sin(0.3)) + ",0.02\n");
  const auto from_states = Zerog("act " + dir + "/run/policy.pb --states " + states);
  const auto from_observations = Zerog("act " + dir + "/run/policy.pb --observations " + observations);
  ASSERT_EQ(from_states.code, 0) << from_states.out;
  ASSERT_EQ(from_observations.code, 0) << from_observations.out;
  const auto a = Rows(from_states.out), b = Rows(from_observations.out);
  ASSERT_EQ(a.size(), 1u);
  ASSERT_EQ(b.size(), 1u);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(a[0][k], b[0][k], 1e-6);
}

// The 10-field observation (state and estimated load), with a normalizer far from identity and an output layer
// large enough that many actions saturate.
TEST(OnnxExport, OnnxruntimeActsAsZerogWithTheLoadObservedAndANormalizer) {
  const std::string dir = testing::TempDir("onnx_load");
  pb::ExperimentConfig config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-floor.pbtxt");
  config.set_observation(pb::STATE_AND_DISTURBANCE);
  learner::PpoLearner learner(learner::OptionsFromConfig(config, "onnx-test"));
  pb::PolicySnapshot snapshot = learner.Snapshot();
  ASSERT_EQ(snapshot.observation_fields_size(), 10);
  for (int i = 0; i < 10; ++i) {
    snapshot.set_obs_mean(i, 0.1f * (i - 4));
    snapshot.set_obs_std(i, 0.05f + 0.3f * i);
  }
  for (auto& layer : *snapshot.mutable_layers())
    for (int j = 0; j < layer.bias_size(); ++j) layer.set_bias(j, 0.01f * (j % 7 - 3));
  auto* output = snapshot.mutable_layers(snapshot.layers_size() - 1);
  for (int j = 0; j < output->weight_size(); ++j) output->set_weight(j, 300 * output->weight(j));
  snapshot.set_weights_checksum(PolicyChecksum(snapshot));
  ASSERT_TRUE(WritePolicy(dir + "/policy.pb", snapshot).ok());
  const double worst = ExportAndCompare(dir, dir + "/policy.pb", /*saturates=*/true);
  EXPECT_LE(worst, 1e-5);
  std::printf("load-observing policy: largest |onnxruntime - zerog act| over 500 observations: %.3g\n", worst);

  // --states cannot make the load fields up.
  const auto refused = Zerog("act " + dir + "/policy.pb --states " +
                             testing::WriteText(dir, "states.csv", "0,0,0,0,0,0\n"));
  EXPECT_EQ(refused.code, 2) << refused.out;
  EXPECT_NE(refused.out.find("also observes the estimated load"), std::string::npos) << refused.out;
}

TEST(OnnxExport, BadInputIsNamed) {
  const std::string dir = testing::TempDir("onnx_bad");
  const auto trained = Zerog("train --config " + testing::TinyConfig(dir) + " --episodes 10 --out " + dir + "/run");
  ASSERT_EQ(trained.code, 0) << trained.out;
  const std::string policy = dir + "/run/policy.pb";
  // A policy whose bytes changed on the way.
  std::string bytes = testing::ReadText(policy);
  bytes[bytes.size() / 2] ^= 0x40;
  const std::string broken = testing::WriteText(dir, "broken.pb", bytes);
  const auto export_broken = Zerog("export " + broken + " --onnx " + dir + "/broken.onnx");
  EXPECT_EQ(export_broken.code, 2) << export_broken.out;
  EXPECT_FALSE(std::filesystem::exists(dir + "/broken.onnx"));
  // An observation file without one of the fields.
  const auto missing = Zerog("act " + policy + " --observations " +
                             testing::WriteText(dir, "missing.csv", "x,y,vx,vy,cos_theta,sin_theta\n0,0,0,0,1,0\n"));
  EXPECT_EQ(missing.code, 2) << missing.out;
  EXPECT_NE(missing.out.find("no column 'omega'"), std::string::npos) << missing.out;
  const auto text = Zerog("act " + policy + " --observations " +
                          testing::WriteText(dir, "text.csv", "x,y,vx,vy,cos_theta,sin_theta,omega\n0,0,0,0,1,zero,0\n"));
  EXPECT_EQ(text.code, 2) << text.out;
  EXPECT_NE(text.out.find("'sin_theta': 'zero': expected a finite number"), std::string::npos) << text.out;
  const auto none = Zerog("act " + policy);
  EXPECT_EQ(none.code, 2) << none.out;
  EXPECT_NE(none.out.find("give one of --fields, --observations CSV or --states CSV"), std::string::npos) << none.out;
}

}  // namespace
}  // namespace zerog
