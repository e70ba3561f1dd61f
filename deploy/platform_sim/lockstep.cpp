#include "deploy/platform_sim/lockstep.h"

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

LockstepMaster::LockstepMaster(const Participant& participant, double silence_s)
    : silence_s_(silence_s),
      pose_topic_(participant, TopicKind::kPose),
      clock_topic_(participant, TopicKind::kClock),
      valves_topic_(participant, TopicKind::kValves),
      pose_writer_(CreateWriter(participant, pose_topic_)),
      clock_writer_(CreateWriter(participant, clock_topic_)),
      valves_reader_(CreateReader(participant, valves_topic_)),
      waiter_(participant, {valves_reader_.get()}) {}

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
    commands_.push_back(c);
    through_s_ = std::max(through_s_, v.computed_through_s);
  });
  return n > 0;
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
  const zerog_dds_Pose p = PoseMessage(t_s, x, y, theta, ++pose_seq_);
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
