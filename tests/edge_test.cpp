// The edge over real DDS on loopback: zerog-edge, zerog-platform-sim and zerog push as processes, the test as
// a further DDS peer (ground station, motion capture). Each test has its own domain id, so ctest -j is safe.
// Tests whose verdict depends on when things happen run in lockstep (zerog-edge --clock sim, with
// zerog-platform-sim --lockstep or the test as the time master): the agent's commands, ticks and timeouts are
// then the same however the machine is loaded. One test flies the real-time (wall clock) chain.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <future>
#include <fstream>
#include <optional>
#include <regex>
#include <sstream>
#include <thread>

#include "common/sysid/calibration.h"
#include "common/sysid/excitation.h"
#include "deploy/edge/dds.h"
#include "deploy/edge/policy_message.h"
#include "tests/edge_test_util.h"
#include "tests/test_util.h"
#include "tests/trained_policy.h"

namespace zerog::testing {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

std::vector<std::string> EdgeArgs(std::uint32_t domain, const std::string& dir, std::vector<std::string> extra = {}) {
  std::vector<std::string> a = {ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--domain", std::to_string(domain),
                                "--log", dir + "/edge.csv"};
  a.insert(a.end(), extra.begin(), extra.end());
  return a;
}

// The agent on the simulated clock: the test or zerog-platform-sim --lockstep is its time master.
std::vector<std::string> LockstepEdgeArgs(std::uint32_t domain, const std::string& dir, std::vector<std::string> extra = {}) {
  extra.insert(extra.begin(), {"--clock", "sim"});
  return EdgeArgs(domain, dir, extra);
}

// Waits until the file at `path` holds `text` (a hang guard of `timeout_s`, not a delay).
bool WaitForText(const std::string& path, const std::string& text, double timeout_s) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
  while (ReadText(path).find(text) == std::string::npos) {
    if (Clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return true;
}

bool AnyOpen(const platform_sim::ValveCommand& c) { return c.open != 0; }

struct StatusAnswer {
  bool accepted = false;
  std::string reason;
  std::uint64_t active_version = 0;
};

// The ground side as the test plays it: publishes policies, reads answers and telemetry.
class Ground {
 public:
  explicit Ground(std::uint32_t domain)
      : participant_(Domain(domain)),
        policy_(participant_, edge::TopicKind::kPolicy),
        status_(participant_, edge::TopicKind::kPolicyStatus),
        telemetry_(participant_, edge::TopicKind::kTelemetry),
        valves_(participant_, edge::TopicKind::kValves),
        status_reader_(edge::CreateReader(participant_, status_)),
        telemetry_reader_(edge::CreateReader(participant_, telemetry_)),
        valves_reader_(edge::CreateReader(participant_, valves_)) {}
  const edge::Participant& participant() const { return participant_; }

  // Publishes bytes as a policy message (with `sha`, or their true SHA-256) and waits for the answer.
  std::optional<StatusAnswer> Push(std::string bytes, std::uint64_t version, std::optional<edge::Sha256Digest> sha = {},
                                   double timeout_s = 30) {
    const edge::Sha256Digest digest = sha ? *sha : edge::Sha256(bytes.data(), bytes.size());
    const edge::Entity writer = edge::CreateWriter(participant_, policy_);
    const zerog_dds_Policy m = edge::PolicyMessageOver(bytes, version, digest);
    edge::Check(dds_write(writer.get(), &m), "write policy");
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    std::optional<StatusAnswer> answer;
    while (!answer && Clock::now() < deadline) {
      edge::TakeAll<zerog_dds_PolicyStatus>(status_reader_.get(), [&](const zerog_dds_PolicyStatus& s, const dds_sample_info_t&) {
        if (s.version == version && std::memcmp(s.sha256, digest.data(), digest.size()) == 0)
          answer = StatusAnswer{s.accepted, s.reason, s.active_version};
      });
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return answer;
  }

  // Telemetry samples received so far (accumulated).
  const std::vector<zerog_dds_Telemetry>& Telemetry() {
    edge::TakeAll<zerog_dds_Telemetry>(telemetry_reader_.get(), [&](const zerog_dds_Telemetry& t, const dds_sample_info_t&) {
      samples_.push_back(t);
      safety_.push_back(t.safety);
      samples_.back().safety = nullptr;
    });
    return samples_;
  }
  const std::vector<std::string>& safety() const { return safety_; }

  // Waits until `count` telemetry samples have arrived in all (a hang guard of `timeout_s`).
  bool WaitForTelemetry(std::size_t count, double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    while (Telemetry().size() < count) {
      if (Clock::now() > deadline) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return true;
  }

  // Waits until a telemetry sample arriving from now on reports `reason`.
  bool WaitForSafety(const std::string& reason, double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    for (std::size_t seen = Telemetry().size(); Clock::now() < deadline; seen = safety_.size()) {
      Telemetry();
      for (std::size_t i = seen; i < safety_.size(); ++i)
        if (safety_[i] == reason) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return false;
  }

  // Waits until a valves message satisfies `pred`; returns when it arrived.
  template <class Pred>
  std::optional<Clock::time_point> WaitForValves(Pred pred, double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    std::optional<Clock::time_point> at;
    while (!at && Clock::now() < deadline) {
      edge::TakeAll<zerog_dds_Valves>(valves_reader_.get(), [&](const zerog_dds_Valves& v, const dds_sample_info_t&) {
        if (!at && pred(v)) at = Clock::now();
      });
      if (!at) std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
    return at;
  }

 private:
  edge::Participant participant_;
  edge::Topic policy_, status_, telemetry_, valves_;
  edge::Entity status_reader_, telemetry_reader_, valves_reader_;
  std::vector<zerog_dds_Telemetry> samples_;
  std::vector<std::string> safety_;
};

bool AnyOpen(const zerog_dds_Valves& v) {
  for (bool o : v.open)
    if (o) return true;
  return false;
}

std::string Serialized(const pb::PolicySnapshot& s) { return s.SerializeAsString(); }

TEST(Edge, LateJoiningAgentGetsThePolicyPushedBeforeItStarted) {
  const std::uint32_t domain = 101;
  const std::string dir = TempDir("edge_late");
  const std::string policy = dir + "/policy.pb";
  ASSERT_TRUE(WritePolicy(policy, TestPolicy(7)).ok());
  ChildProcess push({ZEROG_CLI, "push", policy, "--domain", std::to_string(domain), "--timeout", "30"},
                    dir + "/push.log");
  // The push is out before the agent exists: zerog push says so once it has written it.
  ASSERT_TRUE(WaitForText(dir + "/push.log", "waiting for the agent", 20)) << ReadText(dir + "/push.log");
  ASSERT_TRUE(push.running()) << ReadText(dir + "/push.log");
  ChildProcess agent(EdgeArgs(domain, dir), dir + "/edge.log");
  EXPECT_EQ(push.Wait(20), 0) << ReadText(dir + "/push.log");
  EXPECT_NE(ReadText(dir + "/push.log").find("active: version 7"), std::string::npos) << ReadText(dir + "/push.log");
  EXPECT_EQ(agent.Stop(), 0);
  EXPECT_NE(ReadText(dir + "/edge.log").find("policy version 7 active"), std::string::npos) << ReadText(dir + "/edge.log");
}

TEST(Edge, BadPoliciesAreRejectedWithTheReasonAndThePreviousKeepsFlyingWithoutAMissedTick) {
  const std::uint32_t domain = 102;
  const std::string dir = TempDir("edge_bad");
  Ground ground(domain);
  ChildProcess agent(LockstepEdgeArgs(domain, dir), dir + "/edge.log");
  LockstepMocap mocap(ground.participant(), 0.3, -0.2, 0.1);
  const auto good = ground.Push(Serialized(TestPolicy(1)), 1);
  ASSERT_TRUE(good && good->accepted) << ReadText(dir + "/edge.log");
  mocap.RunUntil(0.5);
  const auto flying = mocap.commands();
  ASSERT_TRUE(std::any_of(flying.begin(), flying.end(), [](const auto& c) { return AnyOpen(c); }))
      << "the good policy never opened a valve";
  ASSERT_TRUE(ground.WaitForTelemetry(6, 30)) << "ticks at 0, 0.1, ... 0.5 s";

  // The rejections happen while platform time runs (as fast as the agent answers, up to 3.5 s).
  mocap.RunInBackground(3.5);
  auto shapes = TestPolicy(2);
  shapes.mutable_layers(1)->set_rows(4);  // layer_sizes say 3 outputs
  shapes.set_weights_checksum(PolicyChecksum(shapes));
  auto nan = TestPolicy(3);
  nan.mutable_layers(0)->set_weight(5, std::nanf(""));
  nan.set_weights_checksum(PolicyChecksum(nan));
  const std::string whole = Serialized(TestPolicy(4));
  struct Case {
    std::string name, bytes;
    std::uint64_t version;
    std::optional<edge::Sha256Digest> sha;
    std::string reason;
  };
  edge::Sha256Digest wrong = edge::Sha256(whole.data(), whole.size());
  wrong[0] ^= 1;
  const std::vector<Case> cases = {
      {"wrong shapes", Serialized(shapes), 2, {}, "layer 1 is 4 x 8, layer_sizes say 3 x 8"},
      {"NaN weight", Serialized(nan), 3, {}, "layer 0 weight"},
      {"truncated", whole.substr(0, whole.size() / 2), 4, {}, "not a PolicySnapshot"},
      {"wrong checksum", whole, 4, wrong, "checksum mismatch"},
  };
  for (const Case& c : cases) {
    const auto answer = ground.Push(c.bytes, c.version, c.sha);
    ASSERT_TRUE(answer) << c.name << ": no answer";
    EXPECT_FALSE(answer->accepted) << c.name;
    EXPECT_NE(answer->reason.find(c.reason), std::string::npos) << c.name << ": " << answer->reason;
    EXPECT_EQ(answer->active_version, 1u) << c.name;
  }
  // zerog push sends bad bytes too when told (--no-check) and says "rejected" with exit code 1.
  const std::string truncated = WriteText(dir, "truncated.pb", whole.substr(0, 40));
  const auto cli = Zerog("push " + truncated + " --no-check --domain " + std::to_string(domain) + " --timeout 30");
  EXPECT_EQ(cli.code, 1) << cli.out;
  EXPECT_NE(cli.out.find("rejected: snapshot of 40 bytes is not a PolicySnapshot"), std::string::npos) << cli.out;
  // Without --no-check it refuses to send a bad file at all.
  const auto refused = Zerog("push " + truncated + " --domain " + std::to_string(domain) + " --timeout 1");
  EXPECT_EQ(refused.code, 2) << refused.out;
  EXPECT_NE(refused.out.find("not sent"), std::string::npos) << refused.out;

  const double reached = mocap.StopRunning();
  // One tick every control period of platform time, each flying version 1: none missed, none lost.
  const std::size_t ticks = static_cast<std::size_t>(std::floor(reached / 0.1 + 1e-6)) + 1;
  ASSERT_TRUE(ground.WaitForTelemetry(ticks, 30)) << ground.Telemetry().size() << " of " << ticks << " ticks";
  const auto& telemetry = ground.Telemetry();
  ASSERT_EQ(telemetry.size(), ticks);
  for (std::size_t i = 0; i < telemetry.size(); ++i) {
    ASSERT_EQ(telemetry[i].tick, i + 1) << "telemetry sample lost or tick skipped at " << i;
    EXPECT_EQ(telemetry[i].missed_ticks, 0u) << i;
    EXPECT_EQ(telemetry[i].policy_version, 1u) << i;
    // The first tick has one pose, too few for a velocity: a stale-pose stop; every later one flies.
    if (i > 0) EXPECT_EQ(ground.safety()[i], "ok") << i;
  }
  const auto later = mocap.commands();
  EXPECT_TRUE(std::any_of(later.begin() + flying.size(), later.end(), [](const auto& c) { return AnyOpen(c); }))
      << "the previous policy no longer flies";
}

TEST(Edge, StalePoseClosesAllValvesWithinTwoControlPeriods) {
  const std::uint32_t domain = 103;
  const std::string dir = TempDir("edge_stale");
  Ground ground(domain);
  ChildProcess agent(LockstepEdgeArgs(domain, dir), dir + "/edge.log");
  LockstepMocap mocap(ground.participant(), 0.3, 0.2, 0.0);
  ASSERT_TRUE(ground.Push(Serialized(TestPolicy(1)), 1));
  mocap.RunUntil(0.5);
  const auto flying = mocap.commands();
  ASSERT_TRUE(std::any_of(flying.begin(), flying.end(), [](const auto& c) { return AnyOpen(c); }))
      << ReadText(dir + "/edge.log");
  // The motion capture goes quiet while platform time runs on.
  mocap.StopPoses();
  const double last_pose = mocap.last_pose_s();
  mocap.RunUntil(1.0);
  const auto commands = mocap.commands();
  const auto closed = std::find_if(commands.begin() + flying.size(), commands.end(),
                                   [](const auto& c) { return c.safe_stop && !AnyOpen(c); });
  ASSERT_NE(closed, commands.end()) << ReadText(dir + "/edge.log");
  const double after_s = closed->from_s - last_pose;
  std::printf("valves closed %.1f ms of platform time after the last pose (limit: 2 control periods = 200 ms)\n",
              1e3 * after_s);
  EXPECT_LE(after_s, 0.2);
  EXPECT_GT(after_s, 0.1) << "closed before the pose timeout (one control period) was over";
  EXPECT_TRUE(std::none_of(closed, commands.end(), [](const auto& c) { return AnyOpen(c); }))
      << "a valve opened without poses";
  ASSERT_TRUE(ground.WaitForTelemetry(10, 30));  // ticks at 0, 0.1, ... 0.9 s (without poses, 5 ms late)
  EXPECT_EQ(ground.safety().back(), "stale pose");
  EXPECT_NE(ReadText(dir + "/edge.log").find("safety: stale pose (all valves closed)"), std::string::npos);
}

// "Accepted" means flying: a policy that arrives during a stale-pose stop is answered when a tick has swapped it
// in, however long that takes, and "not accepted" when the agent stops first.
TEST(Edge, APolicyIsAcceptedOnlyOnceATickHasSwappedItIn) {
  const std::uint32_t domain = 111;
  const std::string dir = TempDir("edge_accepted");
  Ground ground(domain);
  ChildProcess agent(LockstepEdgeArgs(domain, dir), dir + "/edge.log");
  LockstepMocap mocap(ground.participant(), 0.3, 0.2, 0.0);
  ASSERT_TRUE(ground.Push(Serialized(TestPolicy(1)), 1));
  mocap.RunUntil(0.5);
  mocap.StopPoses();
  mocap.RunUntil(0.75);  // stale since 0.6 s; the clock holds between the ticks at 0.7 and 0.8 s
  auto second = std::async(std::launch::async, [&] { return ground.Push(Serialized(TestPolicy(2)), 2, {}, 60); });
  ASSERT_TRUE(WaitForText(dir + "/edge.log", "policy version 2 verified", 30)) << ReadText(dir + "/edge.log");
  // Verified, handed over, and no tick yet: no answer (the agent once said "accepted" after 2 s regardless).
  EXPECT_EQ(second.wait_for(std::chrono::seconds(3)), std::future_status::timeout) << "answered before any tick";
  mocap.RunUntil(0.81);  // the tick at 0.8 s (run at 0.805 s, its grace for a pose over)
  const auto answer = second.get();
  ASSERT_TRUE(answer);
  EXPECT_TRUE(answer->accepted) << answer->reason;
  EXPECT_EQ(answer->active_version, 2u);
  ASSERT_TRUE(ground.WaitForTelemetry(9, 30));
  const auto& telemetry = ground.Telemetry();
  ASSERT_EQ(telemetry.size(), 9u);
  EXPECT_EQ(telemetry[7].policy_version, 1u) << "the tick at 0.7 s";
  EXPECT_EQ(telemetry[8].policy_version, 2u) << "the tick at 0.8 s";
  EXPECT_EQ(ground.safety().back(), "stale pose");

  // A policy waiting for a tick when the agent stops is answered "not accepted", with the reason.
  auto third = std::async(std::launch::async, [&] { return ground.Push(Serialized(TestPolicy(3)), 3, {}, 60); });
  ASSERT_TRUE(WaitForText(dir + "/edge.log", "policy version 3 verified", 30)) << ReadText(dir + "/edge.log");
  EXPECT_EQ(agent.Stop(), 0);
  const auto refused = third.get();
  ASSERT_TRUE(refused) << ReadText(dir + "/edge.log");
  EXPECT_FALSE(refused->accepted);
  EXPECT_NE(refused->reason.find("the agent stopped before a tick swapped it in"), std::string::npos) << refused->reason;
  EXPECT_EQ(refused->active_version, 2u);
}

TEST(Edge, NonFinitePolicyOutputClosesAllValves) {
  const std::uint32_t domain = 108;
  const std::string dir = TempDir("edge_nonfinite");
  Ground ground(domain);
  ChildProcess agent(LockstepEdgeArgs(domain, dir), dir + "/edge.log");
  LockstepMocap mocap(ground.participant(), 0.3, 0.0, 0.0);
  // Finite weights, so the policy passes every check, but large enough that the output overflows to infinity.
  auto overflow = TestPolicy(9);
  for (int i = 0; i < overflow.layers(0).bias_size(); ++i) overflow.mutable_layers(0)->set_bias(i, 1.0f);
  for (int i = 0; i < overflow.layers(1).weight_size(); ++i) overflow.mutable_layers(1)->set_weight(i, 3e38f);
  overflow.set_weights_checksum(PolicyChecksum(overflow));
  const auto answer = ground.Push(Serialized(overflow), 9);
  ASSERT_TRUE(answer && answer->accepted);
  mocap.RunUntil(0.5);
  ASSERT_TRUE(ground.WaitForTelemetry(6, 30)) << ReadText(dir + "/edge.log");
  const auto commands = mocap.commands();
  EXPECT_TRUE(std::none_of(commands.begin(), commands.end(), [](const auto& c) { return AnyOpen(c); }));
  const std::vector<std::string> expected = {"stale pose", "non-finite output", "non-finite output",
                                             "non-finite output", "non-finite output", "non-finite output"};
  EXPECT_EQ(ground.safety(), expected) << "one pose at the first tick is no velocity yet; then every tick";
  EXPECT_NE(ReadText(dir + "/edge.log").find("safety: non-finite output (all valves closed)"), std::string::npos);
}


// Every push of summary.json: recovered, and the errors at the end of its window.
struct Recovery {
  bool recovered;
  double position_m, attitude_deg;
};
std::vector<Recovery> Pushes(const std::string& summary_json) {
  const std::string text = ReadText(summary_json);
  std::vector<Recovery> out;
  for (std::size_t at = text.find("\"recovered\":"); at != std::string::npos; at = text.find("\"recovered\":", at + 1)) {
    Recovery r{};
    r.recovered = text.compare(at + 12, 4, "true") == 0;
    r.position_m = std::atof(text.c_str() + text.find("\"position_error_m\":", at) + 19);
    r.attitude_deg = std::atof(text.c_str() + text.find("\"attitude_error_deg\":", at) + 21);
    out.push_back(r);
  }
  return out;
}

// The zerog eval report of the agent's telemetry log, then both it and the simulator's truth: four pushes, each
// recovered and within the range at the end of its window.
void ExpectFourPushesRecovered(const std::string& dir, const std::string& config) {
  const auto report = Zerog("eval --telemetry " + dir + "/edge.csv --config " + config +
                            " --scenario paper-disturbance --out " + dir + "/telemetry");
  ASSERT_EQ(report.code, 0) << report.out;
  std::printf("from the agent's telemetry:\n%s", report.out.c_str());
  for (const std::string& source : {dir + "/truth", dir + "/telemetry"}) {
    const auto pushes = Pushes(source + "/summary.json");
    ASSERT_EQ(pushes.size(), 4u) << source;
    for (std::size_t i = 0; i < pushes.size(); ++i) {
      EXPECT_TRUE(pushes[i].recovered) << source << " push " << i + 1;
      EXPECT_LE(pushes[i].position_m, 0.05) << source << " push " << i + 1;
      EXPECT_LE(pushes[i].attitude_deg, 5.0) << source << " push " << i + 1;
    }
    EXPECT_TRUE(fs::exists(source + "/errors.png") && fs::exists(source + "/nozzles.png")) << source;
  }
}

TEST(Edge, LeavingTheSafeAreaClosesAllValvesAndLatches) {
  const std::uint32_t domain = 106;
  const std::string dir = TempDir("edge_area");
  Ground ground(domain);
  ChildProcess agent(LockstepEdgeArgs(domain, dir, {"--safe-area", "1.0,1.0"}), dir + "/edge.log");
  LockstepMocap mocap(ground.participant(), 1.2, 0.0, 0.0);
  ASSERT_TRUE(ground.Push(Serialized(TestPolicy(1)), 1));
  mocap.RunUntil(0.5);
  ASSERT_TRUE(ground.WaitForTelemetry(6, 30)) << ReadText(dir + "/edge.log");
  // The first tick sees one pose (no velocity yet: a stale-pose stop), the next one the estimate outside.
  EXPECT_EQ(ground.safety()[1], "outside safe area") << ReadText(dir + "/edge.log");
  // Back inside: still closed, a person must look at it first.
  mocap.SetPose(0.2, 0.0, 0.0);
  mocap.RunUntil(1.5);
  const auto commands = mocap.commands();
  ASSERT_FALSE(commands.empty());
  EXPECT_TRUE(std::none_of(commands.begin(), commands.end(), [](const auto& c) { return AnyOpen(c); }))
      << "a valve opened after leaving the safe area";
  EXPECT_TRUE(commands.back().safe_stop);
  ASSERT_TRUE(ground.WaitForTelemetry(16, 30));
  for (std::size_t i = 1; i < ground.safety().size(); ++i) EXPECT_EQ(ground.safety()[i], "outside safe area") << i;
  EXPECT_NE(ReadText(dir + "/edge.log").find("safety: outside safe area (all valves closed)"), std::string::npos);
}

TEST(Edge, HardwareInTheLoopRecoversFromEachOfTheFourPushes) {
  const std::uint32_t domain = 104;
  const std::string dir = TempDir("edge_hil");
  const std::string policy = TrainedPolicy();
  ASSERT_TRUE(fs::exists(policy));
  ChildProcess agent(LockstepEdgeArgs(domain, dir), dir + "/edge.log");
  // Before the first clock the policy flies from the first tick: the answer comes at once.
  const auto push = Zerog("push " + policy + " --domain " + std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out;
  const auto started = Clock::now();
  ChildProcess sim({ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--scenario", "paper-disturbance",
                    "--domain", std::to_string(domain), "--lockstep", "--out", dir + "/truth"},
                   dir + "/sim.log");
  ASSERT_EQ(sim.Wait(600), 0) << ReadText(dir + "/sim.log");  // a hang guard: lockstep takes about 10 s here
  std::printf("100 s of platform time in lockstep in %.1f s\n",
              std::chrono::duration<double>(Clock::now() - started).count());
  EXPECT_EQ(agent.Stop(), 0);
  std::printf("%s%s", ReadText(dir + "/sim.log").c_str(), ReadText(dir + "/edge.log").c_str());
  // The same report as zerog eval, from what the agent logged.
  ExpectFourPushesRecovered(dir, PaperConfigPath());
  // The log's contract with system identification: the pose as received and the nozzles' open fractions.
  const std::string log = ReadText(dir + "/edge.csv");
  EXPECT_EQ(log.rfind("time_s,x,y,theta,n0,n1,n2,n3,n4,n5,n6,n7,", 0), 0u);
  EXPECT_GT(std::count(log.begin(), log.end(), '\n'), 20000);  // 240 Hz for 100 s, less start-up
}

// The same flight on the lab's ROS 2 topics (deploy/configs/lab-ros2.pbtxt): the simulator publishes the pose as
// vrpn_mocap would (PoseStamped, Motive's Y-up frame) and its valves obey the agent's 9-byte ByteMultiArray, each
// checked against its zerog_valves twin.
TEST(Edge, HardwareInTheLoopRecoversFromEachOfTheFourPushesOnTheLabsRos2Topics) {
  const std::uint32_t domain = 122;
  const std::string dir = TempDir("edge_hil_ros2");
  const std::string policy = TrainedPolicy();
  const std::string edge_config = std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt";
  ASSERT_TRUE(fs::exists(policy));
  ChildProcess agent(LockstepEdgeArgs(domain, dir, {"--edge-config", edge_config}), dir + "/edge.log");
  const auto push = Zerog("push " + policy + " --domain " + std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out;
  ChildProcess sim({ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--scenario", "paper-disturbance",
                    "--domain", std::to_string(domain), "--lockstep", "--edge-config", edge_config, "--out",
                    dir + "/truth"},
                   dir + "/sim.log");
  ASSERT_EQ(sim.Wait(600), 0) << ReadText(dir + "/sim.log");
  EXPECT_EQ(agent.Stop(), 0);
  const std::string sim_log = ReadText(dir + "/sim.log");
  std::printf("%s%s", sim_log.c_str(), ReadText(dir + "/edge.log").c_str());
  unsigned long long messages = 0, mismatches = 1;
  const auto at = sim_log.find("valve messages on /spacer_floating_platform/valves/input: ");
  ASSERT_NE(at, std::string::npos) << sim_log;
  ASSERT_EQ(std::sscanf(sim_log.c_str() + at, "valve messages on /spacer_floating_platform/valves/input: %llu, invalid "
                        "or unlike their zerog_valves twin: %llu", &messages, &mismatches), 2) << sim_log;
  EXPECT_GT(messages, 1000u);
  EXPECT_EQ(mismatches, 0u);
  ExpectFourPushesRecovered(dir, PaperConfigPath());
}

// Go-to-pose: three waypoints from a file, each reached and then held within the success criteria for its hold_s,
// over DDS on the lab's topics (the truth of the simulator says so, not the agent).
TEST(Edge, WaypointsAreEachReachedAndHeld) {
  const std::uint32_t domain = 123;
  const std::string dir = TempDir("edge_waypoints");
  const std::string policy = TrainedPolicy();
  const std::string edge_config = std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt";
  const std::vector<std::array<double, 4>> goals = {{0.5, 0.3, 0.5, 5}, {-0.4, 0.4, -0.8, 5}, {0.2, -0.5, 0.0, 5}};
  std::string csv = "x,y,theta,hold_s\n";
  for (const auto& g : goals) csv += std::to_string(g[0]) + "," + std::to_string(g[1]) + "," + std::to_string(g[2]) + "," +
                                     std::to_string(g[3]) + "\n";
  ChildProcess agent(LockstepEdgeArgs(domain, dir, {"--edge-config", edge_config, "--waypoints",
                                                    WriteText(dir, "waypoints.csv", csv)}),
                     dir + "/edge.log");
  const auto push = Zerog("push " + policy + " --domain " + std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out;
  ChildProcess sim({ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--scenario", "hold", "--duration", "60",
                    "--domain", std::to_string(domain), "--lockstep", "--edge-config", edge_config, "--out",
                    dir + "/truth"},
                   dir + "/sim.log");
  ASSERT_EQ(sim.Wait(600), 0) << ReadText(dir + "/sim.log");
  EXPECT_EQ(agent.Stop(), 0);
  const std::string edge_log = ReadText(dir + "/edge.log");
  std::printf("%s", edge_log.c_str());
  for (const char* line : {"goal 1 (0.5, 0.3, 0.5) reached", "goal 2 (-0.4, 0.4, -0.8) reached",
                           "goal 3 (0.2, -0.5, 0) reached at"})
    EXPECT_NE(edge_log.find(line), std::string::npos) << line;
  // The true trajectory (0.1 s rows): for each goal, a stretch of at least hold_s within the position and attitude
  // criteria, the goals in the order given.
  const pb::ExperimentConfig config = PaperConfig();
  std::istringstream rows(ReadText(dir + "/truth/trajectory.csv"));
  std::string row;
  std::getline(rows, row);
  std::vector<double> run(goals.size(), 0), longest(goals.size(), 0), held_at(goals.size(), -1);
  while (std::getline(rows, row)) {
    double t, x, y, vx, vy, theta;
    ASSERT_EQ(std::sscanf(row.c_str(), "%lf,%lf,%lf,%lf,%lf,%lf", &t, &x, &y, &vx, &vy, &theta), 6) << row;
    for (std::size_t g = 0; g < goals.size(); ++g) {
      const bool within = std::hypot(x - goals[g][0], y - goals[g][1]) <= config.success().position_m() &&
                          std::abs(WrapAngle(theta - goals[g][2])) <= DegToRad(config.success().attitude_deg());
      run[g] = within ? run[g] + 0.1 : 0;
      longest[g] = std::max(longest[g], run[g]);
      if (held_at[g] < 0 && run[g] >= goals[g][3] - 1e-9) held_at[g] = t;
    }
  }
  for (std::size_t g = 0; g < goals.size(); ++g) {
    std::printf("goal %zu: held for %.1f s, the first %g s by %.1f s\n", g + 1, longest[g], goals[g][3], held_at[g]);
    EXPECT_GE(held_at[g], 0) << "goal " << g + 1 << " was never held for " << goals[g][3] << " s";
    if (g > 0) EXPECT_GT(held_at[g], held_at[g - 1]) << "goal " << g + 1 << " before goal " << g;
  }
}

// The lab floor over DDS: a policy of the lab-floor config, its disturbance estimator run by the agent on the
// motion capture's poses, flies the four pushes on a floor tilted 0.2 deg, which the paper's policy cannot hold.
TEST(Edge, HardwareInTheLoopHoldsOnATiltedFloorWithTheEstimator) {
  const std::uint32_t domain = 112;
  const std::string dir = TempDir("edge_hil_lab");
  const std::string policy = TrainedPolicy(LabConfigPath(), "hil-lab-run");
  ASSERT_TRUE(fs::exists(policy));
  std::string text = "mass_kg { value: 5.32 } inertia_kgm2 { value: 0.25 } tilt_x_deg { value: 0.2 } "
                     "tilt_y_deg { value: 0 }";
  for (int i = 0; i < kNozzleCount; ++i) text += " force_scale { value: 1 }";
  const std::string truth = WriteText(dir, "tilted.pbtxt", text + "\n");
  ChildProcess agent({ZEROG_EDGE_BIN, "--config", LabConfigPath(), "--domain", std::to_string(domain), "--log",
                      dir + "/edge.csv", "--clock", "sim"},
                     dir + "/edge.log");
  const auto push = Zerog("push " + policy + " --domain " + std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out << ReadText(dir + "/edge.log");
  ChildProcess sim({ZEROG_PLATFORM_SIM_BIN, "--config", LabConfigPath(), "--scenario", "paper-disturbance",
                    "--truth", truth, "--domain", std::to_string(domain), "--lockstep", "--out", dir + "/truth"},
                   dir + "/sim.log");
  ASSERT_EQ(sim.Wait(600), 0) << ReadText(dir + "/sim.log");  // a hang guard
  EXPECT_EQ(agent.Stop(), 0);
  std::printf("%s%s", ReadText(dir + "/sim.log").c_str(), ReadText(dir + "/edge.log").c_str());
  ExpectFourPushesRecovered(dir, LabConfigPath());
}

// System identification over the whole chain: the agent flies the excitation against the platform simulator's
// sysid scenario (a platform drawn from the config's ranges), and zerog sysid fits the agent's telemetry log
// to that platform with the tolerances (the mass weighed, as pose alone cannot tell it from thrust).
TEST(Edge, ExcitationFlightLogFitsTheSimulatedPlatform) {
  const std::uint32_t domain = 110;
  const std::string dir = TempDir("edge_sysid");
  const std::uint64_t seed = 11;
  ChildProcess agent(LockstepEdgeArgs(domain, dir, {"--excitation"}), dir + "/edge.log");
  ChildProcess sim({ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--scenario", "sysid", "--seed",
                    std::to_string(seed), "--domain", std::to_string(domain), "--lockstep"},
                   dir + "/sim.log");
  ASSERT_EQ(sim.Wait(600), 0) << ReadText(dir + "/sim.log");  // a hang guard
  EXPECT_EQ(agent.Stop(), 0) << ReadText(dir + "/edge.log");
  const PlatformTruth truth = SysidScenario(PaperConfig(), seed).truth;
  const auto fit = Zerog("sysid " + dir + "/edge.csv --config " + PaperConfigPath() + " --out " + dir +
                         "/calibration.pbtxt --mass-kg " + std::to_string(truth.mass_kg));
  ASSERT_EQ(fit.code, 0) << fit.out << ReadText(dir + "/edge.log");
  pb::Calibration c;
  const Status status = ReadCalibration(dir + "/calibration.pbtxt", &c);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_NEAR(c.inertia_kgm2().value() / truth.inertia_kgm2, 1, 0.02) << fit.out;
  const Eigen::Vector2d tilt_deg(RadToDeg(std::asin(truth.tilt_accel_mps2.x() / kGravityMps2)),
                                 RadToDeg(std::asin(truth.tilt_accel_mps2.y() / kGravityMps2)));  // g sin(beta)
  const Eigen::Vector2d measured(c.tilt_x_deg().value(), c.tilt_y_deg().value());
  EXPECT_LE((measured - tilt_deg).norm(), std::max(0.01, 0.05 * tilt_deg.norm())) << fit.out;
  for (int i = 0; i < kNozzleCount; ++i)
    EXPECT_NEAR(c.force_scale(i).value() / truth.force_scale[i], 1, 0.03) << "nozzle " << i << "\n" << fit.out;
  std::printf("%s", fit.out.c_str());
}

// The real-time chain on the wall clock (zerog-edge --speed K, zerog-platform-sim --speed K): it runs and flies
// the policy. How well it flies depends on scheduling, so this asserts only what load cannot undo.
TEST(Edge, RealTimeChainFliesThePushedPolicy) {
  const std::uint32_t domain = 112;
  const std::string dir = TempDir("edge_realtime");
  Ground ground(domain);
  ChildProcess agent(EdgeArgs(domain, dir, {"--speed", "2"}), dir + "/edge.log");
  const auto answer = ground.Push(Serialized(TestPolicy(3)), 3);
  ASSERT_TRUE(answer && answer->accepted) << ReadText(dir + "/edge.log");
  ChildProcess sim({ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--scenario", "paper-disturbance",
                    "--domain", std::to_string(domain), "--speed", "2", "--duration", "6"},
                   dir + "/sim.log");
  EXPECT_TRUE(ground.WaitForSafety("ok", 60)) << ReadText(dir + "/edge.log");
  EXPECT_TRUE(ground.WaitForValves([](const zerog_dds_Valves& v) { return AnyOpen(v); }, 60))
      << ReadText(dir + "/edge.log");
  ASSERT_EQ(sim.Wait(60), 0) << ReadText(dir + "/sim.log");
  EXPECT_EQ(agent.Stop(), 0);
  const std::string log = ReadText(dir + "/edge.log");
  EXPECT_NE(log.find("safety: ok"), std::string::npos) << log;
  EXPECT_NE(log.find("active version 3"), std::string::npos) << log;
  EXPECT_GT(std::count_if(ground.Telemetry().begin(), ground.Telemetry().end(),
                          [](const zerog_dds_Telemetry& t) { return t.policy_version == 3; }), 0);
}

TEST(Edge, WithSecurityOnlyTheGroundIdentityCanFlyAPolicy) {
  const std::uint32_t domain = 105;
  const std::string dir = TempDir("edge_security");
  const std::string pki = dir + "/pki";
  ASSERT_EQ(std::system((std::string(ZEROG_SOURCE_DIR) + "/deploy/dds-security/make-test-pki.sh " + pki + " > " + dir +
                         "/pki.log 2>&1").c_str()), 0) << ReadText(dir + "/pki.log");
  ChildProcess agent(EdgeArgs(domain, dir, {"--security", pki, "--identity", "edge"}), dir + "/edge.log");
  const auto push = [&](std::uint64_t version, const std::string& security, const std::string& identity, double timeout) {
    const std::string policy = dir + "/policy" + std::to_string(version) + ".pb";
    EXPECT_TRUE(WritePolicy(policy, TestPolicy(version)).ok());
    return Zerog("push " + policy + " --domain " + std::to_string(domain) + " --security " + security +
                 " --identity " + identity + " --timeout " + std::to_string(timeout));
  };
  const auto ground = push(5, pki, "ground", 20);
  EXPECT_EQ(ground.code, 0) << ground.out;
  EXPECT_NE(ground.out.find("active: version 5"), std::string::npos) << ground.out;
  // A valid certificate of the same CA, without permission to publish policies: its DDS refuses the writer.
  const auto rogue = push(6, pki, "rogue", 5);
  EXPECT_EQ(rogue.code, 2) << rogue.out;
  EXPECT_NE(rogue.out.find("Not Allowed By Security"), std::string::npos) << rogue.out;
  // Another CA that grants itself everything: the agent never authenticates it, so nothing of it arrives.
  const auto intruder = push(7, pki + "/intruder", "intruder", 5);
  EXPECT_EQ(intruder.code, 3) << intruder.out;
  // Without security at all, on the same domain: not even discovered.
  const std::string plain_policy = dir + "/policy8.pb";
  ASSERT_TRUE(WritePolicy(plain_policy, TestPolicy(8)).ok());
  const auto plain = Zerog("push " + plain_policy + " --domain " + std::to_string(domain) + " --timeout 3");
  EXPECT_EQ(plain.code, 3) << plain.out;
  // rogue may publish nothing: neither play the agent (status, valves, telemetry) nor the motion capture.
  for (const auto& [args, what] : std::vector<std::pair<std::vector<std::string>, std::string>>{
           {EdgeArgs(domain + 100, dir, {"--security", pki, "--identity", "rogue", "--duration", "5"}), "agent"},
           {{ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--domain", std::to_string(domain + 100),
             "--security", pki, "--identity", "rogue", "--duration", "5"},
            "motion capture"}}) {
    ChildProcess impostor(args, dir + "/rogue-" + what + ".log");
    EXPECT_EQ(impostor.Wait(30), 2) << what << ": " << impostor.log();
    EXPECT_NE(impostor.log().find("Not Allowed By Security"), std::string::npos) << what << ": " << impostor.log();
  }
  EXPECT_EQ(agent.Stop(), 0);
  const std::string log = ReadText(dir + "/edge.log");
  EXPECT_NE(log.find("policy version 5 active"), std::string::npos) << log;
  for (const char* v : {"version 6", "version 7", "version 8"}) EXPECT_EQ(log.find(v), std::string::npos) << log;
  EXPECT_NE(log.find("active version 5"), std::string::npos) << log;
}

TEST(Edge, TrainingPublishesItsFinalPolicyToTheAgent) {
  const std::uint32_t domain = 107;
  const std::string dir = TempDir("edge_train");
  ChildProcess agent(EdgeArgs(domain, dir), dir + "/edge.log");
  const auto run = Zerog("train --config " + TinyConfig(dir) + " --out " + dir + "/run --episodes 20 --threads 1" +
                         " --publish-domain " + std::to_string(domain) + " --publish-every --publish-timeout 20");
  EXPECT_EQ(run.code, 0) << run.out;
  EXPECT_NE(run.out.find("active: version 2 on the platform"), std::string::npos) << run.out;
  EXPECT_EQ(agent.Stop(), 0);
  EXPECT_NE(ReadText(dir + "/edge.log").find("policy version 2 active"), std::string::npos) << ReadText(dir + "/edge.log");
  const auto bad = Zerog("train --config " + TinyConfig(dir) + " --out " + dir + "/run2 --publish-every");
  EXPECT_EQ(bad.code, 2) << bad.out;
  EXPECT_NE(bad.out.find("need --publish-domain D"), std::string::npos) << bad.out;
}

// zerog-learner itself (as a Slurm job runs it) publishes too: its exit code is the push's.
TEST(Edge, LearnerProcessPublishesItsFinalPolicyToTheAgent) {
  const std::uint32_t domain = 109;
  const std::string dir = TempDir("edge_learner");
  ChildProcess agent(EdgeArgs(domain, dir), dir + "/edge.log");
  ChildProcess learner({ZEROG_LEARNER_BIN, "--config", TinyConfig(dir), "--out", dir + "/run", "--episodes", "20",
                        "--bind", "tcp://127.0.0.1:0", "--threads", "1", "--publish-domain", std::to_string(domain),
                        "--publish-timeout", "20"},
                       dir + "/learner.log");
  std::smatch endpoint;
  std::string log;
  for (int i = 0; i < 500 && !std::regex_search(log = learner.log(), endpoint, std::regex("listening on (\\S+)")); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_FALSE(endpoint.empty()) << log;
  ChildProcess worker({ZEROG_WORKER_BIN, "--connect", endpoint[1].str()}, dir + "/worker.log");
  EXPECT_EQ(learner.Wait(60), 0) << learner.log();
  EXPECT_NE(learner.log().find("active: version 2 on the platform"), std::string::npos) << learner.log();
  EXPECT_EQ(worker.Wait(10), 0) << worker.log();
  EXPECT_EQ(agent.Stop(), 0);
  EXPECT_NE(ReadText(dir + "/edge.log").find("policy version 2 active"), std::string::npos) << ReadText(dir + "/edge.log");
}

// A policy trained for other wrench limits, pushed to an agent flying the paper config: refused with the reason,
// and nothing flies.
TEST(Edge, RefusesAPolicyTrainedForOtherWrenchLimits) {
  const std::uint32_t domain = 115;
  const std::string dir = TempDir("edge_foreign");
  const std::string config =
      TinyConfig(dir, "weak.pbtxt", "limits {\n  force_n: 1.0", "limits {\n  force_n: 0.5");
  std::string text = ReadText(config);
  text.replace(text.find("  torque_nm: 0.5 "), 16, "  torque_nm: 0.25");
  WriteText(dir, "weak.pbtxt", text);
  const auto run = Zerog("train --config " + config + " --out " + dir + "/run --episodes 10 --threads 1");
  ASSERT_EQ(run.code, 0) << run.out;
  ChildProcess agent(EdgeArgs(domain, dir), dir + "/edge.log");
  const auto push = Zerog("push " + dir + "/run/policy.pb --domain " + std::to_string(domain) + " --timeout 20");
  std::printf("zerog push of the 0.5 N / 0.25 N m policy to the paper agent:\n%s", push.out.c_str());
  EXPECT_EQ(push.code, 1) << push.out;
  EXPECT_NE(push.out.find("rejected: action_scale [0.5, 0.5, 0.25] differs from this agent's wrench limits [1, 1, 0.5]"),
            std::string::npos)
      << push.out;
  EXPECT_EQ(agent.Stop(), 0);
  const std::string log = ReadText(dir + "/edge.log");
  EXPECT_NE(log.find("rejected: action_scale"), std::string::npos) << log;
  EXPECT_EQ(log.find(" active (sha256"), std::string::npos) << log;
}

// A --clock sim agent refuses a clock that is no time, ends before it starts or goes back, and says why.
TEST(Edge, SimClockAgentRefusesABadClockWithTheReason) {
  const std::uint32_t domain = 113;
  const std::string dir = TempDir("edge_bad_clock");
  const edge::Participant master(Domain(domain));
  const edge::Topic clock_topic(master, edge::TopicKind::kClock);
  const edge::Entity clock_writer = edge::CreateWriter(master, clock_topic);
  ChildProcess agent(LockstepEdgeArgs(domain, dir), dir + "/edge.log");
  const auto deadline = Clock::now() + std::chrono::seconds(30);
  while (edge::MatchedReaders(clock_writer.get()) == 0 && Clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  ASSERT_GT(edge::MatchedReaders(clock_writer.get()), 0u) << "the agent's clock reader never appeared";
  for (const auto& [time_s, until_s] : std::vector<std::pair<double, double>>{{std::nan(""), 1}, {1, 0.5}, {0.5, 0.5}, {0.2, 0.3}}) {
    zerog_dds_Clock c{};
    c.time_s = time_s;
    c.until_s = until_s;
    ASSERT_GE(dds_write(clock_writer.get(), &c), 0);
  }
  EXPECT_TRUE(WaitForText(dir + "/edge.log", "clock: refused time 0.2 s until 0.3 s: it goes back", 30))
      << ReadText(dir + "/edge.log");
  const std::string log = ReadText(dir + "/edge.log");
  EXPECT_NE(log.find("clock: refused time nan s until 1 s: expected finite times in 0..1e9 s"), std::string::npos) << log;
  EXPECT_NE(log.find("clock: refused time 1 s until 0.5 s: until_s is before time_s"), std::string::npos) << log;
  EXPECT_EQ(agent.Stop(), 0);
}

TEST(Edge, ProgramsRejectBadOptionsWithOneLine) {
  const std::string dir = TempDir("edge_options");
  int cases = 0;
  for (const auto& [args, expected] : std::vector<std::pair<std::vector<std::string>, std::string>>{
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--speed", "fast"}, "--speed 'fast': expected a number"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--domain", "999"}, "--domain 999: expected 0..230"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--safe-area", "2"}, "--safe-area '2': expected X,Y"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--security", dir}, "missing"},
           {{ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--scenario", "moon"}, "--scenario"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--clock", "gps"}, "--clock 'gps': expected sim|wall"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--clock", "sim", "--speed", "4"},
            "--speed is for --clock wall"},
           {{ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--lockstep", "--speed", "4"},
            "--speed is for the wall clock"},
           {{ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--lockstep-clock", "per-step"},
            "need --lockstep"},
           {{ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--lockstep", "--lockstep-clock", "often"},
            "--lockstep-clock 'often': expected per-pose|per-step"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--edge-config",
             WriteText(dir, "edge.pbtxt", "ros2 { valve_map: [1, 2, 3] }")},
            "--edge-config: " + dir + "/edge.pbtxt: ros2.valve_map has 3 entries: expected 8"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--waypoints",
             WriteText(dir, "far.csv", "x,y,theta,hold_s\n0.5,0,0,1\n9,0,0,1\n")},
            "far.csv:3: goal (9, 0) is outside the safe area"},
           {{ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--waypoints",
             WriteText(dir, "nohold.csv", "x,y,theta\n0.5,0,0\n")},
            "header has no column 'hold_s'"},
           // No agent answers: a clear error after --agent-silence, not a hang.
           {{ZEROG_PLATFORM_SIM_BIN, "--config", PaperConfigPath(), "--lockstep", "--domain", "114", "--agent-silence",
             "0.5"},
            "lockstep: no zerog-edge --clock sim agent answered within 0.5 s"},
       }) {
    const std::string log = dir + "/out" + std::to_string(++cases) + ".log";
    ChildProcess p(args, log);
    EXPECT_EQ(p.Wait(10), 2) << args[0];
    const std::string out = ReadText(log);
    EXPECT_NE(out.find(expected), std::string::npos) << out;
    EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << out;
  }
}

}  // namespace
}  // namespace zerog::testing
