// The chain that cancels a tilted floor, as a user meets it: the lab-floor config, the estimator in the episode,
// the offset-free MPC against the paper's on the hold scenario, a policy that observes the disturbance trained and
// evaluated through the zerog tool, and the robustness matrix.
#include <gtest/gtest.h>

#include <cmath>
#include <algorithm>
#include <cstdlib>
#include <filesystem>

#include "common/config.h"
#include "common/episode.h"
#include "common/policy.h"
#include "common/uncertainty.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

using testing::ReadText;
using testing::TempDir;
using testing::WriteText;
using testing::Zerog;

std::string LabConfigPath() { return std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-floor.pbtxt"; }

double JsonNumber(const std::string& json, const std::string& key) {
  const auto at = json.find("\"" + key + "\":");
  return at == std::string::npos ? std::nan("") : std::atof(json.c_str() + at + key.size() + 3);
}

TEST(LabFloorConfig, DrawsTheLabFloorsUncertainty) {
  const auto config = LoadConfig(LabConfigPath());
  EXPECT_TRUE(config.estimator().enabled());
  EXPECT_TRUE(config.mpc().offset_free());
  EXPECT_TRUE(config.estimator().feedforward());  // the nozzles cancel the load; the network observes the state
  EXPECT_EQ(config.observation(), pb::PAPER_STATE);
  double max_tilt = 0;
  int weak = 0, failed = 0;
  const int n = 2000;
  for (int i = 0; i < n; ++i) {
    const EpisodeConditions c = SampleConditions(config, EpisodeSeed(1, 0, i), true);
    max_tilt = std::max(max_tilt, RadToDeg(std::asin(c.truth.tilt_accel_mps2.norm() / kGravityMps2)));
    EXPECT_LE(std::abs(c.truth.mass_kg / config.platform().mass_kg() - 1), 0.25 + 1e-12);
    const double lowest = *std::min_element(c.truth.force_scale.begin(), c.truth.force_scale.end());
    EXPECT_GE(lowest, 0.6 * 0.9 - 1e-12);
    weak += lowest < 0.9 - 1e-12;  // below the per-nozzle range: the weak nozzle
    failed += c.truth.failed_nozzle >= 0;
  }
  EXPECT_GT(max_tilt, 0.29);
  EXPECT_LE(max_tilt, 0.3 + 1e-9);
  EXPECT_NEAR(static_cast<double>(failed) / n, 0.1, 0.03);
  EXPECT_GT(weak, n / 5);  // half the episodes have one, most of those below 0.9
}

// Without the weak nozzle a config draws every quantity as before it existed.
TEST(LabFloorConfig, AWeakNozzleDoesNotChangeTheOtherDraws) {
  auto plain = testing::PaperConfig();
  auto weak = plain;
  weak.mutable_uncertainty()->mutable_nozzles()->set_weak_probability(1.0);
  weak.mutable_uncertainty()->mutable_nozzles()->set_weak_min_scale(0.6);
  weak.mutable_uncertainty()->mutable_nozzles()->set_weak_max_scale(0.6);
  for (int i = 0; i < 20; ++i) {
    const EpisodeConditions a = SampleConditions(plain, i, true), b = SampleConditions(weak, i, true);
    EXPECT_EQ(a.initial, b.initial);
    EXPECT_EQ(a.truth.tilt_accel_mps2, b.truth.tilt_accel_mps2);
    EXPECT_EQ(a.noise_seed, b.noise_seed);
    int changed = 0;
    for (int k = 0; k < kNozzleCount; ++k) {
      if (a.truth.force_scale[k] != b.truth.force_scale[k]) {
        ++changed;
        EXPECT_DOUBLE_EQ(b.truth.force_scale[k], 0.6 * a.truth.force_scale[k]);
      }
    }
    EXPECT_EQ(changed, 1);
  }
}

TEST(LabFloorConfig, EstimatorAndObservationAreCheckedTogether) {
  auto config = LoadConfig(LabConfigPath());
  config.set_observation(pb::STATE_AND_DISTURBANCE);
  Status status = ValidateConfig(config);
  ASSERT_TRUE(status.ok()) << status.message();
  config.mutable_estimator()->set_enabled(false);
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("estimator.feedforward"), std::string::npos) << status.message();
  config.mutable_estimator()->set_feedforward(false);
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("mpc.offset_free"), std::string::npos) << status.message();
  config.mutable_mpc()->set_offset_free(false);
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("observation: STATE_AND_DISTURBANCE"), std::string::npos) << status.message();
  config = LoadConfig(LabConfigPath());
  config.mutable_estimator()->set_pose_rate_hz(5);  // not one pose per 0.1 s
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("estimator.pose_rate_hz: 5"), std::string::npos) << status.message();
  config = LoadConfig(LabConfigPath());
  config.mutable_estimator()->set_force_drift_n(-1);
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("estimator.force_drift_n: -1: expected a finite value > 0"), std::string::npos)
      << status.message();
  config = LoadConfig(LabConfigPath());
  config.mutable_estimator()->set_integral_zone_mps(-0.005);
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("estimator.integral_zone_mps: -0.005"), std::string::npos) << status.message();
  config = LoadConfig(LabConfigPath());
  config.mutable_uncertainty()->mutable_nozzles()->set_weak_max_scale(1.5);
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("uncertainty.nozzles.weak_max_scale: 1.5"), std::string::npos) << status.message();
  config = LoadConfig(LabConfigPath());
  config.mutable_estimator()->set_failed_nozzle_weak_scale(1);  // the all-work hypothesis again
  status = ValidateConfig(config);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("estimator.failed_nozzle_weak_scale: 1: expected a value in [0, 0.99]"),
            std::string::npos)
      << status.message();
}

