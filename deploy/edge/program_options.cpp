#include "deploy/edge/program_options.h"

#include <charconv>
#include <cstdlib>

#include "deploy/edge/ros2.h"

namespace zerog::edge {

namespace {

constexpr std::uint64_t kMaxDomain = 230;

std::uint32_t DomainFrom(const cli::Args& args) {
  if (args.Get("domain")) {
    const std::uint64_t domain = args.GetUint("domain", 0);
    if (domain > kMaxDomain) throw cli::UsageError("--domain " + std::to_string(domain) + ": expected 0..230");
    return static_cast<std::uint32_t>(domain);
  }
  // ROS 2's convention: the domain of every node started without one. Empty counts as unset, as in ROS 2.
  const char* env = std::getenv("ROS_DOMAIN_ID");
  if (env == nullptr || *env == '\0') return 0;
  const std::string text = env;
  std::uint64_t domain = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), domain);
  if (ec != std::errc() || end != text.data() + text.size() || domain > kMaxDomain)
    throw cli::UsageError("ROS_DOMAIN_ID '" + text +
                          "': expected an integer 0..230 (the DDS domain when --domain is not given)");
  return static_cast<std::uint32_t>(domain);
}

DdsNetwork NetworkFrom(const cli::Args& args) {
  const std::string network = args.GetOr("network", "loopback");
  if (network == "loopback") return DdsNetwork::kLoopback;
  if (network == "interface") return DdsNetwork::kInterface;
  if (network == "environment") return DdsNetwork::kEnvironment;
  throw cli::UsageError("--network " + network + ": expected loopback, interface or environment");
}

}  // namespace

DdsOptions DdsFromArgs(const cli::Args& args, const std::string& default_identity) {
  DdsOptions o;
  o.domain = DomainFrom(args);
  o.network = NetworkFrom(args);
  const auto interface = args.Get("interface");
  if (interface && interface->empty())
    throw cli::UsageError("--interface '': expected an address or an interface name such as eth0");
  switch (o.network) {
    case DdsNetwork::kLoopback:
      o.network_interface = interface.value_or("127.0.0.1");
      break;
    case DdsNetwork::kInterface:
      if (!interface)
        throw cli::UsageError("--network interface needs --interface ADDRESS|NAME: the interface of the network to "
                              "discover on (e.g. eth0 or 192.168.1.20)");
      o.network_interface = *interface;
      break;
    case DdsNetwork::kEnvironment:
      if (interface)
        throw cli::UsageError("--interface is for --network loopback or interface: with --network environment the "
                              "interface is CYCLONEDDS_URI's (or Cyclone's default)");
      o.network_interface.clear();
      break;
  }
  o.security_dir = args.GetOr("security", "");
  o.identity = args.GetOr("identity", default_identity);
  if (!o.security_dir.empty()) {
    if (o.network == DdsNetwork::kEnvironment)
      throw cli::UsageError("--security with --network environment: zerog then adds no configuration of its own, so "
                            "DDS Security belongs in the CYCLONEDDS_URI configuration (or use --network interface "
                            "--interface I --security DIR)");
    if (o.identity.empty() || o.identity.find_first_of("/. ") != std::string::npos)
      throw cli::UsageError("--identity '" + o.identity + "': expected a name such as ground, edge, sim or rogue");
    try {
      DdsConfigXml(o);  // names the missing file now, before DDS does it less clearly
    } catch (const DdsError& e) {
      throw cli::UsageError(e.what());
    }
  }
  return o;
}

std::optional<pb::EdgeConfig> EdgeConfigFromArgs(const cli::Args& args) {
  const auto file = args.Get("edge-config");
  if (!file) return std::nullopt;
  pb::EdgeConfig edge;
  if (const Status s = ReadEdgeConfig(*file, &edge); !s.ok()) throw cli::UsageError("--edge-config: " + s.message());
  return edge;
}

}  // namespace zerog::edge
