// One episode of the platform in closed loop: every control period the controller sees what is sensed (the
// noisy pose with true velocities, or, with config.estimator, the disturbance estimator's output from a
// simulated motion-capture stream), the MPC reference is solved there (offset-free with mpc.offset_free), the
// action goes through allocation, PWPF and the valves, the platform moves under the episode's true parameters
// and pushes, and the reward of eq. (10) is evaluated.
// Shared by `zerog simulate` (MPC or no control) and the rollout worker (the policy).
#pragma once

#include <functional>
#include <optional>
#include <vector>

#include "common/nozzle_monitor.h"
#include "common/mpc_reference.h"
#include "common/platform.h"
#include "common/policy.h"
#include "common/reward.h"
#include "common/thrusters.h"
#include "common/uncertainty.h"
#include "experiment.pb.h"

namespace zerog {

// What a controller knows at a control instant.
struct Sensed {
  State state = State::Zero();                    // the estimate, or the noisy pose with the true velocities
  Disturbance disturbance = Disturbance::Zero();  // the estimator's; zero without one
};

struct StepRecord {
  double time_s = 0;                              // at the start of the step
  State state = State::Zero();                    // true state at the start of the step
  State observed = State::Zero();                 // what the controller saw (Sensed::state)
  Disturbance disturbance = Disturbance::Zero();  // and the disturbance it was told
  Action action = Action::Zero();                 // normalized action the controller chose
  Wrench wrench_body = Wrench::Zero();            // the wrench it stands for (before allocation)
  NozzleDuty nozzle_open = NozzleDuty::Zero();    // fraction of the step each nozzle was open
  State mpc_derivative = State::Zero();           // s'_ref
  State realized_derivative = State::Zero();      // s' over the step
  RewardTerms reward;
  bool pushed = false;                            // a push happened during this step
};

struct EpisodeResult {
  std::vector<StepRecord> steps;  // filled when recording
  bool success = false;           // ended on success (or, for a scripted scenario, stabilized at the end)
  bool reached = false;           // met the stabilization condition at some step
  // Met the condition after the last push, and from then on to the end stayed within the range
  // (success.position_m, success.attitude_deg). A push starts a new recovery, as in the paper's experiment, met
  // once the condition holds while the platform no longer moves away from the target; leaving the range without
  // a push is final.
  bool held = false;
  bool exited = false;            // ended by leaving the range (EpisodeConditions::exit_ends)
  double reach_time_s = -1;       // when it first met the condition; -1 if never
  double reach_speed_mps = -1;    // its speed then
  double exit_time_s = -1;        // when it left the range for good (what made it not held); -1 if it did not
  int found_nozzle = -1;          // the dead nozzle the monitor named last, and when; -1 if none
  double found_time_s = -1;
  int nozzle_names = 0;           // how often it named one (more than once: it corrected itself)
  double stabilize_time_s = -1;   // since when the criteria hold without a break to the end; -1 if they don't
  double duration_s = 0;
  State final_state;
  Sensed final_sensed;            // what the controller would see at the end (the final observation)
  double final_position_error_m = 0, final_attitude_error_deg = 0;
  double late_mean_position_error_m = 0;  // over the second half of the steps: the steady offset
  double nozzle_seconds = 0;
  double total_reward = 0;
  int step_count = 0;
};

// Chooses the normalized action from what the controller sees and the MPC's solution there.
using Controller = std::function<Action(const Sensed& sensed, const MpcSolution& mpc, double time_s)>;

// The MPC itself as the controller: its u*_0 in the body frame, divided by the wrench limits. Whether it is the
// paper's or the offset-free MPC is the runner's config.mpc.offset_free.
Controller MpcController(const pb::ExperimentConfig& config);
// A trained policy as the controller: its mean action on its observation of what is sensed, plus its feedforward
// (the same law as the edge agent's). The policy must outlive the controller, and serves only it: its forward pass
// works in the policy's own buffers.
Controller PolicyController(Policy& policy);
// No control at all (the platform drifts).
Controller ZeroController();

bool IsStabilized(const State& s, const pb::SuccessCriteria& criteria);

class EpisodeRunner {
 public:
  explicit EpisodeRunner(const pb::ExperimentConfig& config);

  // Runs one episode. With `record`, every step is kept in the result; `on_reward`, when given, gets each step's
  // reward as it is earned (a training episode is written in one pass).
  EpisodeResult Run(const EpisodeConditions& conditions, const Controller& controller, bool record,
                    const std::function<void(const RewardTerms&)>& on_reward = {});

 private:
  pb::ExperimentConfig config_;
  MpcReference mpc_;
  std::optional<NozzleMonitor> monitor_;  // with config.estimator.enabled: the estimator and the dead-nozzle test
  PoseStream poses_;
  Actuator actuator_;
  Reward reward_;
};

}  // namespace zerog
