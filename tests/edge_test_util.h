// Helpers for the edge tests and benchmark: child processes that are always gone at the end, a test policy,
// and a DDS peer that plays the ground station or the motion capture.
#pragma once

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <exception>
#include <mutex>
#include <cmath>
#include <cstring>
#include <fcntl.h>
#include <string>
#include <thread>
#include <vector>

#include "common/config.h"
#include "common/observation.h"
#include "common/policy.h"
#include "deploy/edge/dds.h"
#include "deploy/platform_sim/lockstep.h"
#include "deploy/edge/policy_message.h"
#include "tests/child_process.h"

namespace zerog::testing {

// A small valid policy for the paper config: one hidden layer of 8, and a last-layer bias `push` on Fx so that
// the valves work even with the platform at the centre.
inline pb::PolicySnapshot TestPolicy(std::uint64_t version, float push = 0.4f) {
  pb::PolicySnapshot s;
  s.set_format_version(kPolicyFormatVersion);
  for (auto name : ObservationNames(pb::PAPER_STATE)) s.add_observation_fields(std::string(name));
  s.set_observation_description(std::string(ObservationDescription(pb::PAPER_STATE)));
  for (int n : {kPaperObservationSize, 8, kActionSize}) s.add_layer_sizes(n);
  for (int l = 0; l < 2; ++l) {
    auto* layer = s.add_layers();
    const int rows = s.layer_sizes(l + 1), cols = s.layer_sizes(l);
    layer->set_rows(rows);
    layer->set_cols(cols);
    for (int i = 0; i < rows * cols; ++i) layer->add_weight(0.01f * ((i % 7) - 3));
    for (int i = 0; i < rows; ++i) layer->add_bias(l == 1 && i == 0 ? push : 0.0f);
  }
  s.set_hidden_activation("tanh");
  for (int i = 0; i < kPaperObservationSize; ++i) {
    s.add_obs_mean(0);
    s.add_obs_std(1);
  }
  s.set_obs_clip(10);
  for (float v : {1.0f, 1.0f, 0.5f}) s.add_action_scale(v);
  for (int i = 0; i < kActionSize; ++i) s.add_log_std(-1);
  s.set_policy_version(version);
  *s.mutable_training_config() = LoadConfig(std::string(ZEROG_SOURCE_DIR) + "/deploy/configs/paper.pbtxt");
  s.set_weights_checksum(PolicyChecksum(s));
  return s;
}

inline edge::DdsOptions Domain(std::uint32_t domain) {
  edge::DdsOptions o;
  o.domain = domain;
  return o;
}

// Publishes poses at `rate_hz` (wall clock) from a thread until stopped.
class PoseFeed {
 public:
  PoseFeed(const edge::Participant& participant, double x, double y, double theta, double rate_hz = 240)
      : topic_(participant, edge::TopicKind::kPose), writer_(edge::CreateWriter(participant, topic_)) {
    thread_ = std::thread([this, x, y, theta, rate_hz] {
      const auto start = std::chrono::steady_clock::now();
      const auto period = std::chrono::duration<double>(1.0 / rate_hz);
      for (std::uint64_t k = 0; !stop_; ++k) {
        std::this_thread::sleep_until(start + std::chrono::duration_cast<std::chrono::steady_clock::duration>(k * period));
        zerog_dds_Pose p{};
        p.timestamp_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        p.x = x;
        p.y = y;
        p.theta = theta;
        p.seq = k + 1;
        dds_write(writer_.get(), &p);
        last_ = std::chrono::steady_clock::now();
      }
    });
  }
  ~PoseFeed() { Stop(); }
  // Returns when the last pose was published.
  std::chrono::steady_clock::time_point Stop() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
    return last_;
  }

 private:
  edge::Topic topic_;
  edge::Entity writer_;
  std::atomic<bool> stop_{false};
  std::chrono::steady_clock::time_point last_{};
  std::thread thread_;
};

// The motion capture and the clock of a zerog-edge --clock sim, played by the test (deploy/platform_sim/lockstep.h):
// platform time moves only when the test says, in modulation steps, with a pose at 240 Hz on the step grid
// while poses are on. Every valve command the agent sends is kept with the platform time it holds from.
class LockstepMocap {
 public:
  // Waits (up to 30 s, then LockstepError) for the agent to be ready. With `ros2`, on the lab's ROS 2 topics.
  LockstepMocap(const edge::Participant& participant, double x, double y, double theta, double step_s = 1e-3,
                double pose_rate_hz = 240, const pb::Ros2Topics* ros2 = nullptr)
      : master_(participant, 30, ros2), step_s_(step_s), pose_period_s_(1 / pose_rate_hz) {
    SetPose(x, y, theta);
    master_.WaitForAgent([] { return false; });
  }
  ~LockstepMocap() { StopRunning(); }
  void SetPose(double x, double y, double theta) {
    std::lock_guard lock(mutex_);
    poses_ = true;
    x_ = x, y_ = y, theta_ = theta;
  }
  void StopPoses() {
    std::lock_guard lock(mutex_);
    poses_ = false;
  }
  // Runs platform time up to t_s (the step at or before it) and returns when the agent has run it too.
  void RunUntil(double t_s) {
    std::lock_guard lock(mutex_);
    const long last = static_cast<long>(std::floor(t_s / step_s_ + 1e-9));
    while (step_ <= last) {
      const double t = step_ * step_s_;
      long until = last;
      if (poses_) {
        if (t + 1e-12 >= next_pose_s_) {
          master_.PublishPose(t, x_, y_, theta_);
          last_pose_s_ = t;
          next_pose_s_ += pose_period_s_;
        }
        // Up to the step before the next pose: the agent cannot change its mind in between.
        until = std::min(last, static_cast<long>(std::ceil((next_pose_s_ - 1e-12) / step_s_)) - 1);
      }
      until = std::max(until, step_.load());
      master_.Advance(t, until * step_s_, [] { return false; });
      for (auto& c : master_.commands()) commands_.push_back(c);
      master_.commands().clear();
      step_ = until + 1;
    }
  }
  // Runs platform time from a thread, as fast as the agent answers, until StopRunning or up to at most
  // `until_s`. StopRunning returns the time reached, and rethrows what the thread threw.
  void RunInBackground(double until_s) {
    running_ = true;
    thread_ = std::thread([this, until_s] {
      try {
        while (running_ && now() < until_s - step_s_ / 2) RunUntil(std::min(until_s, now() + 0.05));
      } catch (...) {
        error_ = std::current_exception();
      }
    });
  }
  double StopRunning() {
    running_ = false;
    if (thread_.joinable()) thread_.join();
    if (error_) std::rethrow_exception(std::exchange(error_, nullptr));
    return now();
  }
  // The platform time the agent has run through (the last step granted).
  double now() const { return (step_ - 1) * step_s_; }
  double last_pose_s() const { return last_pose_s_; }
  const platform_sim::LockstepMaster& master() const { return master_; }
  // Every command received so far, in order.
  std::vector<platform_sim::ValveCommand> commands() {
    std::lock_guard lock(mutex_);
    return commands_;
  }

 private:
  platform_sim::LockstepMaster master_;
  double step_s_, pose_period_s_;
  std::mutex mutex_;
  bool poses_ = true;
  double x_ = 0, y_ = 0, theta_ = 0;
  std::atomic<long> step_{0};
  double next_pose_s_ = 0, last_pose_s_ = -1;
  std::vector<platform_sim::ValveCommand> commands_;
  std::atomic<bool> running_{false};
  std::thread thread_;
  std::exception_ptr error_;
};

}  // namespace zerog::testing
