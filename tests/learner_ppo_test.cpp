// The PPO learner end to end: updates, the KL adaptation, learning a bandit, snapshots and checkpoints.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "checkpoint.pb.h"
#include "common/config.h"
#include "learner/gaussian.h"
#include "common/files.h"
#include "common/policy.h"
#include "learner/batch_source.h"
#include "learner/ppo_learner.h"
#include "learner/training_session.h"
#include "test_util.h"

namespace zerog::learner {
namespace {

pb::PpoParams BanditParams() {
  pb::PpoParams p;
  p.set_episodes_per_batch(256);
  p.set_total_episodes(256 * 40);
  p.set_checkpoint_every(1);
  p.set_eval_every(1);
  p.set_eval_episodes(1);
  p.set_gamma(0.98);
  p.set_gae_lambda(0.95);
  p.set_kl_target(0.01);
  p.set_kl_adapt_factor(1.5);
  p.set_clip_initial(0.2);
  p.set_clip_min(0.02);
  p.set_clip_max(0.3);
  p.set_lr_initial(1e-3);
  p.set_lr_min(1e-5);
  p.set_lr_max(1e-2);
  p.set_critic_lr(1e-3);
  p.set_epochs(10);
  p.set_minibatch_size(64);
  p.set_kl_early_stop(4);
  p.set_initial_log_std(-0.5);
  p.set_success_is_truncation(true);
  return p;
}

LearnerOptions Options(const pb::PpoParams& p, std::uint64_t seed = 1) {
  LearnerOptions o;
  o.ppo = p;
  o.seed = seed;
  o.action_scale = {1.0f, 1.0f, 0.5f};
  o.config_hash = "test-config";
  return o;
}

Eigen::Matrix<double, 6, 1> RandomState(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1, 1);
  Eigen::Matrix<double, 6, 1> s;
  s << u(rng), u(rng), 0.1 * u(rng), 0.1 * u(rng), 3.0 * u(rng), 0.1 * u(rng);
  return s;
}

// One-step episodes: the action is drawn from the learner's current policy (via its snapshot, as a worker
// would) and rewarded by -(a - 0.5)^2 summed over the three components.
std::vector<pb::Trajectory> BanditBatch(PpoLearner& learner, std::mt19937_64& rng, int episodes) {
  Policy policy;
  EXPECT_TRUE(policy.Load(learner.Snapshot()).ok());
  std::normal_distribution<float> n(0, 1);
  std::vector<pb::Trajectory> batch(episodes);
  for (int e = 0; e < episodes; ++e) {
    pb::Trajectory& t = batch[e];
    t.set_episode_index(e);
    t.set_policy_version(learner.policy_version());
    const Observation obs = FromState(RandomState(rng));
    const Eigen::Vector3f mean = policy.Mean(obs);
    Eigen::Vector3f a;
    for (int i = 0; i < 3; ++i) a[i] = mean[i] + std::exp(policy.log_std()[i]) * n(rng);
    for (float v : obs) t.add_observation(v);
    for (float v : a) t.add_action(v);
    t.add_log_prob(GaussianLogProb(a, mean, policy.log_std()));
    t.add_reward(-(a.array() - 0.5f).square().sum());
  }
  return batch;
}

std::string TempPath(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("zerog_learner_test_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "_" +
                    ::testing::UnitTest::GetInstance()->current_test_info()->name());
  std::filesystem::create_directories(dir);
  return (dir / name).string();
}

TEST(PpoLearner, MovesTheMeanActionTowardTheBanditOptimum) {
  PpoLearner learner(Options(BanditParams()));
  std::mt19937_64 rng(9);
  const Observation probe = FromState(RandomState(rng));
  const Eigen::Vector3f before = learner.ActorMean(probe);
  EXPECT_LT(before.cwiseAbs().maxCoeff(), 0.1f);
  UpdateSummary last;
  for (int u = 0; u < 40; ++u) {
    const auto batch = BanditBatch(learner, rng, 256);
    last = learner.Update(batch);
    ASSERT_TRUE(last.updated) << last.message;
  }
  const Eigen::Vector3f after = learner.ActorMean(probe);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(after[i], 0.5f, 0.15f) << "component " << i << ": " << last.BriefReport();
  EXPECT_EQ(learner.update_count(), 40u);
  EXPECT_EQ(learner.episode_count(), 40u * 256u);
  EXPECT_EQ(learner.policy_version(), 40u);
}

// The update's passes run on several threads, over fixed leaves of 64 samples: 1, 2, 3 and 64 threads leave the
// same checkpoint byte for byte (minibatches of 2,560 samples are 40 leaves, so 64 threads leave some idle and
// 3 split them unevenly).
TEST(PpoLearner, UpdateIsTheSameForAnyThreadCount) {
  for (const pb::UpdatePrecision precision : {pb::FLOAT32, pb::BFLOAT16_HIDDEN}) {
    pb::PpoParams p = BanditParams();
    p.set_minibatch_size(2560);
    p.set_update_precision(precision);
    std::vector<std::string> checkpoints;
    const std::vector<unsigned> thread_counts = {1, 2, 3, 64, 1};
    for (unsigned threads : thread_counts) {
      LearnerOptions o = Options(p);
      o.threads = threads;
      PpoLearner learner(o);
      std::mt19937_64 rng(5);
      // The last learner gets one update fewer: the comparison can tell checkpoints apart.
      const int updates = checkpoints.size() + 1 == thread_counts.size() ? 2 : 3;
      for (int u = 0; u < updates; ++u) ASSERT_TRUE(learner.Update(BanditBatch(learner, rng, 5120)).updated);
      const std::string path = TempPath("threads" + std::to_string(checkpoints.size()) + ".pb");
      std::string bytes;
      Status status = learner.SaveCheckpoint(path);
      ASSERT_TRUE(status.ok()) << status.message();
      status = ReadFile(path, &bytes);
      ASSERT_TRUE(status.ok()) << status.message();
      checkpoints.push_back(bytes);
    }
    for (std::size_t k = 1; k + 1 < checkpoints.size(); ++k)
      EXPECT_EQ(checkpoints[0], checkpoints[k]) << thread_counts[k] << " threads, " << pb::UpdatePrecision_Name(precision);
    EXPECT_NE(checkpoints[0], checkpoints.back());
  }
}

TEST(PpoLearner, ShrinksLearningRateWhenKlOvershoots) {
  pb::PpoParams p = BanditParams();
  p.set_kl_target(1e-8);  // any real update overshoots 2 * target (and kl_early_stop * target)
  PpoLearner learner(Options(p));
  std::mt19937_64 rng(1);
  const UpdateSummary s = learner.Update(BanditBatch(learner, rng, 128));
  ASSERT_TRUE(s.updated);
  EXPECT_GT(s.kl, 2 * p.kl_target());
  EXPECT_TRUE(s.early_stopped);
  EXPECT_EQ(s.epochs, 1);
  EXPECT_NEAR(learner.learning_rate(), p.lr_initial() / 1.5, 1e-12);
  EXPECT_NEAR(learner.clip(), p.clip_initial() / 1.5, 1e-12);
}

TEST(PpoLearner, GrowsLearningRateWhenKlUndershoots) {
  pb::PpoParams p = BanditParams();
  p.set_kl_target(1e3);
  p.set_epochs(2);
  PpoLearner learner(Options(p));
  std::mt19937_64 rng(1);
  const UpdateSummary s = learner.Update(BanditBatch(learner, rng, 128));
  ASSERT_TRUE(s.updated);
  EXPECT_FALSE(s.early_stopped);
  EXPECT_EQ(s.epochs, 2);
  EXPECT_NEAR(learner.learning_rate(), p.lr_initial() * 1.5, 1e-12);
  EXPECT_NEAR(learner.clip(), p.clip_max(), 1e-12);  // 0.2 * 1.5 = 0.3 = clip_max
}

TEST(PpoLearner, SkipsMalformedEpisodesAndCountsThem) {
  PpoLearner learner(Options(BanditParams()));
  std::mt19937_64 rng(2);
  auto batch = BanditBatch(learner, rng, 8);
  batch[2].add_action(1.0f);                                         // 4 actions for 1 step
  batch[5].set_reward(0, std::numeric_limits<float>::quiet_NaN());   // non-finite reward
  batch[6].set_truncated(true);                                      // nothing to bootstrap from
  const UpdateSummary s = learner.Update(batch);
  EXPECT_TRUE(s.updated);
  EXPECT_EQ(s.rejected_episodes, 3);
  EXPECT_EQ(s.episodes, 5);
  EXPECT_NE(s.message.find("episode 2: action has 4 values for 1 steps"), std::string::npos) << s.message;
}

TEST(PpoLearner, ReportsABatchWithoutUsableEpisodesInsteadOfUpdating) {
  PpoLearner learner(Options(BanditParams()));
  pb::Trajectory empty;
  const UpdateSummary s = learner.Update({&empty, 1});
  EXPECT_FALSE(s.updated);
  EXPECT_NE(s.message.find("no usable episode"), std::string::npos) << s.message;
  EXPECT_EQ(learner.update_count(), 0u);
}

TEST(PpoLearner, BootstrapsOnTimeLimitAndOnSuccessOnlyWhenSuccessIsTruncation) {
  pb::PpoParams p = BanditParams();
  pb::Trajectory t;
  EXPECT_FALSE(BootstrapsValue(t, p));  // ended for real: terminal value 0
  t.set_truncated(true);
  EXPECT_TRUE(BootstrapsValue(t, p));
  t.set_truncated(false);
  t.set_success(true);
  EXPECT_TRUE(BootstrapsValue(t, p));
  p.set_success_is_truncation(false);
  EXPECT_FALSE(BootstrapsValue(t, p));
}

TEST(PpoLearner, RejectsInvalidParamsNamingTheField) {
  pb::PpoParams p = BanditParams();
  p.set_gamma(1.5);
  try {
    PpoLearner learner(Options(p));
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "ppo.gamma: 1.5: expected a value in (0, 1)");
  }
}

