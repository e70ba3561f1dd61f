#include "learner/learner_server.h"

#include <pthread.h>
#include <signal.h>

#include <zmq.hpp>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <iterator>
#include <limits>
#include <cstdio>
#include <deque>
#include <map>
#include <optional>
#include <set>
#include <stdexcept>
#include <thread>

#include "common/curve_keys.h"
#include "distributed.pb.h"
#include "learner/ppo_learner.h"

namespace zerog::learner {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// Routing ids are the workers' names; ones ZeroMQ made up (a zero byte first) are shown in hex.
std::string PeerName(const std::string& id) {
  const bool printable = !id.empty() && std::all_of(id.begin(), id.end(), [](char c) { return c >= 32 && c < 127; });
  if (printable) return id;
  std::string hex = "0x";
  char buf[3];
  for (unsigned char c : id) {
    std::snprintf(buf, sizeof buf, "%02x", c);
    hex += buf;
  }
  return hex;
}

// Bounds (protos/distributed.proto, "Bounds").
constexpr std::size_t kMaxNameBytes = 255;
constexpr std::size_t kMinMessageBytes = 64u << 10;
constexpr std::size_t kMaxMessageBytes = std::size_t{1024} << 20;
constexpr std::size_t kQueueBytesPerPeer = 16u << 20;
constexpr std::size_t kStepSamples = 64;  // deliveries the step time's median is taken over

// A serialized Trajectory of `steps` steps: 12 floats per step in packed fields, and the scalars.
std::size_t TrajectoryBytesBound(std::uint64_t steps) { return static_cast<std::size_t>(steps) * 48 + 128; }

// A worker sends what it holds once it reaches delivery_steps, so it holds at most delivery_steps - 1 steps
// before its last episode, in as many episodes (each has a step); each also costs its tag and length.
std::size_t DeliveryBytesBound(std::uint64_t delivery_steps, std::uint64_t max_steps) {
  if (delivery_steps == 0) return TrajectoryBytesBound(max_steps) + 16;
  return TrajectoryBytesBound(delivery_steps - 1 + max_steps) + static_cast<std::size_t>(delivery_steps) * 136 + 16;
}
constexpr std::uint64_t kDeliveryEpisodes = 16;  // delivery_steps = this many of the longest episodes

void Log(const char* fmt, const std::string& a, const std::string& b = "") {
  std::printf("learner: ");
  std::printf(fmt, a.c_str(), b.c_str());
  std::printf("\n");
  std::fflush(stdout);
}

}  // namespace

Status ServerOptions::IsValid() const {
  if (bind.empty()) return Status::Error("bind: empty endpoint");
  if (!(worker_timeout_s > 0)) return Status::Error("worker_timeout_s: expected > 0");
  if (!(heartbeat_interval_s > 0) || heartbeat_interval_s >= worker_timeout_s)
    return Status::Error("heartbeat_interval_s: expected > 0 and < worker_timeout_s");
  if (max_message_bytes != 0 && (max_message_bytes < 1024 || max_message_bytes > kMaxMessageBytes))
    return Status::Error("max_message_bytes: " + std::to_string(max_message_bytes) + ", expected 1024.." +
                         std::to_string(kMaxMessageBytes) + " (1 GiB), or 0 for the config's largest episode");
  if (max_workers < 1 || max_workers > 65536) return Status::Error("max_workers: expected 1..65536");
  if (!(backup_factor == 0 || (backup_factor >= 1 && backup_factor <= 100)))
    return Status::Error("backup_factor: expected 0 (no backup tasks) or 1..100");
  if (!(backup_slack_s >= 0 && backup_slack_s <= 3600)) return Status::Error("backup_slack_s: expected 0..3600 s");
  if (!curve_secret_key.empty() && !IsZ85Key(curve_secret_key))
    return Status::Error("curve_secret_key: expected 40 Z85 characters");
  if (!curve_secret_key.empty() && curve_authorized.empty())
    return Status::Error("curve_authorized: expected at least one worker public key");
  if (!std::all_of(curve_authorized.begin(), curve_authorized.end(), [](const auto& k) { return IsZ85Key(k); }))
    return Status::Error("curve_authorized: expected keys of 40 Z85 characters");
  return Status::Ok();
}

std::string ServerCounters::BriefReport() const {
  char buf[900];
  std::snprintf(buf, sizeof buf,
                "malformed %llu, wrong version %llu, oversized %llu, invalid trajectories %llu, unknown peer %llu, "
                "stale %llu, unexpected %llu, workers joined %llu, workers dropped %llu, episodes reassigned %llu, "
                "refused handshakes %llu, out of bounds %llu, declines %llu, backup episodes %llu, duplicates %llu, "
                "released episodes %llu",
                (unsigned long long)malformed, (unsigned long long)wrong_version, (unsigned long long)oversized,
                (unsigned long long)invalid_trajectories, (unsigned long long)unknown_peer, (unsigned long long)stale,
                (unsigned long long)unexpected, (unsigned long long)joined, (unsigned long long)dropped_workers,
                (unsigned long long)reassigned_episodes, (unsigned long long)refused_handshakes,
                (unsigned long long)out_of_bounds, (unsigned long long)declined, (unsigned long long)backup_episodes,
                (unsigned long long)duplicates, (unsigned long long)released_episodes);
  return buf;
}

