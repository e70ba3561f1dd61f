// The report of one scripted scenario, shared by `zerog eval` (simulated episode), `zerog eval --telemetry`
// (the edge agent's log of a flight) and zerog-platform-sim (its true trajectory): trajectory.csv,
// summary.json with the recovery from each push, errors.png and nozzles.png.
#pragma once

#include <string>
#include <vector>

#include "common/episode.h"
#include "common/uncertainty.h"
#include "experiment.pb.h"

namespace zerog {

// The paper's reading of a recovery: the platform returns to the stabilization condition (every success criterion
// holds), and from then until the next push its errors remain within the range (the position and attitude
// criteria). A sample over the speed or rate criterion after the return does not undo it; leaving the range does.
struct PushRecovery {
  double time_s = 0;
  bool recovered = false;
  double window_end_s = 0;     // the next push, or the end of the episode
  double return_time_s = -1;  // from the push to the return, once in the range for good; -1: never back
  bool in_range_at_end = false;
  double position_error_m = 0, attitude_error_deg = 0;  // at the end of the window, before the next push
};

// Per push (each window runs to the next push, the last one to the end of the episode).
std::vector<PushRecovery> Recoveries(const EpisodeResult& r, const EpisodeConditions& cond,
                                     const pb::SuccessCriteria& criteria);

// The line `zerog eval` prints for push `number` (1-based): the verdict, the time to return (or, when never back,
// how long the window ran without it) and the errors at the window's end.
std::string RecoveryLine(std::size_t number, const PushRecovery& p);

// Writes DIR/trajectory.csv, summary.json, errors.png, nozzles.png (plots when gnuplot runs) and prints the
// recoveries (or the summary as JSON).
void ReportScenario(const EpisodeResult& r, const EpisodeConditions& cond, const pb::ExperimentConfig& config,
                    const std::string& name, const std::string& dir, bool json);

}  // namespace zerog
