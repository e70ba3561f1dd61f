// Helpers for the edge tests and benchmark: child processes that are always gone at the end, a test policy,
// and a DDS peer that plays the ground station or the motion capture.
#pragma once

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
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
#include "deploy/edge/policy_message.h"
#include "tests/child_process.h"

namespace zerog::testing {

// A small valid policy for the paper config: one hidden layer of 8, and a last-layer bias `push` on Fx so that
// the valves work even with the platform at the centre.
inline pb::PolicySnapshot TestPolicy(std::uint64_t version, float push = 0.4f) {
  pb::PolicySnapshot s;
  s.set_format_version(kPolicyFormatVersion);
  for (auto name : kObservationNames) s.add_observation_fields(std::string(name));
  s.set_observation_description(std::string(kObservationDescription));
  for (int n : {kObservationSize, 8, kActionSize}) s.add_layer_sizes(n);
  for (int l = 0; l < 2; ++l) {
    auto* layer = s.add_layers();
    const int rows = s.layer_sizes(l + 1), cols = s.layer_sizes(l);
    layer->set_rows(rows);
    layer->set_cols(cols);
    for (int i = 0; i < rows * cols; ++i) layer->add_weight(0.01f * ((i % 7) - 3));
    for (int i = 0; i < rows; ++i) layer->add_bias(l == 1 && i == 0 ? push : 0.0f);
  }
  s.set_hidden_activation("tanh");
  for (int i = 0; i < kObservationSize; ++i) {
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

}  // namespace zerog::testing
