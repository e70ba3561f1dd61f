// Helpers shared by the tests: the default config and a config edited in text form.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <gtest/gtest.h>
#include <string>

#include "common/config.h"
#include "tests/child_process.h"

namespace zerog::testing {

inline std::string PaperConfigPath() { return std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt"; }
inline pb::ExperimentConfig PaperConfig() { return LoadConfig(PaperConfigPath()); }

// The paper config with every source of uncertainty switched off: the nominal platform.
inline pb::ExperimentConfig NominalConfig() {
  auto config = PaperConfig();
  auto* u = config.mutable_uncertainty();
  u->mutable_tilt()->set_enabled(false);
  u->mutable_pushes()->set_enabled(false);
  u->mutable_model_error()->set_enabled(false);
  u->mutable_nozzles()->set_enabled(false);
  u->mutable_sensing()->set_enabled(false);
  return config;
}

// The zerog tool as a user runs it: a real process, its exit code, stdout and stderr together.
struct CliRun {
  int code;
  std::string out;
};

// A shell command line as a user types it: its exit code, stdout and stderr together.
inline CliRun Shell(const std::string& command) {
  FILE* p = popen((command + " 2>&1").c_str(), "r");
  std::string out;
  std::array<char, 4096> buf;
  while (std::size_t n = std::fread(buf.data(), 1, buf.size(), p)) out.append(buf.data(), n);
  const int status = pclose(p);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

inline CliRun Zerog(const std::string& args) { return Shell(std::string(ZEROG_CLI) + " " + args); }

// A fresh folder under the system's temp directory, unique per test process.
inline std::string TempDir(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() / ("zerog_test_" + name + "_" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

inline std::string WriteText(const std::string& dir, const std::string& name, const std::string& text) {
  const std::string path = dir + "/" + name;
  std::ofstream(path) << text;
  return path;
}

inline std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// The paper config scaled down: batches of 10 short episodes, evaluation and checkpoint every update.
inline std::string TinyConfig(const std::string& dir, const std::string& name = "tiny.pbtxt",
                              const std::string& extra_from = "", const std::string& extra_to = "") {
  std::string text = ReadText(testing::PaperConfigPath());
  const auto replace = [&](const std::string& from, const std::string& to) {
    const auto at = text.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    if (at != std::string::npos) text.replace(at, from.size(), to);
  };
  replace("episodes_per_batch: 200", "episodes_per_batch: 10");
  replace("train_time_limit_s: 60", "train_time_limit_s: 5");
  replace("test_time_limit_s: 100", "test_time_limit_s: 5");
  replace("eval_every: 10", "eval_every: 1");
  replace("eval_episodes: 100", "eval_episodes: 4");
  replace("checkpoint_every: 10", "checkpoint_every: 1");
  replace("minibatch_size: 4096", "minibatch_size: 128");
  if (!extra_from.empty()) replace(extra_from, extra_to);
  return WriteText(dir, name, text);
}

}  // namespace zerog::testing
