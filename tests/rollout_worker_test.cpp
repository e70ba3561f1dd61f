#include "worker/rollout_worker.h"

#include <gtest/gtest.h>

#include "learner/ppo_learner.h"
#include "tests/test_util.h"

namespace zerog::worker {
namespace {

pb::PolicySnapshot FreshPolicy(const pb::ExperimentConfig& config) {
  learner::PpoLearner learner(learner::OptionsFromConfig(config, ConfigHash(config)));
  return learner.Snapshot();
}

TEST(RolloutWorker, ReportsAWellFormedTrajectoryTaggedWithThePolicyVersion) {
  const auto config = testing::PaperConfig();
  RolloutWorker worker(config, 3);
  ASSERT_TRUE(worker.SetPolicy(FreshPolicy(config)).ok());
  const pb::Trajectory t = worker.RunTrainingEpisode(17);
  const Status status = learner::ValidateTrajectory(t, config.ppo(), kPaperObservationSize);
  EXPECT_TRUE(status.ok()) << status.message();
  EXPECT_EQ(t.worker(), 3u);
  EXPECT_EQ(t.episode_index(), 17u);
  EXPECT_EQ(t.policy_version(), worker.policy_version());
  const int steps = t.reward_size();
  EXPECT_GT(steps, 0);
  EXPECT_EQ(t.observation_size(), 7 * steps);
  EXPECT_EQ(t.action_size(), 3 * steps);
  EXPECT_EQ(t.log_prob_size(), steps);
  EXPECT_NEAR(t.duration_s(), steps * config.control_period_s(), 1e-9);
  EXPECT_NE(t.success(), t.truncated());
}

TEST(RolloutWorker, AnEpisodeDependsOnlyOnItsIndex) {
  const auto config = testing::PaperConfig();
  const auto policy = FreshPolicy(config);
  RolloutWorker a(config, 0), b(config, 0);
  ASSERT_TRUE(a.SetPolicy(policy).ok());
  ASSERT_TRUE(b.SetPolicy(policy).ok());
  b.RunTrainingEpisode(4);  // b has run another episode first
  const auto ta = a.RunTrainingEpisode(5), tb = b.RunTrainingEpisode(5);
  ASSERT_EQ(ta.reward_size(), tb.reward_size());
  for (int i = 0; i < ta.reward_size(); ++i) ASSERT_EQ(ta.reward(i), tb.reward(i));
  EXPECT_NE(a.RunTrainingEpisode(6).observation(0), ta.observation(0));
}

TEST(RolloutWorker, RefusesAnInvalidPolicyAndKeepsTheCurrentOne) {
  const auto config = testing::PaperConfig();
  RolloutWorker worker(config, 0);
  const auto good = FreshPolicy(config);
  ASSERT_TRUE(worker.SetPolicy(good).ok());
  pb::PolicySnapshot bad = good;
  bad.mutable_layers(0)->set_rows(5);
  const Status s = worker.SetPolicy(bad);
  EXPECT_FALSE(s.ok());
  EXPECT_FALSE(s.message().empty());
  EXPECT_TRUE(worker.has_policy());
}

TEST(RolloutWorker, TestEpisodesUseTheMeanAction) {
  const auto config = testing::PaperConfig();
  // Wide exploration noise (std e^0.5 = 1.6), so that a sampled action could never pass for the mean.
  pb::PolicySnapshot wide = FreshPolicy(config);
  for (int i = 0; i < 3; ++i) wide.set_log_std(i, 0.5f);
  wide.set_weights_checksum(PolicyChecksum(wide));
  RolloutWorker worker(config, 0);
  ASSERT_TRUE(worker.SetPolicy(wide).ok());
  Policy reference;  // the same snapshot, evaluated apart from the worker
  ASSERT_TRUE(reference.Load(wide).ok());
  const auto cond = SampleConditions(config, 8, false);
  const auto r = worker.RunTestEpisode(cond, true);
  ASSERT_GT(r.steps.size(), 10u);
  // Every step's action is clip(mean, -1, 1) of what the controller observed at that step.
  for (std::size_t k = 0; k < r.steps.size(); ++k)
    ASSERT_EQ(r.steps[k].action, reference.Act(r.steps[k].observed)) << "step " << k;
  // A training episode with this policy does sample: its actions are not the mean of its observations.
  const pb::Trajectory t = worker.RunTrainingEpisode(8);
  int off_mean = 0;
  for (int k = 0; k < t.reward_size(); ++k) {
    Observation obs(kPaperObservationSize);
    for (int i = 0; i < kPaperObservationSize; ++i) obs[i] = t.observation(kPaperObservationSize * k + i);
    const Eigen::Vector3f mean = reference.Mean(obs);
    for (int i = 0; i < 3; ++i) off_mean += std::abs(t.action(3 * k + i) - mean[i]) > 1e-3f;
  }
  EXPECT_GT(off_mean, 3 * t.reward_size() * 9 / 10);  // P(|N(0, 1.6)| < 1e-3) is under 0.1 %
}

}  // namespace
}  // namespace zerog::worker
