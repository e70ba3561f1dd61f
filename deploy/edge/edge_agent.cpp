#include "deploy/edge/edge_agent.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>

#include "common/episode.h"
#include "common/nozzle_monitor.h"
#include "common/sysid/excitation.h"
#include "common/policy.h"
#include "deploy/edge/control_law.h"
#include "deploy/edge/policy_message.h"
#include "deploy/edge/pose_filter.h"
#include "deploy/edge/ros2.h"

namespace zerog::edge {
namespace {

using Clock = std::chrono::steady_clock;
using TimePoint = Clock::time_point;
using PoseHandler = std::function<void(const zerog_dds_Pose&)>;

dds_time_t ToDdsTime(TimePoint t) {
  // dds_waitset_wait_until takes the wall clock; convert through the offset between the two clocks now.
  const auto steady_now = Clock::now();
  const dds_time_t wall_now = dds_time();
  return wall_now + std::chrono::duration_cast<std::chrono::nanoseconds>(t - steady_now).count();
}

// Where the poses come from: zerog_pose, or the lab's PoseStamped (read in the floor frame; numbered as they
// arrive, since vrpn_mocap has no sequence number; one whose stamp does not advance is dropped).
class PoseInput {
 public:
  PoseInput(const Participant& participant, const Topic& topic, const pb::Ros2Topics* ros2)
      : reader_(CreateReader(participant, topic)), ros2_(ros2) {}
  dds_entity_t reader() const { return reader_.get(); }
  void Take(const PoseHandler& on) {
    if (!ros2_) {
      TakeAll<zerog_dds_Pose>(reader_.get(), [&](const zerog_dds_Pose& p, const dds_sample_info_t&) { on(p); });
      return;
    }
    TakeAll<geometry_msgs_msg_dds__PoseStamped_>(
        reader_.get(), [&](const geometry_msgs_msg_dds__PoseStamped_& m, const dds_sample_info_t&) {
          const FloorPose f = FloorPoseFromRos(m, ros2_->frame());
          ++seq_;
          if (have_ && !(f.time_s > last_s_)) return;
          have_ = true;
          last_s_ = f.time_s;
          zerog_dds_Pose p{};
          p.timestamp_s = f.time_s;
          p.x = f.x;
          p.y = f.y;
          p.theta = f.theta;
          p.seq = seq_;
          on(p);
        });
  }

 private:
  Entity reader_;
  const pb::Ros2Topics* ros2_;
  std::uint64_t seq_ = 0;
  bool have_ = false;
  double last_s_ = 0;
};

// Where the control loop's time comes from, and how it waits for its next moment: one loop, two clocks.
class LoopClock {
 public:
  virtual ~LoopClock() = default;
  // Waits until `next_step` or a pose, passing each new pose to `on_pose`. False when nothing happened for a
  // while (the loop looks at its stop conditions and calls again).
  virtual bool Advance(TimePoint next_step, const PoseHandler& on_pose) = 0;
  virtual TimePoint Now() const = 0;
  virtual Clock::duration Period(double platform_s) const = 0;
  virtual double PlatformSeconds(TimePoint t) const = 0;
};

// --clock wall: the steady clock, `speed` platform seconds per second.
class WallClock : public LoopClock {
 public:
  WallClock(double speed, const Participant& participant, PoseInput& poses)
      : speed_(speed), origin_(Clock::now()), poses_(poses), waiter_(participant, {poses.reader()}) {}
  bool Advance(TimePoint next_step, const PoseHandler& on_pose) override {
    waiter_.WaitUntil(next_step > Clock::now() ? ToDdsTime(next_step) : 0);
    poses_.Take(on_pose);
    return true;
  }
  TimePoint Now() const override { return Clock::now(); }
  Clock::duration Period(double platform_s) const override {
    return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(platform_s / speed_));
  }
  double PlatformSeconds(TimePoint t) const override {
    return speed_ * std::chrono::duration<double>(t - origin_).count();
  }

