#include "deploy/edge/dds.h"

#include <arpa/inet.h>

#include <cstdlib>
#include <filesystem>
#include <sstream>

namespace zerog::edge {

dds_return_t Check(dds_return_t rc, const std::string& what) {
  if (rc < 0) throw DdsError(what + ": " + dds_strretcode(rc));
  return rc;
}

namespace {

// An attribute value as XML writes it.
std::string XmlEscaped(const std::string& text) {
  std::string out;
  for (const char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&apos;"; break;
      default: out += c;
    }
  }
  return out;
}

bool IsIpAddress(const std::string& text) {
  unsigned char buf[sizeof(in6_addr)];
  const std::string host = text.substr(0, text.find('%'));  // fe80::1%eth0: the scope is not part of the address
  return inet_pton(AF_INET, text.c_str(), buf) == 1 || inet_pton(AF_INET6, host.c_str(), buf) == 1;
}

// The <Security> section of `o` (security_dir set).
std::string SecurityXml(const DdsOptions& o) {
  std::ostringstream x;
  const std::filesystem::path dir = std::filesystem::absolute(o.security_dir);
  const auto file = [&](const std::string& name) {
    const auto path = dir / name;
    if (!std::filesystem::exists(path))
      throw DdsError("security: missing " + path.string() + " (make it with deploy/dds-security/make-test-pki.sh)");
    return "file:" + path.string();
  };
  if (o.identity.empty()) throw DdsError("security: no identity given (expected ground, edge, sim or rogue)");
  x << "<Security><Authentication>"
    << "<Library path=\"dds_security_auth\" initFunction=\"init_authentication\" "
       "finalizeFunction=\"finalize_authentication\"/>"
    << "<IdentityCertificate>" << file(o.identity + "_cert.pem") << "</IdentityCertificate>"
    << "<PrivateKey>" << file(o.identity + "_key.pem") << "</PrivateKey>"
    << "<IdentityCA>" << file("ca_cert.pem") << "</IdentityCA></Authentication>"
    << "<AccessControl><Library path=\"dds_security_ac\" initFunction=\"init_access_control\" "
       "finalizeFunction=\"finalize_access_control\"/>"
    << "<PermissionsCA>" << file("ca_cert.pem") << "</PermissionsCA>"
    << "<Governance>" << file("governance.p7s") << "</Governance>"
    << "<Permissions>" << file(o.identity + "_permissions.p7s") << "</Permissions></AccessControl>"
    << "<Cryptographic><Library path=\"dds_security_crypto\" initFunction=\"init_crypto\" "
       "finalizeFunction=\"finalize_crypto\"/></Cryptographic></Security>";
  return x.str();
}

}  // namespace

std::string DdsConfigXml(const DdsOptions& o) {
  std::ostringstream x;
  switch (o.network) {
    case DdsNetwork::kEnvironment:
      return "";  // Cyclone's own: CYCLONEDDS_URI or its defaults (Participant creates no domain)
    case DdsNetwork::kLoopback:
      // Unicast discovery on one interface: multicast on loopback is off on Linux, and tests must not leak onto
      // the lab network. Participant indices make the peers' ports predictable, so that 127.0.0.1 finds them.
      x << "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface address=\"" << o.network_interface
        << "\"/></Interfaces><AllowMulticast>false</AllowMulticast></General>"
        << "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>40</MaxAutoParticipantIndex>"
        << "<Peers><Peer address=\"" << o.network_interface << "\"/></Peers></Discovery>";
      break;
    case DdsNetwork::kInterface:
      // Only the interface: discovery, multicast and ports stay Cyclone's defaults, as for a stock ROS 2 node.
      x << "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface "
        << (IsIpAddress(o.network_interface) ? "address" : "name") << "=\"" << XmlEscaped(o.network_interface)
        << "\"/></Interfaces></General>";
      break;
  }
  if (!o.security_dir.empty()) x << SecurityXml(o);
  x << "</Domain></CycloneDDS>";
  return x.str();
}

