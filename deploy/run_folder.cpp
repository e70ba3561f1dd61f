#include "deploy/run_folder.h"

#include <google/protobuf/util/message_differencer.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <stdexcept>

#include "common/calibration.h"
#include "common/config.h"
#include "common/parallel.h"
#include "common/files.h"
#include "common/policy.h"
#include "common/uncertainty.h"
#include "common/args.h"
#include "deploy/cli/plot.h"

namespace zerog::deploy {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr const char* kMetricsHeader =
    "update,episodes,success_rate,mean_return,kl,clip,lr,epochs,policy_loss,value_loss,entropy,"
    "explained_variance,mean_duration_s,steps_per_s,wall_s,eval_success_rate,reward_derivative,reward_action,"
    "reward_attitude_bonus,reward_position_bonus,collect_s,update_s,eval_s";

// Names every field in which two configs differ ("mpc.horizon_steps, reward.scale").
std::string DifferingFields(const pb::ExperimentConfig& a, const pb::ExperimentConfig& b) {
  std::string report;
  google::protobuf::util::MessageDifferencer diff;
  diff.ReportDifferencesToString(&report);
  diff.Compare(a, b);
  // The reporter prints "modified: mpc.horizon_steps: 100 -> 50" lines; keep them as they are.
  std::string fields;
  std::istringstream lines(report);
  for (std::string line; std::getline(lines, line);) fields += (fields.empty() ? "" : "; ") + line;
  return fields;
}

// Rows of an earlier metrics.csv up to `updates`, so that a resumed run continues the same file.
std::vector<std::string> KeptMetrics(const std::string& path, std::uint64_t updates, double* best_eval) {
  std::vector<std::string> rows;
  std::string text, error;
  if (!ReadFile(path, &text, &error)) return rows;
  std::istringstream lines(text);
  std::string line;
  std::getline(lines, line);  // header
  while (std::getline(lines, line)) {
    std::uint64_t update = 0;
    if (std::sscanf(line.c_str(), "%lu", &update) != 1 || update > updates) break;
    rows.push_back(line);
    // eval_success_rate is the 16th column; empty when that update did not evaluate.
    std::istringstream cells(line);
    std::string cell;
    for (int i = 0; i < 16 && std::getline(cells, cell, ','); ++i) {
    }
    if (!cell.empty()) *best_eval = std::max(*best_eval, std::stod(cell));
  }
  return rows;
}

std::string FormatDuration(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%d:%02d", static_cast<int>(s) / 60, static_cast<int>(s) % 60);
  return buf;
}

void WritePolicyOrThrow(const std::string& path, const pb::PolicySnapshot& snapshot) {
  const Status s = WritePolicy(path, snapshot);
  if (!s.ok()) throw std::runtime_error(s.message());
}

// The folder's config, checked against an earlier run's; the learner built for it.
const pb::ExperimentConfig& CheckedConfig(const fs::path& out, const pb::ExperimentConfig& config) {
  fs::create_directories(out);
  const std::string config_path = (out / "config.pbtxt").string();
  if (fs::exists(config_path)) {
    pb::ExperimentConfig previous = LoadConfig(config_path);
    previous.mutable_ppo()->set_total_episodes(config.ppo().total_episodes());
    if (!google::protobuf::util::MessageDifferencer::Equals(previous, config))
      throw cli::UsageError(out.string() + " holds a run with another config; refusing to resume. Differences: " +
                            DifferingFields(previous, config));
  }
  WriteFileOrThrow(config_path, ConfigToText(config));
  return config;
}

// The checkpoint is tied to the config less the episode budget, which a resumed run may raise.
learner::LearnerOptions LearnerOptionsFor(const pb::ExperimentConfig& config, unsigned threads) {
  pb::ExperimentConfig identity = config;
  identity.mutable_ppo()->clear_total_episodes();
  learner::LearnerOptions options = learner::OptionsFromConfig(config, ConfigHash(identity));
  options.threads = std::max(1u, threads);
  return options;
}

}  // namespace

