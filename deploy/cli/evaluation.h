// Controllers under test and what `zerog eval` and `zerog robustness` measure of them: held and reached success
// over randomized episodes, and station keeping.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "common/episode.h"
#include "common/policy.h"
#include "common/uncertainty.h"
#include "experiment.pb.h"
#include "policy.pb.h"

namespace zerog::cli {

// A controller and the config its whole stack runs under (sensing, estimator, observation, MPC).
struct Contender {
  enum class Kind { kPolicy, kMpc, kOffsetFreeMpc };
  Kind kind = Kind::kPolicy;
  std::string name;  // "policy", "mpc", "offset-free-mpc"
  pb::PolicySnapshot snapshot;
  pb::ExperimentConfig config;

  // One per thread: a Policy is not thread-safe. `holder` keeps the policy alive.
  Controller Make(std::shared_ptr<Policy>& holder) const;
};

// The policy as trained: its snapshot's training_config (else `fallback`, the run folder's config), with the
// uncertainty and success criteria of `episodes` when given, so that every contender meets the same episodes.
Contender PolicyContender(const pb::PolicySnapshot& snapshot, const pb::ExperimentConfig& fallback,
                          const std::optional<pb::ExperimentConfig>& episodes);
// The paper's MPC, or the offset-free one (which needs config.estimator), on `config`. Throws UsageError.
Contender MpcContender(const pb::ExperimentConfig& config, bool offset_free);

struct EpisodeStats {
  int episodes = 0, reached = 0, held = 0;
  double mean_reach_time_s = -1, p95_reach_time_s = -1;
  double mean_final_position_error_m = 0, worst_final_position_error_m = 0, worst_final_attitude_error_deg = 0;
  double mean_nozzle_seconds = 0;
  double mean_steady_offset_m = 0;  // the episodes' mean position error over their second half
  double success_rate() const { return episodes ? static_cast<double>(reached) / episodes : 0; }
  double held_success_rate() const { return episodes ? static_cast<double>(held) / episodes : 0; }
};

// `count` test episodes drawn from the contender's config (seeds from `seed`), each run to its time limit so
// that holding is seen; `edit` may change episode i's conditions (a measured or a fixed platform).
// With `table`, one CSV row per episode goes there (EpisodeTable's columns).
EpisodeStats RunEpisodes(const Contender& contender, int count, std::uint64_t seed,
                         const std::function<void(int, EpisodeConditions&)>& edit = {}, std::string* table = nullptr);

struct HoldStats {
  double steady_mean_position_error_m = 0, steady_max_position_error_m = 0, steady_max_attitude_error_deg = 0;
  double nozzle_seconds = 0;
};

// Station keeping: the errors over the last half of the episode.
HoldStats HoldStatistics(const EpisodeResult& recorded);

}  // namespace zerog::cli
