// The libraries' dependency graph, as CMake configured it (build/library_graph.txt): no cycle, and flight
// software that brings no learner onto the platform.
#include <gtest/gtest.h>

#include <algorithm>
#include <functional>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "tests/test_util.h"

namespace zerog {
namespace {

using Graph = std::map<std::string, std::set<std::string>>;

// "target: dep;dep;..." lines; only zerog's own targets count (generator expressions such as
// $<LINK_ONLY:zerog_idl> included).
Graph ReadGraph() {
  Graph graph;
  std::istringstream in(testing::ReadText(ZEROG_LIBRARY_GRAPH));
  const std::regex name("zerog_[a-z_]+");
  for (std::string line; std::getline(in, line);) {
    const auto colon = line.find(':');
    if (colon == std::string::npos) continue;
    const std::string target = line.substr(0, colon), deps = line.substr(colon + 1);
    auto& edges = graph[target];
    for (auto it = std::sregex_iterator(deps.begin(), deps.end(), name); it != std::sregex_iterator(); ++it)
      edges.insert(it->str());
  }
  return graph;
}

// A cycle as "a -> b -> a", or empty.
std::string FindCycle(const Graph& graph) {
  std::map<std::string, int> state;  // 0 unseen, 1 on the path, 2 done
  std::vector<std::string> path;
  std::string cycle;
  std::function<bool(const std::string&)> visit = [&](const std::string& node) {
    state[node] = 1;
    path.push_back(node);
    if (const auto it = graph.find(node); it != graph.end())
      for (const std::string& next : it->second) {
        if (state[next] == 1) {
          for (auto at = std::find(path.begin(), path.end(), next); at != path.end(); ++at) cycle += *at + " -> ";
          cycle += next;
          return true;
        }
        if (state[next] == 0 && visit(next)) return true;
      }
    path.pop_back();
    state[node] = 2;
    return false;
  };
  for (const auto& [node, edges] : graph)
    if (state[node] == 0 && visit(node)) return cycle;
  return {};
}

std::set<std::string> Reachable(const Graph& graph, const std::string& from) {
  std::set<std::string> seen;
  std::vector<std::string> stack{from};
  while (!stack.empty()) {
    const std::string node = stack.back();
    stack.pop_back();
    if (const auto it = graph.find(node); it != graph.end())
      for (const std::string& next : it->second)
        if (seen.insert(next).second) stack.push_back(next);
  }
  return seen;
}

TEST(LibraryGraph, HasNoCycle) {
  const Graph graph = ReadGraph();
  for (const char* library : {"zerog_protos", "zerog_common", "zerog_sysid", "zerog_worker", "zerog_learner",
                              "zerog_edge", "zerog_ground", "zerog_platform_sim", "zerog_cli"})
    EXPECT_TRUE(graph.count(library)) << library << " missing from " << ZEROG_LIBRARY_GRAPH;
  EXPECT_EQ(FindCycle(graph), "");
  // The check itself finds one.
  Graph looped = graph;
  looped["zerog_common"].insert("zerog_cli");
  EXPECT_NE(FindCycle(looped), "");
}

// The platform runs the flight software: common/, protos/ and DDS, no learner, worker or CLI, and no Ceres,
// ZeroMQ, glog or BLAS in the edge agent's binary.
TEST(LibraryGraph, TheFlightSoftwareBringsNoLearner) {
  const std::set<std::string> flight = Reachable(ReadGraph(), "zerog_edge");
  EXPECT_TRUE(flight.count("zerog_common"));
  for (const char* library : {"zerog_learner", "zerog_worker", "zerog_sysid", "zerog_ground", "zerog_platform_sim",
                              "zerog_cli"})
    EXPECT_FALSE(flight.count(library)) << "zerog_edge depends on " << library;
  const auto ldd = testing::Shell(std::string("ldd ") + ZEROG_EDGE_BIN);
  ASSERT_EQ(ldd.code, 0) << ldd.out;
  EXPECT_NE(ldd.out.find("libddsc"), std::string::npos) << ldd.out;
  for (const char* library : {"libceres", "libzmq", "libglog", "libblas", "libatlas", "liblapack"})
    EXPECT_EQ(ldd.out.find(library), std::string::npos) << library << " in zerog-edge:\n" << ldd.out;
}

// The folders' own rule, from their README: what each may include. The CMake graph above is coarser (a library
// may include a header of one it does not link); this reads every #include "dir/..." of the sources.
TEST(LibraryGraph, EachFolderIncludesOnlyWhatItMayDependOn) {
  const std::map<std::string, std::set<std::string>> allowed = {
      {"common", {"common"}},
      {"common/sysid", {"common", "common/sysid"}},
      {"worker", {"common", "common/sysid", "worker"}},
      {"learner", {"common", "common/sysid", "worker", "learner"}},
      {"deploy/edge", {"common", "common/sysid", "deploy/edge"}},
      {"deploy/ground", {"common", "deploy/edge", "deploy/ground"}},
      {"deploy/platform_sim", {"common", "common/sysid", "deploy/edge", "deploy/platform_sim"}},
  };
  // The one deliberate exception: zerog-learner's --publish-domain hands the final policy to the platform.
  const std::set<std::string> exceptions = {"learner/learner_main.cpp -> deploy/ground"};
  const auto listed = testing::Shell(std::string("cd ") + ZEROG_SOURCE_DIR +
                                     " && grep -rH '^#include \"[a-z_]*/' common worker learner deploy/edge "
                                     "deploy/ground deploy/platform_sim --include='*.h' --include='*.cpp'");
  ASSERT_EQ(listed.code, 0) << listed.out;
  const std::regex line("([^:]+)/([^/:]+):#include \"(.+)/[^/]+\"");
  int includes = 0;
  std::istringstream in(listed.out);
  for (std::string text; std::getline(in, text);) {
    std::smatch m;
    ASSERT_TRUE(std::regex_search(text, m, line)) << text;
    const std::string folder = m[1], file = m[2], target = m[3];
    ASSERT_TRUE(allowed.count(folder)) << folder << " has no rule (" << text << ")";
    ++includes;
    if (allowed.at(folder).count(target) || exceptions.count(folder + "/" + file + " -> " + target)) continue;
    ADD_FAILURE() << folder << "/" << file << " includes " << target << "/, which " << folder << " may not depend on";
  }
  EXPECT_GT(includes, 100);
}

}  // namespace
}  // namespace zerog
