// The learner's side of distributed training, measured over real ZeroMQ TCP on loopback.
//
// BM_WorkerScaling: episodes per second collected from N real zerog-worker processes (the untrained policy,
// so every episode runs the full 60 s, 600 steps, as in the first updates of a run). One iteration = one
// batch of 200 episodes; items = episodes. The PPO update is not included: this is what more workers raise.
//
// BM_LearnerIngest: how many episodes per second the learner's socket takes in (receive, parse, check,
// assemble the batch), fed by synthetic senders that speak the worker protocol (protos/distributed.proto)
// over real ZeroMQ TCP on loopback and answer every Assignment with a recorded 60 s episode at once. Divided
// by one worker's episode rate, it is the worker count at which the socket, not the workers, limits the
// collection. One iteration = one batch of 200 episodes; items = episodes.
//
// BM_Straggler: the batch's tail when one of 2 real zerog-worker processes stalls: 50 ms into each 200-episode
// batch it is stopped (SIGSTOP) for stop_ms, then continued (SIGCONT), as a machine that is slow for a while.
// backup = 0: no backup tasks (the batch waits for it); 2: the default deadline (protos/distributed.proto).
// stop_ms = 0 is the unslowed run; 2000 ms is longer than the batch and shorter than the worker timeout (3 s). Each batch acts with a new policy version, as in training.
#include <benchmark/benchmark.h>
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>
#include <zmq.hpp>

#include "common/config.h"
#include "common/policy.h"
#include "distributed.pb.h"
#include "learner/learner_server.h"
#include "learner/ppo_learner.h"
#include "tests/child_process.h"
#include "worker/rollout_worker.h"

