#include "worker/worker_client.h"

#include <unistd.h>

#include <zmq.hpp>

#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <deque>
#include <utility>
#include <optional>
#include <set>

#include "common/config.h"
#include "distributed.pb.h"
#include "worker/rollout_worker.h"

namespace zerog::worker {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

std::string Num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

// Physical ranges of a Welcome's config beyond ValidateConfig (protos/distributed.proto, "Bounds"): a
// learner must not be able to make a worker count steps past what it can hold.
constexpr std::uint64_t kMaxEpisodeSteps = 1'000'000;
Status CheckWelcomeBounds(const pb::Welcome& w) {
  const auto& c = w.config();
  const auto out = [](const std::string& field, double v, const std::string& expected) {
    return Status::Error(field + ": " + Num(v) + ", expected " + expected);
  };
  if (!(c.control_period_s() >= 1e-4 && c.control_period_s() <= 10))
    return out("control_period_s", c.control_period_s(), "1e-4..10 s");
  for (const auto& [field, limit] : {std::pair{"success.train_time_limit_s", c.success().train_time_limit_s()},
                                     std::pair{"success.test_time_limit_s", c.success().test_time_limit_s()}}) {
    if (!(limit > 0 && limit <= 86400)) return out(field, limit, "(0, 86400] s");
    const double steps = limit / c.control_period_s();
    if (!(steps <= kMaxEpisodeSteps))
      return out(std::string(field) + " / control_period_s", steps, "at most 1000000 steps per episode");
  }
  if (c.ppo().episodes_per_batch() > 1'000'000)
    return out("ppo.episodes_per_batch", c.ppo().episodes_per_batch(), "at most 1000000");
  if (!(w.heartbeat_interval_s() == 0 || (w.heartbeat_interval_s() >= 0.001 && w.heartbeat_interval_s() <= 60)))
    return out("heartbeat_interval_s", w.heartbeat_interval_s(), "0.001..60 s (or 0: 0.5 s)");
  if (w.delivery_steps() > kMaxEpisodeSteps)
    return out("delivery_steps", static_cast<double>(w.delivery_steps()), "at most 1000000");
  return Status::Ok();
}

std::string HostName() {
  char host[256] = {};
  if (gethostname(host, sizeof host - 1) != 0) return "unknown";
  return host;
}

class Client {
 public:
  explicit Client(const ClientOptions& options) : options_(options), socket_(context_, zmq::socket_type::dealer) {
    host_ = HostName();
    id_ = options_.worker_id.empty() ? host_ + ":" + std::to_string(getpid()) : options_.worker_id;
    socket_.set(zmq::sockopt::routing_id, id_);
    socket_.set(zmq::sockopt::linger, 0);
    socket_.set(zmq::sockopt::maxmsgsize, std::int64_t{256} << 20);
    socket_.set(zmq::sockopt::reconnect_ivl, 100);
    socket_.set(zmq::sockopt::reconnect_ivl_max, 1000);
    if (!options_.curve_server_key.empty()) {
      socket_.set(zmq::sockopt::curve_serverkey, options_.curve_server_key);
      socket_.set(zmq::sockopt::curve_secretkey, options_.curve_secret_key);
      socket_.set(zmq::sockopt::curve_publickey, options_.curve_public_key);
      // The only sign of a refused key is the monitor's handshake event: without it the worker is just silent.
      const std::string monitor = "inproc://monitor." + std::to_string(reinterpret_cast<std::uintptr_t>(this));
      if (zmq_socket_monitor(socket_.handle(), monitor.c_str(), ZMQ_EVENT_HANDSHAKE_FAILED_AUTH |
                                                                  ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL |
                                                                  ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL) == 0) {
        monitor_ = zmq::socket_t(context_, zmq::socket_type::pair);
        monitor_.set(zmq::sockopt::linger, 0);
        monitor_.connect(monitor);
      }
    }
    socket_.connect(options_.connect);
  }

