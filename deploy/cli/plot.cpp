// zerog plot compare RUN_A RUN_B [--out PNG]: the training curves of two run folders on one chart.
#include <cstdio>
#include <filesystem>

#include "common/args.h"
#include "deploy/cli/commands.h"
#include "learner/training_session.h"

namespace zerog::cli {

int Plot(const std::vector<std::string>& argv) {
  const Args args(argv, {"out"}, {});
  const auto& pos = args.positional();
  if (pos.size() != 3 || pos[0] != "compare")
    throw UsageError("usage: zerog plot compare RUN_A RUN_B [--out PNG]");
  const std::string png = args.GetOr("out", (std::filesystem::path(pos[1]) / "compare.png").string());
  const Status plotted = learner::PlotTraining({pos[1], pos[2]}, png);
  if (!plotted.ok()) throw UsageError(plotted.message());
  std::printf("wrote %s\n", png.c_str());
  return 0;
}

}  // namespace zerog::cli
