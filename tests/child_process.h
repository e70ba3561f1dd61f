// Child processes for tests and benchmarks (no GoogleTest here, so that benchmarks can use it too).
#pragma once

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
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
  // The exit code, -SIGNAL when killed by one, or nullopt when still running after `seconds` (a hang guard: the
  // wait ends on the child's exit itself, through a pidfd, not on a poll interval).
  std::optional<int> Wait(double seconds) {
    if (!running()) return pid_ > 0 ? std::optional<int>(code_) : std::nullopt;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    const int pidfd = static_cast<int>(syscall(SYS_pidfd_open, pid_, 0));
    for (;;) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        if (pidfd >= 0) close(pidfd);
        reaped_ = true;
        code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
        return code_;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) {
        if (pidfd >= 0) close(pidfd);
        return std::nullopt;
      }
      if (pidfd >= 0) {
        pollfd p{pidfd, POLLIN, 0};
        poll(&p, 1, static_cast<int>(std::min<long long>(left.count() + 1, 1 << 30)));  // readable once it exits
      } else {
        std::this_thread::sleep_for(std::chrono::milliseconds(10));  // kernels without pidfd_open (< 5.3)
      }
    }
  }
  // SIGTERM (the programs wind down cleanly), SIGKILL if still running after 20 s; the exit code as Wait gives it.
  std::optional<int> Stop() {
    if (!running()) return Wait(0);
    Kill(SIGTERM);
    if (const auto code = Wait(20)) return code;
    Kill(SIGKILL);
    return Wait(20);
  }

 private:
  pid_t pid_ = -1;
  std::string log_;
  bool reaped_ = false;
  int code_ = 0;
};

}  // namespace zerog::testing
