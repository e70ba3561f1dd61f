// The zerog tool as a user runs it: a real process, its exit code, its stdout and stderr.
#include <gtest/gtest.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sys/wait.h>
#include <unistd.h>

#include <sstream>
#include <vector>

#include "common/config.h"
#include "common/episode.h"
#include "common/mpc_reference.h"
#include "common/trajectory_csv.h"
#include "common/uncertainty.h"
#include "common/sysid/excitation.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

using testing::TempDir;
using testing::WriteText;
using testing::Zerog;
using testing::CliRun;
using testing::ReadText;

const std::string kConfig = " --config " + testing::PaperConfigPath();

// The 9 numbers of a printed row.
std::vector<double> Numbers(const std::string& row) {
  std::vector<double> v;
  std::istringstream in(row);
  for (std::string cell; std::getline(in, cell, ',');) v.push_back(std::stod(cell));
  return v;
}

TEST(ZerogCli, MpcPrintsTheSolutionForEachRow) {
  const std::string dir = TempDir("mpc");
  const std::string states = WriteText(dir, "s.csv", "x,y,vx,vy,theta,omega\n0.5,-0.2,0,0.01,0.3,0\n\n0,0,0,0,0,0\n");
  const CliRun r = Zerog("mpc" + kConfig + " --states " + states);
  ASSERT_EQ(r.code, 0) << r.out;
  std::istringstream lines(r.out);
  std::string header, row1, row2, extra;
  std::getline(lines, header);
  std::getline(lines, row1);
  std::getline(lines, row2);
  EXPECT_EQ(header, "Fx,Fy,M,dx,dy,dvx,dvy,dtheta,domega");
  EXPECT_FALSE(std::getline(lines, extra)) << "one row per state (the blank line is skipped): " << r.out;
  // Every column of both rows against the library at the same state: u*_0 in the body frame, then s'.
  MpcReference mpc(testing::PaperConfig());
  const std::string rows[] = {row1, row2};
  State states_in[2];
  states_in[0] << 0.5, -0.2, 0, 0.01, 0.3, 0;
  states_in[1] = State::Zero();
  for (int k = 0; k < 2; ++k) {
    MpcSolution sol;
    ASSERT_TRUE(mpc.Solve(states_in[k], &sol).ok());
    const std::vector<double> printed = Numbers(rows[k]);
    ASSERT_EQ(printed.size(), 9u) << rows[k];
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(printed[i], sol.input_body[i], 1e-8) << "row " << k << " column " << i;
    for (int i = 0; i < 6; ++i)
      EXPECT_NEAR(printed[3 + i], sol.derivative[i], 1e-8) << "row " << k << " column " << 3 + i;
  }
  // At the origin at rest the MPC asks for nothing.
  for (double v : Numbers(row2)) EXPECT_NEAR(v, 0.0, 1e-12) << row2;
  // Away from it, it pushes back toward the origin (x > 0 in the lab frame: Fx_lab < 0).
  EXPECT_LT(Numbers(row1)[5], 0.0) << row1;  // dvx < 0
}

TEST(ZerogCli, MalformedStateRowNamesFileLineAndExpectation) {
  const std::string dir = TempDir("bad_rows");
  const std::string states = WriteText(dir, "s.csv", "0,0,0,0,0,0\n0.1,0.2,abc,0,0,0\n");
  const CliRun r = Zerog("mpc" + kConfig + " --states " + states);
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("s.csv:2"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("expected 6 finite numbers"), std::string::npos) << r.out;
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1) << r.out;
}

