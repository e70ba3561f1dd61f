// Reading back zerog-edge's telemetry log (--log) as an episode, so that a flight gets the same report as a
// simulated episode (`zerog eval --telemetry LOG`).
#pragma once

#include <string>

#include "common/episode.h"

namespace zerog::edge {

// One step per control period: the pose as measured at the step's first row, the agent's velocity estimate, and
// each nozzle's open fraction averaged over the step's rows. Throws std::runtime_error naming the file and line
// when a column is missing, a row is truncated, a value is not a finite number or time does not increase.
EpisodeResult EpisodeFromTelemetryLog(const std::string& path, double control_period_s);
// Same for the log's text already in memory; `source` names it in the errors.
EpisodeResult EpisodeFromTelemetryText(std::string text, const std::string& source, double control_period_s);

}  // namespace zerog::edge