 private:
  double speed_;
  TimePoint origin_;
  PoseInput& poses_;
  DataWaiter waiter_;
};

// --clock sim: platform time is what the master's Clock says (in nanoseconds, so that steps land exactly on
// it). Each Clock's poses arrive at its time_s; then every step up to until_s runs without waiting, and the
// loop's acknowledgement goes out before the next Clock is read.
class SimClock : public LoopClock {
 public:
  SimClock(const Participant& participant, PoseInput& poses, dds_entity_t clock_reader,
           std::function<void(TimePoint)> acknowledge, std::function<void()> ready)
      : poses_(poses),
        clock_reader_(clock_reader),
        pose_waiter_(participant, {poses.reader()}),
        clock_waiter_(participant, {clock_reader}),
        acknowledge_(std::move(acknowledge)),
        ready_(std::move(ready)) {}

  bool Advance(TimePoint next_step, const PoseHandler& on_pose) override {
    if (granted_ && now_ < until_) {
      now_ = std::clamp(next_step, now_, until_);
      return true;
    }
    if (granted_ && !acknowledged_) {
      acknowledge_(until_);
      acknowledged_ = true;
    }
    if (clocks_.empty()) {
      if (!granted_ && MatchedWriters(poses_.reader()) > 0 && MatchedWriters(clock_reader_) > 0) ready_();
      clock_waiter_.WaitUntil(dds_time() + DDS_MSECS(50));
      TakeAll<zerog_dds_Clock>(clock_reader_, [&](const zerog_dds_Clock& c, const dds_sample_info_t&) {
        if (Acceptable(c)) clocks_.push_back(c);
      });
      if (clocks_.empty()) return false;
    }
    const zerog_dds_Clock c = clocks_.front();
    clocks_.pop_front();
    now_ = FromSeconds(c.time_s);
    until_ = FromSeconds(c.until_s);
    granted_ = true;
    acknowledged_ = false;
    // The master published this clock's poses before it: they arrive now.
    const auto give_up = Clock::now() + std::chrono::seconds(10);
    for (;;) {
      poses_.Take([&](const zerog_dds_Pose& p) {
        seen_seq_ = std::max(seen_seq_, p.seq);
        on_pose(p);
      });
      if (seen_seq_ >= c.pose_seq) break;
      if (Clock::now() > give_up) {
        std::fprintf(stderr, "zerog-edge: clock: pose %llu, announced at %.6g s, has not arrived in 10 s; going on "
                     "without it\n", static_cast<unsigned long long>(c.pose_seq), c.time_s);
        seen_seq_ = c.pose_seq;
        break;
      }
      pose_waiter_.WaitUntil(dds_time() + DDS_MSECS(50));
    }
    return true;
  }
  TimePoint Now() const override { return now_; }
  Clock::duration Period(double platform_s) const override { return FromSeconds(platform_s).time_since_epoch(); }
  double PlatformSeconds(TimePoint t) const override { return 1e-9 * static_cast<double>(t.time_since_epoch().count()); }

 private:
  static TimePoint FromSeconds(double s) {
    return TimePoint(std::chrono::duration_cast<Clock::duration>(std::chrono::nanoseconds(std::llround(s * 1e9))));
  }
  // A clock that is not a time, ends before it starts or goes back is refused, with the reason.
  bool Acceptable(const zerog_dds_Clock& c) {
    const char* why = nullptr;
    if (!std::isfinite(c.time_s) || !std::isfinite(c.until_s) || c.time_s < 0 || c.until_s > 1e9)
      why = "expected finite times in 0..1e9 s";
    else if (c.until_s < c.time_s)
      why = "until_s is before time_s";
    else if (accepted_until_ && FromSeconds(c.time_s) < *accepted_until_)
      why = "it goes back before the time already given";
    if (why) {
      std::fprintf(stderr, "zerog-edge: clock: refused time %g s until %g s: %s\n", c.time_s, c.until_s, why);
      return false;
    }
    accepted_until_ = FromSeconds(c.until_s);
    return true;
  }

  PoseInput& poses_;
  dds_entity_t clock_reader_;
  DataWaiter pose_waiter_, clock_waiter_;
  std::function<void(TimePoint)> acknowledge_;
  std::function<void()> ready_;
  std::deque<zerog_dds_Clock> clocks_;
  bool granted_ = false, acknowledged_ = true;
  TimePoint now_{}, until_{};
  std::optional<TimePoint> accepted_until_;  // of the newest clock taken
  std::uint64_t seen_seq_ = 0;
};

// A policy verified off the control thread, waiting to be swapped in at the next tick.
struct PendingPolicy {
  std::mutex mutex;
  std::condition_variable activated;
  std::unique_ptr<Policy> policy;
  // The disturbance estimator and dead-nozzle monitor the policy was trained with (its equations and parameters
  // come with it).
  std::unique_ptr<NozzleMonitor> estimator;
  std::uint64_t version = 0;
};

}  // namespace