// The values on which the config and the learner once disagreed: both refuse them, with the same message.
TEST(PpoLearner, RefusesAnUnknownUpdatePrecisionNamingTheChoices) {
  pb::PpoParams p = BanditParams();
  p.set_update_precision(static_cast<pb::UpdatePrecision>(7));
  try {
    PpoLearner learner(Options(p));
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "ppo.update_precision: 7: expected FLOAT32 or BFLOAT16_HIDDEN");
  }
}

TEST(PpoLearner, RefusesWhatTheConfigRefusesWithTheSameMessage) {
  const std::vector<std::pair<std::function<void(pb::PpoParams*)>, std::string>> cases = {
      {[](pb::PpoParams* p) { p->set_gamma(1); }, "ppo.gamma: 1: expected a value in (0, 1)"},
      {[](pb::PpoParams* p) { p->set_kl_adapt_factor(1); }, "ppo.kl_adapt_factor: 1: expected a value > 1"},
      {[](pb::PpoParams* p) { p->set_kl_early_stop(0.5); },
       "ppo.kl_early_stop: 0.5: expected a value > 1 (times kl_target)"},
  };
  for (const auto& [change, message] : cases) {
    pb::ExperimentConfig config = testing::PaperConfig();
    change(config.mutable_ppo());
    const Status status = ValidateConfig(config);
    EXPECT_FALSE(status.ok()) << message;
    EXPECT_EQ(status.message(), message);
    try {
      PpoLearner learner(OptionsFromConfig(config, "hash"));
      ADD_FAILURE() << "the learner accepted what the config refuses: " << message;
    } catch (const std::invalid_argument& e) {
      EXPECT_EQ(std::string(e.what()), message);
    }
  }
}

