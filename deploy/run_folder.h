// A training run's folder, shared by `zerog train` (rollout threads in one process) and zerog-learner
// (rollout workers as processes): it owns the PpoLearner, resumes it from the folder's checkpoint, and after
// every update evaluates, keeps the best policy, appends to metrics.csv, checkpoints and prints progress.
//
// Files: config.pbtxt (resolved config), checkpoint.pb, metrics.csv, policy.pb (best by deterministic
// evaluation), last_policy.pb, reward.png. A folder belongs to one config: opening it with another throws
// cli::UsageError naming the differing fields; only ppo.total_episodes may change (a run can be continued).
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "common/args.h"
#include "experiment.pb.h"
#include "learner/ppo_learner.h"
#include "trajectory.pb.h"
#include "worker/rollout_worker.h"

namespace zerog::deploy {

// The options every training command takes for its config, as a set to add to its Args.
inline const std::set<std::string> kRunConfigOptionNames = {"config", "episodes", "seed", "calibration"};

// The run's config from those options: --config FILE, then --episodes N and --seed S over it, then
// --calibration FILE (a zerog sysid calibration, common/calibration.h) applied; validated. The calibrated
// config is the run's config: the run folder stores it, so a resume must bring the same file. Throws
// cli::UsageError naming what is wrong.
pb::ExperimentConfig RunConfigFromArgs(const cli::Args& args);

class RunFolder {
 public:
  // Creates `out`, checks and writes config.pbtxt, resumes from checkpoint.pb (printing "resuming ...").
  // threads: for the PPO update's passes and the deterministic evaluation (results do not depend on it).
  RunFolder(const std::string& out, const pb::ExperimentConfig& config, unsigned threads);

  learner::PpoLearner& learner() { return learner_; }
  const pb::ExperimentConfig& config() const { return config_; }
  bool done() const { return learner_.episode_count() >= config_.ppo().total_episodes(); }
  // Episodes of the next batch: episodes_per_batch, or what is left of the budget.
  int NextBatchSize() const;

  // Prints the "training ..." line; `how` says what collects the episodes ("4 rollout threads").
  void Start(const std::string& how);
  // After learner().Update(batch): evaluation when due (policy.pb when best), a metrics.csv row, the
  // checkpoint when due, the progress line. Throws std::runtime_error when a file cannot be written.
  void Record(const learner::UpdateSummary& summary, std::span<const pb::Trajectory> batch);
  // last_policy.pb, policy.pb when there is none yet, reward.png, the closing line and where the time went
  // (collecting, updating, evaluating; the collection rate is what more workers raise).
  void Finish();

 private:
  double Evaluate();

  std::string out_;
  pb::ExperimentConfig config_;
  learner::PpoLearner learner_;
  std::vector<worker::RolloutWorker> evaluators_;
  std::vector<std::string> metrics_;
  double best_eval_ = -1;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_record_;  // the end of Start or of the last Record
  // Where this session's wall time went: collecting episodes, updating, evaluating.
  double collect_s_ = 0, update_s_ = 0, eval_s_ = 0;
  std::uint64_t episodes_this_session_ = 0;
  std::int64_t steps_this_session_ = 0;
};

}  // namespace zerog::deploy
