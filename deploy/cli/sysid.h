// zerog sysid: system identification from recorded runs (learner/system_id.h).
#pragma once

#include <string>
#include <vector>

namespace zerog::cli {

// zerog sysid LOG... --config FILE --out CALIBRATION.pbtxt [--mass-kg M [--mass-std-kg S]] [--segment-s S]
//                    [--threads T]
int Sysid(const std::vector<std::string>& argv);

}  // namespace zerog::cli