Participant::Participant(const DdsOptions& options) {
  const std::string domain = std::to_string(options.domain);
  if (options.domain > 230) throw DdsError("--domain " + domain + ": expected 0..230");
  const std::string security = options.security_dir.empty() ? "" : " (security: identity " + options.identity + ")";
  std::string configured_by;
  if (options.network == DdsNetwork::kEnvironment) {
    if (!options.security_dir.empty())
      throw DdsError("--network environment adds no configuration of zerog's, so no DDS Security either: put the "
                     "<Security> section into the CYCLONEDDS_URI configuration, or use --network interface");
    // dds_create_domain with no configuration would take Cyclone's defaults and ignore CYCLONEDDS_URI; the
    // participant's implicit domain reads it.
    const char* uri = std::getenv("CYCLONEDDS_URI");
    configured_by = uri && *uri ? std::string(" (--network environment: CYCLONEDDS_URI=") + uri + ")"
                                : " (--network environment: Cyclone's defaults, CYCLONEDDS_URI is not set)";
  } else {
    const dds_entity_t created = dds_create_domain(options.domain, DdsConfigXml(options).c_str());
    // Cyclone says why on stderr (an interface that is not there: "X: does not match an available interface");
    // its return code alone says only "Error".
    if (created == DDS_RETCODE_ERROR)
      throw DdsError("--interface " + options.network_interface + ": Cyclone DDS cannot create domain " + domain +
                     " on it (its reason is on the line above): " + dds_strretcode(created));
    Check(created, "DDS domain " + domain);
    domain_ = Entity(created);
  }
  participant_ = Entity(Check(dds_create_participant(options.domain, nullptr, nullptr),
                              "DDS participant on domain " + domain + security + configured_by));
}

namespace {

const dds_topic_descriptor_t* Descriptor(TopicKind kind) {
  switch (kind) {
    case TopicKind::kPolicy: return &zerog_dds_Policy_desc;
    case TopicKind::kPolicyStatus: return &zerog_dds_PolicyStatus_desc;
    case TopicKind::kPose: return &zerog_dds_Pose_desc;
    case TopicKind::kValves: return &zerog_dds_Valves_desc;
    case TopicKind::kTelemetry: return &zerog_dds_Telemetry_desc;
    case TopicKind::kClock: return &zerog_dds_Clock_desc;
    case TopicKind::kRosPose: return &geometry_msgs_msg_dds__PoseStamped__desc;
    case TopicKind::kRosValves: return &std_msgs_msg_dds__ByteMultiArray__desc;
    case TopicKind::kRosGoal: return &geometry_msgs_msg_dds__Pose2D__desc;
    case TopicKind::kRosState: return &nav_msgs_msg_dds__Odometry__desc;
  }
  return nullptr;
}

const char* Name(TopicKind kind) {
  switch (kind) {
    case TopicKind::kPolicy: return "zerog_policy";
    case TopicKind::kPolicyStatus: return "zerog_policy_status";
    case TopicKind::kPose: return "zerog_pose";
    case TopicKind::kValves: return "zerog_valves";
    case TopicKind::kTelemetry: return "zerog_telemetry";
    case TopicKind::kClock: return "zerog_clock";
    default: return "";  // a ROS 2 topic is named by the edge config
  }
}

struct Qos {
  explicit Qos(const Topic& topic) : q(dds_create_qos()) {
    switch (topic.kind) {
      case TopicKind::kPolicy:
      case TopicKind::kPolicyStatus:
        // The latest policy (and the answer to it) waits for whoever joins later.
        dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_SECS(1));
        dds_qset_durability(q, DDS_DURABILITY_TRANSIENT_LOCAL);
        dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 1);
        break;
      case TopicKind::kPose:
        // A lost pose is replaced 4 ms later: never retransmit stale data.
        dds_qset_reliability(q, DDS_RELIABILITY_BEST_EFFORT, 0);
        dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 16);
        break;
      case TopicKind::kValves:
        // A close must not be lost. An actuator applies the newest, but in lockstep the simulator applies
        // every command of a batch of steps at its commanded_for_s, so a batch must not overwrite itself.
        dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(10));
        dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 64);
        break;
      case TopicKind::kClock:
        // Lockstep: every clock is an instant the agent must run through; the master waits for each answer.
        dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_SECS(1));
        dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 8);
        break;
      case TopicKind::kTelemetry:
        dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
        dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 64);
        break;
      case TopicKind::kRosPose:
      case TopicKind::kRosValves:
      case TopicKind::kRosGoal:
      case TopicKind::kRosState: {
        // As ROS 2 nodes over Cyclone DDS: volatile, keep-last, plain CDR; reliability as the edge config says.
        if (topic.reliable)
          dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
        else
          dds_qset_reliability(q, DDS_RELIABILITY_BEST_EFFORT, 0);
        dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
        // The valves: in lockstep the simulator pairs every message with its zerog_valves twin.
        dds_qset_history(q, DDS_HISTORY_KEEP_LAST, topic.kind == TopicKind::kRosValves ? 64 : 16);
        const dds_data_representation_id_t xcdr1[] = {DDS_DATA_REPRESENTATION_XCDR1};
        dds_qset_data_representation(q, 1, xcdr1);
        break;
      }
    }
  }
  ~Qos() { dds_delete_qos(q); }
  dds_qos_t* q;
};

}  // namespace