  ClientSummary Run(const std::function<bool()>& should_stop) {
    last_rx_ = Clock::now();
    for (;;) {
      if (should_stop && should_stop()) return Done(130, "stopped");
      const auto now = Clock::now();
      if (Seconds(now - last_rx_) > options_.give_up_s)
        return Done(1, "learner at " + options_.connect + " silent for " + std::to_string(options_.give_up_s) + " s");
      if (welcomed_ && Seconds(now - last_rx_) > options_.learner_timeout_s) {
        Log("learner silent for %.1f s: joining again", Seconds(now - last_rx_));
        welcomed_ = false;
      }
      if (!welcomed_ && (!last_hello_ || Seconds(now - *last_hello_) >= options_.hello_interval_s)) SendHello();

      zmq::pollitem_t items[] = {{socket_.handle(), 0, ZMQ_POLLIN, 0}, {monitor_.handle(), 0, ZMQ_POLLIN, 0}};
      const bool busy = welcomed_ && !queue_.empty();
      try {
        zmq::poll(items, monitor_ ? 2 : 1, std::chrono::milliseconds(busy ? 0 : 100));
      } catch (const zmq::error_t& e) {
        if (e.num() != EINTR) throw;
        continue;  // a signal: should_stop() decides
      }
      if (monitor_ && (items[1].revents & ZMQ_POLLIN)) ReadMonitor();
      if (items[0].revents & ZMQ_POLLIN) {
        if (const auto code = Drain()) return Done(*code, "learner said Shutdown");
      }
      if (welcomed_ && !queue_.empty()) RunOneEpisode();
      if (held_ > 0 && queue_.empty()) Deliver();
      if (welcomed_ && Seconds(Clock::now() - last_tx_) >= heartbeat_interval_s_) {
        pb::Envelope e;
        e.mutable_heartbeat()->set_policy_version(rollout_ ? rollout_->policy_version() : 0);
        e.mutable_heartbeat()->set_queued_episodes(
            static_cast<std::uint32_t>(std::min<std::uint64_t>(QueuedEpisodes(), UINT32_MAX)));
        e.mutable_heartbeat()->set_assignments_received(assignments_received_);
        Send(e);
      }
    }
  }

 private:
  // An Assignment's episodes [first, first + count), held as a range.
  struct Episodes {
    std::uint64_t version;
    std::uint64_t first;
    std::uint64_t count;
    std::uint32_t seed_stream;
  };

  std::uint64_t QueuedEpisodes() const {
    std::uint64_t n = 0;
    for (const Episodes& e : queue_) n += e.count;  // each <= episodes_per_batch: no overflow
    return n + held_;
  }

  void Log(const char* fmt, double value) {
    std::printf("worker %s: ", id_.c_str());
    std::printf(fmt, value);
    std::printf("\n");
    std::fflush(stdout);
  }
  void Log(const std::string& line) {
    std::printf("worker %s: %s\n", id_.c_str(), line.c_str());
    std::fflush(stdout);
  }

  ClientSummary Done(int code, const std::string& why) {
    Log(why + "; exiting after " + std::to_string(episodes_) + " episodes");
    return {code, episodes_, welcomes_, why};
  }

  void Send(pb::Envelope& e) {
    e.set_protocol_version(pb::PROTOCOL_V1);
    zmq::message_t bytes(e.ByteSizeLong());  // serialized in place: no copy on the way to the socket
    e.SerializeWithCachedSizesToArray(static_cast<std::uint8_t*>(bytes.data()));
    try {
      // Never blocks: with the learner gone the message is dropped and the learner re-runs the episode.
      (void)socket_.send(bytes, zmq::send_flags::dontwait);
    } catch (const zmq::error_t& err) {
      Log(std::string("cannot send: ") + err.what());
    }
    last_tx_ = Clock::now();
  }

  void SendHello() {
    pb::Envelope e;
    e.mutable_hello()->set_worker_id(id_);
    e.mutable_hello()->set_host(host_);
    e.mutable_hello()->set_pid(static_cast<std::uint32_t>(getpid()));
    Send(e);
    last_hello_ = Clock::now();
  }

  // Monitor events are [uint16 event, uint32 value][endpoint]; each kind of failure is logged once.
  void ReadMonitor() {
    for (;;) {
      zmq::message_t event, address;
      if (!monitor_.recv(event, zmq::recv_flags::dontwait)) return;
      if (event.more()) (void)monitor_.recv(address, zmq::recv_flags::dontwait);
      if (event.size() < 2) continue;
      std::uint16_t id = 0;
      std::memcpy(&id, event.data(), sizeof id);
      if (!logged_events_.insert(id).second) continue;
      Log(id == ZMQ_EVENT_HANDSHAKE_FAILED_AUTH
              ? "CURVE handshake with " + options_.connect + " refused: the learner does not authorize this key"
              : "CURVE handshake with " + options_.connect + " failed (wrong learner key --curve-server-pub, or "
                "a learner without CURVE?)");
    }
  }

