// Trained policies that several tests fly, each trained once per build folder into its test cache.
#pragma once

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <functional>
#include <string>

#include "tests/test_util.h"

namespace zerog::testing {

// The trained policy of the paper config, trained once into the build's test cache (about 2 to 6 minutes on
// this machine, a minute on 16 idle cores) and reused by later runs.
// A default run of `config` (20,000 episodes), trained once per build folder and config text: an edited config
// trains again.
inline std::string TrainedPolicy(const std::string& config = PaperConfigPath(), const std::string& cache = "hil-run") {
  char key[32];
  std::snprintf(key, sizeof key, "-%016zx", std::hash<std::string>{}(ReadText(config)));
  const std::string dir = std::string(ZEROG_TEST_CACHE_DIR) + "/" + cache + key;
  const std::string policy = dir + "/policy.pb";
  // Several tests share one cached run and ctest runs them in parallel: the first trains, the others wait for it.
  std::filesystem::create_directories(ZEROG_TEST_CACHE_DIR);
  const int lock = open((dir + ".lock").c_str(), O_CREAT | O_RDWR, 0644);
  EXPECT_GE(lock, 0) << dir << ".lock: " << std::strerror(errno);
  if (lock >= 0) flock(lock, LOCK_EX);
  if (!std::filesystem::exists(policy)) {
    const auto run = Zerog("train --config " + config + " --out " + dir + " --episodes 20000");
    EXPECT_EQ(run.code, 0) << run.out;
  }
  if (lock >= 0) close(lock);  // and with it the lock
  return policy;
}

inline std::string LabConfigPath() { return std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-floor.pbtxt"; }

}  // namespace zerog::testing
