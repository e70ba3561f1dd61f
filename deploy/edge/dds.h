// Cyclone DDS for the edge programs: RAII handles, the domain configuration (loopback, Cyclone's multicast
// discovery on one named interface, or Cyclone's own CYCLONEDDS_URI/defaults; optional DDS Security) and the QoS
// of each topic (protos/edge_topics.idl).
#pragma once

#include <dds/dds.h>

#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>
#include <utility>

#include "edge_topics.h"
#include "ros2_messages.h"

namespace zerog::edge {

class DdsError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Throws DdsError "what: reason" when `rc` is a DDS error code; returns it otherwise.
dds_return_t Check(dds_return_t rc, const std::string& what);

// Owns one dds_entity_t (participant, topic, reader, writer, waitset...) and deletes it with its children.
class Entity {
 public:
  Entity() = default;
  explicit Entity(dds_entity_t handle) : handle_(handle) {}
  Entity(Entity&& other) noexcept : handle_(std::exchange(other.handle_, 0)) {}
  Entity& operator=(Entity&& other) noexcept {
    if (this != &other) {
      Reset();
      handle_ = std::exchange(other.handle_, 0);
    }
    return *this;
  }
  Entity(const Entity&) = delete;
  Entity& operator=(const Entity&) = delete;
  ~Entity() { Reset(); }
  dds_entity_t get() const { return handle_; }
  void Reset() {
    if (handle_ > 0) dds_delete(handle_);
    handle_ = 0;
  }

 private:
  dds_entity_t handle_ = 0;
};

// How a program finds its peers (--network).
enum class DdsNetwork {
  // Unicast discovery to one address (`network_interface`, default 127.0.0.1), multicast off, participant
  // indices so that the peers' ports are predictable: one machine, the tests; nothing leaks onto a network.
  kLoopback,
  // Cyclone's default discovery (SPDP multicast, AllowMulticast default) on the one interface named by
  // `network_interface` (an address or an interface name such as eth0): the lab network, where stock ROS 2 nodes
  // over Cyclone discover each other the same way.
  kInterface,
  // No configuration of zerog's at all: the domain is created implicitly by the participant, so Cyclone reads
  // CYCLONEDDS_URI when it is set and uses its built-in defaults (multicast discovery on the interface it picks)
  // when not, exactly as a stock ROS 2 node does. Security then belongs in that configuration: with
  // `security_dir` set, Participant throws.
  kEnvironment,
};

// How a program joins DDS. Security is on when security_dir is set: DIR holds the files that
// deploy/dds-security/make-test-pki.sh writes, and `identity` picks IDENTITY_cert.pem, IDENTITY_key.pem and
// IDENTITY_permissions.p7s.
struct DdsOptions {
  std::uint32_t domain = 0;
  DdsNetwork network = DdsNetwork::kLoopback;
  // kLoopback: the address to discover on (unicast); kInterface: the interface, an IPv4/IPv6 address or a name;
  // unused by kEnvironment.
  std::string network_interface = "127.0.0.1";
  std::string security_dir;
  std::string identity;
};

// The Cyclone XML configuration of `options` (what CYCLONEDDS_URI would hold); empty for kEnvironment, which
// adds none. kLoopback: <Interfaces><NetworkInterface address=A/></Interfaces>, AllowMulticast false,
// ParticipantIndex auto (at most 40), Peers A. kInterface: only <Interfaces><NetworkInterface address=A/> or
// name=N/></Interfaces> (address when it parses as an IP address); discovery is Cyclone's default. Either with
// the <Security> section when security_dir is set (throws DdsError naming a missing file).
std::string DdsConfigXml(const DdsOptions& options);

// A domain configured by DdsConfigXml and one participant on it (kEnvironment: the participant alone, on the
// domain Cyclone configures itself). Throws DdsError: a domain above 230, security with kEnvironment, or what
// Cyclone refuses (an interface that is not there: the error names it, Cyclone's own line is on stderr).
class Participant {
 public:
  explicit Participant(const DdsOptions& options);
  dds_entity_t get() const { return participant_.get(); }

 private:
  Entity domain_;
  Entity participant_;
};

// zerog's own topics (protos/edge_topics.idl), and the lab's ROS 2 topics (protos/ros2_messages.idl,
// protos/edge_config.proto): the pose (geometry_msgs/PoseStamped), the valves (std_msgs/ByteMultiArray), the goal
// (geometry_msgs/Pose2D) and the state estimate (nav_msgs/Odometry).
enum class TopicKind { kPolicy, kPolicyStatus, kPose, kValves, kTelemetry, kClock, kRosPose, kRosValves, kRosGoal,
                       kRosState };

// The topic of `kind` with its QoS (see the .cpp for each one's reasons); readers and writers on it use the
// same QoS.
struct Topic {
  // One of zerog's topics, by its fixed name.
  Topic(const Participant& participant, TopicKind kind);
  // A ROS 2 topic (a kRos* kind): ros_name "/a/b" is the DDS topic rt/a/b; reliable, or best effort. Volatile, as
  // ROS 2's default publishers and subscriptions are, so that both match.
  Topic(const Participant& participant, TopicKind kind, const std::string& ros_name, bool reliable);
  Entity topic;
  TopicKind kind;
  std::string name;  // the DDS topic's
  bool reliable = true;
};
Entity CreateWriter(const Participant& participant, const Topic& topic);
Entity CreateReader(const Participant& participant, const Topic& topic);

// Takes every available sample of `reader` (type T as idlc generated it) and passes each valid one to `on`.
// Returns how many it passed.
template <class T>
int TakeAll(dds_entity_t reader, const std::function<void(const T&, const dds_sample_info_t&)>& on) {
  constexpr int kBatch = 32;
  int count = 0;
  for (;;) {
    void* samples[kBatch] = {};
    dds_sample_info_t infos[kBatch];
    const dds_return_t n = dds_take(reader, samples, infos, kBatch, kBatch);
    if (n <= 0) break;
    for (int i = 0; i < n; ++i)
      if (infos[i].valid_data) {
        on(*static_cast<const T*>(samples[i]), infos[i]);
        ++count;
      }
    dds_return_loan(reader, samples, n);
    if (n < kBatch) break;
  }
  return count;
}

// Waits for up to `timeout_s` until one of `readers` has data (a waitset on their data-available status).
class DataWaiter {
 public:
  DataWaiter(const Participant& participant, std::initializer_list<dds_entity_t> readers);
  // False on timeout.
  bool WaitUntil(dds_time_t abstime);

 private:
  Entity waitset_;
};

// The number of writers a reader has matched, and of readers a writer has matched.
std::uint32_t MatchedWriters(dds_entity_t reader);
std::uint32_t MatchedReaders(dds_entity_t writer);

}  // namespace zerog::edge
