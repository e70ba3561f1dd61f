// zerog eval --telemetry LOG: zerog-edge's log of a flight read back as an episode. Throws
// std::runtime_error naming the line, or returns steps in time order with finite states.
#include <cmath>
#include <stdexcept>

#include "deploy/edge/telemetry_log.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  EpisodeResult r;
  try {
    r = edge::EpisodeFromTelemetryText(fuzz::Text(data, size), "fuzz.csv", 0.1);
  } catch (const std::runtime_error& e) {
    if (std::string(e.what()).empty()) fuzz::Broken("a refused log without an error");
    return 0;
  }
  if (r.steps.empty() || r.step_count != static_cast<int>(r.steps.size())) fuzz::Broken("an episode without steps");
  for (std::size_t k = 1; k < r.steps.size(); ++k)
    if (!(r.steps[k].time_s > r.steps[k - 1].time_s)) fuzz::Broken("steps out of time order");
  if (!r.final_state.allFinite()) fuzz::Broken("a non-finite final state");
  return 0;
}
