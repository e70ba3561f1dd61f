// Plots drawn with gnuplot (Debian's gnuplot-nox, pngcairo terminal).
#pragma once

#include <string>
#include <vector>

namespace zerog::cli {

// Fig. 3 of the paper: each batch's mean return, normalized to the run's own range, against episodes, and
// below it the training success rate, one line per run folder.
bool PlotTraining(const std::vector<std::string>& run_dirs, const std::string& png, std::string* error);

// Runs a gnuplot script; false with the reason when gnuplot is missing or fails.
bool RunGnuplot(const std::string& script, std::string* error);

}  // namespace zerog::cli
