// zerog train: the paper's protocol. In one process (default): rollout threads run episodes with the current
// policy (batches of ppo.episodes_per_batch), the learner updates on each batch, deterministic evaluations
// keep the best policy. With --workers N: the same run with N zerog-worker processes on this machine, and the same
// policy. By default this process is the learner and shares each batch with them in shared memory
// (learner/local_workers.h); --transport tcp runs one zerog-learner and the workers over ZeroMQ
// (protos/distributed.proto), as on a cluster. --curve-dir DIR (written by zerog keygen) turns on CURVE between
// them, over tcp.
//
// Run folder (learner/training_session.h): config.pbtxt (resolved config), checkpoint.pb, metrics.csv, policy.pb
// (best by deterministic evaluation), last_policy.pb, reward.png.
#include "deploy/cli/commands.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <optional>
#include <thread>

#include "common/args.h"
#include "deploy/ground/policy_push.h"
#include "learner/batch_source.h"
#include "learner/local_workers.h"
#include "learner/training_session.h"

namespace zerog::cli {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

int TrainInProcess(const std::string& out, const pb::ExperimentConfig& config, unsigned threads) {
  learner::TrainingSession session(out, config, threads);
  learner::RolloutThreads rollouts(session.config(), threads);
  session.Run(rollouts);  // the threads never stop early
  return 0;
}

// --- zerog train --workers N: the learner and the workers as child processes ---------------------------

// The folder of the running zerog binary, where zerog-learner and zerog-worker are built too.
fs::path ToolDir() {
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  return ec ? fs::path(".") : self.parent_path();
}

// A child process that dies with its parent (PR_SET_PDEATHSIG), so that no orphan outlives zerog train.
pid_t Spawn(const std::vector<std::string>& argv, const sigset_t& original_mask) {
  const pid_t parent = getpid();
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error(std::string("fork: ") + std::strerror(errno));
  if (pid > 0) return pid;
  prctl(PR_SET_PDEATHSIG, SIGKILL);
  if (getppid() != parent) _exit(127);
  sigprocmask(SIG_SETMASK, &original_mask, nullptr);
  std::vector<char*> args;
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  execv(args[0], args.data());
  std::fprintf(stderr, "zerog train: cannot run %s: %s\n", args[0], std::strerror(errno));
  _exit(127);
}

// "was killed by signal 9 (Killed)" or "ended with exit code 1": how a child's wait status reads.
std::string HowItEnded(int status) {
  if (WIFSIGNALED(status))
    return "was killed by signal " + std::to_string(WTERMSIG(status)) + " (" + strsignal(WTERMSIG(status)) + ")";
  return "ended with exit code " + std::to_string(WEXITSTATUS(status));
}

// Children still running; each reaped one removed with its status. Until `stopping` (set when zerog train
// signals them itself), a worker that ends other than on the learner's Shutdown is named on stderr.
struct Children {
  pid_t learner = -1;
  std::vector<std::pair<pid_t, unsigned>> workers;  // pid, worker number (1-based)
  int learner_status = 0;
  int clean_worker_exits = 0;  // workers that ended on the learner's Shutdown
  bool stopping = false;

  void Reap() {
    for (;;) {
      int status = 0;
      const pid_t pid = waitpid(-1, &status, WNOHANG);
      if (pid <= 0) return;
      if (pid == learner) {
        learner = -1;
        learner_status = status;
        continue;
      }
      const auto it = std::find_if(workers.begin(), workers.end(), [&](const auto& w) { return w.first == pid; });
      if (it == workers.end()) continue;
      const unsigned number = it->second;
      workers.erase(it);
      if (WIFEXITED(status) && WEXITSTATUS(status) == 0) {
        ++clean_worker_exits;
      } else if (!stopping) {
        std::fprintf(stderr, "zerog train: worker %u (pid %d) %s; %zu worker%s left%s\n", number, pid,
                     HowItEnded(status).c_str(), workers.size(), workers.size() == 1 ? "" : "s",
                     workers.empty() ? "" : ", the episodes it left are run again");
      }
    }
  }
  bool empty() const { return learner < 0 && workers.empty(); }
  void Signal(int sig) {
    stopping = true;
    if (learner > 0) kill(learner, sig);
    for (const auto& w : workers) kill(w.first, sig);
  }
};

// Waits up to `seconds` for every child to end, reaping them (a guard: the children end on their own).
void WaitAll(Children& children, double seconds, const sigset_t& waitset) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(seconds);
  children.Reap();
  while (!children.empty() && Clock::now() < deadline) {
    timespec ts{0, 100'000'000};
    sigtimedwait(&waitset, nullptr, &ts);  // SIGCHLD or 100 ms
    children.Reap();
  }
}

