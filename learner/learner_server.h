// The learner's side of distributed training (protos/distributed.proto): a ROUTER socket that rollout
// workers join, and the collection of one batch of episodes from them.
//
//   socket:  ROUTER, bound to options.bind (e.g. tcp://*:5555; tcp://127.0.0.1:0 picks a free port, see
//            endpoint())
//   inputs:  Hello, Trajectory, Heartbeat from workers
//   outputs: Welcome, PolicyUpdate, Assignment, Heartbeat, Shutdown, Reject to workers; a log line on
//            stdout for every join, leave, drop and rejected message; Counters
//   params:  ServerOptions
//   CURVE:   with options.curve_secret_key set the socket is a CURVE server (authenticated, encrypted) and a
//            ZAP handler thread (inproc://zeromq.zap.01) admits only the clients whose public key is in
//            options.curve_authorized; each refused handshake is logged and counted (a refused peer never
//            reaches the ROUTER, so it never gets a Welcome).
//
// CollectBatch hands the batch's episode indices to the workers in small contiguous chunks, takes a dead
// worker's unfinished chunks back for the others, backs up a late worker's episodes on the others (the
// first copy wins; the deadline rule is in protos/distributed.proto), and returns the episodes sorted by
// index, so that the batch does not depend on the workers, their speed or the arrival order. Everything a
// peer sends is bounded (protos/distributed.proto, "Bounds"); bad input is logged and counted, never fatal.
// Not thread-safe; the socket is only read inside CollectBatch.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "common/status.h"
#include "experiment.pb.h"
#include "learner/batch_source.h"
#include "policy.pb.h"
#include "trajectory.pb.h"

namespace zerog::learner {

struct ServerOptions {
  std::string bind = "tcp://*:5555";
  double worker_timeout_s = 3;          // a worker silent for longer is dropped
  double heartbeat_interval_s = 0.5;
  std::uint64_t max_policy_lag = 0;     // 0: on-policy
  std::size_t max_message_bytes = 0;    // 0: twice the largest valid Delivery for the config, >= 64 KiB
  std::size_t max_workers = 1024;       // a Hello beyond this many workers is refused
  double backup_factor = 2;             // deadline = factor * max_steps * t_step + slack; 0: no backup tasks
  double backup_slack_s = 0.25;        // absorbs scheduling noise (a busy machine stalls a process ~0.1 s)
  std::string curve_secret_key;                // Z85; empty: no CURVE (plain TCP)
  std::vector<std::string> curve_authorized;   // Z85 public keys of the workers let in
  Status IsValid() const;  // Ok, or the first option out of range and what it must be
};

struct ServerCounters {
  std::uint64_t malformed = 0;          // unparseable, multi-frame, no body or a body a worker must not send
  std::uint64_t wrong_version = 0;
  std::uint64_t oversized = 0;
  std::uint64_t invalid_trajectories = 0;
  std::uint64_t unknown_peer = 0;       // messages from peers that never said Hello (answered UNKNOWN_PEER)
  std::uint64_t stale = 0;              // trajectories older than the allowed lag
  std::uint64_t unexpected = 0;         // trajectories outside the current batch or already received
  std::uint64_t joined = 0;
  std::uint64_t dropped_workers = 0;    // silent for longer than the timeout
  std::uint64_t reassigned_episodes = 0;   // taken back from dropped, re-joined or declining workers
  std::uint64_t backup_episodes = 0;       // copies handed out because their worker was late
  std::uint64_t duplicates = 0;            // second copies of an episode already received (dropped)
  std::uint64_t released_episodes = 0;     // given back at a batch's end (Release) and run by an idle worker
  std::uint64_t declined = 0;              // Declines received
  std::uint64_t out_of_bounds = 0;         // Hellos beyond a bound (id or host length, worker count)
  std::uint64_t refused_handshakes = 0; // CURVE clients not authorized (a refused peer keeps retrying)
  std::string BriefReport() const;      // "malformed 1, wrong version 1, ..."
};

// The most steps an episode may have (protos/distributed.proto, "Bounds").
inline constexpr std::uint64_t kMaxEpisodeSteps = 1'000'000;

// Steps of the longest training episode, as EpisodeRunner counts them; 0 when the config has none.
std::uint64_t TrainingStepLimit(const pb::ExperimentConfig& config);

// A worker's episode as the learner takes it: at most the training time limit's steps (max_steps =
// success.train_time_limit_s / control_period_s), then ValidateTrajectory's shapes and finite values.
Status ValidatePeerTrajectory(const pb::Trajectory& trajectory, const pb::PpoParams& params, std::uint64_t max_steps,
                              int observation_size);

class LearnerServer {
 public:
  // Binds the socket; throws std::runtime_error naming the endpoint when it cannot, std::invalid_argument
  // for options or a config outside the bounds (an episode of more than 1,000,000 steps, a batch of more
  // than 2^31 - 1 samples).
  LearnerServer(const pb::ExperimentConfig& config, const ServerOptions& options);
  ~LearnerServer();
  LearnerServer(LearnerServer&&) noexcept;
  LearnerServer& operator=(LearnerServer&&) noexcept;

  // The endpoint actually bound (the port filled in).
  std::string endpoint() const;

  // Collects training episodes [first, first + count) acted by `policy` into *batch, sorted by episode index.
  // Returns false without a full batch when should_stop() turns true (checked every 50 ms).
  bool CollectBatch(const pb::PolicySnapshot& policy, std::uint64_t first, std::uint64_t count,
                    std::vector<pb::Trajectory>* batch, const std::function<bool()>& should_stop);

  // Welcomes workers (with `policy`) until `count` have joined, timeout_s has passed or should_stop() turns
  // true; returns how many joined. For batch systems that start all workers at once: the first batch is then
  // spread over all of them.
  int WaitForWorkers(const pb::PolicySnapshot& policy, int count, double timeout_s,
                     const std::function<bool()>& should_stop);

  // Tells every known worker to exit.
  void Shutdown(const std::string& reason);

  int worker_count() const;
  // The largest episode a worker may send (the time limit's steps) and the message limit in force.
  std::uint64_t max_episode_steps() const;
  std::size_t max_message_bytes() const;
  std::uint64_t delivery_steps() const;  // what a worker may hold before it delivers (Welcome.delivery_steps)
  const ServerCounters& counters() const;

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

// The workers as a training session's batch source (zerog-learner): CollectBatch, stopped by should_stop().
class WorkerBatches final : public BatchSource {
 public:
  WorkerBatches(LearnerServer& server, std::function<bool()> should_stop)
      : server_(server), should_stop_(std::move(should_stop)) {}
  std::string Describe() const override { return "rollout workers over " + server_.endpoint(); }
  bool Collect(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
               std::vector<pb::Trajectory>* batch) override {
    return server_.CollectBatch(policy, first, static_cast<std::uint64_t>(count), batch, should_stop_);
  }

 private:
  LearnerServer& server_;
  std::function<bool()> should_stop_;
};

}  // namespace zerog::learner
