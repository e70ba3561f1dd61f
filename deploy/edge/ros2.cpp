#include "deploy/edge/ros2.h"

#include <google/protobuf/text_format.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <set>

#include "common/files.h"

namespace zerog::edge {
namespace {

constexpr std::uint32_t kLabValveBytes = 9;
// zerog's nozzle i is the lab's byte kLabValveMap[i]: byte 0 is the air bearing, bytes 1..8 the valves in the
// lab's thruster order, which its own code reaches from the nozzles through [2, 5, 4, 7, 6, 1, 0, 3].
constexpr std::uint32_t kLabValveMap[8] = {3, 6, 5, 8, 7, 2, 1, 4};

Eigen::Vector3d AxisVector(pb::MocapAxis a) {
  switch (a) {
    case pb::PLUS_X: return Eigen::Vector3d::UnitX();
    case pb::MINUS_X: return -Eigen::Vector3d::UnitX();
    case pb::PLUS_Y: return Eigen::Vector3d::UnitY();
    case pb::MINUS_Y: return -Eigen::Vector3d::UnitY();
    case pb::PLUS_Z: return Eigen::Vector3d::UnitZ();
    case pb::MINUS_Z: return -Eigen::Vector3d::UnitZ();
    default: return Eigen::Vector3d::Zero();
  }
}

Status CheckRosTopic(const std::string& field, const std::string& name) {
  const bool chars_ok = std::all_of(name.begin(), name.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '/';
  });
  if (name.size() < 2 || name[0] != '/' || name.back() == '/' || name.find("//") != std::string::npos || !chars_ok ||
      std::isdigit(static_cast<unsigned char>(name[1])))
    return Status::Error(field + " '" + name + "': expected an absolute ROS 2 topic name such as /vrpn_mocap/RigidBody/pose "
                         "(letters, digits, _ and /; no empty or trailing part)");
  return Status::Ok();
}

}  // namespace

pb::EdgeConfig LabEdgeConfig() {
  pb::EdgeConfig config;
  const Status s = ResolveEdgeConfig(&config);
  (void)s;  // the lab's defaults are valid (EdgeConfig tests)
  return config;
}

Status ResolveEdgeConfig(pb::EdgeConfig* config) {
  pb::Ros2Topics& t = *config->mutable_ros2();
  const auto fill = [](std::string* field, const char* lab) {
    if (field->empty()) *field = lab;
  };
  fill(t.mutable_pose_topic(), "/vrpn_mocap/RigidBody_005/pose");
  fill(t.mutable_valve_topic(), "/spacer_floating_platform/valves/input");
  fill(t.mutable_goal_topic(), "/spacer_floating_platform/goal");
  fill(t.mutable_state_topic(), "/spacer_floating_platform/odometry");
  fill(t.mutable_state_frame_id(), "floor");
  fill(t.mutable_state_child_frame_id(), "platform");
  if (t.pose_reliability() == pb::RELIABILITY_DEFAULT) t.set_pose_reliability(pb::BEST_EFFORT);
  if (t.valve_reliability() == pb::RELIABILITY_DEFAULT) t.set_valve_reliability(pb::RELIABLE);
  pb::MocapFrame& f = *t.mutable_frame();
  if (f.floor_x() == pb::AXIS_DEFAULT) f.set_floor_x(pb::PLUS_X);
  if (f.floor_y() == pb::AXIS_DEFAULT) f.set_floor_y(pb::MINUS_Z);
  if (f.up() == pb::AXIS_DEFAULT) f.set_up(pb::PLUS_Y);
  if (t.valve_bytes() == 0) t.set_valve_bytes(kLabValveBytes);
  if (t.valve_map_size() == 0)
    for (std::uint32_t b : kLabValveMap) t.add_valve_map(b);

  for (const auto& [field, name] : {std::pair{"ros2.pose_topic", t.pose_topic()}, {"ros2.valve_topic", t.valve_topic()},
                                    {"ros2.goal_topic", t.goal_topic()}, {"ros2.state_topic", t.state_topic()}})
    if (Status s = CheckRosTopic(field, name); !s.ok()) return s;
  const Eigen::Vector3d x = AxisVector(f.floor_x()), y = AxisVector(f.floor_y()), up = AxisVector(f.up());
  if (x.isZero() || y.isZero() || up.isZero() || !x.cross(y).isApprox(up))
    return Status::Error("ros2.frame: floor_x " + pb::MocapAxis_Name(f.floor_x()) + ", floor_y " +
                         pb::MocapAxis_Name(f.floor_y()) + ", up " + pb::MocapAxis_Name(f.up()) +
                         ": expected three of the capture's axes with floor_x x floor_y = up (Motive's Y-up: PLUS_X, "
                         "MINUS_Z, PLUS_Y)");
  if (t.valve_bytes() < 9 || t.valve_bytes() > 64)
    return Status::Error("ros2.valve_bytes " + std::to_string(t.valve_bytes()) + ": expected 9..64");
  if (t.air_bearing_byte() >= t.valve_bytes())
    return Status::Error("ros2.air_bearing_byte " + std::to_string(t.air_bearing_byte()) + ": expected < valve_bytes (" +
                         std::to_string(t.valve_bytes()) + ")");
  if (t.valve_map_size() != 8)
    return Status::Error("ros2.valve_map has " + std::to_string(t.valve_map_size()) +
                         " entries: expected 8, the byte of each of zerog's nozzles 0..7");
  std::set<std::uint32_t> seen;
  for (int i = 0; i < 8; ++i) {
    const std::uint32_t b = t.valve_map(i);
    if (b >= t.valve_bytes() || b == t.air_bearing_byte() || !seen.insert(b).second)
      return Status::Error("ros2.valve_map[" + std::to_string(i) + "] = " + std::to_string(b) +
                           ": expected a byte below valve_bytes (" + std::to_string(t.valve_bytes()) +
                           "), not the air bearing's (" + std::to_string(t.air_bearing_byte()) +
                           ") and not another nozzle's");
  }
  return Status::Ok();
}

