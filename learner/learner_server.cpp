#include "learner/learner_server.h"

#include <pthread.h>
#include <signal.h>

#include <zmq.hpp>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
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

void Log(const char* fmt, const std::string& a, const std::string& b = "") {
  std::printf("learner: ");
  std::printf(fmt, a.c_str(), b.c_str());
  std::printf("\n");
  std::fflush(stdout);
}

}  // namespace

bool ServerOptions::IsValid(std::string* error) const {
  if (bind.empty()) *error = "bind: empty endpoint";
  else if (!(worker_timeout_s > 0)) *error = "worker_timeout_s: expected > 0";
  else if (!(heartbeat_interval_s > 0) || heartbeat_interval_s >= worker_timeout_s)
    *error = "heartbeat_interval_s: expected > 0 and < worker_timeout_s";
  else if (max_message_bytes < 1024) *error = "max_message_bytes: expected >= 1024";
  else if (!curve_secret_key.empty() && !IsZ85Key(curve_secret_key))
    *error = "curve_secret_key: expected 40 Z85 characters";
  else if (!curve_secret_key.empty() && curve_authorized.empty())
    *error = "curve_authorized: expected at least one worker public key";
  else if (!std::all_of(curve_authorized.begin(), curve_authorized.end(), [](const auto& k) { return IsZ85Key(k); }))
    *error = "curve_authorized: expected keys of 40 Z85 characters";
  else return true;
  return false;
}

std::string ServerCounters::BriefReport() const {
  char buf[640];
  std::snprintf(buf, sizeof buf,
                "malformed %llu, wrong version %llu, oversized %llu, invalid trajectories %llu, unknown peer %llu, "
                "stale %llu, unexpected %llu, workers joined %llu, workers dropped %llu, episodes reassigned %llu, "
                "refused handshakes %llu",
                (unsigned long long)malformed, (unsigned long long)wrong_version, (unsigned long long)oversized,
                (unsigned long long)invalid_trajectories, (unsigned long long)unknown_peer, (unsigned long long)stale,
                (unsigned long long)unexpected, (unsigned long long)joined, (unsigned long long)dropped_workers,
                (unsigned long long)reassigned_episodes, (unsigned long long)refused_handshakes);
  return buf;
}

