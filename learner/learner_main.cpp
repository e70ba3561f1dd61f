// zerog-learner: the learner process of distributed training (protos/distributed.proto). It binds a ROUTER
// socket, hands episodes to the rollout workers that connect (zerog-worker), updates the policy on each
// batch and writes the same run folder as `zerog train` (learner/training_session.h); run again with the same
// command it resumes from the folder's checkpoint, and the workers re-join by themselves.
//
//   zerog-learner --config FILE (--bind tcp://*:PORT | --local-workers N) --out DIR [--episodes N] [--seed S]
//                 [--worker-timeout SECONDS] [--max-lag VERSIONS] [--max-message-mib MIB] [--max-workers N]
//                 [--backup-factor F] [--threads T] [--ready-fd FD] [--curve-secret FILE --curve-authorized DIR_OR_FILE]
//                 [--wait-workers N [--wait-timeout SECONDS]] [--calibration FILE]
//                 [--publish-domain D [--publish-every] [--publish-timeout S] [--security DIR --identity NAME]
//                  [--network loopback|interface|environment] [--interface ADDRESS|NAME]]
//
// --max-message-mib: the largest message a worker may send, 1..1024 (default: twice the config's largest
// valid episode, at least 64 KiB). --max-workers: Hellos beyond this many workers are refused (1024).
// --backup-factor: a worker that owes episodes and delivers none for F x (the time limit's steps) x (measured
// time per step) + 0.25 s is late and its episodes are also run elsewhere, first copy wins (default 2; 0: off).
//
// --calibration: a zerog sysid calibration applied to the config (common/sysid/calibration.h), as zerog train does.
//
// --local-workers: N workers on this host (zerog-worker --attach NAME) take their episodes from a shared-memory
// batch (learner/local_workers.h) in place of a socket; the options that set the socket are refused. --ready-fd
// then gets the region's NAME.
//
// --ready-fd: once bound, the endpoint (with the port ZeroMQ chose for :0) is written to FD as one line and
// FD is closed; `zerog train --workers N` uses it. SIGINT/SIGTERM: the workers are told to shut down and
// the learner exits with 130 (the last checkpoint stays). Errors: one line on stderr, exit code 2.
//
// --publish-domain: the final policy.pb is pushed to the edge agent over DDS (deploy/ground/policy_push.h) and the exit
// code is the push's; --publish-every also publishes each new best policy as it is written.
//
// --wait-workers: the first batch starts once N workers have joined (or after --wait-timeout, 60 s, with
// whoever came); deploy/slurm/train.sbatch passes its worker count. Workers may still join and leave later.
//
// --curve-secret/--curve-authorized: CURVE authentication and encryption (common/curve_keys.h for the files):
// the learner's secret key, and the public keys of the workers it lets in (a key file, or a folder whose
// *.pub files are read). Every other peer's handshake is refused, logged and counted.
#include <signal.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "common/args.h"
#include "common/config.h"
#include "common/curve_keys.h"
#include "deploy/ground/policy_push.h"
#include "learner/learner_server.h"
#include "learner/local_workers.h"
#include "learner/training_session.h"

