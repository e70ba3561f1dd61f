// zerog train, eval and plot: the commands of the training workflow.
#pragma once

#include <string>
#include <vector>

namespace zerog::cli {

// zerog train --workers N: the exit code when the learner, or every worker, died before the run was complete
// (killed, or failed other than on a usage error). The run folder keeps its last checkpoint and the same command
// resumes. 0: done; 2: usage, config or resume refused; 130: stopped by SIGINT/SIGTERM.
inline constexpr int kTrainChildDied = 4;

// zerog train --config FILE --out DIR [--episodes N] [--seed S] [--threads T | --workers N [--curve-dir DIR]]
//             [--calibration FILE]
int Train(const std::vector<std::string>& argv);

// zerog eval POLICY (--scenario paper-disturbance --out DIR | --episodes N [--seed S]) [--config FILE] [--json]
//            [--truth CALIBRATION]
int Eval(const std::vector<std::string>& argv);

// zerog robustness POLICY --out DIR [--episodes N] [--seed S] [--json]: held success, steady offset and
// nozzle-seconds of the policy, the paper's MPC and the offset-free MPC over tilt x mass x nozzle cells.
int Robustness(const std::vector<std::string>& argv);

// zerog plot compare RUN_A RUN_B [--out PNG]
int Plot(const std::vector<std::string>& argv);

}  // namespace zerog::cli
