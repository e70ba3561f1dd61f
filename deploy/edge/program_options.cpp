#include "deploy/edge/program_options.h"

#include <charconv>
#include <cmath>
#include <sstream>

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

double GetNumber(const cli::Args& args, const std::string& name, double fallback, double low, double high) {
  const auto v = args.Get(name);
  if (!v) return fallback;
  double out = 0;
  const auto [end, ec] = std::from_chars(v->data(), v->data() + v->size(), out);
  if (ec != std::errc() || end != v->data() + v->size() || !std::isfinite(out) || out < low || out > high) {
    std::ostringstream range;
    range << low << ".." << high;
    throw cli::UsageError("--" + name + " '" + *v + "': expected a number in " + range.str());
  }
  return out;
}

}  // namespace zerog::edge
