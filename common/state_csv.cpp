#include "common/state_csv.h"

#include <charconv>
#include <cmath>
#include <sstream>

namespace zerog {

Status ParseStates(const std::string& text, const std::string& source, std::vector<State>* out) {
  std::vector<State> states;
  std::istringstream lines(text);
  std::string line;
  for (int number = 1; std::getline(lines, line); ++number) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos || line[line.find_first_not_of(" \t")] == '#') continue;
    if (states.empty() && line.rfind("x,", 0) == 0) continue;  // header
    State s;
    int count = 0;
    const char* p = line.data();
    const char* end = line.data() + line.size();
    bool ok = true;
    while (ok && p <= end) {
      while (p < end && (*p == ' ' || *p == '\t')) ++p;
      double v = 0;
      const auto [next, ec] = std::from_chars(p, end, v);
      if (ec != std::errc() || !std::isfinite(v) || count >= 6) {
        ok = false;
        break;
      }
      s[count++] = v;
      p = next;
      while (p < end && (*p == ' ' || *p == '\t')) ++p;
      if (p == end) break;
      if (*p != ',') {
        ok = false;
        break;
      }
      ++p;
    }
    if (!ok || count != 6)
      return Status::Error(source + ":" + std::to_string(number) + ": '" + line +
                           "': expected 6 finite numbers x,y,vx,vy,theta,omega (SI units, radians)");
    states.push_back(s);
  }
  if (states.empty()) return Status::Error(source + ": no state rows (expected lines of x,y,vx,vy,theta,omega)");
  *out = std::move(states);
  return Status::Ok();
}

}  // namespace zerog
