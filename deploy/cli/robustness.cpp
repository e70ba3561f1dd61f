// zerog robustness POLICY --out DIR [--episodes N] [--seed S] [--json]
// The robustness matrix: floor tilt {0, 0.1, 0.2, 0.3} deg x mass and inertia {-25 %, 0, +25 %} x nozzles
// {nominal, one at 70 %, one failed}, for the policy, the paper's MPC and the offset-free MPC, each under the
// policy's config (same sensing and estimator) and on the same episodes: the config's initial states, pushes and
// noise, with the cell's platform; the tilt's direction and the odd nozzle vary from episode to episode.
// Writes DIR/robustness.csv, robustness.json, heatmap_<controller>.png, and prints a Markdown table.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numbers>
#include <sstream>

#include "common/config.h"
#include "common/files.h"
#include "common/args.h"
#include "deploy/cli/evaluation.h"
#include "common/gnuplot.h"
#include "deploy/cli/commands.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;

constexpr double kTiltsDeg[] = {0, 0.1, 0.2, 0.3};
constexpr double kMassChanges[] = {-0.25, 0, 0.25};
enum class Nozzles { kNominal, kOneAt70, kOneFailed };
constexpr Nozzles kNozzleCases[] = {Nozzles::kNominal, Nozzles::kOneAt70, Nozzles::kOneFailed};
const char* NozzleName(Nozzles n) {
  return n == Nozzles::kNominal ? "nominal" : n == Nozzles::kOneAt70 ? "one at 70 %" : "one failed";
}
const char* NozzleKey(Nozzles n) { return n == Nozzles::kNominal ? "nominal" : n == Nozzles::kOneAt70 ? "70" : "failed"; }

struct Cell {
  double tilt_deg, mass_change;
  Nozzles nozzles;
};

struct Row {
  Cell cell;
  std::string controller;
  EpisodeStats stats;
};

// Episode i of a cell: the platform of the cell; the tilt's direction and the odd nozzle from i (the same for every
// controller).
void ApplyCell(const Cell& c, const pb::ExperimentConfig& config, int i, EpisodeConditions& cond) {
  cond.truth = PlatformTruth::Nominal(config);
  cond.truth.mass_kg *= 1 + c.mass_change;
  cond.truth.inertia_kgm2 *= 1 + c.mass_change;
  const double direction = 2 * std::numbers::pi * std::fmod(0.6180339887498949 * i, 1.0);
  cond.truth.tilt_accel_mps2 =
      kGravityMps2 * std::sin(DegToRad(c.tilt_deg)) * Eigen::Vector2d(std::cos(direction), std::sin(direction));
  const int odd = i % kNozzleCount;
  if (c.nozzles == Nozzles::kOneAt70) cond.truth.force_scale[odd] = 0.7;
  if (c.nozzles == Nozzles::kOneFailed) cond.truth.failed_nozzle = odd;
}

Status Heatmap(const std::vector<Row>& rows, const std::string& controller, const std::string& dir) {
  const std::string data = (fs::path(dir) / ("heatmap_" + controller + ".dat")).string();
  std::ostringstream d;
  for (double tilt : kTiltsDeg) {
    for (const Row& r : rows)
      if (r.controller == controller && r.cell.tilt_deg == tilt) d << 100 * r.stats.held_success_rate() << " ";
    d << "\n";
  }
  WriteFileOrThrow(data, d.str());
  std::ostringstream g;
  g << "set terminal pngcairo size 1100,520 font 'sans,11'\n"
    << "set output '" << (fs::path(dir) / ("heatmap_" + controller + ".png")).string() << "'\n"
    << "set title 'held success (%), " << controller << "'\n"
    << "set palette defined (0 '#b2182b', 50 '#f4a582', 90 '#fddbc7', 99 '#d1e5f0', 100 '#2166ac')\n"
    << "set cbrange [0:100]\nset xrange [-0.5:8.5]\nset yrange [-0.5:3.5]\n"
    << "set ytics ('0 deg' 0, '0.1 deg' 1, '0.2 deg' 2, '0.3 deg' 3)\nset ylabel 'floor tilt'\n"
    << "set xtics (";
  int x = 0;
  for (double m : kMassChanges)
    for (Nozzles n : kNozzleCases) {
      // Tic labels are formats to gnuplot: every % is written %%.
      std::string name = NozzleName(n);
      for (std::size_t at = name.find('%'); at != std::string::npos; at = name.find('%', at + 2)) name.insert(at, "%");
      char label[96];
      std::snprintf(label, sizeof label, "%s\"m %+.0f%%%%\\n%s\" %d", x ? ", " : "", 100 * m, name.c_str(), x);
      g << label;
      ++x;
    }
  g << ")\nset bmargin 5\nset xlabel 'mass and inertia, nozzles' offset 0,-1\n"
    << "plot '" << data << "' matrix with image notitle, '' matrix using 1:2:(sprintf('%.0f', $3)) with labels "
    << "notitle\n";
  return RunGnuplot(g.str());
}

}  // namespace