Status ReadEdgeConfig(const std::string& path, pb::EdgeConfig* config) {
  std::string text;
  if (const Status read = ReadFile(path, &text); !read.ok())
    return Status::Error(read.message() + " (expected a text-format EdgeConfig)");
  pb::EdgeConfig parsed;
  if (!google::protobuf::TextFormat::ParseFromString(text, &parsed))
    return Status::Error(path + ": not a text-format EdgeConfig (protos/edge_config.proto)");
  if (Status s = ResolveEdgeConfig(&parsed); !s.ok()) return Status::Error(path + ": " + s.message());
  *config = parsed;
  return Status::Ok();
}

builtin_interfaces_msg_dds__Time_ RosTime(double seconds) {
  const double sec = std::floor(seconds);
  builtin_interfaces_msg_dds__Time_ t{};
  t.sec = static_cast<std::int32_t>(sec);
  t.nanosec = std::min<std::uint32_t>(999999999u, static_cast<std::uint32_t>(std::lround((seconds - sec) * 1e9)));
  return t;
}

FloorPose FloorPoseFromRos(const geometry_msgs_msg_dds__PoseStamped_& m, const pb::MocapFrame& frame) {
  const Eigen::Vector3d ex = AxisVector(frame.floor_x()), ey = AxisVector(frame.floor_y());
  const Eigen::Vector3d p(m.pose.position.x, m.pose.position.y, m.pose.position.z);
  const Eigen::Quaterniond q(m.pose.orientation.w, m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z);
  const Eigen::Vector3d heading = q.normalized() * ex;
  FloorPose out;
  out.time_s = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec;
  out.x = p.dot(ex);
  out.y = p.dot(ey);
  out.theta = std::atan2(heading.dot(ey), heading.dot(ex));
  return out;
}

geometry_msgs_msg_dds__PoseStamped_ RosPoseFromFloor(const FloorPose& pose, const pb::MocapFrame& frame,
                                                      const std::string& frame_id) {
  const Eigen::Vector3d ex = AxisVector(frame.floor_x()), ey = AxisVector(frame.floor_y()), up = AxisVector(frame.up());
  geometry_msgs_msg_dds__PoseStamped_ m{};
  m.header.stamp = RosTime(pose.time_s);
  m.header.frame_id = const_cast<char*>(frame_id.c_str());
  const Eigen::Vector3d p = pose.x * ex + pose.y * ey;
  m.pose.position = {p.x(), p.y(), p.z()};
  const Eigen::Quaterniond q(Eigen::AngleAxisd(pose.theta, up));
  m.pose.orientation = {q.x(), q.y(), q.z(), q.w()};
  return m;
}

void ValveBytes(std::uint8_t open, bool air_bearing, const pb::Ros2Topics& t, std::vector<std::uint8_t>* bytes) {
  bytes->assign(t.valve_bytes(), 0);
  (*bytes)[t.air_bearing_byte()] = air_bearing ? 1 : 0;
  for (int i = 0; i < 8; ++i) (*bytes)[t.valve_map(i)] = (open >> i) & 1;
}

Status OpenFromValveBytes(const std::uint8_t* bytes, std::uint32_t size, const pb::Ros2Topics& t, std::uint8_t* open,
                          bool* air_bearing) {
  if (size != t.valve_bytes())
    return Status::Error("valve message of " + std::to_string(size) + " bytes: expected " +
                         std::to_string(t.valve_bytes()));
  for (std::uint32_t k = 0; k < size; ++k)
    if (bytes[k] > 1)
      return Status::Error("valve message byte " + std::to_string(k) + " is " + std::to_string(bytes[k]) +
                           ": expected 0 (closed) or 1 (open)");
  *air_bearing = bytes[t.air_bearing_byte()] == 1;
  *open = 0;
  for (int i = 0; i < 8; ++i) *open |= static_cast<std::uint8_t>(bytes[t.valve_map(i)] << i);
  return Status::Ok();
}

}  // namespace zerog::edge
