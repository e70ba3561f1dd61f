// Child processes for tests and benchmarks (no GoogleTest here, so that benchmarks can use it too).
#pragma once

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <iterator>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace zerog::testing {

// A program started with fork/exec, its stdout and stderr appended to `log`. Stopped (SIGTERM, then SIGKILL)
// and reaped when destroyed, so that no test leaves a process behind.
class ChildProcess {
 public:
  ChildProcess(const std::vector<std::string>& argv, const std::string& log) : log_(log) {
    pid_ = fork();
    if (pid_ == 0) {
      const int fd = open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
      if (fd >= 0) {
        dup2(fd, 1);
        dup2(fd, 2);
      }
      std::vector<char*> args;
      for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
      args.push_back(nullptr);
      execv(args[0], args.data());
      _exit(127);
    }
  }
  ~ChildProcess() { Stop(); }
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  pid_t pid() const { return pid_; }
  bool running() const { return pid_ > 0 && !reaped_; }
  std::string log() const {
    std::ifstream in(log_, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }
  void Kill(int sig) {
    if (running()) kill(pid_, sig);
  }
  // The exit code, -SIGNAL when killed by one, or nullopt when still running after `seconds`.
  std::optional<int> Wait(double seconds) {
    if (!running()) return pid_ > 0 ? std::optional<int>(code_) : std::nullopt;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    for (;;) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        reaped_ = true;
        code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
        return code_;
      }
      if (std::chrono::steady_clock::now() > deadline) return std::nullopt;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }
  // SIGTERM (the programs wind down cleanly), SIGKILL after 3 s; the exit code as Wait gives it.
  std::optional<int> Stop() {
    if (!running()) return Wait(0);
    Kill(SIGTERM);
    if (const auto code = Wait(3)) return code;
    Kill(SIGKILL);
    return Wait(10);
  }

 private:
  pid_t pid_ = -1;
  std::string log_;
  bool reaped_ = false;
  int code_ = 0;
};

}  // namespace zerog::testing