int Robustness(const std::vector<std::string>& argv) {
  const Args args(argv, {"out", "episodes", "seed", "config"}, {"json"});
  if (args.positional().size() != 1) throw UsageError("expected one POLICY file");
  const std::string policy_path = args.positional()[0], dir = args.Require("out");
  pb::PolicySnapshot snapshot;
  if (const Status s = ReadPolicy(policy_path, &snapshot); !s.ok()) throw UsageError(s.message());
  pb::ExperimentConfig fallback;
  if (!snapshot.has_training_config()) {
    const std::string beside = (fs::path(policy_path).parent_path() / "config.pbtxt").string();
    const std::string path = args.GetOr("config", beside);
    if (!fs::exists(path)) throw UsageError("the policy has no training_config: give --config FILE");
    fallback = LoadConfig(path);
  }
  std::optional<pb::ExperimentConfig> episodes_config;
  if (const auto path = args.Get("config")) episodes_config = LoadConfig(*path);
  const Contender policy = PolicyContender(snapshot, fallback, episodes_config);
  std::vector<Contender> contenders = {policy, MpcContender(policy.config, false)};
  if (policy.config.estimator().enabled()) contenders.push_back(MpcContender(policy.config, true));
  const auto episodes = args.GetUint("episodes", 50);
  if (episodes < 1 || episodes > 100000) throw UsageError("--episodes: expected 1..100000 per cell");
  const std::uint64_t seed = args.GetUint("seed", 1);
  fs::create_directories(dir);

  std::vector<Row> rows;
  const int cells = std::size(kTiltsDeg) * std::size(kMassChanges) * std::size(kNozzleCases);
  int done = 0;
  for (double tilt : kTiltsDeg)
    for (double mass : kMassChanges)
      for (Nozzles nozzles : kNozzleCases) {
        const Cell cell{tilt, mass, nozzles};
        for (const Contender& c : contenders) {
          const EpisodeStats s = RunEpisodes(c, static_cast<int>(episodes), seed, [&](int i, EpisodeConditions& e) {
            ApplyCell(cell, c.config, i, e);
          });
          rows.push_back({cell, c.name, s});
        }
        std::fprintf(stderr, "zerog robustness: cell %d of %d (tilt %.1f deg, mass %+.0f %%, nozzles %s)\n", ++done,
                     cells, tilt, 100 * mass, NozzleName(nozzles));
      }

  std::ostringstream csv, js, md;
  csv << "tilt_deg,mass_change,nozzles,controller,episodes,held_success_rate,success_rate,steady_offset_m,"
         "nozzle_seconds\n";
  js << "{\"policy\":\"" << policy_path << "\",\"episodes_per_cell\":" << episodes << ",\"cells\":[";
  md << "| tilt | mass | nozzles |";
  for (const Contender& c : contenders) md << " " << c.name << ": held, offset, nozzle-s |";
  md << "\n|---|---|---|";
  for (std::size_t k = 0; k < contenders.size(); ++k) md << "---|";
  md << "\n";
  for (std::size_t k = 0; k < rows.size(); ++k) {
    const Row& r = rows[k];
    char line[256];
    std::snprintf(line, sizeof line, "%g,%g,%s,%s,%d,%.4f,%.4f,%.5f,%.3f\n", r.cell.tilt_deg, r.cell.mass_change,
                  NozzleKey(r.cell.nozzles), r.controller.c_str(), r.stats.episodes, r.stats.held_success_rate(),
                  r.stats.success_rate(), r.stats.mean_steady_offset_m, r.stats.mean_nozzle_seconds);
    csv << line;
    std::snprintf(line, sizeof line,
                  "%s{\"tilt_deg\":%g,\"mass_change\":%g,\"nozzles\":\"%s\",\"controller\":\"%s\","
                  "\"held_success_rate\":%.4f,\"success_rate\":%.4f,\"steady_offset_m\":%.5f,\"nozzle_seconds\":%.3f}",
                  k ? "," : "", r.cell.tilt_deg, r.cell.mass_change, NozzleKey(r.cell.nozzles), r.controller.c_str(),
                  r.stats.held_success_rate(), r.stats.success_rate(), r.stats.mean_steady_offset_m,
                  r.stats.mean_nozzle_seconds);
    js << line;
    if (k % contenders.size() == 0) {
      std::snprintf(line, sizeof line, "| %.1f° | %+.0f %% | %s |", r.cell.tilt_deg, 100 * r.cell.mass_change,
                    NozzleName(r.cell.nozzles));
      md << line;
    }
    std::snprintf(line, sizeof line, " %.0f %%, %.1f mm, %.1f |", 100 * r.stats.held_success_rate(),
                  1000 * r.stats.mean_steady_offset_m, r.stats.mean_nozzle_seconds);
    md << line;
    if (k % contenders.size() == contenders.size() - 1) md << "\n";
  }
  js << "]}";
  WriteFileOrThrow((fs::path(dir) / "robustness.csv").string(), csv.str());
  WriteFileOrThrow((fs::path(dir) / "robustness.json").string(), js.str() + "\n");
  WriteFileOrThrow((fs::path(dir) / "robustness.md").string(), md.str());
  Status plotted = Status::Ok();
  for (const Contender& c : contenders)
    if (Status s = Heatmap(rows, c.name, dir); !s.ok()) plotted = s;
  if (args.Has("json")) {
    std::printf("%s\n", js.str().c_str());
  } else {
    std::printf("%s", md.str().c_str());
    std::printf("wrote %s/robustness.csv, robustness.json, robustness.md%s\n", dir.c_str(),
                plotted.ok() ? ", heatmap_*.png" : (" (no heatmaps: " + plotted.message() + ")").c_str());
  }
  return 0;
}

}  // namespace zerog::cli