// Stops every child: politely (SIGTERM), then for certain (SIGKILL); all reaped on return.
void StopAll(Children& children, const sigset_t& waitset) {
  children.Signal(SIGTERM);
  WaitAll(children, 10, waitset);
  if (!children.empty()) {
    children.Signal(SIGKILL);
    WaitAll(children, 10, waitset);
  }
}

// Names the learner that ended without finishing, and says how to go on.
int LearnerDied(pid_t pid, int status, const std::string& out) {
  std::fprintf(stderr,
               "zerog train: the learner (pid %d) %s before the run was complete; the workers were stopped.\n"
               "zerog train: %s keeps the last checkpoint: run the same command again to resume (exit code %d)\n",
               pid, HowItEnded(status).c_str(), out.c_str(), kTrainChildDied);
  return kTrainChildDied;
}

// True when SIGINT or SIGTERM is pending for zerog train (a terminal's Ctrl-C reaches the children at once, so
// the learner's end may be seen first).
bool StopPending() {
  sigset_t pending;
  sigpending(&pending);
  return sigismember(&pending, SIGINT) || sigismember(&pending, SIGTERM);
}

int TrainWithWorkers(const Args& args, unsigned workers) {
  const fs::path dir = ToolDir();
  const std::string learner_bin = (dir / "zerog-learner").string(), worker_bin = (dir / "zerog-worker").string();
  for (const auto& bin : {learner_bin, worker_bin})
    if (access(bin.c_str(), X_OK) != 0) throw UsageError("--workers: " + bin + " not found (built with zerog)");
  const std::string out = args.Require("out");

  // SIGCHLD, SIGINT and SIGTERM are taken with sigtimedwait; the children get the original mask back.
  sigset_t waitset, original;
  sigemptyset(&waitset);
  sigaddset(&waitset, SIGCHLD);
  sigaddset(&waitset, SIGINT);
  sigaddset(&waitset, SIGTERM);
  sigprocmask(SIG_BLOCK, &waitset, &original);

  int ready[2];
  if (pipe(ready) != 0) throw std::runtime_error(std::string("pipe: ") + std::strerror(errno));
  fcntl(ready[0], F_SETFD, FD_CLOEXEC);  // only the learner gets the write end
  std::vector<std::string> learner_argv = {learner_bin, "--config", args.Require("config"), "--out",
                                           out, "--bind", "tcp://127.0.0.1:0",
                                           "--ready-fd", std::to_string(ready[1]),
                                           // The first batch starts with every worker (they start in ms).
                                           "--wait-workers", std::to_string(workers),
                                           // On one machine the workers wait while the learner updates and
                                           // evaluates, so those may take every core.
                                           "--threads",
                                           std::to_string(std::max(1u, std::thread::hardware_concurrency()))};
  for (const char* name : {"episodes", "seed", "calibration"})
    if (const auto v = args.Get(name)) learner_argv.insert(learner_argv.end(), {std::string("--") + name, *v});
  // --curve-dir: the folder zerog keygen wrote; the learner admits worker.pub only.
  std::vector<std::string> worker_curve;
  if (const auto curve = args.Get("curve-dir")) {
    const fs::path d = *curve;
    learner_argv.insert(learner_argv.end(), {"--curve-secret", (d / "learner.key").string(), "--curve-authorized",
                                             (d / "worker.pub").string()});
    worker_curve = {"--curve-server-pub", (d / "learner.pub").string(), "--curve-secret", (d / "worker.key").string(),
                    "--curve-public", (d / "worker.pub").string()};
  }
  Children children;
  children.learner = Spawn(learner_argv, original);
  const pid_t learner_pid = children.learner;
  close(ready[1]);

  // The learner writes its endpoint once bound, or closes the pipe by dying (the deadline only guards a hang).
  std::string endpoint;
  pollfd p{ready[0], POLLIN, 0};
  const auto deadline = Clock::now() + std::chrono::seconds(120);
  while (Clock::now() < deadline) {
    if (poll(&p, 1, 200) > 0) {
      char buf[256];
      const ssize_t n = read(ready[0], buf, sizeof buf);
      if (n <= 0) break;
      endpoint.append(buf, n);
      if (endpoint.find('\n') != std::string::npos) break;
    }
  }
  close(ready[0]);
  if (endpoint.find('\n') == std::string::npos) {
    WaitAll(children, 10, waitset);
    StopAll(children, waitset);
    sigprocmask(SIG_SETMASK, &original, nullptr);
    const int s = children.learner_status;
    if (WIFEXITED(s) && WEXITSTATUS(s) != 0) return WEXITSTATUS(s);  // its own message says why (a usage error: 2)
    std::fprintf(stderr, "zerog train: the learner (pid %d) %s before it was listening\n", learner_pid,
                 WIFSIGNALED(s) ? HowItEnded(s).c_str() : "did not say where it listens");
    return kTrainChildDied;
  }
  endpoint.resize(endpoint.find('\n'));
  std::vector<std::string> worker_argv = {worker_bin, "--connect", endpoint};
  worker_argv.insert(worker_argv.end(), worker_curve.begin(), worker_curve.end());
  std::string pids;
  for (unsigned i = 0; i < workers; ++i) {
    children.workers.emplace_back(Spawn(worker_argv, original), i + 1);
    pids.append(" ").append(std::to_string(children.workers.back().first));
  }
  std::printf("zerog train: learner pid %d, workers 1..%u pid%s\n", learner_pid, workers, pids.c_str());
  std::fflush(stdout);

  int code = 0;
  for (;;) {
    timespec ts{1, 0};
    const int sig = sigtimedwait(&waitset, nullptr, &ts);
    if (sig == SIGINT || sig == SIGTERM || StopPending()) {
      const int stop = sig == SIGINT || sig == SIGTERM ? sig : sigwaitinfo(&waitset, nullptr);
      std::fprintf(stderr, "zerog train: %s: stopping the learner and the workers (the same command resumes)\n",
                   strsignal(stop));
      StopAll(children, waitset);
      code = 130;
      break;
    }
    children.Reap();
    if (children.learner < 0) {  // done, or failed: on its own end it told the workers to shut down
      const int s = children.learner_status;
      if (StopPending()) continue;  // a Ctrl-C that reached the learner first: handled above
      WaitAll(children, WIFEXITED(s) && WEXITSTATUS(s) == 0 ? 10 : 0, waitset);
      StopAll(children, waitset);
      if (WIFEXITED(s) && (WEXITSTATUS(s) == 0 || WEXITSTATUS(s) == 2)) code = WEXITSTATUS(s);  // 2: it said why
      else code = LearnerDied(learner_pid, s, out);
      break;
    }
    if (children.workers.empty() && children.clean_worker_exits == 0) {
      std::fprintf(stderr, "zerog train: every worker has died; stopping the learner\n");
      StopAll(children, waitset);
      std::fprintf(stderr, "zerog train: %s keeps the last checkpoint: run the same command again to resume (exit code %d)\n",
                   out.c_str(), kTrainChildDied);
      code = kTrainChildDied;
      break;
    }
  }
  sigprocmask(SIG_SETMASK, &original, nullptr);
  return code;
}

