// The zerog command's subcommands, one function each (deploy/cli/main.cpp dispatches). Each parses its own
// options and calls the libraries: the training session (learner/), evaluation, system identification
// (common/sysid/), the policy push (deploy/ground/). Usage errors are thrown as cli::UsageError.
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

// zerog sysid LOG... --config FILE --out CALIBRATION.pbtxt [--mass-kg M [--mass-std-kg S]] [--segment-s S]
//                    [--threads T]
int Sysid(const std::vector<std::string>& argv);

// zerog keygen --out DIR [--force]: DIR/learner.key, learner.pub, worker.key, worker.pub
// (format: common/curve_keys.h). Existing key files are kept unless --force.
int Keygen(const std::vector<std::string>& argv);

// zerog push POLICY: exit code 0: active on the platform; 1: rejected (the reason on stderr); 3: no answer within
// --timeout; 2: usage or DDS errors.
int Push(const std::vector<std::string>& argv);

// zerog export POLICY --onnx FILE: the deterministic policy as an ONNX model (deploy/cli/export.cpp says its graph).
int Export(const std::vector<std::string>& argv);

// zerog act POLICY (--observations CSV | --states CSV | --fields): the clipped mean action a_fx,a_fy,a_m for each
// observation row (columns named by the policy's observation fields) or state row; --fields lists the fields.
int Act(const std::vector<std::string>& argv);

}  // namespace zerog::cli
