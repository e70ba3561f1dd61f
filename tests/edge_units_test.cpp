// The edge's pieces without DDS traffic: the pose filter, the platform stepped by external valves, the policy
// message checks and the telemetry log reader.
#include <gtest/gtest.h>

#include <atomic>
#include <functional>
#include <thread>

#include "common/platform.h"
#include "common/pwpf.h"
#include "deploy/edge/dds.h"
#include "deploy/platform_sim/lockstep.h"
#include "deploy/edge/policy_message.h"
#include "deploy/edge/pose_filter.h"
#include "deploy/edge/telemetry_log.h"
#include "tests/edge_test_util.h"
#include "tests/test_util.h"

namespace zerog::testing {
namespace {

TEST(PoseFilter, RecoversPositionAndVelocityOfAConstantVelocityLineAcrossTheAngleWrap) {
  edge::PoseFilter filter(0.2);
  State s;
  EXPECT_FALSE(filter.Estimate(&s));
  for (int k = 0; k <= 100; ++k) {
    const double t = k / 240.0;
    filter.Add(t, 0.5 + 0.1 * t, -0.2 - 0.05 * t, WrapAngle(M_PI - 0.01 + 0.3 * t));
  }
  ASSERT_TRUE(filter.Estimate(&s));
  const double t = 100 / 240.0;
  EXPECT_NEAR(s[kX], 0.5 + 0.1 * t, 1e-9);
  EXPECT_NEAR(s[kY], -0.2 - 0.05 * t, 1e-9);
  EXPECT_NEAR(s[kVx], 0.1, 1e-9);
  EXPECT_NEAR(s[kVy], -0.05, 1e-9);
  EXPECT_NEAR(WrapAngle(s[kTheta] - (M_PI - 0.01 + 0.3 * t)), 0, 1e-9);
  EXPECT_NEAR(s[kOmega], 0.3, 1e-9);
}

TEST(PlatformSim, SteppingWithTheValvesOfTheSamePwpfReproducesStep) {
  const auto config = PaperConfig();
  PlatformTruth truth = PlatformTruth::Nominal(config);
  truth.tilt_accel_mps2 = {0.01, -0.02};
  PlatformSim inside(config, truth), outside(config, truth);
  const State start = (State() << 0.3, -0.2, 0.05, 0.01, 0.4, 0.2).finished();
  inside.Reset(start);
  outside.Reset(start);
  PwpfModulator pwpf(config.pwpf());
  NozzleDuty duty;
  duty << 0.3, 0, 0.1, 0.6, 0, 0, 0.05, 0.9;
  for (int step = 0; step < 20; ++step) {
    inside.Step(duty);
    for (int k = 0; k < inside.substeps(); ++k) outside.StepValves(pwpf.Step(duty));
  }
  EXPECT_LT((inside.state() - outside.state()).cwiseAbs().maxCoeff(), 1e-9)
      << inside.state().transpose() << "\n" << outside.state().transpose();
  EXPECT_NEAR(inside.nozzle_seconds(), outside.nozzle_seconds(), 1e-9);
}

TEST(PolicyMessage, AcceptsAnIntactSnapshotAndNamesWhatIsWrongOtherwise) {
  std::string bytes = TestPolicy(3).SerializeAsString();
  pb::PolicySnapshot out;
  auto m = edge::PolicyMessageOver(bytes, 3, edge::Sha256(bytes.data(), bytes.size()));
  EXPECT_TRUE(edge::VerifyPolicyMessage(m, &out).ok());
  EXPECT_EQ(out.policy_version(), 3u);
  m.version = 4;
  EXPECT_NE(edge::VerifyPolicyMessage(m, &out).message().find("message version 4 differs"), std::string::npos);
  m.sha256[31] ^= 0x80;
  EXPECT_NE(edge::VerifyPolicyMessage(m, &out).message().find("checksum mismatch"), std::string::npos);
  std::string empty;
  const auto none = edge::PolicyMessageOver(empty, 0, edge::Sha256(empty.data(), 0));
  EXPECT_NE(edge::VerifyPolicyMessage(none, &out).message().find("not a PolicySnapshot"), std::string::npos);
  EXPECT_EQ(edge::Hex(edge::Sha256("abc", 3)), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

// The agent flies a policy only as it was trained: the wrench scale and the flight fields of its training config.
TEST(PolicyMessage, RefusesAPolicyTrainedForAnotherPlatformNamingTheFields) {
  const pb::ExperimentConfig agent = PaperConfig();
  EXPECT_TRUE(edge::CheckFlightCompatibility(TestPolicy(1), agent).ok());

  // Trained with limits { force_n: 0.5 torque_nm: 0.25 }: the agent would multiply its action by 1 N.
  pb::PolicySnapshot weak = TestPolicy(1);
  weak.mutable_training_config()->mutable_limits()->set_force_n(0.5);
  weak.mutable_training_config()->mutable_limits()->set_torque_nm(0.25);
  weak.set_action_scale(0, 0.5);
  weak.set_action_scale(1, 0.5);
  weak.set_action_scale(2, 0.25);
  EXPECT_EQ(edge::CheckFlightCompatibility(weak, agent).message(),
            "action_scale [0.5, 0.5, 0.25] differs from this agent's wrench limits [1, 1, 0.5] (limits.force_n, "
            "limits.torque_nm): the policy was trained for other limits");
  // A scale no 8 nozzles of 1 N realize.
  pb::PolicySnapshot strong = TestPolicy(1);
  strong.set_action_scale(0, 3);
  strong.set_action_scale(1, 3);
  EXPECT_NE(edge::CheckFlightCompatibility(strong, agent).message().find("exceeds what this platform's nozzles realize"),
            std::string::npos);
  // Same scale, but another modulator and control period: both named, with both values.
  pb::PolicySnapshot other = TestPolicy(1);
  other.mutable_training_config()->mutable_pwpf()->set_km(agent.pwpf().km() * 2);
  other.mutable_training_config()->set_control_period_s(0.2);
  EXPECT_EQ(edge::CheckFlightCompatibility(other, agent).message(),
            "trained with a config this agent cannot fly as trained: control_period_s 0.2 (agent 0.1), pwpf.km " +
                std::to_string(static_cast<int>(agent.pwpf().km() * 2)) + " (agent " +
                std::to_string(static_cast<int>(agent.pwpf().km())) + ")");
  // Training-only fields (reward, PPO, uncertainty) do not matter to the flight.
  pb::PolicySnapshot reward = TestPolicy(1);
  reward.mutable_training_config()->mutable_ppo()->set_gamma(0.9);
  reward.mutable_training_config()->mutable_uncertainty()->Clear();
  EXPECT_TRUE(edge::CheckFlightCompatibility(reward, agent).ok());
  // An older snapshot without its training config must carry the agent's config hash.
  pb::PolicySnapshot old = TestPolicy(1);
  old.clear_training_config();
  old.set_config_hash("0123");
  EXPECT_NE(edge::CheckFlightCompatibility(old, agent).message().find("config_hash '0123' differs from this agent's"),
            std::string::npos);
  // The learner's hash, of its config less the episode budget.
  pb::ExperimentConfig identity = agent;
  identity.mutable_ppo()->clear_total_episodes();
  old.set_config_hash(ConfigHash(identity));
  EXPECT_TRUE(edge::CheckFlightCompatibility(old, agent).ok());
  pb::ExperimentConfig longer = identity;
  longer.mutable_ppo()->set_total_episodes(agent.ppo().total_episodes() * 2);
  EXPECT_TRUE(edge::CheckFlightCompatibility(old, longer).ok()) << "the episode budget is no flight field";
}

TEST(TelemetryLog, ReadsStepsAndNamesAMissingColumn) {
  const std::string dir = TempDir("edge_log");
  std::string csv = "time_s,x,y,theta,n0,n1,n2,n3,n4,n5,n6,n7,est_vx,est_vy,est_omega\n";
  for (int k = 0; k < 48; ++k)
    csv += std::to_string(k / 240.0) + ",0.01,0.02,0.1," + (k % 2 ? "1" : "0") + ",0,0,0,0,0,0,0.5,0,0,0\n";
  const auto r = edge::EpisodeFromTelemetryLog(WriteText(dir, "ok.csv", csv), 0.1);
  ASSERT_EQ(r.steps.size(), 2u);
  EXPECT_NEAR(r.steps[0].nozzle_open[0], 0.5, 0.03);
  EXPECT_NEAR(r.steps[0].nozzle_open[7], 0.5, 1e-12);
  EXPECT_NEAR(r.final_state[kTheta], 0.1, 1e-12);
  try {
    edge::EpisodeFromTelemetryLog(WriteText(dir, "bad.csv", "time_s,x,y\n0,0,0\n"), 0.1);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("no column 'theta'"), std::string::npos) << e.what();
  }
  const std::string header = csv.substr(0, csv.find('\n') + 1);
  const auto error = [&](const std::string& rows) -> std::string {
    try {
      edge::EpisodeFromTelemetryLog(WriteText(dir, "bad.csv", header + rows), 0.1);
    } catch (const std::runtime_error& e) {
      return e.what();
    }
    return "no error";
  };
  EXPECT_EQ(error("0,0,0,0,0,0,0,0,0,0,0,0,0,0,0\n0,0,0,0,0,0,0,0,0,0,0,0,0,0,0\n"),
            dir + "/bad.csv:3: column 'time_s': 0 after 0: expected strictly increasing time");
  EXPECT_EQ(error("0,0,nan,0,0,0,0,0,0,0,0,0,0,0,0\n"),
            dir + "/bad.csv:2: column 'y': 'nan': expected a finite number");
  EXPECT_EQ(error("0,0,0\n"), dir + "/bad.csv:2: truncated row: 3 of 15 columns");
  EXPECT_EQ(error(""), dir + "/bad.csv: no rows after the header");
}

TEST(DdsConfig, PinsDiscoveryToOneAddressWithoutMulticast) {
  const std::string xml = edge::DdsConfigXml(Domain(7));
  EXPECT_NE(xml.find("<NetworkInterface address=\"127.0.0.1\"/>"), std::string::npos) << xml;
  EXPECT_NE(xml.find("<AllowMulticast>false</AllowMulticast>"), std::string::npos);
  EXPECT_NE(xml.find("<Peer address=\"127.0.0.1\"/>"), std::string::npos);
  EXPECT_EQ(xml.find("<Security>"), std::string::npos);
}

// The time master gives up with a clear error instead of hanging: no agent at all, or one that said it was
// ready (played here by the test) and then does not answer its clock.
TEST(LockstepMaster, SaysWhenTheAgentIsMissingOrSilentInsteadOfHanging) {
  const edge::Participant participant(Domain(130));
  const auto message = [](const std::function<void()>& f) -> std::string {
    try {
      f();
    } catch (const platform_sim::LockstepError& e) {
      return e.what();
    }
    return "no error";
  };
  {
    platform_sim::LockstepMaster alone(participant, 0.3);
    EXPECT_EQ(message([&] { alone.WaitForAgent([] { return false; }); }),
              "lockstep: no zerog-edge --clock sim agent answered within 0.3 s (is one running on this domain, with "
              "--clock sim?)");
  }
  const edge::Participant& agent = participant;  // one domain per process: the agent's side shares it
  const edge::Topic pose(agent, edge::TopicKind::kPose), clock(agent, edge::TopicKind::kClock),
      valves(agent, edge::TopicKind::kValves);
  const edge::Entity pose_reader = edge::CreateReader(agent, pose), clock_reader = edge::CreateReader(agent, clock);
  const edge::Entity valves_writer = edge::CreateWriter(agent, valves);
  platform_sim::LockstepMaster master(participant, 0.3);
  zerog_dds_Valves ready{};
  ready.computed_through_s = -1;
  // Says it is ready until the master has seen it (the write may come before the match).
  std::atomic<bool> found{false};
  std::thread hello([&] {
    while (!found) {
      dds_write(valves_writer.get(), &ready);
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  });
  const bool ok = master.WaitForAgent([] { return false; });
  found = true;
  hello.join();
  ASSERT_TRUE(ok);
  EXPECT_EQ(message([&] { master.Advance(0, 0.004, [] { return false; }); }),
            "lockstep: the agent did not answer the clock at 0 s (until 0.004 s) within 0.3 s; it last ran through -1 s");
  EXPECT_EQ(message([&] { master.Advance(0.5, 0.4, [] { return false; }); }),
            "lockstep: clock until 0.4 s before its time 0.5 s");
}

}  // namespace
}  // namespace zerog::testing
