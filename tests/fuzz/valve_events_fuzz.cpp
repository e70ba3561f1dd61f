// zerog sysid LOG's companion LOG.valves.csv (the commanded valve switches, by header name: time_s, nozzle, open).
// Refused with an error, or every time finite and never decreasing, every nozzle 0..7; what is accepted writes
// back (ValveEventsCsv) to a text that reads as the same events.
#include <cmath>

#include "common/sysid/excitation.h"
#include "common/sysid/system_id.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::vector<ValveEvent> events;
  if (const Status s = sysid::ParseValveEvents(fuzz::Text(data, size), "fuzz.valves.csv", &events); !s.ok()) {
    if (s.message().empty()) fuzz::Broken("refused valve events without an error");
    return 0;
  }
  double previous = -INFINITY;
  for (const ValveEvent& e : events) {
    if (!std::isfinite(e.time_s) || e.time_s < previous) fuzz::Broken("valve events accepted out of time order");
    if (e.nozzle < 0 || e.nozzle > 7) fuzz::Broken("a valve event for no nozzle accepted");
    previous = e.time_s;
  }
  std::vector<ValveEvent> again;
  if (!sysid::ParseValveEvents(ValveEventsCsv(events), "written", &again).ok())
    fuzz::Broken("accepted valve events do not read back");
  if (again.size() != events.size()) fuzz::Broken("valve events read back as another count");
  for (std::size_t i = 0; i < events.size(); ++i)
    if (again[i].nozzle != events[i].nozzle || again[i].open != events[i].open)
      fuzz::Broken("valve events read back as other switches");
  return 0;
}
