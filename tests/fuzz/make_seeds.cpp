// Writes the serialized seeds of the binary fuzz targets into tests/fuzz/corpus/<target>/ (checked in; rerun
// by hand when a message changes): real messages as the learner, a worker and `zerog push` send them.
//   build-fuzz/zerog-fuzz-seeds
#include <google/protobuf/text_format.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "common/sysid/calibration.h"
#include "common/policy.h"
#include "deploy/edge/policy_message.h"
#include "distributed.pb.h"
#include "tests/fuzz/fuzz_util.h"
#include "worker/rollout_worker.h"

using namespace zerog;
namespace fs = std::filesystem;

namespace {

const fs::path kCorpus = fs::path(ZEROG_SOURCE_DIR) / "tests/fuzz/corpus";

void Write(const std::string& target, const std::string& name, const std::string& bytes) {
  fs::create_directories(kCorpus / target);
  std::ofstream(kCorpus / target / name, std::ios::binary) << bytes;
  std::printf("%s/%s: %zu bytes\n", target.c_str(), name.c_str(), bytes.size());
}

std::string Framed(pb::Envelope e) {
  e.set_protocol_version(pb::PROTOCOL_V1);
  return e.SerializeAsString();
}

// A small policy of the deployed shape: 7 inputs, 8 tanh units, 3 outputs.
pb::PolicySnapshot SmallPolicy(std::uint64_t version) {
  pb::PolicySnapshot s;
  s.set_format_version(kPolicyFormatVersion);
  for (auto name : ObservationNames(pb::PAPER_STATE)) s.add_observation_fields(std::string(name));
  for (int n : {kPaperObservationSize, 8, kActionSize}) s.add_layer_sizes(n);
  for (int l = 0; l < 2; ++l) {
    auto* layer = s.add_layers();
    const int rows = s.layer_sizes(l + 1), cols = s.layer_sizes(l);
    layer->set_rows(rows);
    layer->set_cols(cols);
    for (int i = 0; i < rows * cols; ++i) layer->add_weight(0.05f * ((i % 7) - 3));
    for (int i = 0; i < rows; ++i) layer->add_bias(0.01f * i);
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
  s.set_weights_checksum(PolicyChecksum(s));
  return s;
}

}  // namespace

int main() {
  const pb::ExperimentConfig config = fuzz::PaperConfig();
  const pb::PolicySnapshot policy = SmallPolicy(3);

  // The learner's inputs: what a worker sends.
  {
    pb::Envelope hello;
    hello.mutable_hello()->set_worker_id("host:1234");
    hello.mutable_hello()->set_host("host");
    hello.mutable_hello()->set_pid(1234);
    Write("learner_envelope", "hello", Framed(hello));
    pb::Envelope heartbeat;
    heartbeat.mutable_heartbeat()->set_policy_version(3);
    heartbeat.mutable_heartbeat()->set_queued_episodes(2);
    Write("learner_envelope", "heartbeat", Framed(heartbeat));
    // A real training episode, cut to its first steps (and bootstrapped from there) to keep the seed small.
    worker::RolloutWorker rollout(config, 0);
    if (!rollout.SetPolicy(policy).ok()) return 1;
    pb::Trajectory t = rollout.RunTrainingEpisode(7);
    const int keep = std::min(t.reward_size(), 12);
    pb::Trajectory cut = t;
    cut.clear_observation(), cut.clear_action(), cut.clear_log_prob(), cut.clear_reward(), cut.clear_final_observation();
    for (int k = 0; k < keep; ++k) {
      for (int i = 0; i < kPaperObservationSize; ++i) cut.add_observation(t.observation(k * kPaperObservationSize + i));
      for (int i = 0; i < kActionSize; ++i) cut.add_action(t.action(k * kActionSize + i));
      cut.add_log_prob(t.log_prob(k));
      cut.add_reward(t.reward(k));
    }
    const int next = keep < t.reward_size() ? keep : keep - 1;
    for (int i = 0; i < kPaperObservationSize; ++i) cut.add_final_observation(t.observation(next * kPaperObservationSize + i));
    cut.set_success(false);
    cut.set_truncated(true);
    pb::Envelope trajectory;
    *trajectory.mutable_trajectory() = cut;
    Write("learner_envelope", "trajectory", Framed(trajectory));
    pb::Envelope delivery;  // what a worker sends a learner that sets Welcome.delivery_steps
    *delivery.mutable_delivery()->add_trajectory() = cut;
    *delivery.mutable_delivery()->add_trajectory() = cut;
    delivery.mutable_delivery()->mutable_trajectory(1)->set_episode_index(cut.episode_index() + 1);
    Write("learner_envelope", "delivery", Framed(delivery));
  }

  // The worker's inputs: what the learner sends, behind the flags byte (0: as sent).
  {
    const auto flagged = [](const pb::Envelope& e) { return std::string(1, '\0') + Framed(e); };
    pb::Envelope welcome;
    welcome.mutable_welcome()->set_worker_index(1);
    *welcome.mutable_welcome()->mutable_config() = config;
    *welcome.mutable_welcome()->mutable_policy() = policy;
    welcome.mutable_welcome()->set_heartbeat_interval_s(0.5);
    Write("worker_message", "welcome", flagged(welcome));
    pb::Envelope update;
    *update.mutable_policy()->mutable_policy() = SmallPolicy(4);
    Write("worker_message", "policy_update", flagged(update));
    pb::Envelope assignment;
    assignment.mutable_assignment()->set_policy_version(3);
    assignment.mutable_assignment()->set_first_episode(40);
    assignment.mutable_assignment()->set_episode_count(4);
    Write("worker_message", "assignment", flagged(assignment));
    pb::Envelope shutdown;
    shutdown.mutable_shutdown()->set_reason("training done");
    Write("worker_message", "shutdown", flagged(shutdown));
    pb::Envelope reject;
    reject.mutable_reject()->set_reason(pb::UNKNOWN_PEER);
    reject.mutable_reject()->set_detail("send Hello first");
    Write("worker_message", "reject", flagged(reject));
  }

  // The edge agent's input: a policy message as `zerog push` sends it.
  {
    for (std::uint8_t flags : {0, 7}) {
      const std::string bytes = SmallPolicy(5).SerializeAsString();
      const std::uint64_t version = 5;
      const edge::Sha256Digest sha = edge::Sha256(bytes.data(), bytes.size());
      std::string message(1, static_cast<char>(flags));
      message.append(reinterpret_cast<const char*>(&version), sizeof version);
      message.append(reinterpret_cast<const char*>(sha.data()), sha.size());
      message += bytes;
      Write("edge_policy", flags ? "push_resealed" : "push", message);
    }
  }

  // The calibration text zerog sysid writes.
  {
    pb::Calibration c;
    const auto set = [](pb::Estimate* e, double v, double sd) { e->set_value(v), e->set_std_dev(sd); };
    set(c.mutable_mass_kg(), config.platform().mass_kg(), 0.05);
    set(c.mutable_inertia_kgm2(), config.platform().inertia_kgm2(), 0.01);
    set(c.mutable_tilt_x_deg(), 0.02, 0.003);
    set(c.mutable_tilt_y_deg(), -0.01, 0.003);
    for (int i = 0; i < kNozzleCount; ++i) set(c.add_force_scale(), 1 + 0.01 * (i - 4), 0.005);
    c.set_anchor("mean nozzle scale = 1");
    c.set_residual_position_m(0.002);
    c.set_residual_attitude_deg(0.1);
    c.set_samples(3000);
    c.add_source_logs("sysid/trajectory.csv");
    std::string text;
    google::protobuf::TextFormat::PrintToString(c, &text);
    pb::Calibration back;
    if (const Status s = ParseCalibration(text, "seed", &back); !s.ok())
      return std::fprintf(stderr, "%s\n", s.message().c_str()), 1;
    Write("calibration", "calibration.pbtxt", text);
  }
  return 0;
}