TEST(ZerogCli, TooFewColumnsAndNonFiniteValuesAreRejected) {
  const std::string dir = TempDir("few");
  for (const auto& [name, text] : {std::pair{"a.csv", "1,2,3\n"}, {"b.csv", "1,2,3,4,5,nan\n"},
                                   {"c.csv", "1,2,3,4,5,6,7\n"}}) {
    const CliRun r = Zerog("mpc" + kConfig + " --states " + WriteText(dir, name, text));
    EXPECT_EQ(r.code, 2) << name;
    EXPECT_NE(r.out.find(std::string(name) + ":1"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("expected 6 finite numbers"), std::string::npos) << r.out;
  }
  const CliRun empty = Zerog("mpc" + kConfig + " --states " + WriteText(dir, "d.csv", ""));
  EXPECT_EQ(empty.code, 2);
  EXPECT_NE(empty.out.find("d.csv"), std::string::npos) << empty.out;
}

TEST(ZerogCli, BadConfigIsOneLineAndExitCode2) {
  const std::string dir = TempDir("bad_config");
  const std::string config = WriteText(dir, "c.pbtxt", "name: \"x\"\nplatform { mass_kg: -3 }\n");
  const std::string states = WriteText(dir, "s.csv", "0,0,0,0,0,0\n");
  const CliRun r = Zerog("mpc --config " + config + " --states " + states);
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("c.pbtxt"), std::string::npos) << r.out;
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1) << r.out;
}

TEST(ZerogCli, UsageErrorsExitWith2) {
  EXPECT_EQ(Zerog("").code, 2);
  EXPECT_EQ(Zerog("fly-to-mars").code, 2);
  const CliRun missing = Zerog("mpc" + kConfig);
  EXPECT_EQ(missing.code, 2);
  EXPECT_NE(missing.out.find("missing --states"), std::string::npos) << missing.out;
  const CliRun unknown = Zerog("simulate" + kConfig + " --out /tmp/x --speed 3");
  EXPECT_EQ(unknown.code, 2);
  EXPECT_NE(unknown.out.find("unknown option --speed"), std::string::npos) << unknown.out;
  const CliRun choice = Zerog("simulate" + kConfig + " --out /tmp/x --controller pid");
  EXPECT_EQ(choice.code, 2);
  EXPECT_NE(choice.out.find("expected mpc|zero"), std::string::npos) << choice.out;
  EXPECT_EQ(Zerog("simulate" + kConfig + " --out /tmp/x --seed -4").code, 2);
}

TEST(ZerogCli, SimulateWritesTheTrajectoryAndASummary) {
  const std::string dir = TempDir("simulate");
  const CliRun r = Zerog("simulate" + kConfig + " --controller mpc --scenario paper-disturbance --out " + dir);
  ASSERT_EQ(r.code, 0) << r.out;
  // The summary is the episode's: the same scenario flown here by the library gives the same line.
  const auto config = testing::PaperConfig();
  EpisodeRunner runner(config);
  const EpisodeResult expected =
      runner.Run(ScenarioByName("paper-disturbance", config, config.seed()), MpcController(config), true);
  EXPECT_EQ(r.out.rfind(EpisodeSummaryLine(expected) + " controller=mpc scenario=paper-disturbance", 0), 0u)
      << r.out << "\nexpected: " << EpisodeSummaryLine(expected);
  EXPECT_EQ(ReadText(dir + "/trajectory.csv"), TrajectoryCsv(expected));
  std::ifstream csv(dir + "/trajectory.csv");
  ASSERT_TRUE(csv.good());
  int lines = 0;
  for (std::string l; std::getline(csv, l);) ++lines;
  EXPECT_EQ(lines, 1001);  // header + 100 s at 0.1 s
}

TEST(ZerogCli, SimulateIsReproducibleForASeed) {
  const std::string a = TempDir("seed_a"), b = TempDir("seed_b");
  ASSERT_EQ(Zerog("simulate" + kConfig + " --scenario random --seed 9 --out " + a).code, 0);
  ASSERT_EQ(Zerog("simulate" + kConfig + " --scenario random --seed 9 --out " + b).code, 0);
  std::ifstream fa(a + "/trajectory.csv"), fb(b + "/trajectory.csv");
  const std::string ta((std::istreambuf_iterator<char>(fa)), {}), tb((std::istreambuf_iterator<char>(fb)), {});
  EXPECT_FALSE(ta.empty());
  EXPECT_EQ(ta, tb);
}

}  // namespace
}  // namespace zerog
