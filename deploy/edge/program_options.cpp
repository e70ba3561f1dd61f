#include "deploy/edge/program_options.h"

#include "deploy/edge/ros2.h"


namespace zerog::edge {

DdsOptions DdsFromArgs(const cli::Args& args, const std::string& default_identity) {
  DdsOptions o;
  const std::uint64_t domain = args.GetUint("domain", 0);
  if (domain > 230) throw cli::UsageError("--domain " + std::to_string(domain) + ": expected 0..230");
  o.domain = static_cast<std::uint32_t>(domain);
  o.interface_address = args.GetOr("interface", "127.0.0.1");
  o.security_dir = args.GetOr("security", "");
  o.identity = args.GetOr("identity", default_identity);
  if (!o.security_dir.empty()) {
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