pb::ExperimentConfig RunConfigFromArgs(const cli::Args& args) {
  pb::ExperimentConfig config = LoadConfig(args.Require("config"));
  if (args.Get("episodes")) config.mutable_ppo()->set_total_episodes(args.GetUint("episodes", 0));
  if (args.Get("seed")) config.set_seed(args.GetUint("seed", 0));
  std::string error;
  if (const auto file = args.Get("calibration")) {
    pb::Calibration calibration;
    if (!ReadCalibration(*file, &calibration, &error) || !ApplyCalibration(calibration, &config, &error))
      throw cli::UsageError("--calibration: " + error);
  }
  if (!ValidateConfig(config, &error)) throw cli::UsageError(error);
  return config;
}

RunFolder::RunFolder(const std::string& out, const pb::ExperimentConfig& config, unsigned threads)
    : out_(out), config_(CheckedConfig(out, config)), learner_(LearnerOptionsFor(config_, threads)) {
  const std::string checkpoint_path = (fs::path(out_) / "checkpoint.pb").string();
  std::string error;
  if (fs::exists(checkpoint_path)) {
    if (!learner_.LoadCheckpoint(checkpoint_path, &error)) throw std::runtime_error("cannot resume: " + error);
    std::printf("resuming %s at update %llu, episode %llu\n", out_.c_str(),
                static_cast<unsigned long long>(learner_.update_count()),
                static_cast<unsigned long long>(learner_.episode_count()));
  }
  metrics_ = KeptMetrics((fs::path(out_) / "metrics.csv").string(), learner_.update_count(), &best_eval_);
  for (unsigned t = 0; t < std::max(1u, threads); ++t) evaluators_.emplace_back(config_, kTrainingSeedStream);
  start_ = last_record_ = Clock::now();
}

int RunFolder::NextBatchSize() const {
  return static_cast<int>(std::min<std::uint64_t>(config_.ppo().episodes_per_batch(),
                                                  config_.ppo().total_episodes() - learner_.episode_count()));
}

void RunFolder::Start(const std::string& how) {
  std::printf("training %s: %llu episodes, batches of %u, %s\n", config_.name().c_str(),
              static_cast<unsigned long long>(config_.ppo().total_episodes()), config_.ppo().episodes_per_batch(),
              how.c_str());
  std::fflush(stdout);
  start_ = last_record_ = Clock::now();
}

// Deterministic success rate of the current policy on the fixed evaluation episodes: reached, or with
// ppo.eval_held held to the time limit.
double RunFolder::Evaluate() {
  const pb::PolicySnapshot snapshot = learner_.Snapshot();  // once per evaluation, not per thread
  for (auto& w : evaluators_) {
    const Status loaded = w.SetPolicy(snapshot);
    if (!loaded.ok()) throw std::runtime_error("the learner's policy cannot be evaluated: " + loaded.message());
  }
  const int count = static_cast<int>(config_.ppo().eval_episodes());
  const bool held = config_.ppo().eval_held();
  std::atomic<int> successes{0};
  ParallelFor(count, static_cast<unsigned>(evaluators_.size()), [&](unsigned t, int i) {
    auto cond = SampleConditions(config_, EpisodeSeed(config_.seed(), kEvaluationSeedStream, i), /*training=*/false);
    cond.end_on_success = !held;
    const EpisodeResult r = evaluators_[t].RunTestEpisode(cond, false);
    if (held ? r.held : r.success) ++successes;
  });
  return static_cast<double>(successes) / count;
}