std::uint64_t TrainingStepLimit(const pb::ExperimentConfig& config) {
  const double steps = config.success().train_time_limit_s() / config.control_period_s();
  if (!std::isfinite(steps) || steps < 0.5) return 0;
  return steps > 1e18 ? std::numeric_limits<std::uint64_t>::max() : static_cast<std::uint64_t>(std::llround(steps));
}

Status ValidatePeerTrajectory(const pb::Trajectory& t, const pb::PpoParams& params, std::uint64_t max_steps,
                              int observation_size) {
  if (static_cast<std::uint64_t>(t.reward_size()) > max_steps)
    return Status::Error(std::to_string(t.reward_size()) + " steps, more than the time limit allows (" +
                         std::to_string(max_steps) + " = success.train_time_limit_s / control_period_s)");
  return ValidateTrajectory(t, params, observation_size);
}

class LearnerServer::Impl {
 public:
  Impl(const pb::ExperimentConfig& config, const ServerOptions& options)
      : config_(config), options_(options), socket_(context_, zmq::socket_type::router) {
    if (const Status s = options_.IsValid(); !s.ok()) throw std::invalid_argument("learner server: " + s.message());
    max_steps_ = TrainingStepLimit(config_);
    if (max_steps_ < 1 || max_steps_ > kMaxEpisodeSteps)
      throw std::invalid_argument("learner server: success.train_time_limit_s / control_period_s = " +
                                  std::to_string(max_steps_) + " steps, expected 1.." +
                                  std::to_string(kMaxEpisodeSteps));
    const std::uint64_t batch_samples = max_steps_ * std::max<std::uint64_t>(1, config_.ppo().episodes_per_batch());
    if (batch_samples > static_cast<std::uint64_t>(std::numeric_limits<std::int32_t>::max()))
      throw std::invalid_argument("learner server: ppo.episodes_per_batch * steps per episode = " +
                                  std::to_string(batch_samples) + " samples, expected at most 2^31 - 1");
    delivery_steps_ = kDeliveryEpisodes * max_steps_;
    if (options_.max_message_bytes == 0)
      options_.max_message_bytes =
          std::min(kMaxMessageBytes, std::max(kMinMessageBytes, 2 * DeliveryBytesBound(delivery_steps_, max_steps_)));
    // A limit set by hand that cannot hold such a Delivery: the largest that fits, down to one per message.
    while (delivery_steps_ > 0 && DeliveryBytesBound(delivery_steps_, max_steps_) > options_.max_message_bytes)
      delivery_steps_ = delivery_steps_ > max_steps_ ? delivery_steps_ - max_steps_ : 0;
    socket_.set(zmq::sockopt::router_handover, 1);
    socket_.set(zmq::sockopt::router_mandatory, 1);
    socket_.set(zmq::sockopt::linger, 0);
    // ZeroMQ itself cuts off peers sending far more than the limit; the learner counts those up to twice it.
    socket_.set(zmq::sockopt::maxmsgsize, static_cast<std::int64_t>(2 * options_.max_message_bytes));
    // What one connection can queue while the learner is busy: about 16 MiB of the largest messages.
    socket_.set(zmq::sockopt::rcvhwm, static_cast<int>(std::clamp<std::size_t>(
                                          kQueueBytesPerPeer / options_.max_message_bytes, 4, 1000)));
    if (!options_.curve_secret_key.empty()) StartCurve();
    try {
      socket_.bind(options_.bind);
    } catch (const zmq::error_t& e) {
      stop_zap_ = true;  // no destructor runs for a constructor that throws
      if (zap_thread_.joinable()) zap_thread_.join();
      throw std::runtime_error("cannot bind " + options_.bind + ": " + e.what());
    }
    endpoint_ = socket_.get(zmq::sockopt::last_endpoint);
  }

  ~Impl() {
    stop_zap_ = true;
    if (zap_thread_.joinable()) zap_thread_.join();
  }

  std::string endpoint() const { return endpoint_; }
  const ServerCounters& counters() const {
    counters_.refused_handshakes = refused_.load();
    return counters_;
  }
  int worker_count() const { return static_cast<int>(peers_.size()); }
  std::uint64_t max_episode_steps() const { return max_steps_; }
  std::size_t max_message_bytes() const { return options_.max_message_bytes; }
  std::uint64_t delivery_steps() const { return delivery_steps_; }

  bool CollectBatch(const pb::PolicySnapshot& policy, std::uint64_t first, std::uint64_t count,
                    std::vector<pb::Trajectory>* batch, const std::function<bool()>& should_stop) {
    policy_ = policy;
    first_ = first;
    received_.assign(count, std::nullopt);
    missing_ = count;
    pending_.clear();
    for (std::uint64_t i = 0; i < count; ++i) pending_.push_back(first + i);
    pb::Envelope update;
    *update.mutable_policy()->mutable_policy() = policy_;
    const std::string update_bytes = Serialize(update);
    const auto now = Clock::now();
    // Silence is not reset here: a live worker's heartbeats sent during the update wait in the socket and
    // count when the first turn reads them, before anyone is dropped; a dead worker stays silent.
    for (auto& [id, peer] : peers_) {
      peer.owed_since = now;
      peer.outstanding.clear();
      peer.release_asked = peer.stealing = false;
      Send(id, update_bytes);
    }
    last_heartbeat_ = now;

    while (missing_ > 0) {
      if (should_stop && should_stop()) return false;
      Assign();
      Turn();
      BackUpLateWorkers();
    }
    batch->clear();
    batch->reserve(count);
    for (auto& t : received_) batch->push_back(std::move(*t));
    return true;
  }

