#include "common/scenario_report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <string>
#include <utility>

#include "common/files.h"
#include "common/trajectory_csv.h"
#include "common/gnuplot.h"

namespace zerog {
namespace fs = std::filesystem;

namespace {

// The paper's "predefined range" that the errors must stay in once the platform is back.
bool WithinErrorRange(const State& s, const pb::SuccessCriteria& c) {
  return s.head<2>().norm() <= c.position_m() && std::abs(WrapAngle(s[kTheta])) <= DegToRad(c.attitude_deg());
}

}  // namespace

std::vector<PushRecovery> Recoveries(const EpisodeResult& r, const EpisodeConditions& cond,
                                     const pb::SuccessCriteria& criteria) {
  std::vector<PushRecovery> out;
  // A push scripted for after the flight's end (a shortened --duration) never happened.
  std::size_t count = 0;
  while (count < cond.pushes.size() && cond.pushes[count].time_s < r.duration_s) ++count;
  for (std::size_t i = 0; i < count; ++i) {
    const double start = cond.pushes[i].time_s;
    const bool last_window = i + 1 == count;
    const double end = last_window ? r.duration_s + 1 : cond.pushes[i + 1].time_s;
    std::vector<std::pair<double, const State*>> window;
    for (const StepRecord& s : r.steps)
      if (s.time_s >= start && s.time_s < end) window.emplace_back(s.time_s, &s.state);
    if (last_window || window.empty()) window.emplace_back(r.duration_s, &r.final_state);
    const auto stabilized = [&](std::size_t k) { return IsStabilized(*window[k].second, criteria); };

    PushRecovery p;
    p.time_s = start;
    p.window_end_s = last_window ? r.duration_s : end;
    const State& final_state = *window.back().second;
    p.position_error_m = final_state.head<2>().norm();
    p.attitude_error_deg = RadToDeg(std::abs(WrapAngle(final_state[kTheta])));
    p.in_range_at_end = WithinErrorRange(final_state, criteria);
    // The errors stay in the range from `held` on; the push shows from `shown` on (some samples show it late: the
    // step at its time, a velocity estimated over past poses), and a push never shown is recovered at once.
    std::size_t held = window.size();
    while (held > 0 && WithinErrorRange(*window[held - 1].second, criteria)) --held;
    std::size_t shown = 0;
    while (shown < window.size() && stabilized(shown)) ++shown;
    if (shown == window.size()) {
      p.return_time_s = 0;
    } else {
      for (std::size_t k = std::max(held, shown + 1); k < window.size() && p.return_time_s < 0; ++k)
        if (stabilized(k)) p.return_time_s = window[k].first - start;
    }
    p.recovered = p.in_range_at_end && p.return_time_s >= 0;
    out.push_back(p);
  }
  return out;
}

std::string RecoveryLine(std::size_t number, const PushRecovery& p) {
  const char* verdict = p.recovered            ? "recovered"
                        : !p.in_range_at_end ? "NOT recovered (outside the range at the end)"
                                             : "NOT recovered (never back to the stabilization condition)";
  char back[96];
  if (p.return_time_s >= 0)
    std::snprintf(back, sizeof back, "back after %.1f s", p.return_time_s);
  else
    std::snprintf(back, sizeof back, "not back by %.1f s (%.1f s after the push)", p.window_end_s,
                  p.window_end_s - p.time_s);
  char line[320];
  std::snprintf(line, sizeof line, "push %zu at %5.1f s: %s  %s  position error %.4f m  attitude error %.2f deg", number,
                p.time_s, verdict, back, p.position_error_m, p.attitude_error_deg);
  return line;
}

namespace {

Status PlotScenario(const EpisodeConditions& cond, const std::string& dir) {
  const std::string csv = (fs::path(dir) / "trajectory.csv").string();
  std::ostringstream gp;
  gp << "set terminal pngcairo size 1100,700 font ',11'\nset datafile separator ','\nset grid\n";
  gp << "set output '" << (fs::path(dir) / "errors.png").string() << "'\n"
     << "set multiplot layout 2,1 title 'paper-disturbance: errors against time (pushes marked)'\n";
  for (const Push& p : cond.pushes)
    gp << "set arrow from " << p.time_s << ", graph 1 to " << p.time_s << ", graph 0.75 lc rgb 'red' lw 2\n";
  gp << "set ylabel 'position error (m)'\nset xlabel 'time (s)'\n"
     << "plot '" << csv << "' every ::1 using 1:(sqrt($2**2+$3**2)) with lines lw 2 title '|r|', "
     << "0.05 with lines dt 2 lc rgb 'black' title '0.05 m'\n"
     << "set ylabel 'attitude error (deg)'\n"
     << "plot '" << csv << "' every ::1 using 1:(abs($6)*180/pi) with lines lw 2 title '|theta|', "
     << "5 with lines dt 2 lc rgb 'black' title '5 deg'\n"
     << "unset multiplot\nunset arrow\n";
  gp << "set output '" << (fs::path(dir) / "nozzles.png").string() << "'\n"
     << "set multiplot layout 8,1 margins 0.07,0.98,0.08,0.94 spacing 0,0.015 "
        "title 'nozzle pulses (fraction of each 0.1 s step open)'\n"
     << "set yrange [0:1.05]\nset ytics 1\nunset xlabel\nset format x ''\n";
  for (int i = 0; i < kNozzleCount; ++i) {
    if (i == kNozzleCount - 1) gp << "set xlabel 'time (s)'\nset format x '%g'\n";
    gp << "set ylabel 'n" << i << "'\nplot '" << csv << "' every ::1 using 1:" << 11 + i
       << " with impulses lc rgb 'navy' notitle\n";
  }
  gp << "unset multiplot\n";
  return RunGnuplot(gp.str());
}

}  // namespace

void ReportScenario(const EpisodeResult& r, const EpisodeConditions& cond, const pb::ExperimentConfig& config,
                    const std::string& name, const std::string& dir, bool json) {
  WriteFileOrThrow((fs::path(dir) / "trajectory.csv").string(), TrajectoryCsv(r));
  const auto recoveries = Recoveries(r, cond, config.success());
  const Status plotted = PlotScenario(cond, dir);

  std::ostringstream js;
  js << "{\"scenario\":\"" << name << "\",\"success_rate\":" << (r.success ? 1 : 0)
     << ",\"final_position_error_m\":" << r.final_position_error_m
     << ",\"final_attitude_error_deg\":" << r.final_attitude_error_deg << ",\"nozzle_seconds\":" << r.nozzle_seconds
     << ",\"pushes\":[";
  for (std::size_t i = 0; i < recoveries.size(); ++i) {
    const auto& p = recoveries[i];
    js << (i ? "," : "") << "{\"time_s\":" << p.time_s << ",\"recovered\":" << (p.recovered ? "true" : "false")
       << ",\"position_error_m\":" << p.position_error_m << ",\"attitude_error_deg\":" << p.attitude_error_deg
       << ",\"return_time_s\":";
    if (p.return_time_s >= 0) js << p.return_time_s;
    else js << "null";  // never back in the window
    js << "}";
  }
  js << "]}";
  WriteFileOrThrow((fs::path(dir) / "summary.json").string(), js.str() + "\n");
  if (json) {
    std::printf("%s\n", js.str().c_str());
  } else {
    std::printf("%s\n", EpisodeSummaryLine(r).c_str());
    for (std::size_t i = 0; i < recoveries.size(); ++i) std::printf("%s\n", RecoveryLine(i + 1, recoveries[i]).c_str());
    std::printf("wrote %s/trajectory.csv, summary.json%s\n", dir.c_str(),
                plotted.ok() ? ", errors.png, nozzles.png" : (" (no plots: " + plotted.message() + ")").c_str());
  }
}


}  // namespace zerog