struct EdgeAgent::Impl {
  explicit Impl(EdgeAgentOptions o) : options(std::move(o)) {}
  EdgeAgentOptions options;
  std::atomic<std::uint64_t> active_version{0};
  std::atomic<bool> stopping{false};
  PendingPolicy pending;
  EdgeAgentReport report;

  // Ends both loops; a policy waiting to be swapped in is answered "not accepted".
  void Stop() {
    stopping = true;
    std::lock_guard lock(pending.mutex);
    pending.activated.notify_all();
  }
  void PolicyLoop(const Participant& participant, const Topic& policy_topic, const Topic& status_topic);
  void ControlLoop(const Participant& participant, const Topic& pose_topic, const std::function<bool()>& stop);
};

EdgeAgent::EdgeAgent(EdgeAgentOptions options) : impl_(std::make_unique<Impl>(std::move(options))) {}
EdgeAgent::~EdgeAgent() = default;

EdgeAgentReport EdgeAgent::Run(const std::function<bool()>& stop) {
  const Participant participant(impl_->options.dds);
  const Topic policy(participant, TopicKind::kPolicy), status(participant, TopicKind::kPolicyStatus);
  const pb::Ros2Topics* ros2 = impl_->options.ros2 ? &impl_->options.ros2->ros2() : nullptr;
  // In lockstep every pose counts (the master numbers them): read them reliably, as the master writes them.
  const bool reliable_poses = impl_->options.sim_clock || (ros2 && ros2->pose_reliability() == pb::RELIABLE);
  const Topic pose = ros2 ? Topic(participant, TopicKind::kRosPose, ros2->pose_topic(), reliable_poses)
                          : Topic(participant, TopicKind::kPose);
  std::exception_ptr policy_error;
  std::thread policy_thread([&] {
    try {
      impl_->PolicyLoop(participant, policy, status);
    } catch (...) {
      policy_error = std::current_exception();
      impl_->Stop();
    }
  });
  try {
    impl_->ControlLoop(participant, pose, stop);
  } catch (...) {
    impl_->Stop();
    policy_thread.join();
    throw;
  }
  impl_->Stop();
  policy_thread.join();
  if (policy_error) std::rethrow_exception(policy_error);
  impl_->report.active_version = impl_->active_version;
  return impl_->report;
}

void EdgeAgent::Impl::PolicyLoop(const Participant& participant, const Topic& policy_topic,
                                 const Topic& status_topic) {
  const Entity reader = CreateReader(participant, policy_topic);
  const Entity writer = CreateWriter(participant, status_topic);
  DataWaiter waiter(participant, {reader.get()});
  const auto answer = [&](const zerog_dds_Policy& m, bool accepted, const std::string& reason) {
    zerog_dds_PolicyStatus s{};
    s.version = m.version;
    std::memcpy(s.sha256, m.sha256, sizeof s.sha256);
    s.accepted = accepted;
    s.active_version = active_version;
    s.reason = const_cast<char*>(reason.c_str());
    Check(dds_write(writer.get(), &s), "DDS write policy status");
  };
  while (!stopping) {
    waiter.WaitUntil(dds_time() + DDS_MSECS(50));
    TakeAll<zerog_dds_Policy>(reader.get(), [&](const zerog_dds_Policy& m, const dds_sample_info_t&) {
      pb::PolicySnapshot snapshot;
      Status verdict = VerifyPolicyMessage(m, &snapshot);
      if (verdict.ok()) verdict = CheckFlightCompatibility(snapshot, options.config);
      auto candidate = std::make_unique<Policy>();
      if (verdict.ok()) verdict = candidate->Load(snapshot);
      std::unique_ptr<NozzleMonitor> estimator;
      const pb::ExperimentConfig& trained = snapshot.has_training_config() ? snapshot.training_config() : options.config;
      if (verdict.ok() && trained.estimator().enabled()) estimator = std::make_unique<NozzleMonitor>(trained);
      if (!verdict.ok()) {
        ++report.policies_rejected;
        std::fprintf(stderr, "zerog-edge: policy version %llu rejected: %s; keeps flying version %llu\n",
                     static_cast<unsigned long long>(m.version), verdict.message().c_str(),
                     static_cast<unsigned long long>(active_version.load()));
        answer(m, false, verdict.message());
        return;
      }
      // Hand over and wait for the control thread to swap it in at its next tick, so "accepted" means "flying":
      // no time limit (a stale-pose stop may hold the ticks for long), only the agent stopping ends the wait.
      std::fprintf(stderr, "zerog-edge: policy version %llu verified; it flies from the next tick\n",
                   static_cast<unsigned long long>(m.version));
      std::unique_lock lock(pending.mutex);
      pending.policy = std::move(candidate);
      pending.estimator = std::move(estimator);
      pending.version = m.version;
      pending.activated.wait(lock, [&] { return !pending.policy || stopping; });
      if (pending.policy) {
        pending.policy.reset();
        lock.unlock();
        ++report.policies_rejected;
        const std::string reason = "the agent stopped before a tick swapped it in";
        std::fprintf(stderr, "zerog-edge: policy version %llu not accepted: %s\n",
                     static_cast<unsigned long long>(m.version), reason.c_str());
        answer(m, false, reason);
        return;
      }
      lock.unlock();
      ++report.policies_accepted;
      std::fprintf(stderr, "zerog-edge: policy version %llu active (sha256 %s)\n",
                   static_cast<unsigned long long>(m.version),
                   Hex(*reinterpret_cast<const Sha256Digest*>(m.sha256)).substr(0, 16).c_str());
      answer(m, true, "");
    });
  }
}

