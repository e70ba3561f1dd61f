#include "deploy/cli/plot.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "common/config.h"
#include "common/files.h"
#include "deploy/cli/args.h"
#include "deploy/cli/train.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;

struct Curve {
  std::string label;
  std::vector<std::pair<double, double>> points;  // episodes, mean return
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
    if (std::sscanf(line.c_str(), "%lf,%lf,%lf,%lf", &update, &episodes, &success, &ret) == 4 && std::isfinite(ret))
      curve->points.emplace_back(episodes, ret);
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
  double scale = 0;
  for (std::size_t i = 0; i < run_dirs.size(); ++i) {
    if (!ReadCurve(run_dirs[i], &curves[i], error)) return false;
    for (const auto& [e, r] : curves[i].points) scale = std::max(scale, std::abs(r));
  }
  if (scale == 0) scale = 1;
  std::ostringstream gp;
  gp << "set terminal pngcairo size 1000,600 font ',11'\n"
     << "set output '" << png << "'\n"
     << "set title 'Normalized average cumulative reward in training (paper Fig. 3)'\n"
     << "set xlabel 'episodes'\nset ylabel 'mean episode return / max |mean return| (-)'\n"
     << "set grid\nset key bottom right\n";
  gp << "plot ";
  for (std::size_t i = 0; i < curves.size(); ++i)
    gp << (i ? ", " : "") << "'-' using 1:2 with lines lw 2 title '" << curves[i].label << "'";
  gp << "\n";
  for (const auto& c : curves) {
    for (const auto& [e, r] : c.points) gp << e << " " << r / scale << "\n";
    gp << "e\n";
  }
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
