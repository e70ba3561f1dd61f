// zerog-worker: a rollout worker process of distributed training (protos/distributed.proto). It needs no
// config of its own: the learner sends the experiment config and the policy when it welcomes the worker.
//
//   zerog-worker --connect tcp://HOST:PORT [--id NAME] [--learner-timeout SECONDS] [--give-up SECONDS]
//                [--curve-server-pub FILE --curve-secret FILE --curve-public FILE]
//   zerog-worker --attach NAME
//
// --attach: a worker on the learner's host, taking its episodes from the learner's shared-memory batch NAME
// (zerog-learner --local-workers, worker/local_worker.h); it ends when the learner's process does.
//
// --curve-*: CURVE authentication and encryption (common/curve_keys.h for the files): the learner's public
// key and this worker's keypair, whose public key the learner must list in its --curve-authorized.
//
// Exit codes: 0 after the learner's Shutdown, 1 when the learner has been gone for --give-up seconds
// (default 300), 130 on SIGINT/SIGTERM, 2 for usage errors.
#include <signal.h>

#include <csignal>
#include <cstdio>
#include <string>
#include <vector>

#include <zmq.h>

#include "common/curve_keys.h"
#include "common/args.h"
#include "worker/local_worker.h"
#include "worker/worker_client.h"

namespace {


int Run(const std::vector<std::string>& argv) {
  const zerog::cli::Args args(argv, {"connect", "id", "learner-timeout", "give-up", "curve-server-pub", "curve-secret",
                                          "curve-public", "attach"}, {});
  if (const auto name = args.Get("attach")) {
    for (const char* other : {"connect", "id", "learner-timeout", "give-up", "curve-server-pub", "curve-secret",
                              "curve-public"})
      if (args.Get(other))
        throw zerog::cli::UsageError(std::string("--attach and --") + other + ": choose one (--" + other +
                                     " is for a worker that connects over ZeroMQ)");
    return zerog::worker::RunLocalWorker(*name, zerog::cli::StopRequested).exit_code;
  }
  zerog::worker::ClientOptions options;
  options.connect = args.Require("connect");
  options.worker_id = args.GetOr("id", "");
  options.learner_timeout_s = args.GetSeconds("learner-timeout", options.learner_timeout_s);
  options.give_up_s = args.GetSeconds("give-up", options.give_up_s);
  const auto server = args.Get("curve-server-pub"), secret = args.Get("curve-secret"),
             pub = args.Get("curve-public");
  if (server || secret || pub) {
    if (!server || !secret || !pub)
      throw zerog::cli::UsageError("--curve-server-pub, --curve-secret and --curve-public: give all three or none");
    const auto read_key = [](const std::string& path, const std::string& what, std::string* key) {
      if (const zerog::Status s = zerog::ReadCurveKey(path, what, key); !s.ok())
        throw zerog::cli::UsageError(s.message());
    };
    read_key(*server, "public key", &options.curve_server_key);
    read_key(*secret, "secret key", &options.curve_secret_key);
    read_key(*pub, "public key", &options.curve_public_key);
    char derived[41] = {};
    if (zmq_curve_public(derived, options.curve_secret_key.c_str()) != 0 || options.curve_public_key != derived)
      throw zerog::cli::UsageError(*pub + ": not the public key of the secret key in " + *secret +
                                   " (expected the .pub written with it by zerog keygen)");
  }
  const auto summary = zerog::worker::RunWorkerClient(options, zerog::cli::StopRequested);
  return summary.exit_code;
}

}  // namespace

int main(int argc, char** argv) { return zerog::cli::RunProgram("zerog-worker", argc, argv, Run); }