  int WaitForWorkers(const pb::PolicySnapshot& policy, int count, double timeout_s,
                     const std::function<bool()>& should_stop) {
    policy_ = policy;  // what the Welcomes carry
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                             std::chrono::duration<double>(timeout_s));
    while (static_cast<int>(peers_.size()) < count && Clock::now() < deadline) {
      if (should_stop && should_stop()) break;
      Turn();
    }
    return static_cast<int>(peers_.size());
  }

  // One turn of the socket: up to 50 ms waiting for input, everything that came, liveness, heartbeats.
  void Turn() {
    zmq::pollitem_t items[] = {{socket_.handle(), 0, ZMQ_POLLIN, 0}};
    try {
      zmq::poll(items, 1, std::chrono::milliseconds(50));
    } catch (const zmq::error_t& e) {
      if (e.num() != EINTR) throw;
      return;  // a signal: the caller's should_stop() decides
    }
    if (items[0].revents & ZMQ_POLLIN) Drain();
    DropSilentWorkers();
    SendHeartbeats();
  }

  void Shutdown(const std::string& reason) {
    pb::Envelope e;
    e.mutable_shutdown()->set_reason(reason);
    const std::string bytes = Serialize(e);
    for (const auto& [id, peer] : peers_) Send(id, bytes);
    // Give the I/O thread a moment to flush (bounded: linger is what closing the socket waits for).
    socket_.set(zmq::sockopt::linger, 1000);
  }

 private:
  struct Peer {
    std::uint32_t index = 0;
    std::string host;
    std::uint32_t pid = 0;
    Clock::time_point last_seen;
    std::vector<std::uint64_t> outstanding;  // assigned episodes not yet received, in the order assigned
    Clock::time_point owed_since;            // since when it owes a delivery (its deadline's start)
    bool late = false;                       // missed a deadline and has not delivered since
    std::optional<std::uint64_t> declined_version;  // a policy version it refused
    std::uint64_t assignments_sent = 0;      // since its last Welcome
    std::size_t last_chunk = 0;              // the size of the last Assignment it was sent
    bool release_asked = false;              // sent a Release since its last delivery
    std::string release_for;                 // the worker its released episodes go to
    bool stealing = false;                   // a Release was sent on its behalf, not yet answered
  };

  // The ZAP handler must be bound before the first handshake, so before the ROUTER binds.
  void StartCurve() {
    char public_key[41] = {};
    if (zmq_curve_public(public_key, options_.curve_secret_key.c_str()) != 0)
      throw std::invalid_argument("learner server: curve_secret_key is not a CURVE secret key");
    zap_socket_ = zmq::socket_t(context_, zmq::socket_type::rep);
    zap_socket_.set(zmq::sockopt::linger, 0);
    zap_socket_.bind("inproc://zeromq.zap.01");
    socket_.set(zmq::sockopt::curve_server, 1);
    socket_.set(zmq::sockopt::curve_secretkey, options_.curve_secret_key);
    socket_.set(zmq::sockopt::curve_publickey, std::string(public_key));
    authorized_.insert(options_.curve_authorized.begin(), options_.curve_authorized.end());
    zap_thread_ = std::thread([this] { ServeZap(); });
  }

  // ZAP (RFC 27): [version, request id, domain, address, routing id, mechanism, credentials...] in,
  // [version, request id, status code, status text, user id, metadata] out. The socket is this thread's only.
  void ServeZap() {
    sigset_t all;  // signals are the main thread's business (its should_stop)
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, nullptr);
    std::map<std::string, std::uint64_t> refusals;  // per key: log the first and then every 100th
    while (!stop_zap_) {
      zmq::pollitem_t items[] = {{zap_socket_.handle(), 0, ZMQ_POLLIN, 0}};
      try {
        zmq::poll(items, 1, std::chrono::milliseconds(100));
      } catch (const zmq::error_t&) {
        continue;
      }
      if (!(items[0].revents & ZMQ_POLLIN)) continue;
      std::vector<std::string> request;
      for (bool more = true; more;) {
        zmq::message_t part;
        if (!zap_socket_.recv(part)) break;
        more = part.more();
        request.push_back(part.to_string());
      }
      std::string key;
      if (request.size() >= 7 && request[5] == "CURVE" && request[6].size() == 32) {
        char z85[41] = {};
        zmq_z85_encode(z85, reinterpret_cast<const std::uint8_t*>(request[6].data()), 32);
        key = z85;
      }
      const bool ok = !key.empty() && authorized_.count(key) > 0;
      if (!ok) {
        ++refused_;
        const std::uint64_t n = ++refusals[key];
        if (n == 1 || n % 100 == 0) {  // one printf: the main thread logs too
          const std::string why = key.empty() ? "no CURVE key" : "public key " + key + " is not authorized";
          std::printf("learner: refused a CURVE handshake from %s: %s [refused handshakes %llu]\n",
                      request.size() > 3 ? request[3].c_str() : "?", why.c_str(),
                      static_cast<unsigned long long>(refused_.load()));
          std::fflush(stdout);
        }
      }
      const std::string version = request.empty() ? "1.0" : request[0];
      const std::string id = request.size() > 1 ? request[1] : "";
      const std::vector<std::string> reply = {version, id, ok ? "200" : "400", ok ? "OK" : "not authorized",
                                              ok ? key : "", ""};
      for (std::size_t i = 0; i < reply.size(); ++i)
        (void)zap_socket_.send(zmq::buffer(reply[i]),
                               i + 1 < reply.size() ? zmq::send_flags::sndmore : zmq::send_flags::none);
    }
  }

  std::string Serialize(pb::Envelope& e) {
    e.set_protocol_version(pb::PROTOCOL_V1);
    return e.SerializeAsString();
  }

  // Never blocks: a peer that is gone or cannot take more is skipped (its timeout will tell).
  void Send(const std::string& id, const std::string& bytes) {
    try {
      if (!socket_.send(zmq::buffer(id), zmq::send_flags::sndmore | zmq::send_flags::dontwait)) return;
      (void)socket_.send(zmq::buffer(bytes), zmq::send_flags::dontwait);
    } catch (const zmq::error_t& e) {
      if (e.num() != EHOSTUNREACH) Log("cannot send to %s: %s", PeerName(id), e.what());
    }
  }

  void SendReject(const std::string& id, pb::RejectReason reason, const std::string& detail) {
    pb::Envelope e;
    e.mutable_reject()->set_reason(reason);
    e.mutable_reject()->set_detail(detail);
    Send(id, Serialize(e));
  }

  void Assign() {
    if (peers_.empty()) return;
    if (pending_.empty()) return AskForReleases(policy_.policy_version());
    // Guided chunks: half of each worker's fair share of what is left, so that they shrink towards the
    // end of the batch and no worker is left with a long tail while the others idle. A worker holds the
    // chunk it runs and the next one, so that it never waits for work: it gets another once everything
    // it owes is its last chunk. It delivers once per chunk (or per delivery_steps), so fewer, larger
    // chunks mean fewer messages.
    const auto chunk = [this] {
      const std::size_t shares = 2 * peers_.size();
      return std::max<std::size_t>(1, (pending_.size() + shares - 1) / shares);
    };
    const std::uint64_t version = policy_.policy_version();
    const bool someone_on_time = std::any_of(peers_.begin(), peers_.end(), [&](const auto& p) {
      return !p.second.late && p.second.declined_version != version;
    });
    // Workers on time first. A late one (while others are on time) gets a copy of one queued episode at a
    // time, which stays queued for the others: a stuck worker costs the batch nothing more, and one that
    // recovers is back on time with its first delivery.
    for (const bool late_pass : {false, true}) {
      for (auto& [id, peer] : peers_) {
        if (peer.late != late_pass || peer.declined_version == version) continue;
        if (peer.late && someone_on_time) {
          if (peer.outstanding.empty() && !pending_.empty())
            SendAssignment(id, peer, pending_.front(), 1, /*replaces_queue=*/true);
          continue;
        }
        for (std::size_t c = chunk(); !pending_.empty() && peer.outstanding.size() <= peer.last_chunk; c = chunk()) {
          // The longest run of consecutive indices at the front, up to one chunk.
          const std::uint64_t start = pending_.front();
          std::uint32_t n = 0;
          while (!pending_.empty() && n < c && pending_.front() == start + n) {
            pending_.pop_front();
            ++n;
          }
          SendAssignment(id, peer, start, n);
        }
      }
    }
    if (pending_.empty()) AskForReleases(version);
  }

  // Work stealing at a batch's end: nothing is left to assign, and an on-time worker is on its last chunk
  // (it would be sent the next one now). The on-time worker that owes the most, if it owes at least two
  // more, is asked to give back half of what it has not started, and what it gives back (Released) is
  // assigned to the first. Without it, a worker with a chunk of long episodes finishes the batch alone while
  // the others idle. A worker is asked at most once between its deliveries.
  void AskForReleases(std::uint64_t version) {
    const auto on_time = [&](const Peer& p) { return !p.late && p.declined_version != version; };
    // Donors, the most owed first: one pass over them for all the workers that ran dry (a large cluster
    // comes here with every message at a batch's end).
    std::vector<std::pair<const std::string, Peer>*> donors;
    for (auto& p : peers_)
      if (on_time(p.second) && !p.second.release_asked && p.second.outstanding.size() >= 2) donors.push_back(&p);
    std::sort(donors.begin(), donors.end(),
              [](const auto* a, const auto* b) { return a->second.outstanding.size() > b->second.outstanding.size(); });
    std::size_t next = 0;  // donors before it have been asked
    for (auto& [id, peer] : peers_) {
      if (!on_time(peer) || peer.stealing || peer.outstanding.size() > peer.last_chunk) continue;
      while (next < donors.size() && donors[next]->second.release_asked) ++next;
      std::size_t d = next;
      if (d < donors.size() && &donors[d]->second == &peer) ++d;  // not from itself
      if (d >= donors.size() || donors[d]->second.outstanding.size() < peer.outstanding.size() + 2) continue;
      Peer& donor = donors[d]->second;
      donor.release_asked = true;
      donor.release_for = id;
      peer.stealing = true;
      pb::Envelope e;
      e.mutable_release()->set_policy_version(version);
      Send(donors[d]->first, Serialize(e));
    }
  }

  // The episodes of [first, first + count) that the worker owes, taken from it: a peer's range is
  // intersected with what it owes, never expanded.
  std::vector<std::uint64_t> TakeOwed(Peer& peer, std::uint64_t first, std::uint64_t count) {
    const std::uint64_t end = first + std::min(count, std::numeric_limits<std::uint64_t>::max() - first);
    const auto in = [&](std::uint64_t k) { return k >= first && k < end; };
    std::vector<std::uint64_t> taken;
    std::copy_if(peer.outstanding.begin(), peer.outstanding.end(), std::back_inserter(taken), in);
    std::erase_if(peer.outstanding, in);
    return taken;
  }

  void OnReleased(Peer& peer, const pb::Released& r) {
    const auto thief = peers_.find(peer.release_for);
    if (thief != peers_.end()) thief->second.stealing = false;
    if (r.policy_version() != policy_.policy_version() || r.episode_count() == 0) return;
    std::vector<std::uint64_t> back = TakeOwed(peer, r.first_episode(), r.episode_count());
    std::sort(back.begin(), back.end());
    const bool direct = thief != peers_.end() && &thief->second != &peer && !thief->second.late &&
                        thief->second.declined_version != policy_.policy_version();
    if (!direct) return Requeue(back, &counters_.released_episodes);
    counters_.released_episodes += back.size();
    for (std::size_t i = 0, j = 0; i < back.size(); i = j) {  // each run of consecutive indices, one Assignment
      for (j = i + 1; j < back.size() && back[j] == back[i] + (j - i); ++j) {
      }
      SendAssignment(thief->first, thief->second, back[i], static_cast<std::uint32_t>(j - i));
    }
  }

  void SendAssignment(const std::string& id, Peer& peer, std::uint64_t first, std::uint32_t count,
                      bool replaces_queue = false) {
    if (peer.outstanding.empty()) peer.owed_since = Clock::now();
    peer.last_chunk = count;
    for (std::uint32_t i = 0; i < count; ++i) peer.outstanding.push_back(first + i);
    pb::Envelope e;
    auto* a = e.mutable_assignment();
    a->set_policy_version(policy_.policy_version());
    a->set_first_episode(first);
    a->set_episode_count(count);
    a->set_seed_stream(0);
    a->set_replaces_queue(replaces_queue);
    Send(id, Serialize(e));
    ++peer.assignments_sent;
  }

  void Drain() {
    for (;;) {
      zmq::message_t id_frame;
      if (!socket_.recv(id_frame, zmq::recv_flags::dontwait)) return;
      const std::string id = id_frame.to_string();
      std::vector<zmq::message_t> parts;
      for (bool more = id_frame.more(); more;) {
        zmq::message_t part;
        if (!socket_.recv(part, zmq::recv_flags::dontwait)) break;  // frames of a message arrive together
        more = part.more();
        parts.push_back(std::move(part));
      }
      Handle(id, parts);
    }
  }

  void Handle(const std::string& id, const std::vector<zmq::message_t>& parts) {
    const std::string name = PeerName(id);
    if (parts.size() != 1) {
      ++counters_.malformed;
      Log("rejected a message from %s: %s", name, std::to_string(parts.size()) + " frames, expected 1 [malformed]");
      SendReject(id, pb::MALFORMED, "expected one frame holding a zerog.pb.Envelope");
      return;
    }
    const zmq::message_t& m = parts[0];
    if (m.size() > options_.max_message_bytes) {
      ++counters_.oversized;
      Log("rejected a message from %s: %s", name, std::to_string(m.size()) + " bytes, more than the limit [oversized]");
      SendReject(id, pb::OVERSIZED, "message larger than " + std::to_string(options_.max_message_bytes) + " bytes");
      return;
    }
    pb::Envelope e;
    if (!e.ParseFromArray(m.data(), static_cast<int>(m.size()))) {
      ++counters_.malformed;
      Log("rejected a message from %s: %s", name,
          "not a zerog.pb.Envelope (" + std::to_string(m.size()) + " bytes) [malformed]");
      SendReject(id, pb::MALFORMED, "not a zerog.pb.Envelope");
      return;
    }
    if (e.protocol_version() != pb::PROTOCOL_V1) {
      ++counters_.wrong_version;
      Log("rejected a message from %s: %s", name,
          "protocol_version " + std::to_string(e.protocol_version()) + ", expected 1 [wrong version]");
      SendReject(id, pb::WRONG_PROTOCOL_VERSION, "expected protocol_version 1");
      return;
    }
    if (e.has_hello()) return OnHello(id, e.hello());
    auto it = peers_.find(id);
    if (it == peers_.end() &&
        (e.has_trajectory() || e.has_delivery() || e.has_heartbeat() || e.has_decline() || e.has_released())) {
      ++counters_.unknown_peer;
      SendReject(id, pb::UNKNOWN_PEER, "send Hello first");
      return;
    }
    if (e.has_heartbeat()) {
      it->second.last_seen = Clock::now();
      return OnHeartbeat(id, it->second, e.heartbeat());
    }
    if (e.has_decline()) {
      it->second.last_seen = Clock::now();
      return OnDecline(id, it->second, e.decline());
    }
    if (e.has_released()) {
      it->second.last_seen = Clock::now();
      return OnReleased(it->second, e.released());
    }
    if (e.has_trajectory()) {
      it->second.last_seen = Clock::now();
      return Delivered(it->second, Keep(id, it->second, e.mutable_trajectory()));
    }
    if (e.has_delivery()) {
      it->second.last_seen = Clock::now();
      // A bad episode is logged and answered once per Delivery (a Delivery may hold thousands), and counted each.
      const std::uint64_t invalid_before = counters_.invalid_trajectories;
      Kept d;
      for (pb::Trajectory& t : *e.mutable_delivery()->mutable_trajectory())
        d += Keep(id, it->second, &t, /*tell=*/counters_.invalid_trajectories == invalid_before);
      if (const std::uint64_t more = counters_.invalid_trajectories - invalid_before; more > 1)
        Log("rejected %s more trajectories in the same delivery from %s [invalid trajectory]", std::to_string(more - 1),
            name);
      return Delivered(it->second, d);
    }
    ++counters_.malformed;
    Log("rejected a message from %s: %s", name, "no body, or a body only the learner sends [malformed]");
    SendReject(id, pb::MALFORMED, "expected hello, trajectory, delivery, heartbeat, decline or released");
  }

  void RejectOutOfBounds(const std::string& id, const std::string& what) {
    ++counters_.out_of_bounds;
    Log("rejected a message from %s: %s", PeerName(id), what + " [out of bounds]");
    SendReject(id, pb::OUT_OF_BOUNDS, what);
  }

  void OnHello(const std::string& id, const pb::Hello& hello) {
    if (hello.worker_id().size() > kMaxNameBytes || hello.host().size() > kMaxNameBytes)
      return RejectOutOfBounds(id, "Hello.worker_id is " + std::to_string(hello.worker_id().size()) +
                                       " bytes and Hello.host " + std::to_string(hello.host().size()) +
                                       ", expected at most " + std::to_string(kMaxNameBytes) + " each");
    auto it = peers_.find(id);
    if (it == peers_.end() && peers_.size() >= options_.max_workers)
      return RejectOutOfBounds(id, "already " + std::to_string(peers_.size()) + " workers, expected at most " +
                                       std::to_string(options_.max_workers) + " (--max-workers)");
    if (it != peers_.end()) {
      Reclaim(it->second);
      Log("worker %s rejoined (%s)", PeerName(id), "index " + std::to_string(it->second.index));
    } else {
      Peer peer;
      peer.index = next_index_++;
      it = peers_.emplace(id, peer).first;
      ++counters_.joined;
      Log("worker %s joined (%s)", PeerName(id),
          "index " + std::to_string(peer.index) + ", host " + hello.host() + ", pid " + std::to_string(hello.pid()) +
              ", " + std::to_string(peers_.size()) + " workers");
    }
    it->second.host = hello.host();
    it->second.pid = hello.pid();
    it->second.last_seen = Clock::now();
    it->second.assignments_sent = 0;
    it->second.declined_version.reset();
    it->second.release_asked = it->second.stealing = false;
    pb::Envelope e;
    auto* w = e.mutable_welcome();
    w->set_worker_index(it->second.index);
    *w->mutable_config() = config_;
    *w->mutable_policy() = policy_;
    w->set_heartbeat_interval_s(options_.heartbeat_interval_s);
    w->set_delivery_steps(delivery_steps_);
    Send(id, Serialize(e));
  }

  // What a message's episodes did: the steps of the new ones kept, and whether any was an owed episode.
  struct Kept {
    std::uint64_t steps = 0;
    bool on_time = false;  // a new episode, or a copy of one a backup already delivered
    Kept& operator+=(const Kept& o) {
      steps += o.steps;
      on_time = on_time || o.on_time;
      return *this;
    }
  };

  // A delivery restarts the worker's deadline and times its steps.
  void Delivered(Peer& peer, const Kept& d) {
    if (!d.on_time) return;
    const auto now = Clock::now();
    if (d.steps > 0) {
      step_times_.push_back(Seconds(now - peer.owed_since) / static_cast<double>(d.steps));
      if (step_times_.size() > kStepSamples) step_times_.pop_front();
    }
    peer.owed_since = now;
    peer.late = false;
    peer.release_asked = false;
  }

  // Takes *trajectory's contents when it is kept. tell: log and answer a bad one.
  Kept Keep(const std::string& id, Peer& peer, pb::Trajectory* trajectory, bool tell = true) {
    const pb::Trajectory& t = *trajectory;
    const std::uint64_t current = policy_.policy_version();
    if (t.policy_version() > current || current - t.policy_version() > options_.max_policy_lag) {
      ++counters_.stale;
      if (counters_.stale <= 10 || counters_.stale % 100 == 0)
        Log("dropped a trajectory from %s: %s", PeerName(id),
            "policy version " + std::to_string(t.policy_version()) + ", current " + std::to_string(current) +
                " [stale " + std::to_string(counters_.stale) + "]");
      return {};
    }
    // Checked before anything else, so that a bad episode is rejected whether or not another copy came first.
    if (const Status valid =
            ValidatePeerTrajectory(t, config_.ppo(), max_steps_, ObservationSize(config_.observation()));
        !valid.ok()) {
      ++counters_.invalid_trajectories;
      if (tell) {
        Log("rejected a trajectory from %s: %s", PeerName(id), valid.message() + " [invalid trajectory]");
        SendReject(id, pb::INVALID_TRAJECTORY, valid.message());
      }
      return {};  // its episode stays outstanding and is reassigned if the worker dies or is late
    }
    const std::uint64_t k = t.episode_index();
    if (k >= first_ && k - first_ < received_.size() && received_[k - first_]) {
      ++counters_.duplicates;  // a late worker's copy of an episode a backup already delivered
      return {.steps = 0, .on_time = true};
    }
    if (k < first_ || k - first_ >= received_.size()) {
      ++counters_.unexpected;
      return {};
    }
    trajectory->set_worker(peer.index);
    trajectory->DiscardUnknownFields();  // what is kept is bounded by the steps
    const Kept kept{.steps = static_cast<std::uint64_t>(t.reward_size()), .on_time = true};
    received_[k - first_] = std::move(*trajectory);
    --missing_;
    for (auto& [other_id, other] : peers_) {  // every copy of it, wherever it went
      std::erase(other.outstanding, k);
    }
    std::erase(pending_, k);
    return kept;
  }

  bool Owed(std::uint64_t k) const { return k >= first_ && k - first_ < received_.size() && !received_[k - first_]; }

  // Puts episodes back into the queue (kept sorted and without repeats), except those an on-time worker
  // also holds (a late worker's copies).
  void Requeue(const std::vector<std::uint64_t>& episodes, std::uint64_t* counter) {
    for (std::uint64_t k : episodes) {
      if (!Owed(k)) continue;
      const bool held = std::any_of(peers_.begin(), peers_.end(), [&](const auto& p) {
        return !p.second.late && &p.second.outstanding != &episodes &&
               std::find(p.second.outstanding.begin(), p.second.outstanding.end(), k) != p.second.outstanding.end();
      });
      if (held) continue;
      pending_.push_back(k);
      ++*counter;
    }
    std::sort(pending_.begin(), pending_.end());
    pending_.erase(std::unique(pending_.begin(), pending_.end()), pending_.end());
  }

  void OnDecline(const std::string& id, Peer& peer, const pb::Decline& d) {
    ++counters_.declined;
    const std::uint64_t current = policy_.policy_version();
    std::vector<std::uint64_t> back;
    if (d.policy_version() == current) {
      if (d.episode_count() == 0) {
        peer.declined_version = current;
        back.swap(peer.outstanding);
      } else {
        back = TakeOwed(peer, d.first_episode(), d.episode_count());
      }
    }
    Requeue(back, &counters_.reassigned_episodes);
    if (counters_.declined <= 20 || counters_.declined % 100 == 0) {
      const std::string what = d.episode_count() == 0
                                   ? "policy version " + std::to_string(d.policy_version())
                                   : "episodes " + std::to_string(d.first_episode()) + " +" +
                                         std::to_string(d.episode_count()) + " of policy version " +
                                         std::to_string(d.policy_version());
      Log("worker %s declined %s", PeerName(id),
          what + ": " + d.reason().substr(0, 300) + "; " + std::to_string(back.size()) +
              " episodes re-run elsewhere [declines " + std::to_string(counters_.declined) + "]");
    }
  }

  // A worker that has received every Assignment and holds no episode of the current version has lost the
  // ones it owes (it dropped them, e.g. refusing the policy without a Decline).
  void OnHeartbeat(const std::string& id, Peer& peer, const pb::Heartbeat& h) {
    if (peer.outstanding.empty() || h.assignments_received() != peer.assignments_sent) return;
    if (h.queued_episodes() != 0 && h.policy_version() == policy_.policy_version()) return;
    const std::size_t owed = peer.outstanding.size();
    std::vector<std::uint64_t> back;
    back.swap(peer.outstanding);
    Requeue(back, &counters_.reassigned_episodes);
    peer.late = true;  // until it delivers again
    Log("worker %s %s", PeerName(id),
        "holds " + std::to_string(h.queued_episodes()) + " queued episodes of policy version " +
            std::to_string(h.policy_version()) + " after all " + std::to_string(peer.assignments_sent) +
            " assignments, but owes " + std::to_string(owed) + " of version " +
            std::to_string(policy_.policy_version()) + ": re-running them elsewhere");
  }

  double StepTime() const {
    std::vector<double> v(step_times_.begin(), step_times_.end());
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  }

  // Backup tasks: a worker past its deadline has its owed episodes handed out again (the first copy wins).
  void BackUpLateWorkers() {
    if (options_.backup_factor == 0 || step_times_.empty() || peers_.size() < 2) return;
    const double deadline_s =
        (options_.backup_factor * static_cast<double>(max_steps_) + static_cast<double>(delivery_steps_)) * StepTime() +
        options_.backup_slack_s;
    const auto now = Clock::now();
    for (auto& [id, peer] : peers_) {
      // A late worker holds only copies of episodes queued or held elsewhere.
      if (peer.late || peer.outstanding.empty() || Seconds(now - peer.owed_since) <= deadline_s) continue;
      const std::size_t owed = peer.outstanding.size();
      // Its copies stay in its queue: if it delivers first, the backups' copies are the duplicates.
      Requeue(peer.outstanding, &counters_.backup_episodes);
      peer.outstanding.clear();
      const bool first_time = !peer.late;
      peer.late = true;
      if (first_time || ++late_logs_ % 100 == 0) {
        char why[200];
        std::snprintf(why, sizeof why,
                      "no episode for %.3f s, deadline %.3f s ((%g x %llu + %llu) steps x %.2g s + %g s); %zu owed "
                      "episodes backed up elsewhere [backup episodes %llu]",
                      Seconds(now - peer.owed_since), deadline_s, options_.backup_factor,
                      static_cast<unsigned long long>(max_steps_), static_cast<unsigned long long>(delivery_steps_),
                      StepTime(), options_.backup_slack_s, owed,
                      static_cast<unsigned long long>(counters_.backup_episodes));
        Log("worker %s late: %s", PeerName(id), why);
      }
      peer.owed_since = now;
    }
  }

  // A worker's unfinished episodes go back to the front of the queue, in order.
  void Reclaim(Peer& peer) {
    Requeue(peer.outstanding, &counters_.reassigned_episodes);
    peer.outstanding.clear();
  }

  void DropSilentWorkers() {
    const auto now = Clock::now();
    for (auto it = peers_.begin(); it != peers_.end();) {
      const double silent = Seconds(now - it->second.last_seen);
      if (silent <= options_.worker_timeout_s) {
        ++it;
        continue;
      }
      const std::size_t unfinished = it->second.outstanding.size();
      Reclaim(it->second);
      ++counters_.dropped_workers;
      char why[160];
      std::snprintf(why, sizeof why, "silent for %.1f s; %zu unfinished episodes reassigned; %zu workers left", silent,
                    unfinished, peers_.size() - 1);
      Log("worker %s dropped: %s", PeerName(it->first), why);
      it = peers_.erase(it);
    }
  }

  void SendHeartbeats() {
    const auto now = Clock::now();
    if (Seconds(now - last_heartbeat_) < options_.heartbeat_interval_s) return;
    last_heartbeat_ = now;
    pb::Envelope e;
    e.mutable_heartbeat()->set_policy_version(policy_.policy_version());
    const std::string bytes = Serialize(e);
    for (const auto& [id, peer] : peers_) Send(id, bytes);
  }

  pb::ExperimentConfig config_;
  ServerOptions options_;
  zmq::context_t context_;
  zmq::socket_t socket_;
  zmq::socket_t zap_socket_;         // CURVE only; used by zap_thread_ alone once it runs
  std::set<std::string> authorized_;
  std::thread zap_thread_;
  std::atomic<bool> stop_zap_{false};
  std::atomic<std::uint64_t> refused_{0};
  std::string endpoint_;
  mutable ServerCounters counters_;
  std::map<std::string, Peer> peers_;
  std::uint32_t next_index_ = 0;
  pb::PolicySnapshot policy_;
  std::uint64_t first_ = 0;
  std::vector<std::optional<pb::Trajectory>> received_;
  std::uint64_t missing_ = 0;
  std::uint64_t max_steps_ = 0;
  std::uint64_t delivery_steps_ = 0;  // what a worker may hold before it delivers (Welcome)
  std::deque<double> step_times_;  // seconds per step of the last deliveries, for the deadline
  std::uint64_t late_logs_ = 0;
  std::deque<std::uint64_t> pending_;  // unassigned episodes, ascending
  Clock::time_point last_heartbeat_;
};