// With the estimator the controller sees the filter's estimate, computed from 240 Hz poses: close to the truth, but
// not the truth; and the estimated disturbance is the tilt's force.
TEST(EpisodeWithEstimator, TheControllerSeesTheEstimateOfAPoseStream) {
  auto config = LoadConfig(LabConfigPath());
  EpisodeRunner runner(config);
  EpisodeConditions cond = HoldScenario(config, 0.3, 40, 30);
  const EpisodeResult r = runner.Run(cond, MpcController(config), true);
  ASSERT_EQ(r.steps.size(), 300u);
  const Eigen::Vector2d force = config.platform().mass_kg() * cond.truth.tilt_accel_mps2;
  double worst_velocity = 0;
  bool differs = false;
  for (const StepRecord& s : r.steps) {
    worst_velocity = std::max(worst_velocity, (s.observed.segment<2>(kVx) - s.state.segment<2>(kVx)).norm());
    differs = differs || s.observed != s.state;
  }
  EXPECT_TRUE(differs);
  EXPECT_LT(worst_velocity, 0.01);  // m/s, from 1 mm poses
  const StepRecord& last = r.steps.back();
  EXPECT_NEAR(last.disturbance[0], force[0], 0.2 * force.norm()) << last.disturbance.transpose();
  EXPECT_NEAR(last.disturbance[1], force[1], 0.2 * force.norm()) << last.disturbance.transpose();
}

// A dead nozzle, each of the eight in turn: the monitor names it (or none, when the flight hardly asks for it; never
// another) within seconds of flying from 0.5 m away, and the offset-free MPC, allocating without it, holds; a
// weak (60 %) nozzle is not taken for a dead one. That is the weak hypotheses' doing: without them, at the same
// threshold, some weak nozzle is.
TEST(NozzleMonitor, NamesTheDeadNozzleAndNoHealthyOne) {
  const auto config = LoadConfig(LabConfigPath());
  EpisodeRunner runner(config);
  auto mpc = config;
  mpc.mutable_mpc()->set_offset_free(true);
  const Controller controller = MpcController(mpc);
  EpisodeConditions cond = HoldScenario(config, 0.2, 60, 60);
  cond.initial << 0.5, -0.3, 0, 0, DegToRad(20), 0;
  int found = 0;
  for (int dead = 0; dead < kNozzleCount; ++dead) {
    EpisodeConditions c = cond;
    c.truth.failed_nozzle = dead;
    const EpisodeResult r = runner.Run(c, controller, false);
    EXPECT_TRUE(r.found_nozzle == dead || r.found_nozzle == -1) << "nozzle " << dead << " dead, " << r.found_nozzle
                                                                << " named";
    if (r.found_nozzle == dead) {
      ++found;
      EXPECT_LT(r.found_time_s, 20) << "nozzle " << dead;
    }
    EXPECT_TRUE(r.held) << "nozzle " << dead << ": final error " << r.final_position_error_m << " m";
  }
  EXPECT_GE(found, 6);
  for (int weak = 0; weak < kNozzleCount; ++weak) {
    EpisodeConditions c = cond;
    c.truth.force_scale[weak] = 0.6;
    const EpisodeResult r = runner.Run(c, controller, false);
    EXPECT_EQ(r.found_nozzle, -1) << "weak nozzle " << weak << " taken for dead at " << r.found_time_s << " s";
  }
  ASSERT_GT(config.estimator().failed_nozzle_weak_scale(), 0);
  auto no_weak = config;
  no_weak.mutable_estimator()->set_failed_nozzle_weak_scale(0);
  EpisodeRunner without(no_weak);
  int mistaken = 0;
  for (int weak = 0; weak < kNozzleCount; ++weak) {
    EpisodeConditions c = cond;
    c.truth.force_scale[weak] = 0.6;
    mistaken += without.Run(c, controller, false).found_nozzle >= 0;
  }
  EXPECT_GT(mistaken, 0);
}

