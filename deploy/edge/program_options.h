// Options the edge programs (zerog-edge, zerog-platform-sim, zerog push) share: how they join DDS and which topics
// they speak.
#pragma once

#include <string>

#include "common/args.h"
#include <optional>

#include "deploy/edge/dds.h"
#include "edge_config.pb.h"

namespace zerog::edge {

// The option names DdsFromArgs reads, to add to a program's Args.
inline const std::set<std::string> kDdsOptionNames = {"domain", "interface", "security", "identity"};

// --domain D (0..230), --interface ADDRESS (default 127.0.0.1), --security DIR --identity NAME.
DdsOptions DdsFromArgs(const cli::Args& args, const std::string& default_identity);

// --edge-config FILE: the lab's ROS 2 topics (protos/edge_config.proto), resolved; none without the option.
std::optional<pb::EdgeConfig> EdgeConfigFromArgs(const cli::Args& args);

}  // namespace zerog::edge