namespace zerog::learner {
namespace {

// A worker without the episodes: Hello, then one recorded trajectory per assigned episode index.
void SyntheticSender(const std::string& endpoint, int index, const pb::Trajectory& recorded,
                     const std::atomic<bool>& stop) {
  zmq::context_t context;
  zmq::socket_t socket(context, zmq::socket_type::dealer);
  const std::string id = "synthetic-" + std::to_string(getpid()) + "-" + std::to_string(index);
  socket.set(zmq::sockopt::routing_id, id);
  socket.set(zmq::sockopt::linger, 0);
  socket.connect(endpoint);
  auto send = [&](const pb::Envelope& e) {
    const std::string bytes = e.SerializeAsString();
    socket.send(zmq::buffer(bytes), zmq::send_flags::none);
  };
  pb::Envelope hello;
  hello.set_protocol_version(pb::PROTOCOL_V1);
  hello.mutable_hello()->set_worker_id(id);
  hello.mutable_hello()->set_host("localhost");
  hello.mutable_hello()->set_pid(static_cast<std::uint32_t>(getpid()));
  send(hello);
  pb::Envelope reply;
  reply.set_protocol_version(pb::PROTOCOL_V1);
  *reply.mutable_trajectory() = recorded;
  while (!stop) {
    zmq::pollitem_t items[] = {{socket.handle(), 0, ZMQ_POLLIN, 0}};
    zmq::poll(items, 1, std::chrono::milliseconds(20));
    zmq::message_t m;
    while (socket.recv(m, zmq::recv_flags::dontwait)) {
      pb::Envelope e;
      if (!e.ParseFromArray(m.data(), static_cast<int>(m.size())) || !e.has_assignment()) continue;
      const pb::Assignment& a = e.assignment();
      for (std::uint32_t k = 0; k < a.episode_count(); ++k) {
        reply.mutable_trajectory()->set_episode_index(a.first_episode() + k);
        reply.mutable_trajectory()->set_policy_version(a.policy_version());
        send(reply);
      }
    }
  }
}

void BM_LearnerIngest(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  PpoLearner learner(OptionsFromConfig(config, "bench"));
  const pb::PolicySnapshot policy = learner.Snapshot();
  // A real first-update episode: the untrained policy runs the whole 60 s, 600 steps.
  worker::RolloutWorker worker(config, 0);
  (void)worker.SetPolicy(policy);
  const pb::Trajectory recorded = worker.RunTrainingEpisode(0);

  ServerOptions options;
  options.bind = "tcp://127.0.0.1:0";
  LearnerServer server(config, options);
  std::atomic<bool> stop{false};
  std::vector<std::thread> senders;
  const int sender_count = static_cast<int>(state.range(0));
  for (int i = 0; i < sender_count; ++i)
    senders.emplace_back(SyntheticSender, server.endpoint(), i, std::cref(recorded), std::cref(stop));

  constexpr int kBatch = 200;
  std::vector<pb::Trajectory> batch;
  std::uint64_t first = 0;
  // The first batch waits for the senders to join; it is not timed.
  server.CollectBatch(policy, first, kBatch, &batch, nullptr);
  first += kBatch;
  for (auto _ : state) {
    server.CollectBatch(policy, first, kBatch, &batch, nullptr);
    first += kBatch;
  }
  stop = true;
  for (auto& t : senders) t.join();
  state.SetItemsProcessed(state.iterations() * kBatch);
  state.SetBytesProcessed(state.iterations() * kBatch * static_cast<std::int64_t>(recorded.ByteSizeLong()));
  state.counters["steps_per_episode"] = recorded.reward_size();
  state.counters["senders_joined"] = server.worker_count();
}
BENCHMARK(BM_LearnerIngest)->Arg(1)->Arg(2)->Arg(4)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_WorkerScaling(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  PpoLearner learner(OptionsFromConfig(config, "bench"));
  const pb::PolicySnapshot policy = learner.Snapshot();
  ServerOptions options;
  options.bind = "tcp://127.0.0.1:0";
  LearnerServer server(config, options);
  const int worker_count = static_cast<int>(state.range(0));
  // Stopped and reaped when they go out of scope, also when they never joined.
  std::vector<std::unique_ptr<testing::ChildProcess>> workers;
  for (int i = 0; i < worker_count; ++i)
    workers.push_back(std::make_unique<testing::ChildProcess>(
        std::vector<std::string>{ZEROG_WORKER_BIN, "--connect", server.endpoint()},
        (std::filesystem::temp_directory_path() / ("zerog_bench_worker_" + std::to_string(i) + ".log")).string()));
  if (server.WaitForWorkers(policy, worker_count, 30, nullptr) < worker_count) {
    state.SkipWithError("the workers did not join within 30 s");
  } else {
    constexpr int kBatch = 200;
    std::vector<pb::Trajectory> batch;
    std::uint64_t first = 0;
    for (auto _ : state) {
      server.CollectBatch(policy, first, kBatch, &batch, nullptr);
      first += kBatch;
    }
    state.SetItemsProcessed(state.iterations() * kBatch);
  }
  server.Shutdown("benchmark done");
  for (auto& w : workers) w->Wait(10);
  state.counters["workers"] = worker_count;
}
BENCHMARK(BM_WorkerScaling)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);

void BM_Straggler(benchmark::State& state) {
  const auto config = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  PpoLearner learner(OptionsFromConfig(config, "bench"));
  pb::PolicySnapshot policy = learner.Snapshot();
  ServerOptions options;
  options.bind = "tcp://127.0.0.1:0";
  options.backup_factor = static_cast<double>(state.range(0));
  const auto stop_for = std::chrono::milliseconds(state.range(1));
  LearnerServer server(config, options);
  std::vector<std::unique_ptr<testing::ChildProcess>> workers;
  for (int i = 0; i < 2; ++i)
    workers.push_back(std::make_unique<testing::ChildProcess>(
        std::vector<std::string>{ZEROG_WORKER_BIN, "--connect", server.endpoint()},
        (std::filesystem::temp_directory_path() / ("zerog_bench_straggler_" + std::to_string(i) + ".log")).string()));
  if (server.WaitForWorkers(policy, 2, 30, nullptr) < 2) {
    state.SkipWithError("the workers did not join within 30 s");
  } else {
    constexpr int kBatch = 200;
    std::vector<pb::Trajectory> batch;
    std::uint64_t first = 0;
    // One unmeasured batch: the step time is measured from it, as in a run after its first batch.
    server.CollectBatch(policy, first, kBatch, &batch, nullptr);
    first += kBatch;
    for (auto _ : state) {
      policy.set_policy_version(policy.policy_version() + 1);
      policy.set_weights_checksum(PolicyChecksum(policy));
      std::thread staller;
      if (stop_for.count() > 0) {
        staller = std::thread([&] {
          std::this_thread::sleep_for(std::chrono::milliseconds(50));
          workers[1]->Kill(SIGSTOP);
          std::this_thread::sleep_for(stop_for);
          workers[1]->Kill(SIGCONT);
        });
      }
      server.CollectBatch(policy, first, kBatch, &batch, nullptr);
      first += kBatch;
      state.PauseTiming();
      if (staller.joinable()) staller.join();  // the stall is over before the next batch
      state.ResumeTiming();
    }
    state.SetItemsProcessed(state.iterations() * kBatch);
    state.counters["backup_episodes_per_batch"] =
        static_cast<double>(server.counters().backup_episodes) / static_cast<double>(state.iterations());
    state.counters["workers_dropped"] = static_cast<double>(server.counters().dropped_workers);
  }
  server.Shutdown("benchmark done");
  for (auto& w : workers) w->Wait(10);
}
BENCHMARK(BM_Straggler)
    ->ArgNames({"backup", "stop_ms"})
    ->Args({2, 0})
    ->Args({0, 0})
    ->Args({0, 2000})
    ->Args({2, 2000})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(5);

}  // namespace
}  // namespace zerog::learner