// A dead nozzle beside a weak one on the same anchor (a test episode of the lab distribution): the monitor first
// names the weak one dead, then the dead one takes the name, and the platform holds. Named for good, the wrong
// name carried it metres away.
TEST(NozzleMonitor, ADeadNozzleTakesTheNameFromAWronglyNamedNeighbour) {
  const auto config = LoadConfig(LabConfigPath());
  EpisodeConditions c = SampleConditions(config, EpisodeSeed(8, kTestSeedStream, 601), false);
  ASSERT_EQ(c.truth.failed_nozzle, 1) << "the sampler draws other episodes now: pick another such case";
  ASSERT_LT(c.truth.force_scale[0], 0.65);
  c.end_on_success = false;  // as zerog eval flies it
  auto mpc = config;
  mpc.mutable_mpc()->set_offset_free(true);
  const EpisodeResult r = EpisodeRunner(config).Run(c, MpcController(mpc), false);
  EXPECT_GE(r.nozzle_names, 2);
  EXPECT_EQ(r.found_nozzle, 1);
  EXPECT_TRUE(r.held) << "final error " << r.final_position_error_m << " m";
}

// The reason for the whole chain: on a 0.2 deg floor the paper's MPC settles at an offset, the offset-free MPC
// (same config, same estimate) at none.
TEST(ZerogEvalHold, TheOffsetFreeMpcHoldsWhereThePaperMpcSettlesAway) {
  const std::string args = " --config " + LabConfigPath() + " --scenario hold --tilt-deg 0.2 --tilt-dir-deg 30 "
                           "--duration 60 --json";
  const auto paper = Zerog("eval --controller mpc" + args);
  const auto offset_free = Zerog("eval --controller offset-free-mpc" + args);
  ASSERT_EQ(paper.code, 0) << paper.out;
  ASSERT_EQ(offset_free.code, 0) << offset_free.out;
  for (const char* key : {"steady_mean_position_error_m", "steady_max_position_error_m",
                          "steady_max_attitude_error_deg", "nozzle_seconds"}) {
    EXPECT_FALSE(std::isnan(JsonNumber(paper.out, key))) << key << ": " << paper.out;
    EXPECT_FALSE(std::isnan(JsonNumber(offset_free.out, key))) << key << ": " << offset_free.out;
  }
  EXPECT_GT(JsonNumber(paper.out, "steady_mean_position_error_m"), 0.02) << paper.out;
  EXPECT_LT(JsonNumber(offset_free.out, "steady_mean_position_error_m"), 0.005) << offset_free.out;
  EXPECT_LT(JsonNumber(offset_free.out, "steady_max_attitude_error_deg"), 0.5) << offset_free.out;
}

TEST(ZerogEvalHold, BadArgumentsAreClearErrors) {
  const auto no_estimator =
      Zerog("eval --controller offset-free-mpc --config " + testing::PaperConfigPath() + " --episodes 2");
  EXPECT_EQ(no_estimator.code, 2);
  EXPECT_NE(no_estimator.out.find("estimator"), std::string::npos) << no_estimator.out;
  const auto steep = Zerog("eval --controller mpc --config " + LabConfigPath() + " --scenario hold --tilt-deg 9");
  EXPECT_EQ(steep.code, 2);
  EXPECT_NE(steep.out.find("--tilt-deg"), std::string::npos) << steep.out;
}

