// The conditions of one episode: where it starts, what the platform really is, when it is pushed and
// how it is sensed. Drawn per episode from the config's ranges, or scripted (the paper's experiment).
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "common/platform.h"
#include "experiment.pb.h"

namespace zerog {

struct Push {
  double time_s = 0;
  Eigen::Vector2d dv_mps = Eigen::Vector2d::Zero();  // lab frame
  double dw_radps = 0;
};

struct EpisodeConditions {
  State initial = State::Zero();
  PlatformTruth truth;
  std::vector<Push> pushes;  // sorted by time
  double position_noise_m = 0;
  double attitude_noise_rad = 0;
  bool actuation_delay = false;
  double time_limit_s = 0;
  bool end_on_success = true;   // training and random tests end on success; scripted scenarios run out
  double hold_s = 0;             // success once held this long after meeting the criteria (success.train_hold_s)
  bool exit_ends = false;        // leaving the range after meeting them ends the episode (success.train_exit_ends)
  std::uint64_t noise_seed = 0;  // seeds the pose noise of the episode
};

// The motion capture's error on a pose: Gaussian, conditions.position_noise_m on x and y and attitude_noise_rad on
// theta, from its own seeded stream (three draws per pose in x, y, theta order; none while both are zero). Theta
// comes back as measured, not wrapped.
class PoseNoise {
 public:
  PoseNoise(const EpisodeConditions& conditions, std::uint64_t seed)
      : position_m_(conditions.position_noise_m), attitude_rad_(conditions.attitude_noise_rad), rng_(seed) {}
  Eigen::Vector3d operator()(double x, double y, double theta) {
    if (position_m_ > 0 || attitude_rad_ > 0) {
      x += position_m_ * normal_(rng_);
      y += position_m_ * normal_(rng_);
      theta += attitude_rad_ * normal_(rng_);
    }
    return Eigen::Vector3d(x, y, theta);
  }

 private:
  double position_m_, attitude_rad_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
};

// The seed of one episode: run seed, seed stream and episode index mixed, so a run is reproducible.
std::uint64_t EpisodeSeed(std::uint64_t run_seed, std::uint64_t stream, std::uint64_t episode);

// The seed streams: training episodes (every worker draws from stream 0, so an episode depends only on its index),
// the learner's deterministic evaluation, and test episodes (zerog eval, zerog robustness). Apart, so that no
// evaluation or test episode is a training one.
inline constexpr std::uint64_t kTrainingSeedStream = 0;
inline constexpr std::uint64_t kEvaluationSeedStream = 1u << 20;
inline constexpr std::uint64_t kTestSeedStream = 1u << 21;

// Draws an episode from config.uncertainty. `training` picks the 60 s or the 100 s time limit.
EpisodeConditions SampleConditions(const pb::ExperimentConfig& config, std::uint64_t seed, bool training);

// The paper's test (section V): starts at rest at the centre, 100 s, four pushes at set times, the second
// mostly rotational; a slight floor tilt, nominal platform, sensing noise as configured.
EpisodeConditions PaperDisturbanceScenario(const pb::ExperimentConfig& config);

// Station keeping: at rest at the centre, nominal platform, a floor tilted by tilt_deg towards
// tilt_direction_deg (lab frame), no push, sensing as configured, for duration_s.
EpisodeConditions HoldScenario(const pb::ExperimentConfig& config, double tilt_deg, double tilt_direction_deg,
                               double duration_s);

}  // namespace zerog
