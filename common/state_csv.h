// The platform states that `zerog mpc --states CSV` reads: rows of x,y,vx,vy,theta,omega (SI units, radians).
#pragma once

#include <string>
#include <vector>

#include "common/state.h"
#include "common/status.h"

namespace zerog {

// A first row of names ("x,...") is skipped, blank lines and # comments too. An error naming the source, the line
// and what was expected at the first bad row, or when there is no row at all.
Status ParseStates(const std::string& text, const std::string& source, std::vector<State>* out);

}  // namespace zerog