// --- zerog train --workers N over shared memory: this process is the learner, the workers its children ---------

int TrainWithLocalWorkers(const Args& args, const pb::ExperimentConfig& config, unsigned workers) {
  const std::string worker_bin = (ToolDir() / "zerog-worker").string();
  if (access(worker_bin.c_str(), X_OK) != 0) throw UsageError("--workers: " + worker_bin + " not found (built with zerog)");
  CatchStopSignals();  // Ctrl-C ends the batch, tells the workers and exits 130; the checkpoint stays
  // The region first, so that the workers start while the session opens its folder.
  learner::LocalWorkers local(config, workers, StopRequested);
  sigset_t mask;
  sigprocmask(SIG_SETMASK, nullptr, &mask);
  std::vector<pid_t> children;
  std::string pids;
  // However this function ends, no worker outlives it (they also end with this process: PR_SET_PDEATHSIG).
  struct Reaper {
    learner::LocalWorkers& local;
    std::vector<pid_t>& children;
    ~Reaper() {
      local.Shutdown();
      const auto deadline = Clock::now() + std::chrono::seconds(10);
      for (const pid_t pid : children) {
        pid_t reaped = 0;  // -1: reaped already, by the learner's watch when it ended
        while ((reaped = waitpid(pid, nullptr, WNOHANG)) == 0 && Clock::now() < deadline)
          std::this_thread::sleep_for(std::chrono::milliseconds(5));
        if (reaped == 0) {
          kill(pid, SIGKILL);
          waitpid(pid, nullptr, 0);
        }
      }
    }
  } reaper{local, children};
  for (unsigned i = 0; i < workers; ++i) {
    children.push_back(Spawn({worker_bin, "--attach", local.name()}, mask));
    pids.append(" ").append(std::to_string(children.back()));
  }
  std::printf("zerog train: learner pid %d, workers 1..%u pid%s\n", static_cast<int>(getpid()), workers, pids.c_str());
  std::fflush(stdout);
  const unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  learner::TrainingSession session(args.Require("out"), config, threads);
  if (const int joined = local.WaitForWorkers(static_cast<int>(workers), 60); joined < static_cast<int>(workers))
    std::printf("zerog train: %d of %u workers joined within 60 s; the learner runs what the others leave\n", joined,
                workers);
  if (!session.Run(local)) {
    std::printf("learner: stopped by a signal at update %llu; counters: %s\n",
                static_cast<unsigned long long>(session.learner().update_count()),
                local.counters().BriefReport().c_str());
    return 130;
  }
  std::printf("learner: counters: %s\n", local.counters().BriefReport().c_str());
  return 0;
}