void RunFolder::Record(const learner::UpdateSummary& summary, std::span<const pb::Trajectory> batch) {
  const auto& ppo = config_.ppo();
  const std::uint64_t total = ppo.total_episodes();
  const int count = static_cast<int>(batch.size());
  std::int64_t steps = 0;
  for (const auto& e : batch) steps += e.reward_size();
  episodes_this_session_ += count;
  steps_this_session_ += steps;
  const fs::path out(out_);
  const auto entered = Clock::now();
  const double collect_s =
      std::max(0.0, std::chrono::duration<double>(entered - last_record_).count() - summary.seconds);

  std::string eval_cell;
  if (learner_.update_count() % ppo.eval_every() == 0 || learner_.episode_count() >= total) {
    const double eval = Evaluate();
    char cell[32];
    std::snprintf(cell, sizeof cell, "%.4f", eval);
    eval_cell = cell;
    if (eval >= best_eval_) {
      best_eval_ = eval;
      WritePolicyOrThrow((out / "policy.pb").string(), learner_.Snapshot());
    }
  }

  const double eval_s = std::chrono::duration<double>(Clock::now() - entered).count();
  collect_s_ += collect_s;
  update_s_ += summary.seconds;
  eval_s_ += eval_s;
  const double wall = std::chrono::duration<double>(Clock::now() - start_).count();
  double duration = 0, r_deriv = 0, r_action = 0, r_att = 0, r_pos = 0;
  for (const auto& e : batch) {
    duration += e.duration_s();
    r_deriv += e.reward_terms().derivative_error();
    r_action += e.reward_terms().action_cost();
    r_att += e.reward_terms().attitude_bonus();
    r_pos += e.reward_terms().position_bonus();
  }
  const double n = std::max(count, 1);
  char row[720];
  std::snprintf(row, sizeof row,
                "%llu,%llu,%.4f,%.6g,%.4g,%.4g,%.4g,%d,%.5g,%.5g,%.4g,%.4f,%.2f,%.0f,%.1f,%s,%.5g,%.5g,%.5g,%.5g,"
                "%.3f,%.3f,%.3f",
                static_cast<unsigned long long>(learner_.update_count()),
                static_cast<unsigned long long>(learner_.episode_count()), summary.success_rate, summary.mean_return,
                summary.kl, summary.clip, summary.learning_rate, summary.epochs, summary.policy_loss,
                summary.value_loss, summary.entropy, summary.explained_variance, duration / n,
                steps_this_session_ / std::max(wall, 1e-9), wall, eval_cell.c_str(), r_deriv / n, r_action / n,
                r_att / n, r_pos / n, collect_s, summary.seconds, eval_s);
  metrics_.push_back(row);
  std::string csv = std::string(kMetricsHeader) + "\n";
  for (const auto& m : metrics_) csv += m + "\n";
  WriteFileOrThrow((out / "metrics.csv").string(), csv);

  const bool last = learner_.episode_count() >= total;
  if (learner_.update_count() % ppo.checkpoint_every() == 0 || last) {
    std::string error;
    if (!learner_.SaveCheckpoint((out / "checkpoint.pb").string(), &error)) throw std::runtime_error(error);
  }
  const double eta = wall / std::max<std::uint64_t>(episodes_this_session_, 1) * (total - learner_.episode_count());
  std::printf("update %4llu  episodes %6llu/%llu  success %5.1f%%  return %8.4f  kl %.2e  clip %.3f  lr %.2e  "
              "steps/s %7.0f  eta %s%s%s\n",
              static_cast<unsigned long long>(learner_.update_count()),
              static_cast<unsigned long long>(learner_.episode_count()), static_cast<unsigned long long>(total),
              100 * summary.success_rate, summary.mean_return, summary.kl, summary.clip, summary.learning_rate,
              steps_this_session_ / std::max(wall, 1e-9), FormatDuration(eta).c_str(),
              eval_cell.empty() ? "" : "  eval success ", eval_cell.c_str());
  std::fflush(stdout);
  last_record_ = Clock::now();
}

void RunFolder::Finish() {
  const fs::path out(out_);
  const std::string policy_path = (out / "policy.pb").string();
  WritePolicyOrThrow((out / "last_policy.pb").string(), learner_.Snapshot());
  if (!fs::exists(policy_path)) WritePolicyOrThrow(policy_path, learner_.Snapshot());
  const double wall = std::chrono::duration<double>(Clock::now() - start_).count();
  std::string plot_error;
  const std::string png = (out / "reward.png").string();
  if (!cli::PlotTraining({out.string()}, png, &plot_error))
    std::fprintf(stderr, "zerog train: no plot: %s\n", plot_error.c_str());
  std::printf("done: %llu episodes in %s (%.0f steps/s, %.1f episodes/s), best deterministic success %.1f%%; "
              "policy %s, plot %s\n",
              static_cast<unsigned long long>(learner_.episode_count()), FormatDuration(wall).c_str(),
              steps_this_session_ / std::max(wall, 1e-9), episodes_this_session_ / std::max(wall, 1e-9),
              100 * std::max(best_eval_, 0.0), policy_path.c_str(), png.c_str());
  std::printf("time: collecting %.1f s (%.1f episodes/s), updating %.1f s, evaluating %.1f s\n", collect_s_,
              episodes_this_session_ / std::max(collect_s_, 1e-9), update_s_, eval_s_);
  std::fflush(stdout);
}

}  // namespace zerog::deploy