TEST(PpoLearner, AcceptsThePaperConfig) {
  const pb::ExperimentConfig config = testing::PaperConfig();
  const Status status = ValidatePpoParams(config.ppo());
  EXPECT_TRUE(status.ok()) << status.message();
  const LearnerOptions o = OptionsFromConfig(config, "hash");
  EXPECT_EQ(o.action_scale[2], static_cast<float>(config.limits().torque_nm()));
  PpoLearner learner(o);
  EXPECT_EQ(learner.learning_rate(), config.ppo().lr_initial());
}

TEST(PolicySnapshot, EvaluatesToTheLearnersActorMean) {
  PpoLearner learner(Options(BanditParams()));
  std::mt19937_64 rng(3);
  for (int u = 0; u < 3; ++u) learner.Update(BanditBatch(learner, rng, 64));  // a normalizer that is not identity
  Policy policy;
  const Status status = policy.Load(learner.Snapshot());
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_EQ(policy.policy_version(), 3u);
  for (int k = 0; k < 50; ++k) {
    const auto s = RandomState(rng);
    const Eigen::Vector3f expected = learner.ActorMean(FromState(s));
    const Eigen::Vector3f got = policy.Mean(FromState(s));
    EXPECT_LT((got - expected).cwiseAbs().maxCoeff(), 1e-5f) << "state " << s.transpose();
    const Eigen::Vector3d act = policy.Act(s);
    EXPECT_NEAR(act[0], std::clamp(expected[0], -1.0f, 1.0f), 1e-5);
  }
  EXPECT_EQ(policy.action_scale()[2], 0.5f);  // the torque limit: what the feedforward divides by
}