  // Handles every waiting message; an exit code when the learner said Shutdown.
  std::optional<int> Drain() {
    for (;;) {
      zmq::message_t m;
      if (!socket_.recv(m, zmq::recv_flags::dontwait)) return std::nullopt;
      if (m.more()) {  // the learner sends one frame: drop the rest of this message
        Log("ignored a multi-frame message");
        while (m.more() && socket_.recv(m, zmq::recv_flags::dontwait)) {
        }
        continue;
      }
      pb::Envelope e;
      if (!e.ParseFromArray(m.data(), static_cast<int>(m.size())) || e.protocol_version() != pb::PROTOCOL_V1) {
        Log("ignored a message that is not a protocol 1 zerog.pb.Envelope (" + std::to_string(m.size()) + " bytes)");
        continue;
      }
      last_rx_ = Clock::now();
      switch (e.body_case()) {
        case pb::Envelope::kWelcome: OnWelcome(e.welcome()); break;
        case pb::Envelope::kPolicy: OnPolicy(e.policy().policy()); break;
        case pb::Envelope::kAssignment: OnAssignment(e.assignment()); break;
        case pb::Envelope::kRelease: OnRelease(e.release().policy_version()); break;
        case pb::Envelope::kHeartbeat: break;
        case pb::Envelope::kShutdown: return 0;
        case pb::Envelope::kReject:
          if (e.reject().reason() == pb::UNKNOWN_PEER) {
            if (welcomed_) Log("learner does not know this worker (restarted?): joining again");
            welcomed_ = false;
            if (!last_hello_ || Seconds(Clock::now() - *last_hello_) > 0.2) SendHello();
          } else {
            Log("learner rejected a message: " + pb::RejectReason_Name(e.reject().reason()) + ": " +
                e.reject().detail());
          }
          break;
        default: Log("ignored a message with no body or a body only workers send"); break;
      }
    }
  }

  void OnWelcome(const pb::Welcome& w) {
    if (const Status valid = ValidateWelcome(w); !valid.ok()) {
      Log("refused the learner's config: " + valid.message());
      return;
    }
    RolloutWorker fresh(w.config(), kTrainingSeedStream);
    const Status s = fresh.SetPolicy(w.policy());
    if (!s.ok()) {
      Log("refused the learner's policy: " + s.message());
      return;
    }
    config_ = w.config();
    last_policy_ = w.policy();
    rollout_.emplace(std::move(fresh));
    seed_stream_ = 0;
    index_ = w.worker_index();
    if (w.heartbeat_interval_s() > 0) heartbeat_interval_s_ = w.heartbeat_interval_s();
    queue_.clear();
    delivery_steps_ = w.delivery_steps();
    delivery_.mutable_delivery()->mutable_trajectory()->Clear();  // for a learner that no longer expects them
    held_ = held_steps_ = 0;
    assignments_received_ = 0;
    declined_version_.reset();
    welcomed_ = true;
    ++welcomes_;
    Log("welcomed as worker " + std::to_string(index_) + ", policy version " +
        std::to_string(rollout_->policy_version()));
  }

  void SendDecline(std::uint64_t version, std::uint64_t first, std::uint64_t count, const std::string& reason) {
    pb::Envelope e;
    auto* d = e.mutable_decline();
    d->set_policy_version(version);
    d->set_first_episode(first);
    d->set_episode_count(count);
    d->set_reason(reason);
    Send(e);
  }

  void OnPolicy(const pb::PolicySnapshot& policy) {
    if (!rollout_) return;
    const Status s = rollout_->SetPolicy(policy);
    if (!s.ok()) {
      // Keeps acting with the previous policy; the learner re-runs this version's episodes elsewhere.
      Log("refused policy version " + std::to_string(policy.policy_version()) + ": " + s.message() +
          " (told the learner)");
      declined_version_ = policy.policy_version();
      declined_reason_ = s.message();
      SendDecline(policy.policy_version(), 0, 0, s.message());
      std::erase_if(queue_, [&](const Episodes& e) { return e.version != rollout_->policy_version(); });
      return;
    }
    last_policy_ = policy;
    std::erase_if(queue_, [&](const Episodes& e) { return e.version != rollout_->policy_version(); });
  }

  void OnAssignment(const pb::Assignment& a) {
    ++assignments_received_;
    if (!rollout_) return;
    const std::uint64_t current = rollout_->policy_version();
    const auto decline = [&](const std::string& why) {
      Log("declined episodes " + std::to_string(a.first_episode()) + " +" + std::to_string(a.episode_count()) +
          " of policy version " + std::to_string(a.policy_version()) + ": " + why);
      SendDecline(a.policy_version(), a.first_episode(), a.episode_count(), why);
    };
    if (a.policy_version() < current) return;  // outdated: the learner moved on
    if (a.policy_version() != current) {
      return decline(declined_version_ == a.policy_version()
                         ? "policy version " + std::to_string(a.policy_version()) + " refused: " + declined_reason_
                         : "policy version " + std::to_string(a.policy_version()) + " not received (have " +
                               std::to_string(current) + ")");
    }
    if (a.episode_count() == 0) return;
    // replaces_queue: the learner had the queued episodes run elsewhere while this worker was late.
    const std::string why =
        AssignmentBoundViolation(a, config_.ppo().episodes_per_batch(), a.replaces_queue() ? 0 : QueuedEpisodes());
    if (!why.empty()) return decline(why);
    if (a.replaces_queue()) queue_.clear();
    queue_.push_back({a.policy_version(), a.first_episode(), a.episode_count(), a.seed_stream()});
  }