class LearnerServer::Impl {
 public:
  Impl(const pb::ExperimentConfig& config, const ServerOptions& options)
      : config_(config), options_(options), socket_(context_, zmq::socket_type::router) {
    std::string error;
    if (!options_.IsValid(&error)) throw std::invalid_argument("learner server: " + error);
    socket_.set(zmq::sockopt::router_handover, 1);
    socket_.set(zmq::sockopt::router_mandatory, 1);
    socket_.set(zmq::sockopt::linger, 0);
    // ZeroMQ itself cuts off peers sending far more than the limit; the learner counts those up to twice it.
    socket_.set(zmq::sockopt::maxmsgsize, static_cast<std::int64_t>(2 * options_.max_message_bytes));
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

  bool CollectBatch(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
                    std::vector<pb::Trajectory>* batch, const std::function<bool()>& should_stop) {
    policy_ = policy;
    first_ = first;
    received_.assign(count, std::nullopt);
    missing_ = count;
    pending_.clear();
    for (int i = 0; i < count; ++i) pending_.push_back(first + i);
    pb::Envelope update;
    *update.mutable_policy()->mutable_policy() = policy_;
    const std::string update_bytes = Serialize(update);
    const auto now = Clock::now();
    for (auto& [id, peer] : peers_) {
      // The socket was not read during the update: nobody's silence counts from before now.
      peer.last_seen = now;
      peer.outstanding.clear();
      Send(id, update_bytes);
    }
    last_heartbeat_ = now;

    while (missing_ > 0) {
      if (should_stop && should_stop()) return false;
      Assign();
      Turn();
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
    std::vector<std::uint64_t> outstanding;  // assigned episodes not yet received, ascending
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
    if (pending_.empty() || peers_.empty()) return;
    // Guided chunks: a quarter of each worker's fair share of what is left, so that they shrink towards the
    // end of the batch and no worker is left with a long tail while the others idle. Each worker holds up
    // to two chunks, so that it never waits for the next one.
    const auto chunk = [this] {
      const std::size_t shares = 4 * peers_.size();
      return std::max<std::size_t>(1, (pending_.size() + shares - 1) / shares);
    };
    for (auto& [id, peer] : peers_) {
      for (std::size_t c = chunk(); !pending_.empty() && peer.outstanding.size() < 2 * c; c = chunk()) {
        // The longest run of consecutive indices at the front, up to one chunk.
        const std::uint64_t start = pending_.front();
        std::uint32_t n = 0;
        while (!pending_.empty() && n < c && pending_.front() == start + n) {
          peer.outstanding.push_back(pending_.front());
          pending_.pop_front();
          ++n;
        }
        pb::Envelope e;
        auto* a = e.mutable_assignment();
        a->set_policy_version(policy_.policy_version());
        a->set_first_episode(start);
        a->set_episode_count(n);
        a->set_seed_stream(0);
        Send(id, Serialize(e));
      }
    }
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
    if (it == peers_.end() && (e.has_trajectory() || e.has_heartbeat())) {
      ++counters_.unknown_peer;
      SendReject(id, pb::UNKNOWN_PEER, "send Hello first");
      return;
    }
    if (e.has_heartbeat()) {
      it->second.last_seen = Clock::now();
      return;
    }
    if (e.has_trajectory()) {
      it->second.last_seen = Clock::now();
      return OnTrajectory(id, it->second, e.mutable_trajectory());
    }
    ++counters_.malformed;
    Log("rejected a message from %s: %s", name, "no body, or a body only the learner sends [malformed]");
    SendReject(id, pb::MALFORMED, "expected hello, trajectory or heartbeat");
  }

  void OnHello(const std::string& id, const pb::Hello& hello) {
    auto it = peers_.find(id);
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
    pb::Envelope e;
    auto* w = e.mutable_welcome();
    w->set_worker_index(it->second.index);
    *w->mutable_config() = config_;
    *w->mutable_policy() = policy_;
    w->set_heartbeat_interval_s(options_.heartbeat_interval_s);
    w->set_worker_timeout_s(options_.worker_timeout_s);
    Send(id, Serialize(e));
  }

  // Takes *trajectory's contents when it is kept.
  void OnTrajectory(const std::string& id, Peer& peer, pb::Trajectory* trajectory) {
    const pb::Trajectory& t = *trajectory;
    const std::uint64_t current = policy_.policy_version();
    if (t.policy_version() > current || current - t.policy_version() > options_.max_policy_lag) {
      ++counters_.stale;
      if (counters_.stale <= 10 || counters_.stale % 100 == 0)
        Log("dropped a trajectory from %s: %s", PeerName(id),
            "policy version " + std::to_string(t.policy_version()) + ", current " + std::to_string(current) +
                " [stale " + std::to_string(counters_.stale) + "]");
      return;
    }
    const std::uint64_t k = t.episode_index();
    if (k < first_ || k >= first_ + received_.size() || received_[k - first_]) {
      ++counters_.unexpected;
      return;
    }
    std::string error;
    if (!ValidateTrajectory(t, config_.ppo(), &error)) {
      ++counters_.invalid_trajectories;
      Log("rejected a trajectory from %s: %s", PeerName(id), error + " [invalid trajectory]");
      SendReject(id, pb::INVALID_TRAJECTORY, error);
      return;  // its episode stays outstanding and is reassigned if the worker dies
    }
    trajectory->set_worker(peer.index);
    received_[k - first_] = std::move(*trajectory);
    --missing_;
    auto& out = peer.outstanding;
    out.erase(std::remove(out.begin(), out.end(), k), out.end());
    pending_.erase(std::remove(pending_.begin(), pending_.end(), k), pending_.end());
  }

  // A worker's unfinished episodes go back to the front of the queue, in order.
  void Reclaim(Peer& peer) {
    for (std::uint64_t k : peer.outstanding) {
      if (k < first_ || k >= first_ + received_.size() || received_[k - first_]) continue;
      pending_.push_back(k);
      ++counters_.reassigned_episodes;
    }
    peer.outstanding.clear();
    std::sort(pending_.begin(), pending_.end());
    pending_.erase(std::unique(pending_.begin(), pending_.end()), pending_.end());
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
  int missing_ = 0;
  std::deque<std::uint64_t> pending_;  // unassigned episodes, ascending
  Clock::time_point last_heartbeat_;
};

LearnerServer::LearnerServer(const pb::ExperimentConfig& config, const ServerOptions& options)
    : impl_(std::make_unique<Impl>(config, options)) {}
LearnerServer::~LearnerServer() = default;
LearnerServer::LearnerServer(LearnerServer&&) noexcept = default;
LearnerServer& LearnerServer::operator=(LearnerServer&&) noexcept = default;
std::string LearnerServer::endpoint() const { return impl_->endpoint(); }
bool LearnerServer::CollectBatch(const pb::PolicySnapshot& policy, std::uint64_t first, int count,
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

}  // namespace zerog::learner
