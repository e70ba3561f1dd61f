// The report of one scripted scenario, shared by `zerog eval` (simulated episode), `zerog eval --telemetry`
// (the edge agent's log of a flight) and zerog-platform-sim (its true trajectory): trajectory.csv,
// summary.json with the recovery from each push, errors.png and nozzles.png.
#pragma once

#include <string>
#include <vector>

#include "common/episode.h"
#include "common/uncertainty.h"
#include "experiment.pb.h"

namespace zerog::cli {

struct PushRecovery {
  double time_s = 0;
  bool recovered = false;
  double position_error_m = 0, attitude_error_deg = 0;  // at the end of the window, before the next push
  double recovery_time_s = -1;                           // from the push until the criteria hold to the window's end
};

// Per push: the errors at the end of its window (before the next push) and how long recovery took.
std::vector<PushRecovery> Recoveries(const EpisodeResult& r, const EpisodeConditions& cond,
                                     const pb::SuccessCriteria& criteria);

// Writes DIR/trajectory.csv, summary.json, errors.png, nozzles.png (plots when gnuplot runs) and prints the
// recoveries (or the summary as JSON).
void ReportScenario(const EpisodeResult& r, const EpisodeConditions& cond, const pb::ExperimentConfig& config,
                    const std::string& name, const std::string& dir, bool json);

}  // namespace zerog::cli
