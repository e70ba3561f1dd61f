#include "deploy/platform_sim/platform_simulator.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <optional>
#include <thread>

#include "common/platform.h"
#include "deploy/edge/ros2.h"
#include "deploy/platform_sim/lockstep.h"

namespace zerog::platform_sim {

// The flight software's DDS wrappers: the simulator is its peer on the same topics.
using edge::Check;
using edge::CreateReader;
using edge::CreateWriter;
using edge::Entity;
using edge::Participant;
using edge::TakeAll;
using edge::Topic;
using edge::TopicKind;

EpisodeResult PlatformSimulator::Run(const std::function<bool()>& stop) {
  using Clock = std::chrono::steady_clock;
  const pb::ExperimentConfig& config = options_.config;
  const EpisodeConditions& cond = options_.conditions;
  const Participant participant(options_.dds);
  const pb::Ros2Topics* ros2 = options_.ros2 ? &options_.ros2->ros2() : nullptr;
  const std::string pose_frame_id = "mocap";
  std::optional<LockstepMaster> master;
  std::optional<Topic> pose_topic, valves_topic;  // the wall clock's; the master has its own
  Entity pose_writer, valves_reader;
  if (options_.lockstep) {
    master.emplace(participant, options_.agent_silence_s, ros2);
    if (!master->WaitForAgent(stop)) return EpisodeResult{};
  } else if (ros2) {
    pose_topic.emplace(participant, TopicKind::kRosPose, ros2->pose_topic(), ros2->pose_reliability() == pb::RELIABLE);
    valves_topic.emplace(participant, TopicKind::kRosValves, ros2->valve_topic(),
                         ros2->valve_reliability() != pb::BEST_EFFORT);
    pose_writer = CreateWriter(participant, *pose_topic);
    valves_reader = CreateReader(participant, *valves_topic);
  } else {
    pose_topic.emplace(participant, TopicKind::kPose);
    valves_topic.emplace(participant, TopicKind::kValves);
    pose_writer = CreateWriter(participant, *pose_topic);
    valves_reader = CreateReader(participant, *valves_topic);
  }

  PlatformSim sim(config, cond.truth);
  sim.Reset(cond.initial);
  const double h = sim.modulation_period_s();
  const double duration = options_.duration_s > 0 ? options_.duration_s : cond.time_limit_s;
  const long total_steps = std::lround(duration / h);
  const long steps_per_control = std::lround(config.control_period_s() / h);
  const double pose_period = 1.0 / options_.pose_rate_hz;
  PoseNoise noisy(cond, options_.seed);

  EpisodeResult result;
  StepRecord step;
  step.state = sim.state();
  step.nozzle_open.setZero();
  std::size_t next_push = 0;
  std::uint8_t valves = 0;
  std::uint64_t seq = 0;
  double next_pose_s = 0;
  const auto wall_step = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(h / options_.speed));
  const Clock::time_point start = Clock::now();
  // The first step of the next pose: poses go out on the step grid, at the first step at or after their time.
  const auto pose_step = [&](double pose_s) { return std::max(0L, static_cast<long>(std::ceil((pose_s - 1e-12) / h))); };
  long granted_step = -1;  // lockstep: the agent has run through this step
  long k = 0;
  for (; k < total_steps && !stop(); ++k) {
    const double t = k * h;
    if (!master) {
      // Time runs on the wall clock: wait for this step's moment (or run late steps at once, catching up).
      std::this_thread::sleep_until(start + k * wall_step);
      if (ros2) {
        TakeAll<std_msgs_msg_dds__ByteMultiArray_>(
            valves_reader.get(), [&](const std_msgs_msg_dds__ByteMultiArray_& m, const dds_sample_info_t&) {
              std::uint8_t open = 0;
              bool air_bearing = false;
              ++ros2_valves_.messages;
              if (edge::OpenFromValveBytes(m.data._buffer, m.data._length, *ros2, &open, &air_bearing).ok())
                valves = open;
              else
                ++ros2_valves_.mismatches;
            });
      } else {
        TakeAll<zerog_dds_Valves>(valves_reader.get(), [&](const zerog_dds_Valves& v, const dds_sample_info_t&) {
          valves = 0;
          for (int i = 0; i < kNozzleCount; ++i) valves |= (v.open[i] ? 1 : 0) << i;
        });
      }
    }
    while (next_push < cond.pushes.size() && cond.pushes[next_push].time_s <= t) {
      sim.Kick(cond.pushes[next_push].dv_mps, cond.pushes[next_push].dw_radps);
      step.pushed = true;
      ++next_push;
    }
    if (t + 1e-12 >= next_pose_s) {
      const State& s = sim.state();
      const Eigen::Vector3d measured = noisy(s[kX], s[kY], s[kTheta]);
      const double x = measured[0], y = measured[1], theta = WrapAngle(measured[2]);
      if (master) {
        master->PublishPose(t, x, y, theta);
      } else if (ros2) {
        const auto m = edge::RosPoseFromFloor({t, x, y, theta}, ros2->frame(), pose_frame_id);
        Check(dds_write(pose_writer.get(), &m), "DDS write " + pose_topic->name);
      } else {
        const zerog_dds_Pose p = PoseMessage(t, x, y, theta, ++seq);
        Check(dds_write(pose_writer.get(), &p), "DDS write pose");
      }
      next_pose_s += pose_period;
    }
    if (master) {
      if (k > granted_step) {
        // The agent cannot change its mind before the next pose: let it run up to the step before that one.
        const long until = options_.clock_every_step ? k : std::min(pose_step(next_pose_s) - 1, total_steps - 1);
        if (!master->Advance(t, std::max(until, k) * h, stop)) break;
        granted_step = std::max(until, k);
      }
      auto& commands = master->commands();
      while (!commands.empty() && commands.front().from_s <= t + h / 2) {
        valves = commands.front().open;
        commands.pop_front();
      }
    }
    sim.StepValves(valves);
    for (int i = 0; i < kNozzleCount; ++i) step.nozzle_open[i] += ((valves >> i) & 1) / double(steps_per_control);
    if ((k + 1) % steps_per_control == 0) {
      result.steps.push_back(step);
      step = StepRecord{};
      step.time_s = (k + 1) * h;
      step.state = sim.state();
      step.nozzle_open.setZero();
    }
  }
  if (master) ros2_valves_ = {master->ros_valve_messages(), master->ros_valve_mismatches()};
  result.duration_s = k * h;
  result.final_state = sim.state();
  result.final_position_error_m = result.final_state.head<2>().norm();
  result.final_attitude_error_deg = RadToDeg(std::abs(result.final_state[kTheta]));
  result.nozzle_seconds = sim.nozzle_seconds();
  result.step_count = static_cast<int>(result.steps.size());
  result.success = IsStabilized(result.final_state, config.success());
  return result;
}

}  // namespace zerog::platform_sim
