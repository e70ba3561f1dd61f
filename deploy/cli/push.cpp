// zerog push POLICY [--domain D] [--timeout S] [--hold] [--no-check] [--security DIR --identity ground]
//                   [--network loopback|interface|environment] [--interface ADDRESS|NAME]
// (the DDS options as deploy/edge/program_options.h reads them)
#include <set>
#include <string>
#include <vector>

#include "common/args.h"
#include "deploy/cli/commands.h"
#include "deploy/edge/program_options.h"
#include "deploy/ground/policy_push.h"

namespace zerog::cli {

int Push(const std::vector<std::string>& argv) {
  std::set<std::string> names = {"timeout"};
  names.insert(edge::kDdsOptionNames.begin(), edge::kDdsOptionNames.end());
  const Args args(argv, names, {"hold", "no-check"});
  if (args.positional().size() != 1) throw UsageError("expected one POLICY file (a policy.pb that zerog train wrote)");
  return ground::PushPolicyFile(args.positional()[0], edge::DdsFromArgs(args, "ground"),
                        args.GetNumber("timeout", 30, 0.1, 86400), args.Has("hold"), !args.Has("no-check"));
}

}  // namespace zerog::cli
