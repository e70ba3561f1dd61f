// The trajectory CSV that `zerog simulate` and `zerog eval` write (and system identification reads):
// one row per control step, the state at the start of the step and what happened during it.
//   time_s,x,y,vx,vy,theta,omega,Fx,Fy,M,n0..n7,r_derivative,r_action,r_attitude_bonus,r_position_bonus,
//   r_total,pushed,load_Fx,load_Fy,load_M
// SI units, radians; n0..n7 = fraction of the step each nozzle was open; Fx, Fy, M = the body-frame wrench
// commanded; r_* = reward terms of eq. (10); load_* = the lab-frame load the controller was told (the
// disturbance estimator's disturbance plus its integral correction; 0 without the estimator).
#pragma once

#include <string>

#include "common/episode.h"

namespace zerog {

std::string TrajectoryCsv(const EpisodeResult& result);

// One line: success, time to stabilize, final errors, nozzle-seconds, return.
std::string EpisodeSummaryLine(const EpisodeResult& result);

}  // namespace zerog
