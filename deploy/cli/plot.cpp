#include "deploy/cli/plot.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "common/config.h"
#include "common/files.h"
#include "common/args.h"
#include "deploy/cli/train.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;

struct Curve {
  std::string label;
  std::vector<std::pair<double, double>> points;  // episodes, mean return
  std::vector<std::pair<double, double>> success;  // episodes, training success rate
  double low = 0, high = 0;                         // lowest and highest mean return of the run
};

bool ReadCurve(const std::string& dir, Curve* curve, std::string* error) {
  std::string text;
  if (!ReadFile((fs::path(dir) / "metrics.csv").string(), &text, error)) return false;
  std::istringstream lines(text);
  std::string line;
  std::getline(lines, line);
  if (line.rfind("update,episodes,success_rate,mean_return", 0) != 0) {
    *error = dir + "/metrics.csv: not a zerog metrics file (expected header update,episodes,success_rate,mean_return,...)";
    return false;
  }
  while (std::getline(lines, line)) {
    double update, episodes, success, ret;
    if (std::sscanf(line.c_str(), "%lf,%lf,%lf,%lf", &update, &episodes, &success, &ret) == 4 && std::isfinite(ret)) {
      curve->points.emplace_back(episodes, ret);
      curve->success.emplace_back(episodes, 100 * success);
      curve->low = curve->points.size() == 1 ? ret : std::min(curve->low, ret);
      curve->high = curve->points.size() == 1 ? ret : std::max(curve->high, ret);
    }
  }
  if (curve->points.empty()) {
    *error = dir + "/metrics.csv: no rows";
    return false;
  }
  curve->label = fs::path(dir).filename().string();
  try {
    curve->label = LoadConfig((fs::path(dir) / "config.pbtxt").string()).name();
  } catch (const ConfigError&) {
    // keep the folder name
  }
  return true;
}

}  // namespace

bool RunGnuplot(const std::string& script, std::string* error) {
  const std::string path = (fs::temp_directory_path() / ("zerog_plot_" + std::to_string(::getpid()) + ".gp")).string();
  WriteFileOrThrow(path, script);
  const std::string cmd = "gnuplot " + path + " 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  std::string out;
  char buf[512];
  while (p && std::fgets(buf, sizeof buf, p)) out += buf;
  const int status = p ? pclose(p) : -1;
  fs::remove(path);
  if (status != 0) {
    *error = "gnuplot failed (is gnuplot-nox installed?): " + out;
    return false;
  }
  return true;
}

bool PlotTraining(const std::vector<std::string>& run_dirs, const std::string& png, std::string* error) {
  std::vector<Curve> curves(run_dirs.size());
  for (std::size_t i = 0; i < run_dirs.size(); ++i)
    if (!ReadCurve(run_dirs[i], &curves[i], error)) return false;
  // Runs with different rewards (PPO-MPC, PPO-only) have returns on different scales, so each curve is
  // normalized to its own range (0 = worst batch, 1 = best); the success rate below is the yardstick they share.
  std::ostringstream gp;
  gp << "set terminal pngcairo size 1000,800 font ',11'\n"
     << "set output '" << png << "'\n"
     << "set multiplot layout 2,1 title 'Training (paper Fig. 3)'\n"
     << "set grid\nset key bottom right\nset xlabel 'episodes'\n"
     << "set ylabel 'normalized mean return (0 worst, 1 best batch)'\n";
  const auto series = [&](auto member, const char* ylabel) {
    if (ylabel) gp << "set ylabel '" << ylabel << "'\n";
    gp << "plot ";
    for (std::size_t i = 0; i < curves.size(); ++i)
      gp << (i ? ", " : "") << "'-' using 1:2 with lines lw 2 title '" << curves[i].label << "'";
    gp << "\n";
    for (const auto& c : curves) {
      const bool normalize = member == &Curve::points && c.high > c.low;
      for (const auto& [e, v] : c.*member) gp << e << " " << (normalize ? (v - c.low) / (c.high - c.low) : v) << "\n";
      gp << "e\n";
    }
  };
  series(&Curve::points, nullptr);
  gp << "set yrange [0:100]\n";
  series(&Curve::success, "training success rate (%)");
  gp << "unset multiplot\n";
  return RunGnuplot(gp.str(), error);
}

int Plot(const std::vector<std::string>& argv) {
  const Args args(argv, {"out"}, {});
  const auto& pos = args.positional();
  if (pos.size() != 3 || pos[0] != "compare")
    throw UsageError("usage: zerog plot compare RUN_A RUN_B [--out PNG]");
  const std::string png = args.GetOr("out", (fs::path(pos[1]) / "compare.png").string());
  std::string error;
  if (!PlotTraining({pos[1], pos[2]}, png, &error)) throw UsageError(error);
  std::printf("wrote %s\n", png.c_str());
  return 0;
}

}  // namespace zerog::cli