Topic::Topic(const Participant& participant, TopicKind k) : kind(k), name(Name(k)) {
  const Qos qos(*this);
  topic = Entity(Check(dds_create_topic(participant.get(), Descriptor(k), name.c_str(), qos.q, nullptr),
                       "DDS topic " + name));
}

Topic::Topic(const Participant& participant, TopicKind k, const std::string& ros_name, bool is_reliable)
    : kind(k), name("rt" + ros_name), reliable(is_reliable) {
  const Qos qos(*this);
  topic = Entity(Check(dds_create_topic(participant.get(), Descriptor(k), name.c_str(), qos.q, nullptr),
                       "DDS topic " + name));
}

Entity CreateWriter(const Participant& participant, const Topic& topic) {
  const Qos qos(topic);
  return Entity(Check(dds_create_writer(participant.get(), topic.topic.get(), qos.q, nullptr),
                      "DDS writer on " + topic.name));
}

Entity CreateReader(const Participant& participant, const Topic& topic) {
  const Qos qos(topic);
  return Entity(Check(dds_create_reader(participant.get(), topic.topic.get(), qos.q, nullptr),
                      "DDS reader on " + topic.name));
}

DataWaiter::DataWaiter(const Participant& participant, std::initializer_list<dds_entity_t> readers)
    : waitset_(Check(dds_create_waitset(participant.get()), "DDS waitset")) {
  for (dds_entity_t r : readers) {
    // Triggers while unread samples are there, so nothing is missed between a wake-up and the take.
    const dds_entity_t cond = Check(dds_create_readcondition(r, DDS_NOT_READ_SAMPLE_STATE), "DDS read condition");
    Check(dds_waitset_attach(waitset_.get(), cond, r), "DDS waitset attach");
  }
}

bool DataWaiter::WaitUntil(dds_time_t abstime) {
  dds_attach_t triggered[8];
  return Check(dds_waitset_wait_until(waitset_.get(), triggered, 8, abstime), "DDS wait") > 0;
}

std::uint32_t MatchedWriters(dds_entity_t reader) {
  dds_subscription_matched_status_t s{};
  Check(dds_get_subscription_matched_status(reader, &s), "DDS subscription matched status");
  return s.current_count;
}

std::uint32_t MatchedReaders(dds_entity_t writer) {
  dds_publication_matched_status_t s{};
  Check(dds_get_publication_matched_status(writer, &s), "DDS publication matched status");
  return s.current_count;
}

}  // namespace zerog::edge