// A policy that observes the disturbance, trained through learner and workers, flies as trained in zerog eval
// (10 observation fields, the estimator from its snapshot), and the robustness matrix runs on it.
TEST(ZerogTrainLab, APolicyThatObservesTheDisturbanceTrainsEvaluatesAndIsMeasured) {
  const std::string dir = TempDir("lab_train"), run = dir + "/run";
  std::string text = ReadText(LabConfigPath());
  for (auto [from, to] : {std::pair<std::string, std::string>{"episodes_per_batch: 200", "episodes_per_batch: 10"},
                          {"train_time_limit_s: 60", "train_time_limit_s: 5"},
                          {"test_time_limit_s: 100", "test_time_limit_s: 5"},
                          {"eval_episodes: 100", "eval_episodes: 4"},
                          {"minibatch_size: 4096", "minibatch_size: 128"},
                          {"observation: PAPER_STATE", "observation: STATE_AND_DISTURBANCE"}}) {
    const auto at = text.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    text.replace(at, from.size(), to);
  }
  const std::string config = WriteText(dir, "lab-tiny.pbtxt", text);
  const auto train = Zerog("train --config " + config + " --out " + run + " --episodes 20 --workers 2");
  ASSERT_EQ(train.code, 0) << train.out;
  pb::PolicySnapshot snapshot;
  ASSERT_TRUE(ReadPolicy(run + "/policy.pb", &snapshot).ok());
  EXPECT_EQ(snapshot.observation_fields_size(), 10);
  EXPECT_EQ(snapshot.observation_fields(9), "disturbance_m");
  EXPECT_EQ(snapshot.layer_sizes(0), 10u);
  EXPECT_TRUE(snapshot.training_config().estimator().enabled());

  const auto eval = Zerog("eval " + run + "/policy.pb --episodes 4 --seed 2 --json --episodes-csv " + dir + "/ep.csv");
  ASSERT_EQ(eval.code, 0) << eval.out;
  EXPECT_EQ(JsonNumber(eval.out, "episodes"), 4) << eval.out;
  EXPECT_FALSE(std::isnan(JsonNumber(eval.out, "held_success_rate"))) << eval.out;
  // A header and one row per episode: what it was and how it went.
  const std::string table = ReadText(dir + "/ep.csv");
  ASSERT_EQ(table.rfind("episode,tilt_deg,tilt_dir_deg,mass_scale,", 0), 0u) << table;
  EXPECT_EQ(std::count(table.begin(), table.end(), '\n'), 5) << table;
  const auto unwritable = Zerog("eval " + run + "/policy.pb --episodes 1 --episodes-csv " + dir + "/ep.csv/x.csv");
  EXPECT_NE(unwritable.code, 0);
  EXPECT_NE(unwritable.out.find("ep.csv"), std::string::npos) << unwritable.out;
  const auto hold = Zerog("eval " + run + "/policy.pb --scenario hold --tilt-deg 0.1 --duration 5 --json");
  ASSERT_EQ(hold.code, 0) << hold.out;
  EXPECT_FALSE(std::isnan(JsonNumber(hold.out, "steady_mean_position_error_m"))) << hold.out;

  const auto matrix = Zerog("robustness " + run + "/policy.pb --out " + dir + "/matrix --episodes 1 --json");
  ASSERT_EQ(matrix.code, 0) << matrix.out;
  std::size_t cells = 0;
  for (auto at = matrix.out.find("\"held_success_rate\":"); at != std::string::npos;
       at = matrix.out.find("\"held_success_rate\":", at + 1))
    ++cells;
  EXPECT_EQ(cells, 4u * 3 * 3 * 3);  // tilt x mass x nozzles, three controllers
  for (const char* f : {"robustness.csv", "robustness.json", "robustness.md", "heatmap_policy.png", "heatmap_mpc.png",
                        "heatmap_offset-free-mpc.png"})
    EXPECT_TRUE(std::filesystem::exists(dir + "/matrix/" + f)) << f;
}

}  // namespace
}  // namespace zerog
