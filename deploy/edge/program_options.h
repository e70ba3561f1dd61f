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
inline const std::set<std::string> kDdsOptionNames = {"domain", "network", "interface", "security", "identity"};

// --domain D (0..230; without it the environment variable ROS_DOMAIN_ID when set and not empty, as in ROS 2,
// else 0), --network loopback|interface|environment (DdsNetwork, default loopback), --interface ADDRESS|NAME
// (loopback: an address, default 127.0.0.1; interface: required, an address or a name such as eth0;
// environment: refused), --security DIR --identity NAME (refused with --network environment: the security
// then belongs in CYCLONEDDS_URI). Every bad value is a UsageError naming the option (or ROS_DOMAIN_ID).
DdsOptions DdsFromArgs(const cli::Args& args, const std::string& default_identity);

// --edge-config FILE: the lab's ROS 2 topics (protos/edge_config.proto), resolved; none without the option.
std::optional<pb::EdgeConfig> EdgeConfigFromArgs(const cli::Args& args);

}  // namespace zerog::edge