int TrainBody(const Args& args, const pb::ExperimentConfig& config) {
  if (args.Get("workers")) {
    const std::uint64_t workers = args.GetUint("workers", 0);
    if (workers < 1 || workers > 256) throw UsageError("--workers: expected 1..256");
    if (args.Get("threads")) throw UsageError("--threads and --workers: choose one");
    // CURVE secures a socket: with --curve-dir the workers connect over TCP.
    const std::string transport = args.GetOr("transport", args.Get("curve-dir") ? "tcp" : "shared-memory");
    if (transport != "shared-memory" && transport != "tcp")
      throw UsageError("--transport: '" + transport + "', expected shared-memory or tcp");
    if (transport == "shared-memory" && args.Get("curve-dir"))
      throw UsageError("--curve-dir and --transport shared-memory: choose one (CURVE is for --transport tcp)");
    return transport == "tcp" ? TrainWithWorkers(args, static_cast<unsigned>(workers))
                              : TrainWithLocalWorkers(args, config, static_cast<unsigned>(workers));
  }
  if (args.Get("curve-dir")) throw UsageError("--curve-dir: only with --workers");
  if (args.Get("transport")) throw UsageError("--transport: only with --workers");
  const unsigned threads = static_cast<unsigned>(
      args.GetUint("threads", std::max(1u, std::thread::hardware_concurrency())));
  if (threads < 1 || threads > 256) throw UsageError("--threads: expected 1..256");
  return TrainInProcess(args.Require("out"), config, threads);
}

}  // namespace

int Train(const std::vector<std::string>& argv) {
  std::set<std::string> names = {"out", "threads", "workers", "curve-dir", "transport"};
  names.insert(learner::kRunConfigOptionNames.begin(), learner::kRunConfigOptionNames.end());
  names.insert(ground::kPublishOptionNames.begin(), ground::kPublishOptionNames.end());
  const Args args(argv, names, ground::kPublishSwitchNames);
  const pb::ExperimentConfig config = learner::RunConfigFromArgs(args);
  // The final policy.pb goes to the edge agent over DDS when asked (deploy/ground/policy_push.h).
  ground::PolicyPublication publication(args, (fs::path(args.Require("out")) / "policy.pb").string());
  const int code = TrainBody(args, config);
  return code != 0 ? code : publication.Finish();
}

}  // namespace zerog::cli
