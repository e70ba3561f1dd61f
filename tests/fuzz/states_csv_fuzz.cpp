// zerog mpc --states CSV: rows of x,y,vx,vy,theta,omega. Refused with an error, or every state finite.
#include <cmath>

#include "common/state_csv.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::vector<State> states;
  if (const Status s = ParseStates(fuzz::Text(data, size), "fuzz.csv", &states); !s.ok()) {
    if (s.message().empty()) fuzz::Broken("refused states without an error");
    return 0;
  }
  if (states.empty()) fuzz::Broken("no states and no error");
  for (const State& s : states)
    if (!s.allFinite()) fuzz::Broken("a non-finite state accepted");
  return 0;
}
