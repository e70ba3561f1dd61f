#include "deploy/platform_sim/lockstep.h"

#include "deploy/edge/ros2.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>

namespace zerog::platform_sim {

// The flight software's DDS wrappers: the simulator is its peer on the same topics.
using edge::Check;
using edge::CreateReader;
using edge::CreateWriter;
using edge::MatchedReaders;
using edge::Participant;
using edge::TakeAll;
using edge::TopicKind;
namespace {

using Wall = std::chrono::steady_clock;

// The agent's times are its clock's nanoseconds: allow for their rounding.
constexpr double kTimeTolerance_s = 1e-7;

std::string Seconds(double s) {
  char text[32];
  std::snprintf(text, sizeof text, "%.6g s", s);
  return text;
}

}  // namespace

namespace {

// Lockstep counts every pose: on the ROS 2 topic they go out reliably, whatever the edge config says.
edge::Topic PoseTopic(const Participant& participant, const pb::Ros2Topics* ros2) {
  return ros2 ? edge::Topic(participant, TopicKind::kRosPose, ros2->pose_topic(), true)
              : edge::Topic(participant, TopicKind::kPose);
}

}  // namespace

LockstepMaster::LockstepMaster(const Participant& participant, double silence_s, const pb::Ros2Topics* ros2)
    : silence_s_(silence_s),
      ros2_(ros2),
      pose_topic_(PoseTopic(participant, ros2)),
      clock_topic_(participant, TopicKind::kClock),
      valves_topic_(participant, TopicKind::kValves),
      pose_writer_(CreateWriter(participant, pose_topic_)),
      clock_writer_(CreateWriter(participant, clock_topic_)),
      valves_reader_(CreateReader(participant, valves_topic_)),
      waiter_(participant, {valves_reader_.get()}) {
  if (ros2_) {
    ros_valves_topic_.emplace(participant, TopicKind::kRosValves, ros2_->valve_topic(),
                              ros2_->valve_reliability() != pb::BEST_EFFORT);
    ros_valves_reader_ = CreateReader(participant, *ros_valves_topic_);
    waiter_ = edge::DataWaiter(participant, {valves_reader_.get(), ros_valves_reader_.get()});
  }
}

bool LockstepMaster::TakeValves() {
  const int n = TakeAll<zerog_dds_Valves>(valves_reader_.get(), [&](const zerog_dds_Valves& v, const dds_sample_info_t&) {
    if (v.computed_through_s < 0) {
      agent_ready_ = true;
      return;
    }
    ValveCommand c;
    c.from_s = v.commanded_for_s;
    for (int i = 0; i < 8; ++i) c.open |= (v.open[i] ? 1 : 0) << i;
    c.safe_stop = v.safe_stop;
    if (ros2_) {
      unpaired_.emplace_back(c, v.computed_through_s);
    } else {
      commands_.push_back(c);
      through_s_ = std::max(through_s_, v.computed_through_s);
    }
  });
  if (!ros2_) return n > 0;
  const int m = TakeAll<std_msgs_msg_dds__ByteMultiArray_>(
      ros_valves_reader_.get(), [&](const std_msgs_msg_dds__ByteMultiArray_& msg, const dds_sample_info_t&) {
        std::uint8_t open = 0;
        bool air_bearing = false;
        const bool valid = edge::OpenFromValveBytes(msg.data._buffer, msg.data._length, *ros2_, &open, &air_bearing).ok();
        ros_bits_.emplace_back(open, valid);
      });
  while (!unpaired_.empty() && !ros_bits_.empty()) {
    auto [command, through] = unpaired_.front();
    const auto [bits, valid] = ros_bits_.front();
    unpaired_.pop_front();
    ros_bits_.pop_front();
    ++ros_valve_messages_;
    if (!valid || bits != command.open) ++ros_valve_mismatches_;
    command.open = bits;  // the platform's valves obey the lab's topic
    commands_.push_back(command);
    through_s_ = std::max(through_s_, through);
  }
  return n + m > 0;
}

bool LockstepMaster::WaitForAgent(const std::function<bool()>& stop) {
  const auto deadline = Wall::now() + std::chrono::duration<double>(silence_s_);
  while (!stop()) {
    TakeValves();
    // The agent says ready once its readers have matched; these writers must have matched it as well, or the
    // first pose could go out before the agent is known to them.
    if (agent_ready_ && MatchedReaders(pose_writer_.get()) > 0 && MatchedReaders(clock_writer_.get()) > 0) {
      commands_.clear();
      return true;
    }
    if (Wall::now() > deadline)
      throw LockstepError("lockstep: no zerog-edge --clock sim agent answered within " + Seconds(silence_s_) +
                          " (is one running on this domain, with --clock sim?)");
    waiter_.WaitUntil(dds_time() + DDS_MSECS(50));
  }
  return false;
}

zerog_dds_Pose PoseMessage(double t_s, double x, double y, double theta, std::uint64_t seq) {
  zerog_dds_Pose p{};
  p.timestamp_s = t_s;
  p.x = x;
  p.y = y;
  p.theta = theta;
  p.seq = seq;
  return p;
}

void LockstepMaster::PublishPose(double t_s, double x, double y, double theta) {
  ++pose_seq_;
  if (ros2_) {
    const auto m = edge::RosPoseFromFloor({t_s, x, y, theta}, ros2_->frame(), pose_frame_id_);
    Check(dds_write(pose_writer_.get(), &m), "DDS write " + pose_topic_.name);
    return;
  }
  const zerog_dds_Pose p = PoseMessage(t_s, x, y, theta, pose_seq_);
  Check(dds_write(pose_writer_.get(), &p), "DDS write pose");
}

bool LockstepMaster::Advance(double time_s, double until_s, const std::function<bool()>& stop) {
  if (!(until_s >= time_s) || !std::isfinite(until_s))
    throw LockstepError("lockstep: clock until " + Seconds(until_s) + " before its time " + Seconds(time_s));
  zerog_dds_Clock c{};
  c.time_s = time_s;
  c.until_s = until_s;
  c.pose_seq = pose_seq_;
  Check(dds_write(clock_writer_.get(), &c), "DDS write clock");
  auto deadline = Wall::now() + std::chrono::duration<double>(silence_s_);
  while (through_s_ < until_s - kTimeTolerance_s) {
    if (stop()) return false;
    if (TakeValves()) {
      deadline = Wall::now() + std::chrono::duration<double>(silence_s_);
      continue;
    }
    if (Wall::now() > deadline)
      throw LockstepError("lockstep: the agent did not answer the clock at " + Seconds(time_s) + " (until " +
                          Seconds(until_s) + ") within " + Seconds(silence_s_) + "; it last ran through " +
                          Seconds(through_s_));
    waiter_.WaitUntil(dds_time() + DDS_MSECS(50));
  }
  return true;
}

}  // namespace zerog::platform_sim
