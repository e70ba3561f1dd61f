// zerog sysid: fits mass, yaw inertia, floor tilt and per-nozzle thrust to one or more recordings (CSV with
// time_s, x, y, theta, n0..n7 by header name: `zerog simulate --scenario sysid`'s pose_log.csv, its trajectory.csv,
// or the edge agent's telemetry log) and writes the calibration (protos/calibration.proto) that
// `zerog train --calibration` takes. --mass-kg: the weighed mass, which tells mass and thrust apart; without it the
// nozzles' mean thrust is taken as nominal. An unexcited parameter is an error ("parameter X is not observable").
// A log's valve events (LOG.valves.csv beside LOG.csv, read when it exists) give the commands' times, and the
// valves' open and close delays are fitted with the rest; --no-valve-delays takes the thrust as commanded.
#include "deploy/cli/commands.h"

#include <glog/logging.h>
#include <google/protobuf/text_format.h>

#include <cstdio>

#include "common/config.h"
#include "common/files.h"
#include "common/args.h"
#include "common/sysid/system_id.h"

namespace zerog::cli {

int Sysid(const std::vector<std::string>& argv) {
  const Args args(argv, {"config", "out", "mass-kg", "mass-std-kg", "segment-s", "threads"}, {"no-valve-delays"});
  FLAGS_minloglevel = google::GLOG_ERROR;  // Ceres' solver warnings (a rejected step) are not the user's business
  if (args.positional().empty()) throw UsageError("expected one or more recordings (LOG.csv ...) before the options");
  const auto config = LoadConfig(args.Require("config"));
  const std::string out = args.Require("out");
  sysid::FitOptions options = sysid::FitOptionsFromConfig(config);
  options.weighed_mass_kg = args.GetPositive("mass-kg", 0, "the weighed mass in kg (> 0)");
  options.weighed_mass_std_kg = args.GetPositive("mass-std-kg", options.weighed_mass_std_kg, "kg (> 0)");
  options.segment_s = args.GetPositive("segment-s", options.segment_s, "seconds (> 0)");
  options.threads = static_cast<int>(args.GetUint("threads", 1));
  if (options.threads < 1 || options.threads > 256) throw UsageError("--threads: expected 1..256");
  options.fit_valve_delays = !args.Has("no-valve-delays");

  std::vector<sysid::Recording> recordings(args.positional().size());
  for (std::size_t i = 0; i < recordings.size(); ++i)
    if (const Status s = sysid::ReadRecording(args.positional()[i], &recordings[i]); !s.ok())
      throw UsageError(s.message());
  std::string sources;
  for (const auto& r : recordings)
    sources += r.source + ": " + std::to_string(r.samples.size()) + " poses, valve commands " +
               (r.events_source.empty() ? std::string("from its n0..n7 (no valve events file)")
                                        : "from " + r.events_source + " (" + std::to_string(r.events.size()) +
                                              " switches)") +
               "\n";
  const sysid::FitSummary fit = sysid::Fit(recordings, config, options);
  if (!fit.ok) throw std::runtime_error(fit.message);
  std::string text;
  google::protobuf::TextFormat::PrintToString(fit.calibration, &text);
  WriteFileOrThrow(out, "# zerog sysid calibration (protos/calibration.proto)\n" + text);
  std::printf("%s%s\nwrote %s\n", sources.c_str(), fit.BriefReport().c_str(), out.c_str());
  return 0;
}

}  // namespace zerog::cli