  // Work stealing: up to half of the episodes not started, from the back of the queue (the last
  // Assignment), go back to the learner, which hands them to an idle worker.
  void OnRelease(std::uint64_t version) {
    pb::Envelope e;
    auto* r = e.mutable_released();
    r->set_policy_version(version);
    if (!queue_.empty() && queue_.back().version == version) {
      std::uint64_t waiting = 0;
      for (const Episodes& q : queue_) waiting += q.version == version ? q.count : 0;
      Episodes& back = queue_.back();
      const std::uint64_t n = std::min(waiting / 2, back.count);
      back.count -= n;
      r->set_first_episode(back.first + back.count);
      r->set_episode_count(n);
      if (back.count == 0) queue_.pop_back();  // if it was the one running, what it holds goes out now
    }
    Send(e);
  }

  void RunOneEpisode() {
    Episodes& front = queue_.front();
    const struct {
      std::uint64_t version, index;
      std::uint32_t seed_stream;
    } ep{front.version, front.first, front.seed_stream};
    ++front.first;
    const bool assignment_done = --front.count == 0;
    if (assignment_done) queue_.pop_front();
    if (ep.seed_stream != seed_stream_) {
      RolloutWorker other(config_, ep.seed_stream);
      if (!other.SetPolicy(last_policy_).ok()) return;
      rollout_.emplace(std::move(other));
      seed_stream_ = ep.seed_stream;
    }
    ++episodes_;
    if (delivery_steps_ == 0) {  // an older learner: one message per episode
      // One envelope for the worker's life: the trajectory is written into its buffers, kept from the last episode.
      rollout_->RunTrainingEpisode(ep.index, envelope_.mutable_trajectory());
      envelope_.mutable_trajectory()->set_worker(index_);
      Send(envelope_);
      return;
    }
    // A cleared Delivery keeps its trajectories' buffers, so the next ones do not allocate again.
    pb::Trajectory* t = delivery_.mutable_delivery()->add_trajectory();
    rollout_->RunTrainingEpisode(ep.index, t);
    t->set_worker(index_);
    ++held_;
    held_steps_ += static_cast<std::uint64_t>(t->reward_size());
    if (assignment_done || held_steps_ >= delivery_steps_) Deliver();
  }

  void Deliver() {
    Send(delivery_);
    delivery_.mutable_delivery()->mutable_trajectory()->Clear();
    held_ = held_steps_ = 0;
  }

  pb::Envelope envelope_;  // the trajectory being sent, to a learner that takes one per message
  pb::Envelope delivery_;  // the finished episodes held (Welcome.delivery_steps)
  std::uint64_t delivery_steps_ = 0, held_ = 0, held_steps_ = 0;
  ClientOptions options_;
  zmq::context_t context_;
  zmq::socket_t socket_;
  zmq::socket_t monitor_;  // CURVE only: handshake failures
  std::set<std::uint16_t> logged_events_;
  std::string host_, id_;
  bool welcomed_ = false;
  std::optional<Clock::time_point> last_hello_;
  Clock::time_point last_rx_, last_tx_;
  double heartbeat_interval_s_ = 0.5;
  pb::ExperimentConfig config_;
  std::optional<RolloutWorker> rollout_;
  pb::PolicySnapshot last_policy_;
  std::uint32_t seed_stream_ = 0, index_ = 0;
  std::deque<Episodes> queue_;
  std::uint64_t assignments_received_ = 0;
  std::optional<std::uint64_t> declined_version_;
  std::string declined_reason_;
  std::uint64_t episodes_ = 0, welcomes_ = 0;
};

}  // namespace

Status ValidateWelcome(const pb::Welcome& w) {
  if (Status s = ValidateConfig(w.config()); !s.ok()) return s;
  return CheckWelcomeBounds(w);
}

std::string AssignmentBoundViolation(const pb::Assignment& a, std::uint64_t batch, std::uint64_t queued) {
  if (a.episode_count() > batch)
    return "episode_count " + std::to_string(a.episode_count()) + ", expected at most " + std::to_string(batch) +
           " (ppo.episodes_per_batch)";
  if (a.first_episode() > UINT64_MAX - a.episode_count())
    return "first_episode " + std::to_string(a.first_episode()) + " + episode_count " +
           std::to_string(a.episode_count()) + " overflows 64 bits";
  if (queued + a.episode_count() > 4 * batch)
    return std::to_string(queued) + " episodes already queued, expected at most " + std::to_string(4 * batch) +
           " (4 x ppo.episodes_per_batch)";
  return "";
}

ClientSummary RunWorkerClient(const ClientOptions& options, const std::function<bool()>& should_stop) {
  Client client(options);
  return client.Run(should_stop);
}

}  // namespace zerog::worker
