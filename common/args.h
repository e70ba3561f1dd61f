// Command-line arguments of every zerog program (the CLI, the learner and worker, the edge agent and the
// platform simulator): `--name value` options, `--flag` switches and positionals.
// Anything unknown or malformed throws UsageError, which the tools print as one line and exit 2.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

namespace zerog::cli {

class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Args {
 public:
  // `options` take a value, `switches` don't; everything else starting with -- is an error.
  Args(const std::vector<std::string>& argv, const std::set<std::string>& options,
       const std::set<std::string>& switches);

  std::optional<std::string> Get(const std::string& name) const;
  std::string Require(const std::string& name) const;
  std::string GetOr(const std::string& name, const std::string& fallback) const;
  std::uint64_t GetUint(const std::string& name, std::uint64_t fallback) const;
  // A finite number in [low, high].
  double GetNumber(const std::string& name, double fallback, double low, double high) const;
  // A finite number > 0; otherwise UsageError "--name: 'value': expected <expected>".
  double GetPositive(const std::string& name, double fallback, const std::string& expected) const;
  double GetSeconds(const std::string& name, double fallback) const {
    return GetPositive(name, fallback, "seconds > 0");
  }
  // One of `allowed`, or fallback when absent.
  std::string GetChoice(const std::string& name, const std::set<std::string>& allowed, const std::string& fallback) const;
  bool Has(const std::string& name) const { return switches_.count(name) > 0; }
  const std::vector<std::string>& positional() const { return positional_; }

 private:
  std::map<std::string, std::string> values_;
  std::set<std::string> switches_;
  std::vector<std::string> positional_;
};

// The frame of a zerog process: SIGINT and SIGTERM make StopRequested() true (the process winds down by itself),
// and an exception escaping `run` becomes one line "NAME: what" on stderr and exit code 2.
bool StopRequested();
void CatchStopSignals();  // from here on SIGINT and SIGTERM make StopRequested() true (RunProgram does it first)
int RunProgram(const char* name, int argc, char** argv, int (*run)(const std::vector<std::string>& args));

}  // namespace zerog::cli