namespace {


using zerog::cli::UsageError;

// Writes `line` to --ready-fd's descriptor and closes it, when asked.
void SayReady(const zerog::cli::Args& args, const std::string& what) {
  if (const auto fd = args.Get("ready-fd")) {
    const int n = static_cast<int>(args.GetUint("ready-fd", 0));
    const std::string line = what + "\n";
    if (write(n, line.data(), line.size()) != static_cast<ssize_t>(line.size()))
      std::fprintf(stderr, "zerog-learner: cannot write to --ready-fd %s\n", fd->c_str());
    close(n);
  }
}

unsigned UpdateThreads(const zerog::cli::Args& args) {
  const unsigned threads =
      static_cast<unsigned>(args.GetUint("threads", std::max(1u, std::thread::hardware_concurrency())));
  if (threads < 1 || threads > 256) throw UsageError("--threads: expected 1..256");
  return threads;
}

// --local-workers N: the session's batches from a shared-memory region.
int RunWithLocalWorkers(const zerog::cli::Args& args, const zerog::pb::ExperimentConfig& config) {
  for (const char* socket_option : {"bind", "worker-timeout", "max-lag", "max-message-mib", "max-workers",
                                    "backup-factor", "curve-secret", "curve-authorized"})
    if (args.Get(socket_option))
      throw UsageError(std::string("--") + socket_option + " and --local-workers: choose one (--" + socket_option +
                       " sets the socket that local workers do not use)");
  const std::uint64_t workers = args.GetUint("local-workers", 0);
  if (workers < 1 || workers > 256) throw UsageError("--local-workers: " + std::to_string(workers) + ", expected 1..256");
  const unsigned threads = UpdateThreads(args);
  // The region first, so that the workers start while the session opens its folder.
  zerog::learner::LocalWorkers local(config, static_cast<unsigned>(workers), zerog::cli::StopRequested);
  std::printf("learner: shared batch %s for %llu local workers\n", local.name().c_str(),
              static_cast<unsigned long long>(workers));
  std::fflush(stdout);
  SayReady(args, local.name());
  zerog::learner::TrainingSession session(args.Require("out"), config, threads);
  zerog::ground::PolicyPublication publication(args,
                                               (std::filesystem::path(args.Require("out")) / "policy.pb").string());
  if (const int wanted = static_cast<int>(args.GetUint("wait-workers", 0)); wanted > 0) {
    const int joined = local.WaitForWorkers(wanted, args.GetSeconds("wait-timeout", 60));
    std::printf("learner: %d of %d workers joined%s\n", joined, wanted, joined < wanted ? " before the timeout" : "");
  }
  const bool complete = session.Run(local);  // on an exception too, the destructor tells the workers to exit
  local.Shutdown();
  if (!complete) {
    std::printf("learner: stopped by a signal at update %llu; counters: %s\n",
                static_cast<unsigned long long>(session.learner().update_count()),
                local.counters().BriefReport().c_str());
    return 130;
  }
  std::printf("learner: counters: %s\n", local.counters().BriefReport().c_str());
  return publication.Finish();
}

int Run(const std::vector<std::string>& argv) {
  std::set<std::string> names = {"bind", "out", "worker-timeout", "max-lag", "max-message-mib", "max-workers",
                                 "backup-factor", "threads", "ready-fd", "curve-secret", "curve-authorized",
                                 "wait-workers", "wait-timeout", "local-workers"};
  names.insert(zerog::learner::kRunConfigOptionNames.begin(), zerog::learner::kRunConfigOptionNames.end());
  names.insert(zerog::ground::kPublishOptionNames.begin(), zerog::ground::kPublishOptionNames.end());
  const zerog::cli::Args args(argv, names, zerog::ground::kPublishSwitchNames);
  const zerog::pb::ExperimentConfig config = zerog::learner::RunConfigFromArgs(args);
  if (args.Get("local-workers")) return RunWithLocalWorkers(args, config);

  zerog::learner::ServerOptions options;
  options.bind = args.Require("bind");
  if (args.Get("worker-timeout")) {
    options.worker_timeout_s = args.GetSeconds("worker-timeout", options.worker_timeout_s);
    options.heartbeat_interval_s = std::min(0.5, options.worker_timeout_s / 4);
  }
  options.max_policy_lag = args.GetUint("max-lag", 0);
  if (args.Get("max-message-mib")) {
    const std::uint64_t mib = args.GetUint("max-message-mib", 0);
    if (mib < 1 || mib > 1024) throw UsageError("--max-message-mib: " + std::to_string(mib) + ", expected 1..1024");
    options.max_message_bytes = static_cast<std::size_t>(mib) << 20;
  }
  if (args.Get("max-workers")) {
    const std::uint64_t n = args.GetUint("max-workers", 0);
    if (n < 1 || n > 65536) throw UsageError("--max-workers: " + std::to_string(n) + ", expected 1..65536");
    options.max_workers = static_cast<std::size_t>(n);
  }
  if (const auto f = args.Get("backup-factor")) {
    try {
      std::size_t used = 0;
      options.backup_factor = std::stod(*f, &used);
      if (used != f->size()) throw std::invalid_argument(*f);
    } catch (const std::exception&) {
      throw UsageError("--backup-factor: '" + *f + "', expected a number: 0 (off) or 1..100");
    }
  }
  const auto secret = args.Get("curve-secret"), authorized = args.Get("curve-authorized");
  if (secret.has_value() != authorized.has_value())
    throw UsageError("--curve-secret and --curve-authorized: give both (CURVE) or neither (plain TCP)");
  if (secret) {
    if (const zerog::Status s = zerog::ReadCurveKey(*secret, "secret key", &options.curve_secret_key); !s.ok())
      throw UsageError(s.message());
    if (const zerog::Status s = zerog::ReadAuthorizedKeys(*authorized, &options.curve_authorized); !s.ok())
      throw UsageError(s.message());
  }
  if (const zerog::Status s = options.IsValid(); !s.ok()) throw UsageError(s.message());
  // The PPO update and the evaluation; the workers wait for the update (on-policy), so their cores are free
  // (with ppo.overlap_collection they collect the next batch meanwhile).
  const unsigned threads = UpdateThreads(args);

  zerog::learner::TrainingSession session(args.Require("out"), config, threads);
  zerog::ground::PolicyPublication publication(args,
                                               (std::filesystem::path(args.Require("out")) / "policy.pb").string());
  zerog::learner::LearnerServer server(session.config(), options);
  std::printf("learner: listening on %s%s\n", server.endpoint().c_str(),
              secret ? (" (CURVE, " + std::to_string(options.curve_authorized.size()) + " authorized worker keys)").c_str()
                     : "");
  std::fflush(stdout);
  SayReady(args, server.endpoint());

  if (const int wanted = static_cast<int>(args.GetUint("wait-workers", 0)); wanted > 0) {
    const int joined = server.WaitForWorkers(session.policy(), wanted, args.GetSeconds("wait-timeout", 60),
                                             zerog::cli::StopRequested);
    std::printf("learner: %d of %d workers joined%s\n", joined, wanted, joined < wanted ? " before the timeout" : "");
  }
  zerog::learner::WorkerBatches workers(server, zerog::cli::StopRequested);
  bool complete = false;
  try {
    complete = session.Run(workers);
  } catch (...) {
    server.Shutdown("learner failed");
    throw;
  }
  if (!complete) {
    server.Shutdown("learner stopped by a signal");
    std::printf("learner: stopped by a signal at update %llu; counters: %s\n",
                static_cast<unsigned long long>(session.learner().update_count()),
                server.counters().BriefReport().c_str());
    return 130;
  }
  server.Shutdown("run complete");
  std::printf("learner: counters: %s\n", server.counters().BriefReport().c_str());
  return publication.Finish();
}

}  // namespace

int main(int argc, char** argv) { return zerog::cli::RunProgram("zerog-learner", argc, argv, Run); }
