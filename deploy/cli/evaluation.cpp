#include "deploy/cli/evaluation.h"

#include <algorithm>
#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "common/config.h"
#include "common/parallel.h"
#include "common/args.h"

namespace zerog::cli {

Controller Contender::Make(std::shared_ptr<Policy>& holder) const {
  if (kind != Kind::kPolicy) return MpcController(config);
  holder = std::make_shared<Policy>();
  const Status loaded = holder->Load(snapshot);  // PolicyContender checked the snapshot; this only confirms it
  if (!loaded.ok()) throw std::runtime_error("policy: " + loaded.message());
  return PolicyController(*holder);
}

Contender PolicyContender(const pb::PolicySnapshot& snapshot, const pb::ExperimentConfig& fallback,
                          const std::optional<pb::ExperimentConfig>& episodes) {
  Contender c;
  c.kind = Contender::Kind::kPolicy;
  c.name = "policy";
  c.snapshot = snapshot;
  c.config = snapshot.has_training_config() ? snapshot.training_config() : fallback;
  if (episodes) {
    *c.config.mutable_uncertainty() = episodes->uncertainty();
    *c.config.mutable_success() = episodes->success();
  }
  if (Resolved(c.config.observation()) != SnapshotObservationKind(snapshot))
    throw UsageError("the policy observes " + std::to_string(snapshot.observation_fields_size()) +
                     " fields, but its config's observation is " + pb::ObservationKind_Name(c.config.observation()));
  if (const Status s = ValidateConfig(c.config); !s.ok()) throw UsageError("the policy's config: " + s.message());
  return c;
}

Contender MpcContender(const pb::ExperimentConfig& config, bool offset_free) {
  Contender c;
  c.kind = offset_free ? Contender::Kind::kOffsetFreeMpc : Contender::Kind::kMpc;
  c.name = offset_free ? "offset-free-mpc" : "mpc";
  c.config = config;
  if (offset_free && !config.estimator().enabled())
    throw UsageError("--controller offset-free-mpc plans with the disturbance estimator's output: the config (" +
                     config.name() + ") needs estimator { enabled: true ... }");
  c.config.mutable_mpc()->set_offset_free(offset_free);
  return c;
}

namespace {

// What each episode was and how it went: which ones fail, and under what.
std::string EpisodeTable(const std::vector<EpisodeConditions>& conds, const std::vector<EpisodeResult>& results,
                         const pb::ExperimentConfig& config) {
  std::ostringstream out;
  out << "episode,tilt_deg,tilt_dir_deg,mass_scale,inertia_scale,weakest_nozzle,weakest_scale,failed_nozzle,pushes,"
         "last_push_s,start_distance_m,reached,held,reach_time_s,reach_speed_mps,exit_time_s,final_position_error_m,"
         "final_attitude_error_deg,steady_offset_m,nozzle_seconds,found_nozzle,found_time_s\n";
  for (std::size_t i = 0; i < results.size(); ++i) {
    const EpisodeConditions& c = conds[i];
    const EpisodeResult& r = results[i];
    const auto weakest = std::min_element(c.truth.force_scale.begin(), c.truth.force_scale.end());
    const Eigen::Vector2d a = c.truth.tilt_accel_mps2;
    char row[512];
    std::snprintf(row, sizeof row,
                  "%zu,%.4f,%.1f,%.4f,%.4f,%d,%.4f,%d,%zu,%.1f,%.4f,%d,%d,%.1f,%.4f,%.1f,%.5f,%.3f,%.5f,%.3f,%d,%.1f\n", i,
                  RadToDeg(std::asin(std::min(1.0, a.norm() / kGravityMps2))), RadToDeg(std::atan2(a.y(), a.x())),
                  c.truth.mass_kg / config.platform().mass_kg(), c.truth.inertia_kgm2 / config.platform().inertia_kgm2(),
                  static_cast<int>(weakest - c.truth.force_scale.begin()), *weakest, c.truth.failed_nozzle,
                  c.pushes.size(), c.pushes.empty() ? -1.0 : c.pushes.back().time_s, c.initial.head<2>().norm(),
                  r.reached, r.held, r.reach_time_s, r.reach_speed_mps, r.exit_time_s, r.final_position_error_m,
                  r.final_attitude_error_deg, r.late_mean_position_error_m, r.nozzle_seconds, r.found_nozzle,
                  r.found_time_s);
    out << row;
  }
  return out.str();
}

}  // namespace

EpisodeStats RunEpisodes(const Contender& contender, int count, std::uint64_t seed,
                         const std::function<void(int, EpisodeConditions&)>& edit, std::string* table) {
  std::vector<EpisodeResult> results(count);
  std::vector<EpisodeConditions> conds(table ? count : 0);
  const unsigned threads = std::max(1u, std::min<unsigned>(count, std::thread::hardware_concurrency()));
  std::vector<EpisodeRunner> runners;
  std::vector<std::shared_ptr<Policy>> holders(threads);
  std::vector<Controller> controllers;
  for (unsigned t = 0; t < threads; ++t) {
    runners.emplace_back(contender.config);
    controllers.push_back(contender.Make(holders[t]));
  }
  ParallelFor(count, threads, [&](unsigned t, int i) {
    EpisodeConditions cond = SampleConditions(contender.config, EpisodeSeed(seed, kTestSeedStream, i), false);
    cond.end_on_success = false;  // to the time limit: holding is part of the verdict
    if (edit) edit(i, cond);
    results[i] = runners[t].Run(cond, controllers[t], false);
    if (table) conds[i] = std::move(cond);
  });
  if (table) *table = EpisodeTable(conds, results, contender.config);

  EpisodeStats s;
  s.episodes = count;
  std::vector<double> times;
  for (const auto& r : results) {
    s.reached += r.reached;
    s.held += r.held;
    if (r.reached) times.push_back(r.reach_time_s);
    s.worst_final_position_error_m = std::max(s.worst_final_position_error_m, r.final_position_error_m);
    s.worst_final_attitude_error_deg = std::max(s.worst_final_attitude_error_deg, r.final_attitude_error_deg);
    s.mean_final_position_error_m += r.final_position_error_m / count;
    s.mean_nozzle_seconds += r.nozzle_seconds / count;
    s.mean_steady_offset_m += r.late_mean_position_error_m / count;
  }
  std::sort(times.begin(), times.end());
  if (!times.empty()) {
    s.mean_reach_time_s = 0;
    for (double t : times) s.mean_reach_time_s += t / times.size();
    s.p95_reach_time_s = times[std::min(times.size() - 1, times.size() * 95 / 100)];
  }
  return s;
}

HoldStats HoldStatistics(const EpisodeResult& r) {
  HoldStats h;
  h.nozzle_seconds = r.nozzle_seconds;
  const std::size_t from = r.steps.size() / 2;
  double sum = 0;
  std::size_t n = 0;
  auto add = [&](const State& s) {
    const double e = s.head<2>().norm();
    sum += e;
    ++n;
    h.steady_max_position_error_m = std::max(h.steady_max_position_error_m, e);
    h.steady_max_attitude_error_deg = std::max(h.steady_max_attitude_error_deg, RadToDeg(std::abs(WrapAngle(s[kTheta]))));
  };
  for (std::size_t k = from + 1; k < r.steps.size(); ++k) add(r.steps[k].state);
  add(r.final_state);
  h.steady_mean_position_error_m = sum / n;
  return h;
}

}  // namespace zerog::cli
