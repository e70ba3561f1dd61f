#include "learner/training_session.h"

#include <google/protobuf/util/message_differencer.h>

#include <algorithm>
#include <atomic>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <future>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string_view>

#include "common/config.h"
#include "common/files.h"
#include "common/gnuplot.h"
#include "common/named_csv.h"
#include "common/parallel.h"
#include "common/policy.h"
#include "common/sysid/calibration.h"
#include "common/uncertainty.h"
#include "learner/actor_critic.h"

namespace zerog::learner {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr const char* kMetricsHeader =
    "update,episodes,success_rate,mean_return,kl,clip,lr,epochs,policy_loss,value_loss,entropy,"
    "explained_variance,mean_duration_s,steps_per_s,wall_s,eval_success_rate,reward_derivative,reward_action,"
    "reward_attitude_bonus,reward_position_bonus,collect_s,update_s,eval_s,samples,update_gflops";
constexpr int kMetricsColumns = 1 + static_cast<int>(std::ranges::count(std::string_view(kMetricsHeader), ','));

// update_gflops: the update's forward and backward passes (samples x epochs x TrainingFlopsPerSample) per second.
double UpdateGflops(const UpdateSummary& s, int observation_size) {
  return static_cast<double>(s.samples) * s.epochs * TrainingFlopsPerSample(observation_size) * 1e-9 /
         std::max(s.seconds, 1e-9);
}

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

// metrics.csv read back, by a resumed run and by the training plot.
struct MetricsRow {
  std::string text;  // as written
  std::uint64_t update = 0;
  double episodes = 0, success_rate = 0;
  std::optional<double> mean_return, eval_success_rate;  // empty (no evaluation that update) or not finite: none
};

std::optional<double> FiniteCell(const std::string* cell) {
  double v = 0;
  if (!cell || cell->empty()) return std::nullopt;
  const auto [end, ec] = std::from_chars(cell->data(), cell->data() + cell->size(), v);
  if (ec != std::errc() || end != cell->data() + cell->size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

// The rows up to the first that is not one (a last line cut short by a crash), or why the file is no metrics.csv.
Status ReadMetrics(const std::string& path, std::vector<MetricsRow>* rows) {
  std::string text;
  if (Status s = ReadFile(path, &text); !s.ok()) return s;
  std::optional<NamedCsv> csv;
  if (Status s = NamedCsv::Open(std::move(text), path, {"update", "episodes", "success_rate"},
                                "update, episodes, success_rate, mean_return, ... (the metrics.csv zerog train writes)",
                                &csv);
      !s.ok())
    return s;
  rows->clear();
  std::vector<double> v;
  for (bool got_row = false; csv->Next(&v, &got_row).ok() && got_row;) {
    MetricsRow row;
    row.text = std::string(csv->Row());
    row.update = static_cast<std::uint64_t>(v[0]);
    row.episodes = v[1];
    row.success_rate = v[2];
    row.mean_return = FiniteCell(csv->CellNamed("mean_return"));
    row.eval_success_rate = FiniteCell(csv->CellNamed("eval_success_rate"));
    rows->push_back(std::move(row));
  }
  return Status::Ok();
}

// Rows of an earlier metrics.csv up to `updates`, so that a resumed run continues the same file.
std::vector<std::string> KeptMetrics(const std::string& path, std::uint64_t updates, double* best_eval) {
  std::vector<MetricsRow> rows;
  std::vector<std::string> kept;
  if (!ReadMetrics(path, &rows).ok()) return kept;
  for (const MetricsRow& row : rows) {
    if (row.update > updates) break;
    // A row written before the header grew gets empty cells for the columns it lacks.
    const int cells = 1 + static_cast<int>(std::count(row.text.begin(), row.text.end(), ','));
    kept.push_back(row.text + std::string(std::max(0, kMetricsColumns - cells), ','));
    if (row.eval_success_rate) *best_eval = std::max(*best_eval, *row.eval_success_rate);
  }
  return kept;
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
LearnerOptions LearnerOptionsFor(const pb::ExperimentConfig& config, unsigned threads) {
  pb::ExperimentConfig identity = config;
  identity.mutable_ppo()->clear_total_episodes();
  LearnerOptions options = OptionsFromConfig(config, ConfigHash(identity));
  options.threads = std::max(1u, threads);
  return options;
}

struct Curve {
  std::string label;
  std::vector<std::pair<double, double>> points;  // episodes, mean return
  std::vector<std::pair<double, double>> success;  // episodes, training success rate
  double low = 0, high = 0;                         // lowest and highest mean return of the run
};

Status ReadCurve(const std::string& dir, Curve* curve) {
  std::vector<MetricsRow> rows;
  if (Status s = ReadMetrics((fs::path(dir) / "metrics.csv").string(), &rows); !s.ok()) return s;
  for (const MetricsRow& row : rows) {
    if (!row.mean_return) continue;
    const double ret = *row.mean_return;
    curve->points.emplace_back(row.episodes, ret);
    curve->success.emplace_back(row.episodes, 100 * row.success_rate);
    curve->low = curve->points.size() == 1 ? ret : std::min(curve->low, ret);
    curve->high = curve->points.size() == 1 ? ret : std::max(curve->high, ret);
  }
  if (curve->points.empty()) return Status::Error(dir + "/metrics.csv: no rows with a mean return");
  curve->label = fs::path(dir).filename().string();
  try {
    curve->label = LoadConfig((fs::path(dir) / "config.pbtxt").string()).name();
  } catch (const ConfigError&) {
    // keep the folder name
  }
  return Status::Ok();
}

}  // namespace

Status PlotTraining(const std::vector<std::string>& run_dirs, const std::string& png) {
  std::vector<Curve> curves(run_dirs.size());
  for (std::size_t i = 0; i < run_dirs.size(); ++i)
    if (Status s = ReadCurve(run_dirs[i], &curves[i]); !s.ok()) return s;
  // Runs with different rewards (PPO-MPC, PPO-only) have returns on different scales, so each curve is
  // normalized to its own range (0 = worst batch, 1 = best); the success rate below is the yardstick they share.
  std::ostringstream gp;
  gp << "set terminal pngcairo size 1000,800 font ',11'\n"
     << "set output '" << png << "'\n"
     << "set multiplot layout 2,1 title 'Training (paper Fig. 3)'\n"
     << "set grid\nset key bottom right\nset xlabel 'episodes'\n"
     << "set ylabel 'normalized mean return (0 worst, 1 best batch)'\n";
  const auto series = [&](auto member, const char* ylabel) {
    if (ylabel) gp << "set ylabel '" << ylabel << "'\n";
    gp << "plot ";
    for (std::size_t i = 0; i < curves.size(); ++i)
      gp << (i ? ", " : "") << "'-' using 1:2 with lines lw 2 title '" << curves[i].label << "'";
    gp << "\n";
    for (const auto& c : curves) {
      const bool normalize = member == &Curve::points && c.high > c.low;
      for (const auto& [e, v] : c.*member) gp << e << " " << (normalize ? (v - c.low) / (c.high - c.low) : v) << "\n";
      gp << "e\n";
    }
  };
  series(&Curve::points, nullptr);
  gp << "set yrange [0:100]\n";
  series(&Curve::success, "training success rate (%)");
  gp << "unset multiplot\n";
  return RunGnuplot(gp.str());
}

pb::ExperimentConfig RunConfigFromArgs(const cli::Args& args) {
  pb::ExperimentConfig config = LoadConfig(args.Require("config"));
  if (args.Get("episodes")) config.mutable_ppo()->set_total_episodes(args.GetUint("episodes", 0));
  if (args.Get("seed")) config.set_seed(args.GetUint("seed", 0));
  if (const auto file = args.Get("calibration")) {
    pb::Calibration calibration;
    Status applied = ReadCalibration(*file, &calibration);
    if (applied.ok()) applied = ApplyCalibration(calibration, &config);
    if (!applied.ok()) throw cli::UsageError("--calibration: " + applied.message());
  }
  if (const Status s = ValidateConfig(config); !s.ok()) throw cli::UsageError(s.message());
  return config;
}

TrainingSession::TrainingSession(const std::string& out, const pb::ExperimentConfig& config, unsigned threads)
    : out_(out), config_(CheckedConfig(out, config)), learner_(LearnerOptionsFor(config_, threads)) {
  const std::string checkpoint_path = (fs::path(out_) / "checkpoint.pb").string();
  if (fs::exists(checkpoint_path)) {
    if (const Status s = learner_.LoadCheckpoint(checkpoint_path); !s.ok())
      throw std::runtime_error("cannot resume: " + s.message());
    std::printf("resuming %s at update %llu, episode %llu\n", out_.c_str(),
                static_cast<unsigned long long>(learner_.update_count()),
                static_cast<unsigned long long>(learner_.episode_count()));
  }
  metrics_ = KeptMetrics((fs::path(out_) / "metrics.csv").string(), learner_.update_count(), &best_eval_);
  for (unsigned t = 0; t < std::max(1u, threads); ++t) evaluators_.emplace_back(config_, kTrainingSeedStream);
  policy_ = learner_.Snapshot();
  // Overlapped collection: the batch after the checkpoint was acted by the policy one version older, which the
  // folder keeps beside the checkpoint. Without it (or an older one) the first batch is acted by the current one.
  const std::string behaviour_path = (fs::path(out_) / "behaviour_policy.pb").string();
  if (config_.ppo().overlap_collection() && learner_.update_count() > 0 && fs::exists(behaviour_path)) {
    pb::PolicySnapshot saved;
    if (ReadPolicy(behaviour_path, &saved).ok() && saved.policy_version() + 1 == learner_.policy_version() &&
        saved.config_hash() == policy_.config_hash()) {
      behaviour_ = std::move(saved);
      resumed_behaviour_ = true;
    } else {
      std::printf("%s is not the policy the batch after the checkpoint was acted by (the run ended there, or stopped "
                  "between the two files): the first batch is acted by the checkpoint's policy\n",
                  behaviour_path.c_str());
    }
  }
  start_ = last_record_ = Clock::now();
}

int TrainingSession::NextBatchSize() const {
  return static_cast<int>(std::min<std::uint64_t>(config_.ppo().episodes_per_batch(),
                                                  config_.ppo().total_episodes() - learner_.episode_count()));
}

void TrainingSession::Start(const std::string& how) {
  std::printf("training %s: %llu episodes, batches of %u, %s\n", config_.name().c_str(),
              static_cast<unsigned long long>(config_.ppo().total_episodes()), config_.ppo().episodes_per_batch(),
              how.c_str());
  std::fflush(stdout);
  start_ = last_record_ = Clock::now();
}

// Deterministic success rate of the current policy on the fixed evaluation episodes: reached, or with
// ppo.eval_held held to the time limit.
double TrainingSession::Evaluate() {
  for (auto& w : evaluators_) {
    const Status loaded = w.SetPolicy(policy_);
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

void TrainingSession::Record(const UpdateSummary& summary, std::span<const pb::Trajectory> batch) {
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
  policy_ = learner_.Snapshot();  // the new version, once: for evaluation, the files and the next batch

  std::string eval_cell;
  if (learner_.update_count() % ppo.eval_every() == 0 || learner_.episode_count() >= total) {
    const double eval = Evaluate();
    char cell[32];
    std::snprintf(cell, sizeof cell, "%.4f", eval);
    eval_cell = cell;
    if (eval >= best_eval_) {
      best_eval_ = eval;
      WritePolicyOrThrow((out / "policy.pb").string(), policy_);
    }
  }

  const double eval_s = std::chrono::duration<double>(Clock::now() - entered).count();
  collect_s_ += collect_s;
  update_s_ += summary.seconds;
  const double update_gflops = UpdateGflops(summary, ObservationSize(Resolved(config_.observation())));
  update_gflop_ += update_gflops * summary.seconds;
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
                "%.3f,%.3f,%.3f,%lld,%.1f",
                static_cast<unsigned long long>(learner_.update_count()),
                static_cast<unsigned long long>(learner_.episode_count()), summary.success_rate, summary.mean_return,
                summary.kl, summary.clip, summary.learning_rate, summary.epochs, summary.policy_loss,
                summary.value_loss, summary.entropy, summary.explained_variance, duration / n,
                steps_this_session_ / std::max(wall, 1e-9), wall, eval_cell.c_str(), r_deriv / n, r_action / n,
                r_att / n, r_pos / n, collect_s, summary.seconds, eval_s, static_cast<long long>(summary.samples),
                update_gflops);
  metrics_.push_back(row);
  std::string csv = std::string(kMetricsHeader) + "\n";
  for (const auto& m : metrics_) csv += m + "\n";
  WriteFileOrThrow((out / "metrics.csv").string(), csv);

  const bool last = learner_.episode_count() >= total;
  if (learner_.update_count() % ppo.checkpoint_every() == 0 || last) {
    // First the policy the batch being collected is acted by, then the checkpoint it belongs to (both atomic).
    if (collecting_) WritePolicyOrThrow((out / "behaviour_policy.pb").string(), behaviour_);
    if (const Status s = learner_.SaveCheckpoint((out / "checkpoint.pb").string()); !s.ok())
      throw std::runtime_error(s.message());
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

bool TrainingSession::Run(BatchSource& source) {
  if (config_.ppo().overlap_collection()) return RunOverlapped(source);
  Start(source.Describe());
  std::vector<pb::Trajectory> batch;  // reused: its messages keep their capacity from batch to batch
  while (!done()) {
    if (!source.Collect(policy_, learner_.episode_count(), NextBatchSize(), &batch)) return false;
    const UpdateSummary summary = learner_.Update(batch);
    if (!summary.updated) throw std::runtime_error("update failed: " + summary.message);
    Record(summary, batch);
  }
  Finish();
  return true;
}

bool TrainingSession::RunOverlapped(BatchSource& source) {
  Start(source.Describe() + ", the next batch collected during each update");
  const std::uint64_t total = config_.ppo().total_episodes();
  // Two batches: the collecting thread fills `next` while the update reads `batch`; their messages keep their
  // capacity from batch to batch.
  std::vector<pb::Trajectory> batch, next;
  std::uint64_t first = 0;  // batch's first episode index
  bool have_batch = false;  // batch holds the batch collected beside the last update
  while (!done()) {
    if (!have_batch) {  // the session's first batch (or one after rejected episodes left the budget short)
      first = learner_.episode_count();
      if (!resumed_behaviour_) behaviour_ = policy_;
      resumed_behaviour_ = false;
      if (!source.Collect(behaviour_, first, NextBatchSize(), &batch)) return false;
    }
    // The next batch follows this one's episodes and stays within the budget, acted by the current policy.
    const std::uint64_t next_first = first + batch.size();
    std::future<bool> collected;
    if (next_first < total) {
      behaviour_ = policy_;
      const int count =
          static_cast<int>(std::min<std::uint64_t>(config_.ppo().episodes_per_batch(), total - next_first));
      // The thread reads only behaviour_ (not replaced until it is joined) and writes only `next`; the source's
      // workers (or socket) are used by nothing else meanwhile. The future's destructor joins it on an exception.
      collected = std::async(std::launch::async, [&source, this, next_first, count, &next] {
        return source.Collect(behaviour_, next_first, count, &next);
      });
      collecting_ = true;
    }
    const UpdateSummary summary = learner_.Update(batch);
    if (!summary.updated) throw std::runtime_error("update failed: " + summary.message);
    Record(summary, batch);
    collecting_ = false;
    have_batch = collected.valid();
    if (!have_batch) continue;
    if (!collected.get()) return false;  // stopped; Record kept the folder's checkpoint
    std::swap(batch, next);
    first = next_first;
  }
  Finish();
  return true;
}

void TrainingSession::Finish() {
  const fs::path out(out_);
  const std::string policy_path = (out / "policy.pb").string();
  WritePolicyOrThrow((out / "last_policy.pb").string(), policy_);
  if (!fs::exists(policy_path)) WritePolicyOrThrow(policy_path, policy_);
  const double wall = std::chrono::duration<double>(Clock::now() - start_).count();
  const std::string png = (out / "reward.png").string();
  if (const Status plotted = PlotTraining({out.string()}, png); !plotted.ok())
    std::fprintf(stderr, "zerog train: no plot: %s\n", plotted.message().c_str());
  std::printf("done: %llu episodes in %s (%.0f steps/s, %.1f episodes/s), best deterministic success %.1f%%; "
              "policy %s, plot %s\n",
              static_cast<unsigned long long>(learner_.episode_count()), FormatDuration(wall).c_str(),
              steps_this_session_ / std::max(wall, 1e-9), episodes_this_session_ / std::max(wall, 1e-9),
              100 * std::max(best_eval_, 0.0), policy_path.c_str(), png.c_str());
  const double gflops = update_gflop_ / std::max(update_s_, 1e-9);
  if (config_.ppo().overlap_collection())
    std::printf("time: waiting for collection %.1f s (beyond the updates it overlapped), updating %.1f s (%.0f "
                "GFLOP/s in its passes), evaluating %.1f s\n",
                collect_s_, update_s_, gflops, eval_s_);
  else
    std::printf("time: collecting %.1f s (%.1f episodes/s), updating %.1f s (%.0f GFLOP/s in its passes), "
                "evaluating %.1f s\n",
                collect_s_, episodes_this_session_ / std::max(collect_s_, 1e-9), update_s_, gflops, eval_s_);
  std::fflush(stdout);
}

}  // namespace zerog::learner
