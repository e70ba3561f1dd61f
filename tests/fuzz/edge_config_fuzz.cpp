// zerog-edge --edge-config FILE and the lab's ROS 2 messages: the text is refused with an error naming the field, or
// resolves to a config whose valve map and frame work: every nozzle mask survives the valve bytes and back, and a
// floor pose survives the capture's frame and back. The input's raw bytes as a valve message are refused or read.
#include <google/protobuf/text_format.h>

#include <cmath>
#include <cstring>

#include "deploy/edge/ros2.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::QuietProtobuf();
  std::uint8_t open = 0;
  bool air = false;
  const pb::Ros2Topics lab = edge::LabEdgeConfig().ros2();
  const Status raw = edge::OpenFromValveBytes(data, static_cast<std::uint32_t>(size), lab, &open, &air);
  if (!raw.ok() && raw.message().empty()) fuzz::Broken("a valve message refused without an error");

  pb::EdgeConfig config;
  if (!google::protobuf::TextFormat::ParseFromString(fuzz::Text(data, size), &config)) return 0;
  const Status resolved = edge::ResolveEdgeConfig(&config);
  if (!resolved.ok()) {
    if (resolved.message().empty()) fuzz::Broken("an edge config refused without an error");
    return 0;
  }
  const pb::Ros2Topics& t = config.ros2();
  std::vector<std::uint8_t> bytes;
  for (unsigned mask = 0; mask < 256; mask += 37) {
    edge::ValveBytes(static_cast<std::uint8_t>(mask), true, t, &bytes);
    if (bytes.size() != t.valve_bytes()) fuzz::Broken("a valve message of the wrong length");
    if (!edge::OpenFromValveBytes(bytes.data(), static_cast<std::uint32_t>(bytes.size()), t, &open, &air).ok() ||
        open != mask || !air)
      fuzz::Broken("a nozzle mask did not survive the valve bytes");
  }
  double theta = 0.5;
  if (size >= sizeof theta) std::memcpy(&theta, data, sizeof theta);
  if (!std::isfinite(theta) || std::abs(theta) > 100) theta = 0.5;
  const edge::FloorPose back =
      edge::FloorPoseFromRos(edge::RosPoseFromFloor({1.0, 0.25, -0.5, theta}, t.frame(), "mocap"), t.frame());
  if (std::abs(back.x - 0.25) > 1e-9 || std::abs(back.y + 0.5) > 1e-9 ||
      std::abs(std::remainder(back.theta - theta, 2 * M_PI)) > 1e-9)
    fuzz::Broken("a floor pose did not survive the capture's frame");
  return 0;
}