namespace {

// The telemetry log: one row per pose, written when the next pose shows how long the row's interval was; and
// beside it (ValveEventsPath) every commanded valve switch with the platform time it was commanded at.
class TelemetryLog {
 public:
  explicit TelemetryLog(const std::string& path) {
    if (path.empty()) return;
    file_ = Open(path);
    events_ = Open(ValveEventsPath(path));
    std::fputs("time_s,x,y,theta,n0,n1,n2,n3,n4,n5,n6,n7,est_x,est_y,est_vx,est_vy,est_theta,est_omega,"
               "a_fx,a_fy,a_m,policy_version,tick,missed_ticks,safety\n",
               file_.get());
    std::fputs("time_s,nozzle,open\n", events_.get());
  }
  bool enabled() const { return file_ != nullptr; }
  FILE* file() const { return file_.get(); }
  // The valves commanded from `from` to `to` at platform time t_s: one row per nozzle that changes. Never
  // earlier than the switch before: a later pose that arrived with more latency maps the clock a little back.
  void Switched(double t_s, std::uint8_t from, std::uint8_t to) {
    if (!events_) return;
    last_switch_s_ = std::max(t_s, last_switch_s_);
    for (int i = 0; i < kNozzleCount; ++i)
      if (((from ^ to) >> i) & 1) std::fprintf(events_.get(), "%.6f,%d,%d\n", last_switch_s_, i, (to >> i) & 1);
  }
  void Flush() {
    if (file_) std::fflush(file_.get());
    if (events_) std::fflush(events_.get());
  }

 private:
  struct Close {
    void operator()(FILE* f) const { std::fclose(f); }
  };
  using File = std::unique_ptr<FILE, Close>;
  static File Open(const std::string& path) {
    File f(std::fopen(path.c_str(), "w"));
    if (!f) throw DdsError("--log " + path + ": cannot open for writing: " + std::strerror(errno));
    return f;
  }
  File file_, events_;
  double last_switch_s_ = -std::numeric_limits<double>::infinity();
};

}  // namespace

