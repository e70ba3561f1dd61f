#include "deploy/cli/scenario_report.h"

#include <cstdio>
#include <filesystem>
#include <sstream>

#include "common/files.h"
#include "common/trajectory_csv.h"
#include "deploy/cli/plot.h"

namespace zerog::cli {
namespace fs = std::filesystem;


std::vector<PushRecovery> Recoveries(const EpisodeResult& r, const EpisodeConditions& cond,
                                     const pb::SuccessCriteria& criteria) {
  std::vector<PushRecovery> out;
  for (std::size_t i = 0; i < cond.pushes.size(); ++i) {
    const double start = cond.pushes[i].time_s;
    const double end = i + 1 < cond.pushes.size() ? cond.pushes[i + 1].time_s : r.duration_s + 1;
    PushRecovery p;
    p.time_s = start;
    double since = -1;
    const StepRecord* last = nullptr;
    for (const StepRecord& s : r.steps) {
      if (s.time_s < start || s.time_s >= end) continue;
      last = &s;
      if (IsStabilized(s.state, criteria)) {
        if (since < 0) since = s.time_s;
      } else {
        since = -1;
      }
    }
    const State final_state = (i + 1 == cond.pushes.size() || !last) ? r.final_state : last->state;
    p.position_error_m = final_state.head<2>().norm();
    p.attitude_error_deg = RadToDeg(std::abs(final_state[kTheta]));
    p.recovered = IsStabilized(final_state, criteria);
    p.recovery_time_s = p.recovered && since >= 0 ? since - start : -1;
    out.push_back(p);
  }
  return out;
}

namespace {

bool PlotScenario(const EpisodeResult& r, const EpisodeConditions& cond, const std::string& dir, std::string* error) {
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
  (void)r;
  return RunGnuplot(gp.str(), error);
}

}  // namespace

void ReportScenario(const EpisodeResult& r, const EpisodeConditions& cond, const pb::ExperimentConfig& config,
                    const std::string& name, const std::string& dir, bool json) {
  WriteFileOrThrow((fs::path(dir) / "trajectory.csv").string(), TrajectoryCsv(r));
  const auto recoveries = Recoveries(r, cond, config.success());
  std::string plot_error;
  const bool plotted = PlotScenario(r, cond, dir, &plot_error);

  std::ostringstream js;
  js << "{\"scenario\":\"" << name << "\",\"success_rate\":" << (r.success ? 1 : 0)
     << ",\"final_position_error_m\":" << r.final_position_error_m
     << ",\"final_attitude_error_deg\":" << r.final_attitude_error_deg << ",\"nozzle_seconds\":" << r.nozzle_seconds
     << ",\"pushes\":[";
  for (std::size_t i = 0; i < recoveries.size(); ++i) {
    const auto& p = recoveries[i];
    js << (i ? "," : "") << "{\"time_s\":" << p.time_s << ",\"recovered\":" << (p.recovered ? "true" : "false")
       << ",\"position_error_m\":" << p.position_error_m << ",\"attitude_error_deg\":" << p.attitude_error_deg
       << ",\"recovery_time_s\":" << p.recovery_time_s << "}";
  }
  js << "]}";
  WriteFileOrThrow((fs::path(dir) / "summary.json").string(), js.str() + "\n");
  if (json) {
    std::printf("%s\n", js.str().c_str());
  } else {
    std::printf("%s\n", EpisodeSummaryLine(r).c_str());
    for (std::size_t i = 0; i < recoveries.size(); ++i) {
      const auto& p = recoveries[i];
      std::printf("push %zu at %5.1f s: %s  position error %.4f m  attitude error %.2f deg  recovery time %.1f s\n",
                  i + 1, p.time_s, p.recovered ? "recovered" : "NOT recovered", p.position_error_m,
                  p.attitude_error_deg, p.recovery_time_s);
    }
    std::printf("wrote %s/trajectory.csv, summary.json%s\n", dir.c_str(),
                plotted ? ", errors.png, nozzles.png" : (" (no plots: " + plot_error + ")").c_str());
  }
}


}  // namespace zerog::cli