LearnerServer::LearnerServer(const pb::ExperimentConfig& config, const ServerOptions& options)
    : impl_(std::make_unique<Impl>(config, options)) {}
LearnerServer::~LearnerServer() = default;
LearnerServer::LearnerServer(LearnerServer&&) noexcept = default;
LearnerServer& LearnerServer::operator=(LearnerServer&&) noexcept = default;
std::string LearnerServer::endpoint() const { return impl_->endpoint(); }
bool LearnerServer::CollectBatch(const pb::PolicySnapshot& policy, std::uint64_t first, std::uint64_t count,
                                 std::vector<pb::Trajectory>* batch, const std::function<bool()>& should_stop) {
  return impl_->CollectBatch(policy, first, count, batch, should_stop);
}
int LearnerServer::WaitForWorkers(const pb::PolicySnapshot& policy, int count, double timeout_s,
                                  const std::function<bool()>& should_stop) {
  return impl_->WaitForWorkers(policy, count, timeout_s, should_stop);
}
void LearnerServer::Shutdown(const std::string& reason) { impl_->Shutdown(reason); }
int LearnerServer::worker_count() const { return impl_->worker_count(); }
const ServerCounters& LearnerServer::counters() const { return impl_->counters(); }
std::uint64_t LearnerServer::max_episode_steps() const { return impl_->max_episode_steps(); }
std::size_t LearnerServer::max_message_bytes() const { return impl_->max_message_bytes(); }
std::uint64_t LearnerServer::delivery_steps() const { return impl_->delivery_steps(); }

}  // namespace zerog::learner
