// zerog train: the paper's protocol in one process. Rollout threads run episodes with the current policy
// (batches of ppo.episodes_per_batch), the learner updates on each batch, deterministic evaluations keep the
// best policy, and the run folder holds everything needed to resume, plot and deploy.
//
// Run folder: config.pbtxt (resolved config), checkpoint.pb, metrics.csv, policy.pb (best by deterministic
// evaluation), last_policy.pb, reward.png.
#include "deploy/cli/train.h"

#include <google/protobuf/util/message_differencer.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <thread>

#include "common/config.h"
#include "common/files.h"
#include "common/uncertainty.h"
#include "deploy/cli/args.h"
#include "deploy/cli/plot.h"
#include "common/policy.h"
#include "learner/ppo_learner.h"
#include "worker/rollout_worker.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr const char* kMetricsHeader =
    "update,episodes,success_rate,mean_return,kl,clip,lr,epochs,policy_loss,value_loss,entropy,"
    "explained_variance,mean_duration_s,steps_per_s,wall_s,eval_success_rate,reward_derivative,reward_action,"
    "reward_attitude_bonus,reward_position_bonus";

// Test episodes of the deterministic evaluation: a stream of seeds no training episode uses.
constexpr std::uint64_t kEvalWorker = 1u << 20;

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

struct Batch {
  std::vector<pb::Trajectory> episodes;
  std::int64_t steps = 0;
};

// Runs episodes [first, first + count) on `workers` threads, one RolloutWorker each; every episode's result
// depends only on its index, so the batch is the same for any thread count.
Batch Collect(std::vector<worker::RolloutWorker>& workers, std::uint64_t first, int count) {
  Batch batch;
  batch.episodes.resize(count);
  std::atomic<int> next{0};
  auto run = [&](worker::RolloutWorker& w) {
    for (int i = next++; i < count; i = next++) batch.episodes[i] = w.RunTrainingEpisode(first + i);
  };
  std::vector<std::thread> threads;
  for (std::size_t t = 1; t < workers.size(); ++t) threads.emplace_back(run, std::ref(workers[t]));
  run(workers[0]);
  for (auto& t : threads) t.join();
  for (const auto& e : batch.episodes) batch.steps += e.reward_size();
  return batch;
}

// Deterministic success rate of the current policy on the fixed evaluation episodes.
double Evaluate(std::vector<worker::RolloutWorker>& workers, const pb::ExperimentConfig& config) {
  const int count = static_cast<int>(config.ppo().eval_episodes());
  std::atomic<int> next{0}, successes{0};
  auto run = [&](worker::RolloutWorker& w) {
    for (int i = next++; i < count; i = next++) {
      const auto cond = SampleConditions(config, EpisodeSeed(config.seed(), kEvalWorker, i), /*training=*/false);
      if (w.RunTestEpisode(cond, false).success) ++successes;
    }
  };
  std::vector<std::thread> threads;
  for (std::size_t t = 1; t < workers.size(); ++t) threads.emplace_back(run, std::ref(workers[t]));
  run(workers[0]);
  for (auto& t : threads) t.join();
  return static_cast<double>(successes) / count;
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

}  // namespace

