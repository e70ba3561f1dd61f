// --network loopback|interface|environment and ROS_DOMAIN_ID (deploy/edge/program_options.h, deploy/edge/dds.h).
// The DdsConfigXml of each choice and the option errors run anywhere. The network tests need root: each makes
// its own multicast-capable link, two network namespaces joined by a veth pair, and flies a push across it
// between zerog-edge on one side and zerog push on the other, one of them with Cyclone's stock configuration
// (--network environment, no CYCLONEDDS_URI: SPDP multicast discovery, as a stock ROS 2 node). Without root or
// `ip netns` they fail, saying so: they must not pass by skipping. Verdicts are exit codes and answers, each
// wait a generous hang guard, never a time limit, so machine load does not change them.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "common/policy.h"
#include "deploy/edge/dds.h"
#include "tests/edge_test_util.h"
#include "tests/test_util.h"
#include "tests/trained_policy.h"

namespace zerog::testing {
namespace {

namespace fs = std::filesystem;

bool Contains(const std::string& text, const std::string& part) { return text.find(part) != std::string::npos; }

// Why the network tests cannot run here, or "" when they can.
std::string NetnsProblem() {
  if (geteuid() != 0)
    return "the DdsNetwork link tests must run as root: they create network namespaces and a veth pair "
           "(ip netns add, ip link add ... type veth); run the tests as root (CI does)";
  const CliRun list = Shell("ip netns list");
  if (list.code != 0) return "`ip netns` is not available (iproute2 with network namespaces is needed): " + list.out;
  return "";
}

// Two network namespaces joined by a veth pair, loopback and the link up, multicast on, 10.231.X.1/24 and
// 10.231.X.2/24; gone when destroyed (also when the test fails half-way). Names carry the pid and a counter, so
// parallel test processes never collide; the addresses live only inside the two namespaces, so a shared X
// between two processes could not make them meet either.
class VethLink {
 public:
  VethLink() {
    static std::atomic<int> count{0};
    const int n = count++;
    const std::string id = std::to_string(getpid()) + "_" + std::to_string(n);
    ns_a_ = "zerog_" + id + "_a";
    ns_b_ = "zerog_" + id + "_b";
    if_a_ = "zg" + std::to_string(getpid()) + "a" + std::to_string(n);  // at most 15 characters
    if_b_ = "zg" + std::to_string(getpid()) + "b" + std::to_string(n);
    const std::string subnet = "10.231." + std::to_string(1 + (getpid() + n) % 254) + ".";
    address_a_ = subnet + "1";
    address_b_ = subnet + "2";
    for (const std::string& c : {
             "ip netns add " + ns_a_,
             "ip netns add " + ns_b_,
             "ip link add " + if_a_ + " type veth peer name " + if_b_,
             "ip link set " + if_a_ + " netns " + ns_a_,
             "ip link set " + if_b_ + " netns " + ns_b_,
             In(ns_a_, "ip link set lo up"),
             In(ns_b_, "ip link set lo up"),
             In(ns_a_, "ip addr add " + address_a_ + "/24 dev " + if_a_),
             In(ns_b_, "ip addr add " + address_b_ + "/24 dev " + if_b_),
             In(ns_a_, "ip link set " + if_a_ + " multicast on up"),
             In(ns_b_, "ip link set " + if_b_ + " multicast on up"),
         }) {
      const CliRun r = Shell(c);
      if (r.code != 0) {
        error_ = c + ": exit " + std::to_string(r.code) + ": " + r.out;
        return;
      }
    }
  }
  ~VethLink() {
    // Deleting a namespace deletes the veth end in it, and with it its peer. The host-side `ip link del`
    // covers a failure before the ends were moved.
    Shell("ip netns del " + ns_a_);
    Shell("ip netns del " + ns_b_);
    Shell("ip link del " + if_a_);
  }
  VethLink(const VethLink&) = delete;
  VethLink& operator=(const VethLink&) = delete;

  const std::string& error() const { return error_; }
  const std::string& ns_a() const { return ns_a_; }
  const std::string& ns_b() const { return ns_b_; }
  const std::string& if_a() const { return if_a_; }
  const std::string& if_b() const { return if_b_; }
  const std::string& address_a() const { return address_a_; }

  // `command` run in namespace `ns`, with neither CYCLONEDDS_URI nor ROS_DOMAIN_ID from the test's environment.
  static std::string In(const std::string& ns, const std::string& command) {
    return "ip netns exec " + ns + " env -u CYCLONEDDS_URI -u ROS_DOMAIN_ID " + command;
  }

