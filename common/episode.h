// One episode of the platform in closed loop: every control period the controller sees the (noisy) pose,
// the MPC reference is solved at it, the action goes through allocation, PWPF and the valves, the platform
// moves under the episode's true parameters and pushes, and the reward of eq. (10) is evaluated.
// Shared by `zerog simulate` (MPC or no control) and the rollout worker (the policy).
#pragma once

#include <functional>
#include <vector>

#include "common/mpc_reference.h"
#include "common/platform.h"
#include "common/reward.h"
#include "common/thrusters.h"
#include "common/uncertainty.h"
#include "experiment.pb.h"

namespace zerog {

struct StepRecord {
  double time_s = 0;          // at the start of the step
  State state;                // true state at the start of the step
  State observed;             // what the controller saw
  Action action;              // normalized action the controller chose
  Wrench wrench_body;         // the wrench it stands for (before allocation)
  NozzleDuty nozzle_open;     // fraction of the step each nozzle was open
  State mpc_derivative;       // s'_ref
  State realized_derivative;  // s' over the step
  RewardTerms reward;
  bool pushed = false;        // a push happened during this step
};

struct EpisodeResult {
  std::vector<StepRecord> steps;  // filled when recording
  bool success = false;           // ended on success (or, for a scripted scenario, stabilized at the end)
  double stabilize_time_s = -1;   // since when the criteria hold without a break to the end; -1 if they don't
  double duration_s = 0;
  State final_state;
  double final_position_error_m = 0, final_attitude_error_deg = 0;
  double nozzle_seconds = 0;
  double total_reward = 0;
  int step_count = 0;
};

// Chooses the normalized action from what the controller sees and the MPC's solution there.
using Controller = std::function<Action(const State& observed, const MpcSolution& mpc, double time_s)>;

// The MPC itself as the controller: its u*_0 in the body frame, divided by the wrench limits.
Controller MpcController(const pb::ExperimentConfig& config);
// No control at all (the platform drifts).
Controller ZeroController();

bool IsStabilized(const State& s, const pb::SuccessCriteria& criteria);

class EpisodeRunner {
 public:
  explicit EpisodeRunner(const pb::ExperimentConfig& config);

  // Runs one episode. With `record`, every step is kept in the result.
  EpisodeResult Run(const EpisodeConditions& conditions, const Controller& controller, bool record);

 private:
  pb::ExperimentConfig config_;
  MpcReference mpc_;
  ThrusterLayout layout_;
  Reward reward_;
  Wrench limits_;
};

}  // namespace zerog
