// The lab's ROS 2 stack as the edge agent and the platform simulator meet it (protos/edge_config.proto): the edge
// config with the lab's defaults, ROS topic names on DDS, the motion capture's frame, and the valve bytes.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/status.h"
#include "edge_config.pb.h"
#include "ros2_messages.h"

namespace zerog::edge {

// The Zero-G Lab's names: every field of protos/edge_config.proto at its default.
pb::EdgeConfig LabEdgeConfig();
// Fills every unset field of *config with the lab's default, then checks it: topic names ("/a/b"), the frame
// (right-handed), the valve map (8 distinct bytes inside the message, none the air bearing's).
Status ResolveEdgeConfig(pb::EdgeConfig* config);
// Reads a protobuf-text EdgeConfig and resolves it; the error names the file and the field.
Status ReadEdgeConfig(const std::string& path, pb::EdgeConfig* config);

// A time in seconds as ROS 2's builtin_interfaces/Time (nanoseconds rounded, at most 999999999).
builtin_interfaces_msg_dds__Time_ RosTime(double seconds);

// A pose on the floor: platform time (s), position (m), heading (rad).
struct FloorPose {
  double time_s = 0, x = 0, y = 0, theta = 0;
};
// A vrpn_mocap PoseStamped read in the floor frame: its header stamp, its position along floor_x and floor_y, and
// the heading of the body's floor_x axis about `up`.
FloorPose FloorPoseFromRos(const geometry_msgs_msg_dds__PoseStamped_& pose, const pb::MocapFrame& frame);
// The PoseStamped the motion capture would publish for a floor pose (the inverse of FloorPoseFromRos); the frame_id
// points into `frame_id`, which must outlive the message.
geometry_msgs_msg_dds__PoseStamped_ RosPoseFromFloor(const FloorPose& pose, const pb::MocapFrame& frame,
                                                      const std::string& frame_id);

// The valve message's bytes for nozzle mask `open` (bit i = zerog nozzle i) and the air bearing, into *bytes
// (resized to valve_bytes: a buffer kept from call to call does not allocate again; the control thread calls it).
void ValveBytes(std::uint8_t open, bool air_bearing, const pb::Ros2Topics& topics, std::vector<std::uint8_t>* bytes);
// The nozzle mask of a valve message; the error names a message of the wrong length or a byte other than 0 or 1.
Status OpenFromValveBytes(const std::uint8_t* bytes, std::uint32_t size, const pb::Ros2Topics& topics,
                          std::uint8_t* open, bool* air_bearing);

}  // namespace zerog::edge