pb::PolicySnapshot Sealed(pb::PolicySnapshot s) {
  s.set_weights_checksum(PolicyChecksum(s));
  return s;
}

TEST(Policy, RejectsSnapshotsWithWrongShapesNonFiniteWeightsOrAnotherFormat) {
  PpoLearner learner(Options(BanditParams()));
  const pb::PolicySnapshot good = learner.Snapshot();
  Policy policy;
  ASSERT_TRUE(policy.Load(good).ok());
  const Eigen::Vector3f before = policy.Mean(Observation::Ones(kPaperObservationSize));

  pb::PolicySnapshot s = good;
  s.mutable_layers(1)->mutable_weight()->RemoveLast();
  Status st = policy.Load(Sealed(s));
  EXPECT_FALSE(st.ok());
  EXPECT_EQ(st.message(), "policy snapshot: layer 1 weight has 8191 values, expected 64 x 128 = 8192");

  s = good;
  s.set_layer_sizes(1, 100);
  st = policy.Load(Sealed(s));
  EXPECT_EQ(st.message(), "policy snapshot: layer 0 is 128 x 7, layer_sizes say 100 x 7");

  s = good;
  s.mutable_layers(0)->set_weight(5, std::numeric_limits<float>::quiet_NaN());
  st = policy.Load(Sealed(s));
  EXPECT_EQ(st.message(), "policy snapshot: layer 0 weight[5] is not finite (nan)");

  s = good;
  s.set_format_version(2);
  st = policy.Load(Sealed(s));
  EXPECT_EQ(st.message(), "policy snapshot: format_version 2, expected 1");

  s = good;
  s.mutable_layers(2)->set_bias(0, 0.25f);  // changed without resealing: corrupted in transit
  st = policy.Load(s);
  EXPECT_NE(st.message().find("weights_checksum"), std::string::npos) << st.message();

  s = good;
  s.set_obs_std(2, 0.0f);
  st = policy.Load(Sealed(s));
  EXPECT_EQ(st.message(), "policy snapshot: obs_std[2] is not > 0");

  s = good;
  s.set_observation_fields(4, "theta");
  st = policy.Load(Sealed(s));
  EXPECT_NE(st.message().find("observation_fields"), std::string::npos) << st.message();

  // A refused snapshot leaves the loaded policy in place.
  EXPECT_EQ(policy.Mean(Observation::Ones(kPaperObservationSize)), before);
}

TEST(Policy, IsInertUntilLoaded) {
  Policy policy;
  EXPECT_FALSE(policy.loaded());
  EXPECT_EQ(policy.Act(Eigen::Matrix<double, 6, 1>::Ones()), Eigen::Vector3d::Zero());
}

TEST(PolicyFile, RoundTripsAndReportsTruncatedOrMissingFiles) {
  PpoLearner learner(Options(BanditParams()));
  const pb::PolicySnapshot snapshot = learner.Snapshot();
  const std::string path = TempPath("policy.pb");
  ASSERT_TRUE(WritePolicy(path, snapshot).ok());
  pb::PolicySnapshot read;
  Status st = ReadPolicy(path, &read);
  ASSERT_TRUE(st.ok()) << st.message();
  EXPECT_EQ(read.SerializeAsString(), snapshot.SerializeAsString());

  std::filesystem::resize_file(path, std::filesystem::file_size(path) / 2);
  st = ReadPolicy(path, &read);
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find(path), std::string::npos) << st.message();

  st = ReadPolicy(TempPath("absent.pb"), &read);
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("cannot open"), std::string::npos) << st.message();
}

std::string ReadBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

