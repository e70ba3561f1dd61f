// Options the edge programs (zerog-edge, zerog-platform-sim, zerog push) share: how they join DDS and how fast
// their clocks run.
#pragma once

#include <string>

#include "common/args.h"
#include "deploy/edge/dds.h"

namespace zerog::edge {

// The option names DdsFromArgs reads, to add to a program's Args.
inline const std::set<std::string> kDdsOptionNames = {"domain", "interface", "security", "identity"};

// --domain D (0..230), --interface ADDRESS (default 127.0.0.1), --security DIR --identity NAME.
DdsOptions DdsFromArgs(const cli::Args& args, const std::string& default_identity);

}  // namespace zerog::edge
