#include "common/args.h"

#include <csignal>
#include <cstdio>

#include <charconv>
#include <cmath>
#include <sstream>

namespace zerog::cli {

Args::Args(const std::vector<std::string>& argv, const std::set<std::string>& options,
           const std::set<std::string>& switches) {
  for (std::size_t i = 0; i < argv.size(); ++i) {
    const std::string& a = argv[i];
    if (a.rfind("--", 0) != 0) {
      positional_.push_back(a);
      continue;
    }
    std::string name = a.substr(2), value;
    const auto eq = name.find('=');
    const bool inline_value = eq != std::string::npos;
    if (inline_value) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
    }
    if (switches.count(name)) {
      if (inline_value) throw UsageError("--" + name + " takes no value");
      switches_.insert(name);
    } else if (options.count(name)) {
      if (!inline_value) {
        if (i + 1 >= argv.size()) throw UsageError("--" + name + " needs a value");
        value = argv[++i];
      }
      values_[name] = value;
    } else {
      std::string known;
      for (const auto& o : options) known += " --" + o;
      for (const auto& s : switches) known += " --" + s;
      throw UsageError("unknown option --" + name + " (expected one of:" + known + ")");
    }
  }
}

std::optional<std::string> Args::Get(const std::string& name) const {
  const auto it = values_.find(name);
  if (it == values_.end()) return std::nullopt;
  return it->second;
}

std::string Args::Require(const std::string& name) const {
  const auto v = Get(name);
  if (!v) throw UsageError("missing --" + name);
  return *v;
}

std::string Args::GetOr(const std::string& name, const std::string& fallback) const {
  return Get(name).value_or(fallback);
}

std::uint64_t Args::GetUint(const std::string& name, std::uint64_t fallback) const {
  const auto v = Get(name);
  if (!v) return fallback;
  std::uint64_t out = 0;
  const auto [end, ec] = std::from_chars(v->data(), v->data() + v->size(), out);
  if (ec != std::errc() || end != v->data() + v->size())
    throw UsageError("--" + name + " '" + *v + "': expected a non-negative integer");
  return out;
}

namespace {

// The whole text as one finite number.
bool ParseFinite(const std::string& text, double* out) {
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), *out);
  return ec == std::errc() && end == text.data() + text.size() && std::isfinite(*out);
}

}  // namespace

double Args::GetNumber(const std::string& name, double fallback, double low, double high) const {
  const auto v = Get(name);
  if (!v) return fallback;
  double out = 0;
  if (!ParseFinite(*v, &out) || out < low || out > high) {
    std::ostringstream range;
    range << low << ".." << high;
    throw UsageError("--" + name + " '" + *v + "': expected a number in " + range.str());
  }
  return out;
}

double Args::GetPositive(const std::string& name, double fallback, const std::string& expected) const {
  const auto v = Get(name);
  if (!v) return fallback;
  double out = 0;
  if (!ParseFinite(*v, &out) || out <= 0) throw UsageError("--" + name + ": '" + *v + "': expected " + expected);
  return out;
}

std::string Args::GetChoice(const std::string& name, const std::set<std::string>& allowed,
                            const std::string& fallback) const {
  const auto v = Get(name);
  if (!v) return fallback;
  if (!allowed.count(*v)) {
    std::string list;
    for (const auto& a : allowed) list += (list.empty() ? "" : "|") + a;
    throw UsageError("--" + name + " '" + *v + "': expected " + list);
  }
  return *v;
}

namespace {
volatile std::sig_atomic_t g_stop = 0;  // a signal handler can reach nothing else
void OnStopSignal(int) { g_stop = 1; }
}  // namespace

bool StopRequested() { return g_stop != 0; }

void CatchStopSignals() {
  struct sigaction sa = {};
  sa.sa_handler = OnStopSignal;
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

int RunProgram(const char* name, int argc, char** argv, int (*run)(const std::vector<std::string>& args)) {
  CatchStopSignals();
  try {
    return run(std::vector<std::string>(argv + 1, argv + argc));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: %s\n", name, e.what());
  }
  return 2;
}

}  // namespace zerog::cli