void EdgeAgent::Impl::ControlLoop(const Participant& participant, const Topic& pose_topic,
                                  const std::function<bool()>& stop) {
  const pb::ExperimentConfig& config = options.config;
  const Topic valves_topic(participant, TopicKind::kValves), telemetry_topic(participant, TopicKind::kTelemetry);
  const pb::Ros2Topics* ros2 = options.ros2 ? &options.ros2->ros2() : nullptr;
  PoseInput poses(participant, pose_topic, ros2);
  const Entity valves_writer = CreateWriter(participant, valves_topic);
  const Entity telemetry_writer = CreateWriter(participant, telemetry_topic);
  // The lab's ROS 2 topics besides: valves, state estimate, goals.
  std::optional<Topic> ros_valves_topic, ros_state_topic, ros_goal_topic;
  Entity ros_valves_writer, ros_state_writer, ros_goal_reader;
  if (ros2) {
    ros_valves_topic.emplace(participant, TopicKind::kRosValves, ros2->valve_topic(),
                             ros2->valve_reliability() != pb::BEST_EFFORT);
    ros_state_topic.emplace(participant, TopicKind::kRosState, ros2->state_topic(), true);
    ros_goal_topic.emplace(participant, TopicKind::kRosGoal, ros2->goal_topic(), true);
    ros_valves_writer = CreateWriter(participant, *ros_valves_topic);
    ros_state_writer = CreateWriter(participant, *ros_state_topic);
    ros_goal_reader = CreateReader(participant, *ros_goal_topic);
    std::fprintf(stderr, "zerog-edge: on the lab's ROS 2 topics: pose %s (%s), valves %s, goal %s, state %s\n",
                 pose_topic.name.c_str(), pose_topic.reliable ? "reliable" : "best effort",
                 ros_valves_topic->name.c_str(), ros_goal_topic->name.c_str(), ros_state_topic->name.c_str());
  }
  bool air_bearing = true;  // on while the agent runs; off in the last valve message
  std::optional<Topic> clock_topic;
  Entity clock_reader;
  TelemetryLog log(options.log_path);

  ControlLaw law(config);
  std::optional<Excitation> excitation;
  if (options.excitation) excitation.emplace(ThrusterLayout(config.thrusters()));
  std::uint8_t excitation_valves = 0;  // the pattern of the current control period
  std::uint64_t excitation_periods = 0;  // periods of the script flown: it starts at the first good tick
  PoseFilter filter(options.velocity_window_s);
  std::unique_ptr<Policy> policy;
  std::unique_ptr<NozzleMonitor> estimator;  // with a policy trained on one
  Disturbance disturbance = Disturbance::Zero();
  int failed_nozzle = -1;  // the estimator's dead nozzle, once found
  std::uint64_t version = 0;

  // The latest pose and what came of it.
  bool have_pose = false;
  TimePoint last_pose_at{};
  zerog_dds_Pose last_pose{};
  std::array<std::uint32_t, kNozzleCount> open_steps{};  // modulation steps each nozzle was open since last pose
  std::uint32_t steps_since_pose = 0;
  State estimate = State::Zero();
  Action action = Action::Zero();
  std::string safety = "no policy";
  bool latched_outside = false;
  std::uint8_t valves = 0;
  bool valves_sent = false, last_safe_stop = true;
  double published_through_s = -1;

  // Goals: the waypoints in order (the origin when none), each held hold_s once met; a goal topic message replaces them.
  std::vector<Goal> goals = options.waypoints.empty() ? std::vector<Goal>{Goal{}} : options.waypoints;
  std::size_t goal_index = 0;
  std::optional<double> met_since_s;  // platform time since which the current goal's criteria hold

  std::unique_ptr<LoopClock> clock;
  std::vector<std::uint8_t> bytes;  // the lab's valve message, kept: sized on the first call
  const auto publish_ros_valves = [&]() {
    if (!ros2) return;
    ValveBytes(valves, air_bearing, *ros2, &bytes);
    std_msgs_msg_dds__ByteMultiArray_ m{};
    m.data._length = m.data._maximum = static_cast<std::uint32_t>(bytes.size());
    m.data._buffer = bytes.data();
    m.data._release = false;
    Check(dds_write(ros_valves_writer.get(), &m), "DDS write " + ros_valves_topic->name);
  };
  const auto publish_valves = [&](bool safe_stop, TimePoint at) {
    publish_ros_valves();  // first: in lockstep the simulator pairs it with the zerog_valves below
    zerog_dds_Valves v{};
    v.timestamp_s = last_pose.timestamp_s;
    for (int i = 0; i < kNozzleCount; ++i) v.open[i] = (valves >> i) & 1;
    v.pose_seq = last_pose.seq;
    v.safe_stop = safe_stop;
    v.tick = report.ticks;
    // Published after the step at `at` has run: it holds from that step and acknowledges every step up to it.
    v.commanded_for_s = v.computed_through_s = clock->PlatformSeconds(at);
    Check(dds_write(valves_writer.get(), &v), "DDS write valves");
    valves_sent = true;
    last_safe_stop = safe_stop;
    published_through_s = v.computed_through_s;
  };
  if (options.sim_clock) {
    clock_topic.emplace(participant, TopicKind::kClock);
    clock_reader = CreateReader(participant, *clock_topic);
    const auto acknowledge = [&](TimePoint through) {
      if (published_through_s < clock->PlatformSeconds(through)) publish_valves(last_safe_stop, through);
    };
    const auto ready = [&] {
      if (MatchedReaders(valves_writer.get()) == 0) return;
      zerog_dds_Valves v{};
      v.safe_stop = true;
      v.commanded_for_s = v.computed_through_s = -1;  // ready for the first Clock
      Check(dds_write(valves_writer.get(), &v), "DDS write valves");
    };
    clock = std::make_unique<SimClock>(participant, poses, clock_reader.get(), acknowledge, ready);
  } else {
    clock = std::make_unique<WallClock>(options.speed, participant, poses);
  }
  const auto control_period = clock->Period(config.control_period_s());
  const auto modulation_period = clock->Period(1.0 / config.pwpf().rate_hz());
  const auto pose_timeout = clock->Period(options.pose_timeout_s);
  // A tick waits up to this long past its time for a fresh pose, so that it flies the newest measurement
  // instead of one up to a pose period old.
  const auto tick_grace = clock->Period(0.005);

  // A valve command's time on the motion capture's clock: the newest pose's timestamp plus the agent's platform
  // time since that pose arrived (on the wall clock the pose's transport latency is not known here; it adds to the
  // valve delays that zerog sysid fits; in lockstep a pose arrives at its own timestamp, so this is exact).
  const auto log_switch = [&](TimePoint at, std::uint8_t from, std::uint8_t to) {
    if (!have_pose || from == to) return;  // before the first pose every valve is closed
    log.Switched(last_pose.timestamp_s + clock->PlatformSeconds(at) - clock->PlatformSeconds(last_pose_at), from, to);
  };
  const auto write_row = [&]() {
    if (!log.enabled() || !have_pose) return;
    FILE* f = log.file();
    std::fprintf(f, "%.6f,%.6f,%.6f,%.6f", last_pose.timestamp_s, last_pose.x, last_pose.y, last_pose.theta);
    for (int i = 0; i < kNozzleCount; ++i) {
      const double frac = steps_since_pose ? static_cast<double>(open_steps[i]) / steps_since_pose : ((valves >> i) & 1);
      std::fprintf(f, ",%.4g", frac);
    }
    for (int i = 0; i < 6; ++i) std::fprintf(f, ",%.6g", estimate[i]);
    std::fprintf(f, ",%.5g,%.5g,%.5g,%llu,%llu,%llu,%s\n", action[0], action[1], action[2],
                 static_cast<unsigned long long>(version), static_cast<unsigned long long>(report.ticks),
                 static_cast<unsigned long long>(report.missed_ticks), safety.c_str());
  };
  const PoseHandler on_pose = [&](const zerog_dds_Pose& p) {
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.theta) || !std::isfinite(p.timestamp_s))
      return;  // a broken sample is no pose: the staleness timer keeps running
    write_row();
    open_steps.fill(0);
    steps_since_pose = 0;
    last_pose = p;
    have_pose = true;
    last_pose_at = clock->Now();
    filter.Add(p.timestamp_s, p.x, p.y, p.theta);
    if (estimator) estimator->AddPose(p.timestamp_s, p.x, p.y, p.theta);
    ++report.poses;
  };
  // Swap in a verified policy: between ticks, never inside one.
  const auto swap_in_pending = [&] {
    std::lock_guard lock(pending.mutex);
    if (!pending.policy) return;
    policy = std::move(pending.policy);
    estimator = std::move(pending.estimator);
    disturbance.setZero();
    failed_nozzle = -1;
    version = pending.version;
    active_version = version;
    pending.activated.notify_all();
  };

  std::optional<TimePoint> start;  // the first moment the clock gave
  TimePoint next_step = TimePoint::min(), next_tick{}, end = TimePoint::max();
  while (!stop() && !stopping) {
    if (!clock->Advance(next_step, on_pose)) {
      // The simulated clock has not started (or paused): before the first tick a policy flies from it at once.
      if (report.ticks == 0) swap_in_pending();
      continue;
    }
    const TimePoint now = clock->Now();
    if (!start) {
      start = now;
      next_step = next_tick = now;
      if (options.duration_s > 0) end = now + clock->Period(options.duration_s);
    }
    if (now >= end) break;
    // Far behind (the process was not scheduled): skip the lost modulation steps instead of racing through them.
    if (now - next_step > 20 * modulation_period) next_step = now;
    // A control tick: due at next_tick, run on the first pose after it (or without one after tick_grace).
    if (next_tick <= now && ((have_pose && last_pose_at >= next_tick) || now >= next_tick + tick_grace)) {
      const bool stale = !have_pose || now - last_pose_at > pose_timeout;
      swap_in_pending();
      bool have_estimate = have_pose && filter.Estimate(&estimate);
      if (estimator && estimator->estimator().ready() && have_estimate) {
        estimate = estimator->estimator().state();
        disturbance = estimator->estimator().load();
        if (estimator->failed_nozzle() != failed_nozzle) {
          failed_nozzle = estimator->failed_nozzle();
          std::fprintf(stderr, "zerog-edge: nozzle %d gives no thrust (evidence %.1f nats); flying on the other seven\n",
                       failed_nozzle, estimator->evidence(failed_nozzle));
        }
      }
      if (ros2) {
        TakeAll<geometry_msgs_msg_dds__Pose2D_>(
            ros_goal_reader.get(), [&](const geometry_msgs_msg_dds__Pose2D_& g, const dds_sample_info_t&) {
              if (!options.InSafeArea(g.x, g.y) || !std::isfinite(g.theta)) {
                std::fprintf(stderr, "zerog-edge: goal (%g, %g, %g) refused: outside the safe area |x| <= %g m, "
                             "|y| <= %g m (or not finite); keeps the goal (%g, %g, %g)\n", g.x, g.y, g.theta,
                             options.safe_x_m, options.safe_y_m, goals[goal_index].x, goals[goal_index].y,
                             goals[goal_index].theta);
                return;
              }
              goals = {Goal{g.x, g.y, WrapAngle(g.theta), 0}};
              goal_index = 0;
              met_since_s.reset();
              std::fprintf(stderr, "zerog-edge: goal (%g, %g, %g) from %s\n", g.x, g.y, g.theta,
                           ros_goal_topic->name.c_str());
            });
      }
      // The error to the goal, in the goal's frame: what the policy flies on.
      const Goal& goal = goals[goal_index];
      const double gc = std::cos(goal.theta), gs = std::sin(goal.theta);
      const auto to_goal = [&](double x, double y) { return Eigen::Vector2d(gc * x + gs * y, -gs * x + gc * y); };
      State relative = estimate;
      relative.segment<2>(kX) = to_goal(estimate[kX] - goal.x, estimate[kY] - goal.y);
      relative.segment<2>(kVx) = to_goal(estimate[kVx], estimate[kVy]);
      relative[kTheta] = WrapAngle(estimate[kTheta] - goal.theta);
      Disturbance relative_load = disturbance;
      relative_load.head<2>() = to_goal(disturbance[0], disturbance[1]);
      if (have_estimate) {
        const double t_s = clock->PlatformSeconds(now);
        const bool last = goal_index + 1 == goals.size();
        if (!IsStabilized(relative, config.success())) {
          met_since_s.reset();
        } else if (!met_since_s) {
          met_since_s = t_s;
          std::fprintf(stderr, "zerog-edge: goal %zu (%g, %g, %g) reached at %.1f s; holding %s\n", goal_index + 1,
                       goal.x, goal.y, goal.theta, t_s, last ? "to the end" : (std::to_string(goal.hold_s) + " s").c_str());
        } else if (!last && t_s - *met_since_s >= goal.hold_s) {
          ++goal_index;
          met_since_s.reset();
          std::fprintf(stderr, "zerog-edge: goal %zu (%g, %g, %g) from %.1f s\n", goal_index + 1, goals[goal_index].x,
                       goals[goal_index].y, goals[goal_index].theta, t_s);
        }
      }
      std::string verdict = "ok";
      if (!policy && !excitation) {
        verdict = "no policy";
      } else if (stale || !have_estimate) {
        verdict = "stale pose";
      } else if (latched_outside || std::abs(estimate[kX]) > options.safe_x_m ||
                 std::abs(estimate[kY]) > options.safe_y_m) {
        latched_outside = true;
        verdict = "outside safe area";
      } else if (excitation) {
        // Patterns change only at ticks, one whole control period each.
        excitation_valves =
            excitation->Valves(static_cast<double>(excitation_periods++) * config.control_period_s(), estimate);
      } else if (!law.Tick(*policy, relative, relative_load, failed_nozzle, &action)) {
        verdict = "non-finite output";
      }
      if (verdict != "ok") {
        law.Stop();
        excitation_valves = 0;
      }
      // The estimator predicts with what the nozzles are told from now on, on the motion capture's clock.
      if (estimator && have_pose)
        estimator->Command(last_pose.timestamp_s + clock->PlatformSeconds(now) - clock->PlatformSeconds(last_pose_at),
                           law.duty());
      if (verdict != safety)
        std::fprintf(stderr, "zerog-edge: safety: %s%s\n", verdict.c_str(),
                     verdict == "ok" ? "" : " (all valves closed)");
      safety = verdict;
      ++report.ticks;
      zerog_dds_Telemetry t{};
      t.timestamp_s = last_pose.timestamp_s;
      t.tick = report.ticks;
      t.missed_ticks = report.missed_ticks;
      for (int i = 0; i < 6; ++i) t.state[i] = estimate[i];
      for (int i = 0; i < 3; ++i) t.action[i] = action[i];
      t.position_error_m = relative.head<2>().norm();  // to the goal
      t.attitude_error_deg = std::abs(relative[kTheta]) * 180.0 / M_PI;
      t.policy_version = version;
      t.safety = const_cast<char*>(safety.c_str());
      Check(dds_write(telemetry_writer.get(), &t), "DDS write telemetry");
      if (ros2) {
        // The estimate as ROS 2 odometry: the floor frame with z up, the twist in the platform's frame.
        nav_msgs_msg_dds__Odometry_ odometry{};
        odometry.header.stamp = RosTime(last_pose.timestamp_s);
        odometry.header.frame_id = const_cast<char*>(ros2->state_frame_id().c_str());
        odometry.child_frame_id = const_cast<char*>(ros2->state_child_frame_id().c_str());
        odometry.pose.pose.position = {estimate[kX], estimate[kY], 0};
        odometry.pose.pose.orientation = {0, 0, std::sin(estimate[kTheta] / 2), std::cos(estimate[kTheta] / 2)};
        const double c = std::cos(estimate[kTheta]), sn = std::sin(estimate[kTheta]);
        odometry.twist.twist.linear = {c * estimate[kVx] + sn * estimate[kVy], -sn * estimate[kVx] + c * estimate[kVy], 0};
        odometry.twist.twist.angular = {0, 0, estimate[kOmega]};
        Check(dds_write(ros_state_writer.get(), &odometry), "DDS write " + ros_state_topic->name);
      }
      log.Flush();
      next_tick += control_period;
      // A tick that could not run within its period is missed, not made up later.
      while (next_tick + control_period <= now) {
        next_tick += control_period;
        ++report.missed_ticks;
      }
      valves_sent = false;  // every tick republishes the valve state
      next_step = std::min(next_step, now);  // the new command reaches the valves now, not a step later
    }
    while (next_step <= now) {
      const bool stale = !have_pose || now - last_pose_at > pose_timeout;
      std::uint8_t next = 0;
      const bool safe_stop = safety != "ok" || stale;
      if (safe_stop) {
        if (stale && safety == "ok") {
          // Between ticks too: a stale pose closes the valves at once, not at the next tick.
          law.Stop();
          if (estimator)
            estimator->Command(last_pose.timestamp_s + clock->PlatformSeconds(now) - clock->PlatformSeconds(last_pose_at),
                               NozzleDuty::Zero());
          safety = "stale pose";
          std::fprintf(stderr, "zerog-edge: safety: stale pose (all valves closed)\n");
        }
      } else {
        next = excitation ? excitation_valves : law.Modulate();
      }
      for (int i = 0; i < kNozzleCount; ++i) open_steps[i] += (next >> i) & 1;
      ++steps_since_pose;
      if (next != valves || !valves_sent) {
        log_switch(now, valves, next);
        valves = next;
        publish_valves(safe_stop, now);
      }
      next_step += modulation_period;
    }
  }
  // Leave the platform with every valve closed (and, on the lab's topics, the air bearing off).
  log_switch(clock->Now(), valves, 0);
  valves = 0;
  air_bearing = false;
  publish_valves(true, clock->Now());
  write_row();
  log.Flush();
}

}  // namespace zerog::edge
