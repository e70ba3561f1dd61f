// The zerog tool as a user runs it: a real process, its exit code, its stdout and stderr.
#include <gtest/gtest.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sys/wait.h>
#include <unistd.h>

#include <sstream>

#include "common/config.h"
#include "common/mpc_reference.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

using testing::TempDir;
using testing::WriteText;
using testing::Zerog;
using testing::CliRun;

const std::string kConfig = " --config " + testing::PaperConfigPath();

TEST(ZerogCli, MpcPrintsTheSolutionForEachRow) {
  const std::string dir = TempDir("mpc");
  const std::string states = WriteText(dir, "s.csv", "x,y,vx,vy,theta,omega\n0.5,-0.2,0,0.01,0.3,0\n\n0,0,0,0,0,0\n");
  const CliRun r = Zerog("mpc" + kConfig + " --states " + states);
  ASSERT_EQ(r.code, 0) << r.out;
  std::istringstream lines(r.out);
  std::string header, row1, row2;
  std::getline(lines, header);
  std::getline(lines, row1);
  std::getline(lines, row2);
  EXPECT_EQ(header, "Fx,Fy,M,dx,dy,dvx,dvy,dtheta,domega");
  // Compare with the library at the same state.
  MpcReference mpc(testing::PaperConfig());
  MpcSolution sol;
  State s;
  s << 0.5, -0.2, 0, 0.01, 0.3, 0;
  ASSERT_TRUE(mpc.Solve(s, &sol));
  double fx = 0;
  ASSERT_EQ(std::sscanf(row1.c_str(), "%lf", &fx), 1);
  EXPECT_NEAR(fx, sol.input_body[0], 1e-8);
  EXPECT_EQ(row2.substr(0, 2), "0,");
  EXPECT_EQ(std::count(row1.begin(), row1.end(), ','), 8);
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
  EXPECT_EQ(Zerog("mpc" + kConfig + " --states " + WriteText(dir, "a.csv", "1,2,3\n")).code, 2);
  EXPECT_EQ(Zerog("mpc" + kConfig + " --states " + WriteText(dir, "b.csv", "1,2,3,4,5,nan\n")).code, 2);
  EXPECT_EQ(Zerog("mpc" + kConfig + " --states " + WriteText(dir, "c.csv", "1,2,3,4,5,6,7\n")).code, 2);
  EXPECT_EQ(Zerog("mpc" + kConfig + " --states " + WriteText(dir, "d.csv", "")).code, 2);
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
  EXPECT_NE(choice.out.find("expected mpc|zero"), std::string::npos) << choice.out;
  EXPECT_EQ(Zerog("simulate" + kConfig + " --out /tmp/x --seed -4").code, 2);
}

TEST(ZerogCli, SimulateWritesTheTrajectoryAndASummary) {
  const std::string dir = TempDir("simulate");
  const CliRun r = Zerog("simulate" + kConfig + " --controller mpc --scenario paper-disturbance --out " + dir);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("success="), std::string::npos);
  EXPECT_NE(r.out.find("nozzle_seconds="), std::string::npos);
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
