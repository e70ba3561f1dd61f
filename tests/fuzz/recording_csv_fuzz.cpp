// zerog sysid LOG: a pose recording by header name (time_s, x, y, theta, n0..n7). Refused with an error, or
// enough rows, time strictly increasing, every nozzle fraction in [0, 1].
#include <cmath>

#include "common/sysid/system_id.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  sysid::Recording recording;
  if (const Status s = sysid::ParseRecording(fuzz::Text(data, size), "fuzz.csv", &recording); !s.ok()) {
    if (s.message().empty()) fuzz::Broken("a refused recording without an error");
    return 0;
  }
  double previous = -INFINITY;
  for (const auto& p : recording.samples) {
    if (!(p.time_s > previous)) fuzz::Broken("time does not increase in an accepted recording");
    previous = p.time_s;
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.theta)) fuzz::Broken("non-finite pose");
    for (double n : p.open)
      if (!(n >= 0 && n <= 1)) fuzz::Broken("a nozzle fraction outside [0, 1] accepted");
  }
  return 0;
}