void WriteBytes(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

TEST(Checkpoint, RoundTripRestoresEveryParameterCounterAndTheRng) {
  PpoLearner a(Options(BanditParams(), 1));
  std::mt19937_64 rng(5);
  for (int u = 0; u < 2; ++u) a.Update(BanditBatch(a, rng, 128));
  const std::string path = TempPath("learner.ckpt");
  Status status = a.SaveCheckpoint(path);
  ASSERT_TRUE(status.ok()) << status.message();

  PpoLearner b(Options(BanditParams(), 99));  // other seed: other weights and RNG until loaded
  ASSERT_NE(a.actor_parameters(), b.actor_parameters());
  status = b.LoadCheckpoint(path);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_EQ(a.actor_parameters(), b.actor_parameters());
  EXPECT_EQ(a.critic_parameters(), b.critic_parameters());
  EXPECT_EQ(a.log_std(), b.log_std());
  EXPECT_EQ(a.learning_rate(), b.learning_rate());
  EXPECT_EQ(a.clip(), b.clip());
  EXPECT_EQ(a.update_count(), b.update_count());
  EXPECT_EQ(a.episode_count(), b.episode_count());
  EXPECT_EQ(a.policy_version(), b.policy_version());
  EXPECT_EQ(a.Snapshot().SerializeAsString(), b.Snapshot().SerializeAsString());  // normalizer too
  // Saved again, the state is byte-identical: Adam moments, normalizer accumulators and RNG included.
  status = b.SaveCheckpoint(TempPath("again.ckpt"));
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_EQ(ReadBytes(path), ReadBytes(TempPath("again.ckpt")));
  // And both go on identically: the same shuffles and the same steps.
  std::mt19937_64 rng_a(6), rng_b(6);
  a.Update(BanditBatch(a, rng_a, 128));
  b.Update(BanditBatch(b, rng_b, 128));
  EXPECT_EQ(a.actor_parameters(), b.actor_parameters());
  EXPECT_EQ(a.critic_parameters(), b.critic_parameters());
}

TEST(Checkpoint, TruncatedGarbageCorruptOrMissingFilesGiveAClearErrorAndChangeNothing) {
  PpoLearner a(Options(BanditParams()));
  const std::string path = TempPath("learner.ckpt");
  Status status = a.SaveCheckpoint(path);
  ASSERT_TRUE(status.ok()) << status.message();
  const std::string bytes = ReadBytes(path);
  PpoLearner b(Options(BanditParams(), 2));
  const Eigen::VectorXf before = b.actor_parameters();

  WriteBytes(path, bytes.substr(0, bytes.size() / 2));
  status = b.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("checkpoint " + path + ": truncated: the header promises"), std::string::npos)
      << status.message();

  WriteBytes(path, "this is not a checkpoint at all, just some text that is long enough");
  status = b.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("checkpoint " + path + ": not a zerog learner checkpoint"), std::string::npos)
      << status.message();

  std::string flipped = bytes;
  flipped[flipped.size() / 2] ^= 0x5a;
  WriteBytes(path, flipped);
  status = b.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("corrupt: checksum mismatch"), std::string::npos) << status.message();

  status = b.LoadCheckpoint(TempPath("missing.ckpt"));
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("missing.ckpt: cannot open"), std::string::npos) << status.message();
  EXPECT_NE(status.message().find("No such file"), std::string::npos) << status.message();

  EXPECT_EQ(b.actor_parameters(), before);
  EXPECT_EQ(b.update_count(), 0u);
}

// The envelope of learner/ppo_learner.cpp, written by hand: a well-formed file with the wrong contents.
std::string Envelope(const std::string& payload) {
  std::string out = "ZGLEARN1";
  auto put = [&](std::uint64_t v) {
    for (int i = 0; i < 8; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
  };
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (unsigned char c : payload) h = (h ^ c) * 0x100000001b3ull;
  put(payload.size());
  put(h);
  return out + payload;
}

TEST(Checkpoint, MismatchedShapesOrConfigAreRejectedByName) {
  PpoLearner a(Options(BanditParams()));
  const std::string path = TempPath("learner.ckpt");
  Status status = a.SaveCheckpoint(path);
  ASSERT_TRUE(status.ok());
  pb::LearnerCheckpoint c;
  ASSERT_TRUE(c.ParseFromString(ReadBytes(path).substr(24)));

  pb::LearnerCheckpoint bad = c;
  bad.mutable_actor_params()->RemoveLast();
  WriteBytes(path, Envelope(bad.SerializeAsString()));
  status = a.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("actor_params has 9474 values, expected 9475"), std::string::npos)
      << status.message();

  bad = c;
  bad.set_format_version(7);
  WriteBytes(path, Envelope(bad.SerializeAsString()));
  status = a.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("format_version 7, expected 1"), std::string::npos) << status.message();

  bad = c;
  bad.set_config_hash("another-config");
  WriteBytes(path, Envelope(bad.SerializeAsString()));
  status = a.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("config_hash another-config differs"), std::string::npos) << status.message();

  bad = c;
  bad.set_rng_state("not a generator");
  WriteBytes(path, Envelope(bad.SerializeAsString()));
  status = a.LoadCheckpoint(path);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("rng_state"), std::string::npos) << status.message();

  WriteBytes(path, Envelope(c.SerializeAsString()));
  status = a.LoadCheckpoint(path);
  EXPECT_TRUE(status.ok()) << status.message();
}

