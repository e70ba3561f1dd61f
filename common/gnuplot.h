// Plots are drawn by gnuplot (Debian's gnuplot-nox, pngcairo terminal): the reports write a script, this runs it.
#pragma once

#include <string>

#include "common/status.h"

namespace zerog {

// Runs a gnuplot script; the error names gnuplot's own output when gnuplot is missing or fails.
Status RunGnuplot(const std::string& script);

}  // namespace zerog
