// A training session: the PpoLearner, its run folder and the one training loop, shared by `zerog train` (rollout
// threads in one process) and zerog-learner (rollout workers as processes). It resumes the learner from the
// folder's checkpoint, and after every update evaluates, keeps the best policy, appends to metrics.csv,
// checkpoints and prints progress.
//
// Files: config.pbtxt (resolved config), checkpoint.pb, metrics.csv, policy.pb (best by deterministic
// evaluation), last_policy.pb, reward.png; with ppo.overlap_collection also behaviour_policy.pb (written before
// each checkpoint: the policy the batch after it is acted by, so that a resumed run is the uninterrupted one).
// A folder belongs to one config: opening it with another throws cli::UsageError naming the differing fields;
// only ppo.total_episodes may change (a run can be continued).
#pragma once

#include <chrono>
#include <cstdint>
#include <set>
#include <span>
#include <string>
#include <vector>

#include "common/args.h"
#include "common/status.h"
#include "experiment.pb.h"
#include "learner/batch_source.h"
#include "learner/ppo_learner.h"
#include "policy.pb.h"
#include "trajectory.pb.h"
#include "worker/rollout_worker.h"

namespace zerog::learner {

// The options every training command takes for its config, as a set to add to its Args.
inline const std::set<std::string> kRunConfigOptionNames = {"config", "episodes", "seed", "calibration"};

// The run's config from those options: --config FILE, then --episodes N and --seed S over it, then
// --calibration FILE (a zerog sysid calibration, common/sysid/calibration.h) applied; validated. The calibrated
// config is the run's config: the run folder stores it, so a resume must bring the same file. Throws
// cli::UsageError naming what is wrong.
pb::ExperimentConfig RunConfigFromArgs(const cli::Args& args);

// Fig. 3 of the paper: each batch's mean return, normalized to the run's own range, against episodes, and
// below it the training success rate, one line per run folder (their metrics.csv).
Status PlotTraining(const std::vector<std::string>& run_dirs, const std::string& png);

class TrainingSession {
 public:
  // Creates `out`, checks and writes config.pbtxt, resumes from checkpoint.pb (printing "resuming ...").
  // threads: for the PPO update's passes and the deterministic evaluation (results do not depend on it).
  TrainingSession(const std::string& out, const pb::ExperimentConfig& config, unsigned threads);

  const pb::ExperimentConfig& config() const { return config_; }
  const PpoLearner& learner() const { return learner_; }
  // The current policy, built once per policy version: what the next batch is collected with.
  const pb::PolicySnapshot& policy() const { return policy_; }

  // The loop: collect a batch from `source` with the current policy, update, record; until the episode budget is
  // spent (then last_policy.pb, reward.png and the closing lines) or the source stops (false; the folder keeps
  // its last checkpoint). Throws std::runtime_error when an update fails or a file cannot be written.
  //
  // With ppo.overlap_collection the source collects the next batch, with a copy of the current policy, on its
  // own thread while the update on this batch and its record (evaluation, files) run; the loop joins it before
  // the next update. So batch k + 1 is acted by the policy batch k's update starts from (a lag of one version;
  // the first batch of a session is collected alone). Every episode depends only on its index and the policy
  // that acted it, so the run does not depend on timing. metrics.csv's collect_s is then the time the loop
  // waited for the batch beyond the update and the record (0 when collection kept up), not the collection's
  // own time. A stop during the overlapped collection still records the update that ran beside it.
  bool Run(BatchSource& source);

 private:
  bool done() const { return learner_.episode_count() >= config_.ppo().total_episodes(); }
  int NextBatchSize() const;  // episodes_per_batch, or what is left of the budget
  void Start(const std::string& how);
  void Record(const UpdateSummary& summary, std::span<const pb::Trajectory> batch);
  bool RunOverlapped(BatchSource& source);
  void Finish();
  double Evaluate();

  std::string out_;
  pb::ExperimentConfig config_;
  PpoLearner learner_;
  pb::PolicySnapshot policy_;
  // ppo.overlap_collection: the policy the batch being collected beside the update is acted by (the collecting
  // thread's copy; only replaced while no collection runs), and on a resume the one behaviour_policy.pb held.
  pb::PolicySnapshot behaviour_;
  bool collecting_ = false;        // a collection with behaviour_ runs beside the update being recorded
  bool resumed_behaviour_ = false;  // behaviour_ came from behaviour_policy.pb: the first batch's policy
  std::vector<worker::RolloutWorker> evaluators_;
  std::vector<std::string> metrics_;
  double best_eval_ = -1;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_record_;  // the end of Start or of the last Record
  // Where this session's wall time went: collecting episodes, updating, evaluating.
  double collect_s_ = 0, update_s_ = 0, eval_s_ = 0;
  double update_gflop_ = 0;  // the update's passes (metrics.csv's update_gflops x update_s, summed)
  std::uint64_t episodes_this_session_ = 0;
  std::int64_t steps_this_session_ = 0;
};

}  // namespace zerog::learner
