// The platform states that `zerog mpc --states CSV` reads: rows of x,y,vx,vy,theta,omega (SI units, radians).
#pragma once

#include <string>
#include <vector>

#include "common/state.h"

namespace zerog {

// A first row of names ("x,...") is skipped, blank lines and # comments too. False with `error` naming the
// source, the line and what was expected at the first bad row, or when there is no row at all.
bool ParseStates(const std::string& text, const std::string& source, std::vector<State>* out, std::string* error);

}  // namespace zerog
