// The edge agent on the lab's ROS 2 stack (deploy/edge/ros2.h, protos/edge_config.proto): the edge config and its
// checks, the motion capture's frame, the valve bytes, and the agent flying on PoseStamped in and ByteMultiArray
// out, against a DDS peer that plays vrpn_mocap and the valve board.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include <google/protobuf/text_format.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <thread>
#include <tuple>

#include "deploy/edge/ros2.h"
#include "tests/edge_test_util.h"
#include "tests/test_util.h"

namespace zerog::testing {
namespace {

// The lab's byte for each of zerog's nozzles, as its documentation gives it (not read from zerog's code).
constexpr int kLabByte[8] = {3, 6, 5, 8, 7, 2, 1, 4};

Status Resolved(const std::string& text) {
  pb::EdgeConfig c;
  EXPECT_TRUE(google::protobuf::TextFormat::ParseFromString(text, &c)) << text;
  return edge::ResolveEdgeConfig(&c);
}

TEST(EdgeConfig, TheDefaultsAreTheLabsAndEveryBadFieldIsNamed) {
  const pb::EdgeConfig lab = edge::LabEdgeConfig();
  EXPECT_EQ(lab.ros2().pose_topic(), "/vrpn_mocap/RigidBody_005/pose");
  EXPECT_EQ(lab.ros2().valve_topic(), "/spacer_floating_platform/valves/input");
  EXPECT_EQ(lab.ros2().goal_topic(), "/spacer_floating_platform/goal");
  EXPECT_EQ(lab.ros2().pose_reliability(), pb::BEST_EFFORT);
  EXPECT_EQ(lab.ros2().valve_bytes(), 9u);
  EXPECT_EQ(lab.ros2().air_bearing_byte(), 0u);
  for (int i = 0; i < 8; ++i) EXPECT_EQ(lab.ros2().valve_map(i), static_cast<std::uint32_t>(kLabByte[i]));
  // The shipped file says the same as the defaults.
  pb::EdgeConfig file;
  ASSERT_TRUE(edge::ReadEdgeConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt", &file).ok());
  EXPECT_EQ(file.SerializeAsString(), lab.SerializeAsString());

  const std::vector<std::pair<std::string, std::string>> bad = {
      {"ros2 { pose_topic: \"vrpn/pose\" }", "ros2.pose_topic 'vrpn/pose': expected an absolute ROS 2 topic name"},
      {"ros2 { valve_topic: \"/a//b\" }", "ros2.valve_topic '/a//b'"},
      {"ros2 { frame { floor_x: PLUS_X floor_y: PLUS_Z up: PLUS_Y } }", "expected three of the capture's axes with floor_x x floor_y = up"},
      {"ros2 { valve_map: [1, 2, 3] }", "ros2.valve_map has 3 entries: expected 8"},
      {"ros2 { valve_map: [1, 2, 3, 4, 5, 6, 7, 7] }", "ros2.valve_map[7] = 7"},
      {"ros2 { valve_map: [0, 2, 3, 4, 5, 6, 7, 8] }", "not the air bearing's (0)"},
      {"ros2 { valve_bytes: 8 }", "ros2.valve_bytes 8: expected 9..64"},
      {"ros2 { air_bearing_byte: 9 }", "ros2.air_bearing_byte 9: expected < valve_bytes (9)"},
  };
  for (const auto& [text, expected] : bad) {
    const Status s = Resolved(text);
    EXPECT_FALSE(s.ok()) << text;
    EXPECT_NE(s.message().find(expected), std::string::npos) << text << " -> " << s.message();
  }
  const std::string dir = TempDir("edge_config");
  pb::EdgeConfig c;
  const Status not_text = edge::ReadEdgeConfig(WriteText(dir, "bad.pbtxt", "ros2 { pose_topic: 5 "), &c);
  EXPECT_NE(not_text.message().find("bad.pbtxt: not a text-format EdgeConfig"), std::string::npos) << not_text.message();
}

// Motive's Y-up frame, written out by hand: floor x = X, floor y = -Z, yaw about +Y.
TEST(EdgeConfig, APoseInMotivesYUpFrameIsReadOnTheFloor) {
  const pb::MocapFrame frame = edge::LabEdgeConfig().ros2().frame();
  for (double theta : {0.0, 0.4, -2.0, 3.1}) {
    geometry_msgs_msg_dds__PoseStamped_ m{};
    m.header.stamp.sec = 12;
    m.header.stamp.nanosec = 250000000;
    m.pose.position = {1.5, 0.3, 0.7};  // X, Y (height), Z
    m.pose.orientation = {0, std::sin(theta / 2), 0, std::cos(theta / 2)};
    const edge::FloorPose f = edge::FloorPoseFromRos(m, frame);
    EXPECT_DOUBLE_EQ(f.time_s, 12.25);
    EXPECT_NEAR(f.x, 1.5, 1e-12);
    EXPECT_NEAR(f.y, -0.7, 1e-12);
    EXPECT_NEAR(WrapAngle(f.theta - theta), 0, 1e-12) << theta;
    // And back, for any frame: the pose the capture would send reads as the same floor pose.
    for (const auto& [x, y, up] : {std::tuple{pb::PLUS_X, pb::MINUS_Z, pb::PLUS_Y},
                                   std::tuple{pb::PLUS_X, pb::PLUS_Y, pb::PLUS_Z},
                                   std::tuple{pb::MINUS_Y, pb::PLUS_X, pb::PLUS_Z}}) {
      pb::MocapFrame other;
      other.set_floor_x(x);
      other.set_floor_y(y);
      other.set_up(up);
      const std::string id = "mocap";
      const edge::FloorPose back = edge::FloorPoseFromRos(edge::RosPoseFromFloor({3.5, -0.4, 0.9, theta}, other, id), other);
      EXPECT_NEAR(back.time_s, 3.5, 1e-9);
      EXPECT_NEAR(back.x, -0.4, 1e-12);
      EXPECT_NEAR(back.y, 0.9, 1e-12);
      EXPECT_NEAR(WrapAngle(back.theta - theta), 0, 1e-12);
    }
  }
}

TEST(EdgeConfig, ValveBytesFollowTheLabsMap) {
  const pb::Ros2Topics lab = edge::LabEdgeConfig().ros2();
  for (int i = 0; i < 8; ++i) {
    std::vector<std::uint8_t> bytes;
    edge::ValveBytes(static_cast<std::uint8_t>(1u << i), true, lab, &bytes);
    ASSERT_EQ(bytes.size(), 9u);
    for (int b = 0; b < 9; ++b) EXPECT_EQ(bytes[b], b == 0 || b == kLabByte[i] ? 1 : 0) << "nozzle " << i << " byte " << b;
    std::uint8_t open = 0;
    bool air = false;
    ASSERT_TRUE(edge::OpenFromValveBytes(bytes.data(), 9, lab, &open, &air).ok());
    EXPECT_EQ(open, 1u << i);
    EXPECT_TRUE(air);
  }
  std::uint8_t open = 0;
  bool air = false;
  const std::uint8_t short_message[3] = {1, 0, 0};
  EXPECT_EQ(edge::OpenFromValveBytes(short_message, 3, lab, &open, &air).message(),
            "valve message of 3 bytes: expected 9");
  const std::uint8_t two[9] = {1, 0, 2, 0, 0, 0, 0, 0, 0};
  EXPECT_EQ(edge::OpenFromValveBytes(two, 9, lab, &open, &air).message(),
            "valve message byte 2 is 2: expected 0 (closed) or 1 (open)");
}

// Raw readers of the lab's valve topic and zerog_valves: what a valve board and a logger would see.
struct ValveTaps {
  ValveTaps(const edge::Participant& participant, const pb::Ros2Topics& ros2)
      : ros_topic(participant, edge::TopicKind::kRosValves, ros2.valve_topic(), true),
        zerog_topic(participant, edge::TopicKind::kValves),
        odometry_topic(participant, edge::TopicKind::kRosState, ros2.state_topic(), true),
        ros_reader(edge::CreateReader(participant, ros_topic)),
        zerog_reader(edge::CreateReader(participant, zerog_topic)),
        odometry_reader(edge::CreateReader(participant, odometry_topic)) {}
  void Take() {
    edge::TakeAll<std_msgs_msg_dds__ByteMultiArray_>(
        ros_reader.get(), [&](const std_msgs_msg_dds__ByteMultiArray_& m, const dds_sample_info_t&) {
          ros.emplace_back(m.data._buffer, m.data._buffer + m.data._length);
        });
    edge::TakeAll<zerog_dds_Valves>(zerog_reader.get(), [&](const zerog_dds_Valves& v, const dds_sample_info_t&) {
      if (v.computed_through_s < 0) return;  // the lockstep "ready", which has no twin
      std::uint8_t bits = 0;
      for (int i = 0; i < 8; ++i) bits |= (v.open[i] ? 1 : 0) << i;
      zerog.push_back(bits);
    });
    edge::TakeAll<nav_msgs_msg_dds__Odometry_>(
        odometry_reader.get(), [&](const nav_msgs_msg_dds__Odometry_& o, const dds_sample_info_t&) {
          odometry.push_back({o.pose.pose.position.x, o.pose.pose.position.y,
                              2 * std::atan2(o.pose.pose.orientation.z, o.pose.pose.orientation.w)});
        });
  }
  edge::Topic ros_topic, zerog_topic, odometry_topic;
  edge::Entity ros_reader, zerog_reader, odometry_reader;
  std::vector<std::vector<std::uint8_t>> ros;
  std::vector<std::uint8_t> zerog;
  std::vector<std::array<double, 3>> odometry;
};

TEST(Ros2Edge, PoseStampedInValvesOutAsNineBytesInTheLabsOrder) {
  const std::uint32_t domain = 121;
  const std::string dir = TempDir("ros2_edge");
  const std::string config = std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt";
  const pb::EdgeConfig lab = edge::LabEdgeConfig();
  ChildProcess agent({ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--domain", std::to_string(domain), "--clock",
                      "sim", "--edge-config", config},
                     dir + "/edge.log");
  // The peer: its own participant, the PoseStamped of protos/ros2_messages.idl on rt/vrpn_mocap/RigidBody_005/pose.
  const edge::Participant peer(Domain(domain));
  ValveTaps taps(peer, lab.ros2());
  LockstepMocap mocap(peer, 0.3, -0.2, 0.1, 1e-3, 240, &lab.ros2());
  const auto push = Zerog("push " + WriteText(dir, "policy.pb", TestPolicy(3).SerializeAsString()) + " --domain " +
                          std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out;
  for (double t = 0.05; t <= 2.0 + 1e-9; t += 0.05) {
    mocap.RunUntil(t);
    taps.Take();
  }
  EXPECT_EQ(agent.Stop(), 0) << ReadText(dir + "/edge.log");
  for (int i = 0; i < 100 && taps.ros.size() < taps.zerog.size() + 1; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // the closing messages
    taps.Take();
  }
  EXPECT_NE(ReadText(dir + "/edge.log").find("rt/vrpn_mocap/RigidBody_005/pose"), std::string::npos);
  ASSERT_GT(taps.zerog.size(), 10u);
  ASSERT_EQ(taps.ros.size(), taps.zerog.size()) << "every zerog_valves message has its twin on the lab's topic";
  int opened = 0;
  for (std::size_t k = 0; k < taps.ros.size(); ++k) {
    const auto& bytes = taps.ros[k];
    ASSERT_EQ(bytes.size(), 9u) << k;
    const bool last = k + 1 == taps.ros.size();
    EXPECT_EQ(bytes[0], last ? 0 : 1) << "the air bearing, message " << k;
    for (int i = 0; i < 8; ++i) EXPECT_EQ(bytes[kLabByte[i]], (taps.zerog[k] >> i) & 1) << "message " << k << " nozzle " << i;
    opened += taps.zerog[k] != 0;
  }
  EXPECT_GT(opened, 5) << "the policy never fired: the byte order would be untested";
  EXPECT_EQ(mocap.master().ros_valve_mismatches(), 0u);
  // The state estimate on the lab's odometry topic: where the capture put the platform.
  ASSERT_FALSE(taps.odometry.empty());
  EXPECT_NEAR(taps.odometry.back()[0], 0.3, 1e-6);
  EXPECT_NEAR(taps.odometry.back()[1], -0.2, 1e-6);
  EXPECT_NEAR(taps.odometry.back()[2], 0.1, 1e-6);
}

// A goal on the goal topic: one outside the safe area is refused with the reason; one inside is flown, so that the
// agent's error (telemetry) is to the goal, not to the origin.
TEST(Ros2Edge, AGoalFromTheGoalTopicIsFlownAndOneOutsideTheSafeAreaRefused) {
  const std::uint32_t domain = 124;
  const std::string dir = TempDir("ros2_goal");
  const pb::EdgeConfig lab = edge::LabEdgeConfig();
  ChildProcess agent({ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--domain", std::to_string(domain), "--clock",
                      "sim", "--edge-config", std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt",
                      "--safe-area", "1.5,1.5"},
                     dir + "/edge.log");
  const edge::Participant peer(Domain(domain));
  const edge::Topic goal_topic(peer, edge::TopicKind::kRosGoal, lab.ros2().goal_topic(), true);
  const edge::Topic telemetry_topic(peer, edge::TopicKind::kTelemetry);
  const edge::Entity goal_writer = edge::CreateWriter(peer, goal_topic);
  const edge::Entity telemetry_reader = edge::CreateReader(peer, telemetry_topic);
  LockstepMocap mocap(peer, 0.6, -0.4, 0.3, 1e-3, 240, &lab.ros2());
  const auto push = Zerog("push " + WriteText(dir, "policy.pb", TestPolicy(4).SerializeAsString()) + " --domain " +
                          std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out;
  for (int i = 0; i < 500 && edge::MatchedReaders(goal_writer.get()) == 0; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  ASSERT_GT(edge::MatchedReaders(goal_writer.get()), 0u) << "the agent's goal reader never matched";
  const geometry_msgs_msg_dds__Pose2D_ outside{4.0, 0.0, 0.0}, inside{0.6, -0.4, 0.3};
  ASSERT_GE(dds_write(goal_writer.get(), &outside), 0);
  mocap.RunUntil(0.5);
  ASSERT_GE(dds_write(goal_writer.get(), &inside), 0);
  double error_m = -1, error_deg = -1;
  for (double t = 0.6; t <= 2.0 + 1e-9; t += 0.1) {
    mocap.RunUntil(t);
    edge::TakeAll<zerog_dds_Telemetry>(telemetry_reader.get(), [&](const zerog_dds_Telemetry& tm, const dds_sample_info_t&) {
      error_m = tm.position_error_m;
      error_deg = tm.attitude_error_deg;
    });
  }
  EXPECT_EQ(agent.Stop(), 0);
  const std::string log = ReadText(dir + "/edge.log");
  EXPECT_NE(log.find("goal (4, 0, 0) refused: outside the safe area |x| <= 1.5 m, |y| <= 1.5 m"), std::string::npos) << log;
  EXPECT_NE(log.find("goal (0.6, -0.4, 0.3) from rt/spacer_floating_platform/goal"), std::string::npos) << log;
  // The platform sits where the capture says, which is the accepted goal: no error left (it was 0.72 m, 17 deg).
  EXPECT_GE(error_m, 0);
  EXPECT_LT(error_m, 1e-6);
  EXPECT_LT(error_deg, 1e-4);
}

// On the wall clock, with poses written by hand as vrpn_mocap sends them (Y-up, epoch stamps, 100 Hz): while the
// stamps advance the agent flies; when they freeze, though messages keep coming, the pose is stale and every valve
// closes.
TEST(Ros2Edge, PosesWhoseStampStopsAdvancingAreStale) {
  const std::uint32_t domain = 125;
  const std::string dir = TempDir("ros2_stale");
  const pb::EdgeConfig lab = edge::LabEdgeConfig();
  ChildProcess agent({ZEROG_EDGE_BIN, "--config", PaperConfigPath(), "--domain", std::to_string(domain),
                      "--edge-config", std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/lab-ros2.pbtxt"},
                     dir + "/edge.log");
  const auto push = Zerog("push " + WriteText(dir, "policy.pb", TestPolicy(5).SerializeAsString()) + " --domain " +
                          std::to_string(domain) + " --timeout 30");
  ASSERT_EQ(push.code, 0) << push.out;
  const edge::Participant peer(Domain(domain));
  const edge::Topic pose_topic(peer, edge::TopicKind::kRosPose, lab.ros2().pose_topic(), false);
  const edge::Topic telemetry_topic(peer, edge::TopicKind::kTelemetry);
  const edge::Entity writer = edge::CreateWriter(peer, pose_topic);
  const edge::Entity telemetry_reader = edge::CreateReader(peer, telemetry_topic);
  std::vector<std::string> before, after;
  double stamp = 1.7e9;  // seconds since the epoch, as ROS time
  const auto feed = [&](double seconds, bool advance, std::vector<std::string>* safety) {
    const auto start = std::chrono::steady_clock::now();
    for (int k = 0; std::chrono::steady_clock::now() - start < std::chrono::duration<double>(seconds); ++k) {
      if (advance) stamp += 0.01;
      geometry_msgs_msg_dds__PoseStamped_ m{};
      m.header.stamp.sec = static_cast<std::int32_t>(stamp);
      m.header.stamp.nanosec = static_cast<std::uint32_t>((stamp - std::floor(stamp)) * 1e9);
      m.header.frame_id = const_cast<char*>("world");
      m.pose.position = {0.3, 0.0, 0.2};  // floor (0.3, -0.2)
      m.pose.orientation = {0, 0, 0, 1};
      dds_write(writer.get(), &m);
      edge::TakeAll<zerog_dds_Telemetry>(telemetry_reader.get(), [&](const zerog_dds_Telemetry& t, const dds_sample_info_t&) {
        safety->push_back(t.safety);
      });
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  };
  feed(3.0, true, &before);
  feed(1.5, false, &after);
  EXPECT_EQ(agent.Stop(), 0);
  const std::string log = ReadText(dir + "/edge.log");
  EXPECT_NE(std::find(before.begin(), before.end(), "ok"), before.end()) << log;
  ASSERT_FALSE(after.empty()) << log;
  EXPECT_EQ(after.back(), "stale pose") << log;
}

}  // namespace
}  // namespace zerog::testing