 private:
  std::string ns_a_, ns_b_, if_a_, if_b_, address_a_, address_b_, error_;
};

// A program run through the shell in a namespace; exec all the way down, so that ChildProcess's SIGTERM
// reaches the program itself.
std::vector<std::string> InNamespace(const std::string& ns, const std::string& command) {
  return {"/bin/sh", "-c", "exec " + VethLink::In(ns, command)};
}

std::string EdgeCommand(std::uint32_t domain, const std::string& dir, const std::string& network) {
  return std::string(ZEROG_EDGE_BIN) + " --config " + PaperConfigPath() + " --domain " + std::to_string(domain) +
         " --log " + dir + "/edge.csv " + network;
}

std::string PushCommand(const std::string& policy, std::uint32_t domain, const std::string& network, int timeout_s) {
  return std::string(ZEROG_CLI) + " push " + policy + " --domain " + std::to_string(domain) + " " + network +
         " --timeout " + std::to_string(timeout_s);
}

std::string Policy(const std::string& dir, std::uint64_t version) {
  const std::string path = dir + "/policy" + std::to_string(version) + ".pb";
  EXPECT_TRUE(WritePolicy(path, TestPolicy(version)).ok()) << path;
  return path;
}

// --- DdsConfigXml of each choice ---------------------------------------------------------------------------

// The loopback XML is byte for byte what DdsConfigXml produced before --network existed (the strings below are
// that code's output, without and with security).
TEST(DdsNetwork, LoopbackXmlIsUnchanged) {
  edge::DdsOptions o;
  o.domain = 7;
  ASSERT_EQ(o.network, edge::DdsNetwork::kLoopback) << "loopback is the default";
  EXPECT_EQ(edge::DdsConfigXml(o),
            "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces>"
            "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
            "<MaxAutoParticipantIndex>40</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
            "</Discovery></Domain></CycloneDDS>");
  const std::string pki = TempDir("dds_network_xml");
  for (const char* name : {"edge_cert.pem", "edge_key.pem", "ca_cert.pem", "governance.p7s", "edge_permissions.p7s"})
    WriteText(pki, name, "");
  o.security_dir = pki;
  o.identity = "edge";
  const std::string d = "file:" + fs::absolute(pki).string() + "/";
  EXPECT_EQ(edge::DdsConfigXml(o),
            "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces>"
            "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
            "<MaxAutoParticipantIndex>40</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
            "</Discovery><Security><Authentication><Library path=\"dds_security_auth\" "
            "initFunction=\"init_authentication\" finalizeFunction=\"finalize_authentication\"/><IdentityCertificate>" +
                d + "edge_cert.pem</IdentityCertificate><PrivateKey>" + d + "edge_key.pem</PrivateKey><IdentityCA>" + d +
                "ca_cert.pem</IdentityCA></Authentication><AccessControl><Library path=\"dds_security_ac\" "
                "initFunction=\"init_access_control\" finalizeFunction=\"finalize_access_control\"/><PermissionsCA>" +
                d + "ca_cert.pem</PermissionsCA><Governance>" + d + "governance.p7s</Governance><Permissions>" + d +
                "edge_permissions.p7s</Permissions></AccessControl><Cryptographic><Library "
                "path=\"dds_security_crypto\" initFunction=\"init_crypto\" finalizeFunction=\"finalize_crypto\"/>"
                "</Cryptographic></Security></Domain></CycloneDDS>");
}

TEST(DdsNetwork, InterfaceXmlNamesOnlyTheInterfaceAndLeavesDiscoveryToCyclone) {
  edge::DdsOptions o;
  o.network = edge::DdsNetwork::kInterface;
  const auto xml = [&](const std::string& interface) {
    o.network_interface = interface;
    return edge::DdsConfigXml(o);
  };
  const std::string head = "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface ";
  const std::string tail = "/></Interfaces></General></Domain></CycloneDDS>";
  EXPECT_EQ(xml("eth0"), head + "name=\"eth0\"" + tail);
  EXPECT_EQ(xml("veth0"), head + "name=\"veth0\"" + tail);
  EXPECT_EQ(xml("192.168.1.20"), head + "address=\"192.168.1.20\"" + tail);
  EXPECT_EQ(xml("fe80::1%eth0"), head + "address=\"fe80::1%eth0\"" + tail);
  EXPECT_EQ(xml("a\"<b"), head + "name=\"a&quot;&lt;b\"" + tail);
  for (const std::string& x : {xml("eth0"), xml("10.0.0.1")}) {
    EXPECT_FALSE(Contains(x, "AllowMulticast")) << x;  // Cyclone's default: multicast on where the link has it
    EXPECT_FALSE(Contains(x, "Peers")) << x;
    EXPECT_FALSE(Contains(x, "ParticipantIndex")) << x;
  }
  // With security: the same section as loopback's.
  const std::string pki = TempDir("dds_network_xml_interface");
  for (const char* name : {"edge_cert.pem", "edge_key.pem", "ca_cert.pem", "governance.p7s", "edge_permissions.p7s"})
    WriteText(pki, name, "");
  o.security_dir = pki;
  o.identity = "edge";
  const std::string secured = xml("eth0");
  EXPECT_EQ(secured.rfind(head + "name=\"eth0\"/></Interfaces></General><Security><Authentication>", 0), 0u) << secured;
  EXPECT_TRUE(Contains(secured, "edge_permissions.p7s</Permissions>")) << secured;
  EXPECT_FALSE(Contains(secured, "AllowMulticast")) << secured;
  o.network = edge::DdsNetwork::kLoopback;
  const std::string loopback = edge::DdsConfigXml(o);
  EXPECT_EQ(secured.substr(secured.find("<Security>")), loopback.substr(loopback.find("<Security>")));
}

// No XML at all: the participant makes the domain, so Cyclone reads CYCLONEDDS_URI (shown by a child process
// whose CYCLONEDDS_URI names an interface that is not there) or takes its defaults; with loopback, zerog's own
// configuration ignores CYCLONEDDS_URI. Security is refused: it would belong in that configuration.
TEST(DdsNetwork, EnvironmentAddsNoConfigurationAndCycloneReadsCycloneddsUri) {
  edge::DdsOptions o;
  o.network = edge::DdsNetwork::kEnvironment;
  EXPECT_EQ(edge::DdsConfigXml(o), "");
  o.security_dir = "pki";
  o.identity = "edge";
  EXPECT_THROW(edge::Participant{o}, edge::DdsError);

  const std::string dir = TempDir("dds_network_env");
  const std::string policy = Policy(dir, 1);
  const std::string uri =
      "CYCLONEDDS_URI='<CycloneDDS><Domain><General><Interfaces><NetworkInterface name=\"zgnosuch0\"/></Interfaces>"
      "</General></Domain></CycloneDDS>' ";
  const auto env = Shell(uri + PushCommand(policy, 142, "--network environment", 1));
  EXPECT_EQ(env.code, 2) << env.out;
  EXPECT_TRUE(Contains(env.out, "zgnosuch0: does not match an available interface")) << env.out;  // Cyclone's own line
  EXPECT_TRUE(Contains(env.out, "--network environment: CYCLONEDDS_URI=<CycloneDDS>")) << env.out;
  const auto loopback = Shell(uri + PushCommand(policy, 142, "--network loopback", 1));
  EXPECT_EQ(loopback.code, 3) << "no agent, but no DDS error either: " << loopback.out;
}

// --- Option errors -------------------------------------------------------------------------------------------

TEST(DdsNetwork, BadValuesAreRefusedNamingTheOption) {
  const std::string dir = TempDir("dds_network_usage");
  const std::string policy = Policy(dir, 1);
  struct Case {
    std::string args, message;
  };
  const std::vector<Case> cases = {
      {"--network mesh", "--network mesh: expected loopback, interface or environment"},
      {"--network interface", "--network interface needs --interface ADDRESS|NAME"},
      {"--network interface --interface ''", "--interface '': expected an address or an interface name"},
      // Cyclone's own line, then ours naming the option.
      {"--network interface --interface zgnosuch0", "zgnosuch0: does not match an available interface"},
      {"--network interface --interface zgnosuch0", "--interface zgnosuch0: Cyclone DDS cannot create domain 143 on it"},
      {"--network environment --interface eth0", "--interface is for --network loopback or interface"},
      {"--network environment --security " + dir, "--security with --network environment"},
  };
  for (const Case& c : cases) {
    const auto run = Shell("env -u CYCLONEDDS_URI " + PushCommand(policy, 143, c.args, 1));
    EXPECT_EQ(run.code, 2) << c.args << ": " << run.out;
    EXPECT_TRUE(Contains(run.out, c.message)) << c.args << ": " << run.out;
  }
  // The agent and the simulator read the same options.
  for (const std::string& program : {std::string(ZEROG_EDGE_BIN), std::string(ZEROG_PLATFORM_SIM_BIN)}) {
    const auto run = Shell(program + " --config " + PaperConfigPath() + " --domain 143 --network mesh");
    EXPECT_EQ(run.code, 2) << program << ": " << run.out;
    EXPECT_TRUE(Contains(run.out, "--network mesh: expected loopback, interface or environment")) << run.out;
  }
}

// ROS 2's convention: without --domain, ROS_DOMAIN_ID is the domain (validated as --domain); --domain wins.
TEST(DdsNetwork, RosDomainIdIsTheDomainWhenDomainIsNotGiven) {
  const std::string dir = TempDir("dds_network_ros_domain");
  for (const std::string& bad : {"999", "abc", "-1", "7x"}) {
    const auto run = Shell("ROS_DOMAIN_ID=" + bad + " " + ZEROG_CLI + " push " + Policy(dir, 1) + " --timeout 0.5");
    EXPECT_EQ(run.code, 2) << bad << ": " << run.out;
    EXPECT_TRUE(Contains(run.out, "ROS_DOMAIN_ID '" + bad + "': expected an integer 0..230")) << run.out;
  }
  // The agent takes its domain from ROS_DOMAIN_ID; one push finds it through ROS_DOMAIN_ID, the other through
  // --domain (which a bad ROS_DOMAIN_ID then does not disturb).
  ChildProcess agent({"/usr/bin/env", "-u", "CYCLONEDDS_URI", "ROS_DOMAIN_ID=141", ZEROG_EDGE_BIN, "--config",
                      PaperConfigPath(), "--log", dir + "/edge.csv"},
                     dir + "/edge.log");
  const auto by_env = Shell("env -u CYCLONEDDS_URI ROS_DOMAIN_ID=141 " + std::string(ZEROG_CLI) + " push " +
                            Policy(dir, 2) + " --timeout 60");
  EXPECT_EQ(by_env.code, 0) << by_env.out << agent.log();
  EXPECT_TRUE(Contains(by_env.out, "active: version 2")) << by_env.out;
  const auto by_option = Shell("env -u CYCLONEDDS_URI ROS_DOMAIN_ID=999 " + PushCommand(Policy(dir, 3), 141, "", 60));
  EXPECT_EQ(by_option.code, 0) << by_option.out << agent.log();
  EXPECT_TRUE(Contains(by_option.out, "active: version 3")) << by_option.out;
  EXPECT_EQ(agent.Stop(), 0) << agent.log();
}

// --- Across a real multicast link ----------------------------------------------------------------------------

// zerog-edge --network interface on one end of the link; on the other a push with Cyclone's stock configuration.
// The policy goes one way and the agent's answer the other: each side discovered the other. A push with the
// loopback configuration from the same namespace finds nobody: the test exercises the network path.
TEST(DdsNetwork, InterfaceAgentAndAStockCyclonePeerDiscoverEachOtherOverMulticast) {
  const std::string problem = NetnsProblem();
  ASSERT_TRUE(problem.empty()) << problem;
  const VethLink link;
  ASSERT_TRUE(link.error().empty()) << link.error();
  const std::string dir = TempDir("dds_network_interface");
  const std::uint32_t domain = 7;
  ChildProcess agent(InNamespace(link.ns_a(), EdgeCommand(domain, dir, "--network interface --interface " + link.if_a())),
                     dir + "/edge.log");
  const auto stock = Shell(VethLink::In(link.ns_b(), PushCommand(Policy(dir, 1), domain, "--network environment", 60)));
  EXPECT_EQ(stock.code, 0) << stock.out << "\nagent:\n" << agent.log();
  EXPECT_TRUE(Contains(stock.out, "active: version 1")) << stock.out;
  const auto loopback = Shell(VethLink::In(link.ns_b(), PushCommand(Policy(dir, 2), domain, "--network loopback", 3)));
  EXPECT_EQ(loopback.code, 3) << loopback.out;
  EXPECT_TRUE(Contains(loopback.out, "no answer from an edge agent")) << loopback.out;
  EXPECT_EQ(agent.Stop(), 0) << agent.log();
  EXPECT_TRUE(Contains(agent.log(), "policy version 1 active")) << agent.log();
  EXPECT_FALSE(Contains(agent.log(), "policy version 2")) << agent.log();
}

// The lab's setting end to end: on one side of the link zerog-edge on --network interface, on the lab's ROS 2
// topics; on the other the platform and its motion capture (zerog-platform-sim, PoseStamped out, the 9-byte valve
// array in) and the push, both on Cyclone's stock configuration with multicast discovery. The agent finds them
// and flies the paper's four pushes.
TEST(DdsNetwork, TheAgentFliesTheLabsRos2TopicsWithAStockCyclonePlatformAcrossTheLink) {
  const std::string problem = NetnsProblem();
  ASSERT_TRUE(problem.empty()) << problem;
  const std::string policy = TrainedPolicy();
  ASSERT_TRUE(fs::exists(policy));
  const VethLink link;
  ASSERT_TRUE(link.error().empty()) << link.error();
  const std::string dir = TempDir("dds_network_ros2");
  const std::uint32_t domain = 9;
  const std::string edge_config = std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt";
  ChildProcess agent(InNamespace(link.ns_a(), EdgeCommand(domain, dir, "--network interface --interface " + link.if_a() +
                                                                          " --clock sim --edge-config " + edge_config)),
                     dir + "/edge.log");
  const auto push = Shell(VethLink::In(link.ns_b(), PushCommand(policy, domain, "--network environment", 60)));
  ASSERT_EQ(push.code, 0) << push.out << "\nagent:\n" << agent.log();
  ChildProcess sim(InNamespace(link.ns_b(), std::string(ZEROG_PLATFORM_SIM_BIN) + " --config " + PaperConfigPath() +
                                                " --scenario paper-disturbance --domain " + std::to_string(domain) +
                                                " --network environment --lockstep --edge-config " + edge_config +
                                                " --out " + dir + "/truth"),
                   dir + "/sim.log");
  ASSERT_EQ(sim.Wait(600), 0) << sim.log() << "\nagent:\n" << agent.log();
  EXPECT_EQ(agent.Stop(), 0) << agent.log();
  std::printf("%s", sim.log().c_str());
  EXPECT_TRUE(Contains(agent.log(), "on the lab's ROS 2 topics: pose rt/vrpn_mocap/RigidBody_005/pose")) << agent.log();
  EXPECT_TRUE(Contains(sim.log(), "invalid or unlike their zerog_valves twin: 0")) << sim.log();
  const std::string summary = ReadText(dir + "/truth/summary.json");
  int recovered = 0;
  for (auto at = summary.find("\"recovered\":true"); at != std::string::npos; at = summary.find("\"recovered\":true", at + 1))
    ++recovered;
  EXPECT_EQ(recovered, 4) << summary;
}

// The roles the other way round: the agent on Cyclone's stock configuration, the push on --network interface
// with the interface given by its address.
TEST(DdsNetwork, StockCycloneAgentAndAnInterfacePeerByAddressDiscoverEachOther) {
  const std::string problem = NetnsProblem();
  ASSERT_TRUE(problem.empty()) << problem;
  const VethLink link;
  ASSERT_TRUE(link.error().empty()) << link.error();
  const std::string dir = TempDir("dds_network_environment");
  const std::uint32_t domain = 8;
  ChildProcess agent(InNamespace(link.ns_b(), EdgeCommand(domain, dir, "--network environment")), dir + "/edge.log");
  const auto push = Shell(VethLink::In(
      link.ns_a(), PushCommand(Policy(dir, 4), domain, "--network interface --interface " + link.address_a(), 60)));
  EXPECT_EQ(push.code, 0) << push.out << "\nagent:\n" << agent.log();
  EXPECT_TRUE(Contains(push.out, "active: version 4")) << push.out;
  EXPECT_EQ(agent.Stop(), 0) << agent.log();
}

// DDS Security over the network: both sides on --network interface with the test PKI; an unsecured stock peer
// on the same link and domain is not even discovered.
TEST(DdsNetwork, SecurityWorksOnTheInterfaceNetwork) {
  const std::string problem = NetnsProblem();
  ASSERT_TRUE(problem.empty()) << problem;
  const VethLink link;
  ASSERT_TRUE(link.error().empty()) << link.error();
  const std::string dir = TempDir("dds_network_security");
  const std::string pki = dir + "/pki";
  ASSERT_EQ(Shell(std::string(ZEROG_SOURCE_DIR) + "/deploy/dds-security/make-test-pki.sh " + pki).code, 0);
  const std::uint32_t domain = 9;
  ChildProcess agent(InNamespace(link.ns_a(), EdgeCommand(domain, dir,
                                                          "--network interface --interface " + link.if_a() +
                                                              " --security " + pki + " --identity edge")),
                     dir + "/edge.log");
  const auto ground = Shell(VethLink::In(
      link.ns_b(), PushCommand(Policy(dir, 5), domain,
                               "--network interface --interface " + link.if_b() + " --security " + pki, 60)));
  EXPECT_EQ(ground.code, 0) << ground.out << "\nagent:\n" << agent.log();
  EXPECT_TRUE(Contains(ground.out, "active: version 5")) << ground.out;
  const auto plain = Shell(VethLink::In(link.ns_b(), PushCommand(Policy(dir, 6), domain, "--network environment", 3)));
  EXPECT_EQ(plain.code, 3) << plain.out;
  EXPECT_EQ(agent.Stop(), 0) << agent.log();
}

}  // namespace
}  // namespace zerog::testing
