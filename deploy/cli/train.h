// zerog train, eval and plot: the commands of the training workflow.
#pragma once

#include <string>
#include <vector>

namespace zerog::cli {

// zerog train --config FILE --out DIR [--episodes N] [--seed S] [--threads T | --workers N [--curve-dir DIR]]
//             [--calibration FILE]
int Train(const std::vector<std::string>& argv);

// zerog eval POLICY (--scenario paper-disturbance --out DIR | --episodes N [--seed S]) [--config FILE] [--json]
//            [--truth CALIBRATION]
int Eval(const std::vector<std::string>& argv);

// zerog plot compare RUN_A RUN_B [--out PNG]
int Plot(const std::vector<std::string>& argv);

}  // namespace zerog::cli