int Train(const std::vector<std::string>& argv) {
  const Args args(argv, {"config", "out", "episodes", "seed", "threads"}, {});
  pb::ExperimentConfig config = LoadConfig(args.Require("config"));
  if (args.Get("episodes")) config.mutable_ppo()->set_total_episodes(args.GetUint("episodes", 0));
  if (args.Get("seed")) config.set_seed(args.GetUint("seed", 0));
  std::string error;
  if (!ValidateConfig(config, &error)) throw UsageError(error);
  const unsigned threads = static_cast<unsigned>(
      args.GetUint("threads", std::max(1u, std::thread::hardware_concurrency())));
  if (threads < 1 || threads > 256) throw UsageError("--threads: expected 1..256");

  const fs::path out(args.Require("out"));
  fs::create_directories(out);
  const std::string config_path = (out / "config.pbtxt").string();
  const std::string checkpoint_path = (out / "checkpoint.pb").string();
  const std::string metrics_path = (out / "metrics.csv").string();
  const std::string policy_path = (out / "policy.pb").string();

  // A run folder belongs to one config: resuming with another is refused, naming what differs. The episode
  // budget may grow, so that a finished run can be continued.
  if (fs::exists(config_path)) {
    pb::ExperimentConfig previous = LoadConfig(config_path);
    previous.mutable_ppo()->set_total_episodes(config.ppo().total_episodes());
    if (!google::protobuf::util::MessageDifferencer::Equals(previous, config))
      throw UsageError(out.string() + " holds a run with another config; refusing to resume. Differences: " +
                       DifferingFields(previous, config));
  }
  WriteFileOrThrow(config_path, ConfigToText(config));

  // The checkpoint is tied to the config less the episode budget, which a resumed run may raise.
  pb::ExperimentConfig identity = config;
  identity.mutable_ppo()->clear_total_episodes();
  learner::PpoLearner learner(learner::OptionsFromConfig(config, ConfigHash(identity)));
  if (fs::exists(checkpoint_path)) {
    if (!learner.LoadCheckpoint(checkpoint_path, &error)) throw std::runtime_error("cannot resume: " + error);
    std::printf("resuming %s at update %llu, episode %llu\n", out.c_str(),
                static_cast<unsigned long long>(learner.update_count()),
                static_cast<unsigned long long>(learner.episode_count()));
  }
  double best_eval = -1;
  std::vector<std::string> metrics = KeptMetrics(metrics_path, learner.update_count(), &best_eval);

  std::vector<worker::RolloutWorker> workers;
  for (unsigned t = 0; t < threads; ++t) workers.emplace_back(config, /*worker_index=*/0);

  const auto& ppo = config.ppo();
  const std::uint64_t total = ppo.total_episodes();
  const auto start = Clock::now();
  std::uint64_t episodes_this_session = 0;
  std::int64_t steps_this_session = 0;
  std::printf("training %s: %llu episodes, batches of %u, %u rollout threads\n", config.name().c_str(),
              static_cast<unsigned long long>(total), ppo.episodes_per_batch(), threads);
  std::fflush(stdout);

  while (learner.episode_count() < total) {
    const pb::PolicySnapshot snapshot = learner.Snapshot();
    for (auto& w : workers) {
      const Status s = w.SetPolicy(snapshot);
      if (!s.ok()) throw std::runtime_error("learner produced an invalid policy: " + s.message());
    }
    const int count = static_cast<int>(std::min<std::uint64_t>(ppo.episodes_per_batch(), total - learner.episode_count()));
    const Batch batch = Collect(workers, learner.episode_count(), count);
    const learner::UpdateSummary summary = learner.Update(batch.episodes);
    if (!summary.updated) throw std::runtime_error("update failed: " + summary.message);
    episodes_this_session += count;
    steps_this_session += batch.steps;

    std::string eval_cell;
    if (learner.update_count() % ppo.eval_every() == 0 || learner.episode_count() >= total) {
      for (auto& w : workers) w.SetPolicy(learner.Snapshot());
      const double eval = Evaluate(workers, config);
      char cell[32];
      std::snprintf(cell, sizeof cell, "%.4f", eval);
      eval_cell = cell;
      if (eval >= best_eval) {
        best_eval = eval;
        WritePolicyOrThrow(policy_path, learner.Snapshot());
      }
    }

    const double wall = std::chrono::duration<double>(Clock::now() - start).count();
    double duration = 0, r_deriv = 0, r_action = 0, r_att = 0, r_pos = 0;
    for (const auto& e : batch.episodes) {
      duration += e.duration_s();
      r_deriv += e.reward_terms().derivative_error();
      r_action += e.reward_terms().action_cost();
      r_att += e.reward_terms().attitude_bonus();
      r_pos += e.reward_terms().position_bonus();
    }
    char row[640];
    std::snprintf(row, sizeof row, "%llu,%llu,%.4f,%.6g,%.4g,%.4g,%.4g,%d,%.5g,%.5g,%.4g,%.4f,%.2f,%.0f,%.1f,%s,%.5g,%.5g,%.5g,%.5g",
                  static_cast<unsigned long long>(learner.update_count()),
                  static_cast<unsigned long long>(learner.episode_count()), summary.success_rate, summary.mean_return,
                  summary.kl, summary.clip, summary.learning_rate, summary.epochs, summary.policy_loss,
                  summary.value_loss, summary.entropy, summary.explained_variance, duration / count,
                  steps_this_session / std::max(wall, 1e-9), wall, eval_cell.c_str(), r_deriv / count,
                  r_action / count, r_att / count, r_pos / count);
    metrics.push_back(row);
    std::string csv = std::string(kMetricsHeader) + "\n";
    for (const auto& m : metrics) csv += m + "\n";
    WriteFileOrThrow(metrics_path, csv);

    const bool last = learner.episode_count() >= total;
    if (learner.update_count() % ppo.checkpoint_every() == 0 || last) {
      if (!learner.SaveCheckpoint(checkpoint_path, &error)) throw std::runtime_error(error);
    }
    const double eta = wall / episodes_this_session * (total - learner.episode_count());
    std::printf("update %4llu  episodes %6llu/%llu  success %5.1f%%  return %8.4f  kl %.2e  clip %.3f  lr %.2e  "
                "steps/s %7.0f  eta %s%s%s\n",
                static_cast<unsigned long long>(learner.update_count()),
                static_cast<unsigned long long>(learner.episode_count()), static_cast<unsigned long long>(total),
                100 * summary.success_rate, summary.mean_return, summary.kl, summary.clip, summary.learning_rate,
                steps_this_session / std::max(wall, 1e-9), FormatDuration(eta).c_str(),
                eval_cell.empty() ? "" : "  eval success ", eval_cell.c_str());
    std::fflush(stdout);
  }

  WritePolicyOrThrow((out / "last_policy.pb").string(), learner.Snapshot());
  if (!fs::exists(policy_path)) WritePolicyOrThrow(policy_path, learner.Snapshot());
  const double wall = std::chrono::duration<double>(Clock::now() - start).count();
  std::string plot_error;
  const std::string png = (out / "reward.png").string();
  if (!PlotTraining({out.string()}, png, &plot_error)) std::fprintf(stderr, "zerog train: no plot: %s\n", plot_error.c_str());
  std::printf("done: %llu episodes in %s (%.0f steps/s), best deterministic success %.1f%%; policy %s, plot %s\n",
              static_cast<unsigned long long>(learner.episode_count()), FormatDuration(wall).c_str(),
              steps_this_session / std::max(wall, 1e-9), 100 * std::max(best_eval, 0.0), policy_path.c_str(),
              png.c_str());
  return 0;
}

}  // namespace zerog::cli
