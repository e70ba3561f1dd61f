// A rollout worker process's link to the learner (protos/distributed.proto): it says Hello, takes the
// experiment config and the policy from the Welcome, runs the episodes it is assigned with a RolloutWorker
// and sends each one back as a Trajectory, heartbeats, re-joins a restarted learner, and returns on Shutdown.
//
//   socket:  DEALER connected to options.connect, routing id = options.worker_id
//   inputs:  Welcome, PolicyUpdate, Assignment, Heartbeat, Shutdown, Reject
//   outputs: Hello, Trajectory, Heartbeat; a log line on stdout for every join, re-join and refusal
//   params:  ClientOptions
//   CURVE:   with options.curve_server_key set the socket is a CURVE client (authenticated, encrypted); a
//            learner that refuses its key, or a learner whose key differs, never answers: the worker logs
//            the failed handshake once and keeps retrying until give_up_s.
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "common/status.h"
#include "distributed.pb.h"

namespace zerog::worker {

struct ClientOptions {
  std::string connect = "tcp://127.0.0.1:5555";
  std::string worker_id;               // empty: "host:pid"
  double hello_interval_s = 1;         // Hello resent this often until a Welcome comes
  double learner_timeout_s = 10;       // learner silent this long: say Hello again
  double give_up_s = 300;              // learner silent this long: Run returns 1
  std::string curve_server_key;        // Z85 public key of the learner; empty: no CURVE (plain TCP)
  std::string curve_secret_key;        // Z85, this worker's keypair
  std::string curve_public_key;
};

struct ClientSummary {
  int exit_code = 0;                   // 0 after Shutdown, 1 when the learner was gone too long, 130 when stopped
  std::uint64_t episodes = 0;
  std::uint64_t welcomes = 0;
  std::string message;
};

// A learner's Welcome as the worker takes it: ValidateConfig, then the physical ranges a worker can hold
// (protos/distributed.proto, "Bounds": control period, time limits, steps per episode, batch, heartbeat).
Status ValidateWelcome(const pb::Welcome& welcome);

// Why a worker declines an Assignment of its current policy version (empty: it takes it): more episodes than a
// batch, a range past 2^64, or more than 4 batches queued with the `queued` it already holds.
std::string AssignmentBoundViolation(const pb::Assignment& assignment, std::uint64_t episodes_per_batch,
                                     std::uint64_t queued);

// Runs until the learner says Shutdown, the learner has been gone for give_up_s, or should_stop() (checked
// every 100 ms and between episodes) turns true.
ClientSummary RunWorkerClient(const ClientOptions& options, const std::function<bool()>& should_stop);

}  // namespace zerog::worker