// Rollout threads that note what each batch is asked for, and stop (return false, as a signal does) at the
// stop_at-th batch.
class NotingSource final : public BatchSource {
 public:
  struct Call {
    std::uint64_t first, version;
    int count;
    bool operator==(const Call&) const = default;
  };
  NotingSource(const pb::ExperimentConfig& config, int stop_at = -1) : threads_(config, 2), stop_at_(stop_at) {}
  std::string Describe() const override { return threads_.Describe(); }
  bool Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
               std::vector<pb::Trajectory>* batch) override {
    if (static_cast<int>(calls.size()) == stop_at_) return false;
    calls.push_back({first, policy.policy_version(), count});
    return threads_.Collect(policy, first, count, batch);
  }
  std::vector<Call> calls;

 private:
  RolloutThreads threads_;
  int stop_at_;
};

pb::ExperimentConfig OverlapConfig(const std::string& dir, std::uint64_t episodes) {
  pb::ExperimentConfig config = LoadConfig(testing::TinyConfig(dir));  // batches of 10 episodes of 5 s
  config.mutable_ppo()->set_total_episodes(episodes);
  config.mutable_ppo()->set_overlap_collection(true);
  return config;
}

// Batch k + 1 is acted by the policy update k starts from (version k - 1), the first two by the initial one; the
// last batch is what is left of the budget, and nothing is collected past it.
TEST(PpoLearner, OverlappedSessionCollectsEachBatchWithThePolicyOneVersionBackWithinTheBudget) {
  const std::string dir = testing::TempDir("overlap_session");
  const pb::ExperimentConfig config = OverlapConfig(dir, 45);
  TrainingSession session(dir + "/run", config, 2);
  NotingSource source(config);
  ASSERT_TRUE(session.Run(source));
  using Call = NotingSource::Call;
  EXPECT_EQ(source.calls, (std::vector<Call>{{0, 0, 10}, {10, 0, 10}, {20, 1, 10}, {30, 2, 10}, {40, 3, 5}}));
  EXPECT_EQ(session.learner().episode_count(), 45u);
  EXPECT_EQ(session.learner().update_count(), 5u);
}

// Stopped while the batch beside update 3 was being collected: the update is recorded, the folder keeps its
// checkpoint and the policy that batch is acted by, and the same session resumed ends as the uninterrupted run.
TEST(PpoLearner, OverlappedSessionStoppedAndResumedIsTheUninterruptedRun) {
  const std::string dir = testing::TempDir("overlap_resume");
  const pb::ExperimentConfig config = OverlapConfig(dir, 50);
  {
    TrainingSession straight(dir + "/straight", config, 2);
    NotingSource source(config);
    ASSERT_TRUE(straight.Run(source));
  }
  {
    TrainingSession stopped(dir + "/run", config, 2);
    NotingSource source(config, 3);
    EXPECT_FALSE(stopped.Run(source));
    EXPECT_EQ(stopped.learner().update_count(), 3u);
  }
  pb::PolicySnapshot behaviour;
  ASSERT_TRUE(ReadPolicy(dir + "/run/behaviour_policy.pb", &behaviour).ok());
  EXPECT_EQ(behaviour.policy_version(), 2u);
  TrainingSession resumed(dir + "/run", config, 2);
  EXPECT_EQ(resumed.learner().update_count(), 3u);
  NotingSource source(config);
  ASSERT_TRUE(resumed.Run(source));
  using Call = NotingSource::Call;
  EXPECT_EQ(source.calls, (std::vector<Call>{{30, 2, 10}, {40, 3, 10}}));
  const std::string a = testing::ReadText(dir + "/run/last_policy.pb");
  const std::string b = testing::ReadText(dir + "/straight/last_policy.pb");
  EXPECT_FALSE(a.empty());
  EXPECT_TRUE(a == b);  // byte for byte
}

}  // namespace
}  // namespace zerog::learner
