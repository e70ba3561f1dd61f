// The time master's side of lockstep simulated time (zerog-platform-sim --lockstep, and tests playing the motion
// capture): it owns the platform clock, and the agent (zerog-edge --clock sim) runs on it.
//
//   out  zerog_pose    (Pose)    the poses, with their seq
//   out  zerog_clock   (Clock)   after the poses up to its pose_seq: "time is now time_s; run up to until_s"
//   in   zerog_valves  (Valves)  every command with the step it holds from (commanded_for_s), and the
//                                acknowledgement computed_through_s >= until_s that lets the master go on
//
// One round trip per Clock: nothing is published until the agent has answered, so the agent's commands do not
// depend on how either process is scheduled.
//
// On the lab's ROS 2 topics (ros2 given): the poses go out as PoseStamped on its pose topic, and each command's bits
// are those of the agent's ByteMultiArray twin on its valve topic, paired in order with the zerog_valves message
// that carries the timing and the acknowledgement. A command counts as received once both have come.
#pragma once

#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>

#include "deploy/edge/dds.h"
#include "edge_config.pb.h"

namespace zerog::platform_sim {

// A zerog_pose message: the pose measured at platform time t_s, numbered seq (from 1).
zerog_dds_Pose PoseMessage(double t_s, double x, double y, double theta, std::uint64_t seq);

class LockstepError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A valve command as the master receives it: the bits (nozzle i = bit i) hold from from_s on.
struct ValveCommand {
  double from_s = 0;
  std::uint8_t open = 0;
  bool safe_stop = false;
};

class LockstepMaster {
 public:
  // silence_s: how long (wall clock) the agent may be silent before the master gives up with LockstepError.
  LockstepMaster(const edge::Participant& participant, double silence_s = 30, const pb::Ros2Topics* ros2 = nullptr);
  // Waits until a --clock sim agent says it is ready and this master's pose and clock writers reach it.
  // False when `stop` returned true first; LockstepError after silence_s.
  bool WaitForAgent(const std::function<bool()>& stop);
  // Publishes a pose measured at platform time t_s (seq numbers count up from 1).
  void PublishPose(double t_s, double x, double y, double theta);
  std::uint64_t pose_seq() const { return pose_seq_; }
  // Tells the agent the time is time_s and that it may run up to until_s, then waits for its acknowledgement;
  // the commands it sent meanwhile are appended to commands(). False when `stop` returned true first.
  bool Advance(double time_s, double until_s, const std::function<bool()>& stop);
  // The commands received and not yet consumed, in the order sent.
  std::deque<ValveCommand>& commands() { return commands_; }
  // On the ROS 2 topics: the valve messages paired, and those whose bits differed from their zerog_valves twin or
  // that were not a valid valve message (both should stay 0).
  std::uint64_t ros_valve_messages() const { return ros_valve_messages_; }
  std::uint64_t ros_valve_mismatches() const { return ros_valve_mismatches_; }

 private:
  // Takes the valves messages there are; true when one arrived.
  bool TakeValves();

  double silence_s_;
  const pb::Ros2Topics* ros2_;
  edge::Topic pose_topic_, clock_topic_, valves_topic_;
  std::optional<edge::Topic> ros_valves_topic_;
  edge::Entity pose_writer_, clock_writer_, valves_reader_, ros_valves_reader_;
  edge::DataWaiter waiter_;
  std::string pose_frame_id_ = "mocap";
  // ROS 2: zerog_valves commands waiting for their twin (with the time they acknowledge), and twins waiting.
  std::deque<std::pair<ValveCommand, double>> unpaired_;
  std::deque<std::pair<std::uint8_t, bool>> ros_bits_;  // bits, valid
  std::uint64_t ros_valve_messages_ = 0, ros_valve_mismatches_ = 0;
  std::uint64_t pose_seq_ = 0;
  bool agent_ready_ = false;
  double through_s_ = -1;
  std::deque<ValveCommand> commands_;
};

}  // namespace zerog::platform_sim
