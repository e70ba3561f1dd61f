#include "learner/ppo_learner.h"

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <random>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "checkpoint.pb.h"
#include "common/config.h"
#include "learner/actor_critic.h"
#include "common/files.h"
#include "common/fnv.h"
#include "learner/gae.h"
#include "learner/gaussian.h"
#include "learner/kl_schedule.h"
#include "learner/normalizer.h"
#include "learner/ppo_loss.h"
#include "common/policy.h"

namespace zerog::learner {

namespace {

constexpr std::uint32_t kCheckpointFormatVersion = 1;
constexpr char kCheckpointMagic[8] = {'Z', 'G', 'L', 'E', 'A', 'R', 'N', '1'};
constexpr std::size_t kHeaderSize = 24;  // magic, payload length, payload FNV-1a (little-endian u64s)
constexpr float kObservationClip = 10.0f;

void PutU64(std::string* out, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

std::uint64_t GetU64(std::string_view in) {
  std::uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= static_cast<std::uint64_t>(static_cast<unsigned char>(in[i])) << (8 * i);
  return v;
}

template <typename T>
std::string Str(T v) {
  std::ostringstream out;
  out << v;
  return out.str();
}

template <typename Range>
bool AllFinite(const Range& values) {
  for (auto v : values)
    if (!std::isfinite(v)) return false;
  return true;
}

// The floats without a branch per value, so that it vectorizes (every batch passes through it): a float is finite unless its
// exponent bits are all ones.
bool AllFinite(const google::protobuf::RepeatedField<float>& values) {
  std::uint32_t non_finite = 0;
  for (const float v : values) non_finite |= (std::bit_cast<std::uint32_t>(v) & 0x7f800000u) == 0x7f800000u;
  return non_finite == 0;
}

Eigen::VectorXf ToVector(const google::protobuf::RepeatedField<float>& values) {
  return Eigen::Map<const Eigen::VectorXf>(values.data(), values.size());
}

void AddAll(google::protobuf::RepeatedField<float>* out, const Eigen::VectorXf& v) {
  out->Reserve(static_cast<int>(v.size()));
  for (float x : v) out->Add(x);
}

}  // namespace

LearnerOptions OptionsFromConfig(const pb::ExperimentConfig& config, std::string config_hash) {
  LearnerOptions o;
  o.ppo = config.ppo();
  o.seed = config.seed();
  o.action_scale = {static_cast<float>(config.limits().force_n()), static_cast<float>(config.limits().force_n()),
                    static_cast<float>(config.limits().torque_nm())};
  o.config_hash = std::move(config_hash);
  o.training_config = config;
  o.observation = Resolved(config.observation());
  return o;
}

bool BootstrapsValue(const pb::Trajectory& t, const pb::PpoParams& params) {
  return t.success() ? params.success_is_truncation() : t.truncated();
}

Status ValidateTrajectory(const pb::Trajectory& t, const pb::PpoParams& params, int n_obs) {
  auto fail = [](std::string m) { return Status::Error(std::move(m)); };
  const int steps = t.reward_size();
  if (steps == 0) return fail("no steps");
  if (t.observation_size() != static_cast<std::int64_t>(n_obs) * steps)
    return fail("observation has " + Str(t.observation_size()) + " values for " + Str(steps) + " steps, expected " +
                Str(static_cast<std::int64_t>(n_obs) * steps) + " (" + Str(n_obs) + " per step)");
  if (t.action_size() != kActionSize * steps)
    return fail("action has " + Str(t.action_size()) + " values for " + Str(steps) + " steps, expected " +
                Str(kActionSize * steps));
  if (t.log_prob_size() != steps)
    return fail("log_prob has " + Str(t.log_prob_size()) + " values for " + Str(steps) + " steps");
  if (t.final_observation_size() != 0 && t.final_observation_size() != n_obs)
    return fail("final_observation has " + Str(t.final_observation_size()) + " values, expected " + Str(n_obs));
  if (BootstrapsValue(t, params) && t.final_observation_size() == 0)
    return fail(std::string(t.success() ? "success" : "truncated") +
                " episode without the final_observation to bootstrap from");
  if (!AllFinite(t.observation()) || !AllFinite(t.action()) || !AllFinite(t.log_prob()) || !AllFinite(t.reward()) ||
      !AllFinite(t.final_observation()))
    return fail("non-finite value in observation, action, log_prob, reward or final_observation");
  return Status::Ok();
}

std::string UpdateSummary::BriefReport() const {
  if (!updated) return "no update: " + message;
  char line[400];
  std::snprintf(line, sizeof line,
                "episodes %d (rejected %d) samples %lld return %.4g success %.1f%% | epochs %d%s kl %.3g "
                "lr %.3g clip %.3g | policy loss %.4g value loss %.4g entropy %.3g expl.var %.3f clipped %.1f%%",
                episodes, rejected_episodes, static_cast<long long>(samples), mean_return, 100 * success_rate,
                epochs, early_stopped ? " (early stop)" : "", kl, learning_rate, clip, policy_loss, value_loss,
                entropy, explained_variance, 100 * clip_fraction);
  return line;
}

class PpoLearner::Impl {
 public:
  explicit Impl(const LearnerOptions& o)
      : options(o),
        rng(o.seed),
        n_obs(ObservationSize(o.observation)),
        net(n_obs, static_cast<float>(o.ppo.initial_log_std()), rng, o.threads,
            o.ppo.update_precision() == pb::BFLOAT16_HIDDEN ? Precision::kBf16HiddenLayers : Precision::kFloat32),
        normalizer(n_obs, kObservationClip),
        schedule(o.ppo) {}

  UpdateSummary Update(std::span<const pb::Trajectory> batch);
  void Reserve(int samples, int episodes);
  double MeasureKl(int n);  // the mean KL from the update's starting policy over the first n samples
  pb::LearnerCheckpoint ToCheckpoint() const;
  Status FromCheckpoint(const pb::LearnerCheckpoint& c, const std::string& path);

  LearnerOptions options;
  std::mt19937_64 rng;  // initialization, then minibatch shuffling
  int n_obs;
  ActorCritic net;
  RunningNormalizer normalizer;
  KlAdaptiveSchedule schedule;
  std::uint64_t updates = 0, episodes = 0, version = 0;
  double last_success_rate = 0, last_mean_return = 0, last_kl = 0;

  // Per-update buffers (one column per sample), grown when a batch is larger than any before.
  Eigen::MatrixXf obs, action, old_log_prob, advantage, target, value, old_mean, new_mean;
  Eigen::MatrixXf prox_log_prob;  // ppo.overlap_collection: log-probs under the policy at the start of the update
  Eigen::MatrixXf final_obs, final_value;
  Eigen::VectorXf old_log_std;
  std::vector<int> order;
};

void PpoLearner::Impl::Reserve(int samples, int eps) {
  if (obs.cols() < samples) {
    obs.resize(n_obs, samples);
    for (Eigen::MatrixXf* m : {&action, &old_mean, &new_mean}) m->resize(kActionSize, samples);
    for (Eigen::MatrixXf* m : {&old_log_prob, &advantage, &target, &value}) m->resize(1, samples);
    if (options.ppo.overlap_collection()) prox_log_prob.resize(1, samples);
  }
  if (final_obs.cols() < eps) {
    final_obs.resize(n_obs, eps);
    final_value.resize(1, eps);
  }
  order.resize(samples);
}

double PpoLearner::Impl::MeasureKl(int n) {
  net.Means(obs.leftCols(n), new_mean.leftCols(n));
  const GaussianKlOfMeans kl_of(old_log_std, net.log_std);
  double kl = 0;
  for (int j = 0; j < n; ++j) kl += kl_of(old_mean.col(j), new_mean.col(j));
  return kl / n;
}

UpdateSummary PpoLearner::Impl::Update(std::span<const pb::Trajectory> batch) {
  UpdateSummary s;
  const pb::PpoParams& p = options.ppo;
  std::vector<const pb::Trajectory*> used;
  used.reserve(batch.size());
  int samples = 0;
  for (const pb::Trajectory& t : batch) {
    if (const Status valid = ValidateTrajectory(t, p, n_obs); !valid.ok()) {
      if (s.rejected_episodes++ == 0)
        s.message = "worker " + Str(t.worker()) + " episode " + Str(t.episode_index()) + ": " + valid.message();
      continue;
    }
    used.push_back(&t);
    samples += t.reward_size();
  }
  s.episodes = static_cast<int>(used.size());
  s.samples = samples;
  if (used.empty()) {
    s.message = "no usable episode in a batch of " + Str(batch.size()) + (s.message.empty() ? "" : "; " + s.message);
    return s;
  }
  const int n_eps = static_cast<int>(used.size());
  Reserve(samples, n_eps);

  // Observations: update the running statistics with this batch, then normalize with them frozen.
  int col = 0;
  for (int e = 0; e < n_eps; ++e) {
    const pb::Trajectory& t = *used[e];
    const int steps = t.reward_size();
    obs.middleCols(col, steps) = Eigen::Map<const Eigen::MatrixXf>(t.observation().data(), n_obs, steps);
    action.middleCols(col, steps) = Eigen::Map<const Eigen::MatrixXf>(t.action().data(), kActionSize, steps);
    old_log_prob.middleCols(col, steps) = Eigen::Map<const Eigen::MatrixXf>(t.log_prob().data(), 1, steps);
    if (t.final_observation_size() == n_obs)
      final_obs.col(e) = Eigen::Map<const Eigen::VectorXf>(t.final_observation().data(), n_obs);
    else
      final_obs.col(e).setZero();
    col += steps;
  }
  normalizer.Update(obs.leftCols(samples));
  normalizer.Normalize(obs.leftCols(samples), obs.leftCols(samples));
  normalizer.Normalize(final_obs.leftCols(n_eps), final_obs.leftCols(n_eps));

  // The policy and values before this update.
  net.Values(obs.leftCols(samples), value.leftCols(samples));
  net.Values(final_obs.leftCols(n_eps), final_value.leftCols(n_eps));
  net.Means(obs.leftCols(samples), old_mean.leftCols(samples));
  old_log_std = net.log_std;
  // With overlapped collection the batch was acted by the policy before this one: the decoupled loss clips the
  // ratio against this update's starting (proximal) policy and weights each sample by pi_prox / pi_behaviour.
  const bool decoupled = p.overlap_collection();
  if (decoupled)
    PolicyLogProbs<float>(old_mean.leftCols(samples), old_log_std, action.leftCols(samples),
                          prox_log_prob.leftCols(samples));
  const Eigen::Ref<const Eigen::MatrixXf> prox =
      decoupled ? Eigen::Ref<const Eigen::MatrixXf>(prox_log_prob.leftCols(samples))
                : Eigen::Ref<const Eigen::MatrixXf>(old_log_prob.leftCols(samples));

  // Advantages per episode; bootstrap V(final) where the episode was cut off rather than ended.
  col = 0;
  double return_sum = 0;
  int successes = 0;
  for (int e = 0; e < n_eps; ++e) {
    const pb::Trajectory& t = *used[e];
    const int steps = t.reward_size();
    const bool bootstrap = BootstrapsValue(t, p);
    ComputeGae({t.reward().data(), static_cast<std::size_t>(steps)},
               {value.data() + col, static_cast<std::size_t>(steps)}, bootstrap ? final_value(0, e) : 0.0f,
               p.gamma(), p.gae_lambda(), {advantage.data() + col, static_cast<std::size_t>(steps)});
    return_sum += std::accumulate(t.reward().begin(), t.reward().end(), 0.0);
    successes += t.success() ? 1 : 0;
    col += steps;
  }
  target.leftCols(samples) = advantage.leftCols(samples) + value.leftCols(samples);
  s.mean_return = return_sum / n_eps;
  s.success_rate = static_cast<double>(successes) / n_eps;
  {
    const Eigen::ArrayXd ret = target.leftCols(samples).transpose().cast<double>().array();
    const Eigen::ArrayXd res = ret - value.leftCols(samples).transpose().cast<double>().array();
    const double var_ret = (ret - ret.mean()).square().mean();
    const double var_res = (res - res.mean()).square().mean();
    s.explained_variance = var_ret > 0 ? 1.0 - var_res / var_ret : 0.0;
    const Eigen::ArrayXd adv = advantage.leftCols(samples).transpose().cast<double>().array();
    const double mean = adv.mean();
    const double std = std::sqrt((adv - mean).square().mean());
    advantage.leftCols(samples) =
        ((advantage.leftCols(samples).array() - static_cast<float>(mean)) / static_cast<float>(std + 1e-8)).matrix();
  }

  // Epochs of shuffled minibatches, stopped early when the policy has moved too far.
  const int minibatches = std::max(1, (samples + static_cast<int>(p.minibatch_size()) - 1) /
                                          static_cast<int>(p.minibatch_size()));
  std::iota(order.begin(), order.end(), 0);
  // The early stop after an epoch is tested in the next epoch's first minibatch, whose forward pass sees the
  // parameters that epoch ended with: the KL over its random ~4,000 samples, with no pass of its own. Above the
  // limit that minibatch's step is held back. The KL that adapts the step and is reported is the whole batch's.
  const double kl_limit = p.kl_early_stop() * p.kl_target();
  const Eigen::Ref<const Eigen::MatrixXf> old_means = old_mean.leftCols(samples);
  const KlLimit early_stop{.old_mean = &old_means, .old_log_std = old_log_std, .limit = kl_limit};
  for (std::uint32_t epoch = 0; epoch < p.epochs(); ++epoch) {
    std::shuffle(order.begin(), order.begin() + samples, rng);
    MinibatchStats epoch_stats;
    for (int k = 0; k < minibatches; ++k) {
      const int start = static_cast<int>(static_cast<std::int64_t>(samples) * k / minibatches);
      const int n = static_cast<int>(static_cast<std::int64_t>(samples) * (k + 1) / minibatches) - start;
      const MinibatchStats m = net.TrainMinibatch(
          obs.leftCols(samples), action.leftCols(samples), old_log_prob.leftCols(samples),
          advantage.leftCols(samples), target.leftCols(samples),
          std::span<const int>(order).subspan(start, n), static_cast<float>(schedule.clip()),
          schedule.learning_rate(), p.critic_lr(), decoupled ? &prox : nullptr,
          epoch > 0 && k == 0 ? &early_stop : nullptr);
      if (m.held) {
        s.early_stopped = true;
        break;
      }
      epoch_stats.policy_loss += m.policy_loss;
      epoch_stats.value_loss += m.value_loss;
      epoch_stats.clipped += m.clipped;
    }
    if (s.early_stopped) break;
    s.policy_loss = epoch_stats.policy_loss / minibatches;
    s.value_loss = epoch_stats.value_loss / minibatches;
    s.clip_fraction = static_cast<double>(epoch_stats.clipped) / samples;
    s.epochs = static_cast<int>(epoch) + 1;
  }
  const double kl = MeasureKl(samples);
  if (kl > kl_limit) s.early_stopped = true;  // a limit passed in the last epoch is reported as a stop too

  schedule.Adapt(kl);
  ++updates;
  ++version;
  episodes += static_cast<std::uint64_t>(n_eps);
  last_kl = kl;
  last_success_rate = s.success_rate;
  last_mean_return = s.mean_return;
  s.updated = true;
  s.kl = kl;
  s.learning_rate = schedule.learning_rate();
  s.clip = schedule.clip();
  s.entropy = GaussianEntropy(net.log_std.cast<double>());
  return s;
}

pb::LearnerCheckpoint PpoLearner::Impl::ToCheckpoint() const {
  pb::LearnerCheckpoint c;
  c.set_format_version(kCheckpointFormatVersion);
  for (int v : net.actor.layer_sizes()) c.add_actor_layer_sizes(v);
  for (int v : net.critic.layer_sizes()) c.add_critic_layer_sizes(v);
  AddAll(c.mutable_actor_params(), net.actor.parameters());
  AddAll(c.mutable_critic_params(), net.critic.parameters());
  AddAll(c.mutable_log_std(), net.log_std);
  auto save_adam = [](const Adam& a, pb::AdamState* out) {
    AddAll(out->mutable_first_moment(), a.first_moment());
    AddAll(out->mutable_second_moment(), a.second_moment());
    out->set_step(a.step());
  };
  save_adam(net.actor_adam, c.mutable_actor_adam());
  save_adam(net.log_std_adam, c.mutable_log_std_adam());
  save_adam(net.critic_adam, c.mutable_critic_adam());
  pb::NormalizerState* n = c.mutable_normalizer();
  n->set_count(normalizer.count());
  for (double v : normalizer.running_mean()) n->add_mean(v);
  for (double v : normalizer.running_m2()) n->add_m2(v);
  c.set_clip(schedule.clip());
  c.set_learning_rate(schedule.learning_rate());
  c.set_update_count(updates);
  c.set_episode_count(episodes);
  c.set_policy_version(version);
  std::ostringstream r;
  r << rng;
  c.set_rng_state(r.str());
  c.set_config_hash(options.config_hash);
  c.set_last_success_rate(last_success_rate);
  c.set_last_mean_return(last_mean_return);
  c.set_last_kl(last_kl);
  return c;
}

Status PpoLearner::Impl::FromCheckpoint(const pb::LearnerCheckpoint& c, const std::string& path) {
  auto fail = [&](const std::string& m) { return Status::Error("checkpoint " + path + ": " + m); };
  if (c.format_version() != kCheckpointFormatVersion)
    return fail("format_version " + Str(c.format_version()) + ", expected " + Str(kCheckpointFormatVersion));
  auto same_sizes = [](const auto& stored, const std::vector<int>& expected) {
    return std::equal(stored.begin(), stored.end(), expected.begin(), expected.end(),
                      [](std::uint32_t a, int b) { return static_cast<int>(a) == b; });
  };
  if (!same_sizes(c.actor_layer_sizes(), net.actor.layer_sizes()) ||
      !same_sizes(c.critic_layer_sizes(), net.critic.layer_sizes()))
    return fail("network layer sizes differ from this learner's (actor " + Str(n_obs) + "-128-64-3, critic " +
                Str(n_obs) + "-128-64-8-1): was it trained with another observation?");
  auto check = [&](const google::protobuf::RepeatedField<float>& v, Eigen::Index expected,
                   const std::string& field) -> std::string {
    if (v.size() != expected) return field + " has " + Str(v.size()) + " values, expected " + Str(expected);
    if (!AllFinite(v)) return field + " has a non-finite value";
    return {};
  };
  const Eigen::Index na = net.actor.parameters().size(), nc = net.critic.parameters().size();
  for (const std::string& m :
       {check(c.actor_params(), na, "actor_params"), check(c.critic_params(), nc, "critic_params"),
        check(c.log_std(), kActionSize, "log_std"),
        check(c.actor_adam().first_moment(), na, "actor_adam.first_moment"),
        check(c.actor_adam().second_moment(), na, "actor_adam.second_moment"),
        check(c.log_std_adam().first_moment(), kActionSize, "log_std_adam.first_moment"),
        check(c.log_std_adam().second_moment(), kActionSize, "log_std_adam.second_moment"),
        check(c.critic_adam().first_moment(), nc, "critic_adam.first_moment"),
        check(c.critic_adam().second_moment(), nc, "critic_adam.second_moment")})
    if (!m.empty()) return fail(m);
  const pb::NormalizerState& n = c.normalizer();
  if (n.mean_size() != n_obs || n.m2_size() != n_obs || !(n.count() >= 0) || !AllFinite(n.mean()) ||
      !AllFinite(n.m2()))
    return fail("normalizer state is malformed (expected " + Str(n_obs) +
                " finite means and M2 sums and a count >= 0)");
  std::mt19937_64 restored_rng;
  std::istringstream rng_in(c.rng_state());
  rng_in >> restored_rng;
  if (rng_in.fail()) return fail("rng_state cannot be read as a std::mt19937_64 state");
  if (!options.config_hash.empty() && !c.config_hash().empty() && c.config_hash() != options.config_hash)
    return fail("config_hash " + c.config_hash() + " differs from this run's " + options.config_hash +
                " (resume with the config the checkpoint was trained with)");
  if (!std::isfinite(c.clip()) || !std::isfinite(c.learning_rate()))
    return fail("clip or learning_rate is not finite");

  // Everything checked: commit.
  net.actor.parameters() = ToVector(c.actor_params());
  net.critic.parameters() = ToVector(c.critic_params());
  net.log_std = ToVector(c.log_std());
  // The moments' sizes were checked above, so every Restore takes them.
  const bool restored =
      net.actor_adam.Restore(ToVector(c.actor_adam().first_moment()), ToVector(c.actor_adam().second_moment()),
                             c.actor_adam().step()) &&
      net.log_std_adam.Restore(ToVector(c.log_std_adam().first_moment()),
                               ToVector(c.log_std_adam().second_moment()), c.log_std_adam().step()) &&
      net.critic_adam.Restore(ToVector(c.critic_adam().first_moment()), ToVector(c.critic_adam().second_moment()),
                              c.critic_adam().step());
  if (!restored) return fail("an Adam state's moments do not fit its network");
  normalizer.Restore(n.count(), Eigen::Map<const RunningNormalizer::Stats>(n.mean().data(), n_obs),
                     Eigen::Map<const RunningNormalizer::Stats>(n.m2().data(), n_obs));
  schedule.Restore(c.learning_rate(), c.clip());
  updates = c.update_count();
  episodes = c.episode_count();
  version = c.policy_version();
  rng = restored_rng;
  last_success_rate = c.last_success_rate();
  last_mean_return = c.last_mean_return();
  last_kl = c.last_kl();
  return Status::Ok();
}

PpoLearner::PpoLearner(const LearnerOptions& options) {
  if (const Status s = ValidatePpoParams(options.ppo); !s.ok()) throw std::invalid_argument(s.message());
  for (float a : options.action_scale)
    if (!(a > 0) || !std::isfinite(a)) throw std::invalid_argument("action_scale: every entry must be finite and > 0");
  impl_ = std::make_unique<Impl>(options);
}

PpoLearner::~PpoLearner() = default;
PpoLearner::PpoLearner(PpoLearner&&) noexcept = default;
PpoLearner& PpoLearner::operator=(PpoLearner&&) noexcept = default;

UpdateSummary PpoLearner::Update(std::span<const pb::Trajectory> batch) {
  const auto start = std::chrono::steady_clock::now();
  UpdateSummary s = impl_->Update(batch);
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return s;
}

pb::PolicySnapshot PpoLearner::Snapshot() const {
  const Impl& m = *impl_;
  pb::PolicySnapshot s;
  s.set_format_version(kPolicyFormatVersion);
  for (std::string_view name : ObservationNames(m.options.observation)) s.add_observation_fields(std::string(name));
  s.set_observation_description(std::string(ObservationDescription(m.options.observation)));
  for (int v : m.net.actor.layer_sizes()) s.add_layer_sizes(v);
  for (int l = 0; l < m.net.actor.layer_count(); ++l) {
    const auto w = m.net.actor.Weight(l);
    pb::LayerWeights* layer = s.add_layers();
    layer->set_rows(static_cast<std::uint32_t>(w.rows()));
    layer->set_cols(static_cast<std::uint32_t>(w.cols()));
    layer->mutable_weight()->Reserve(static_cast<int>(w.size()));
    for (Eigen::Index r = 0; r < w.rows(); ++r)
      for (Eigen::Index c = 0; c < w.cols(); ++c) layer->add_weight(w(r, c));  // row-major
    for (float b : m.net.actor.Bias(l)) layer->add_bias(b);
  }
  s.set_hidden_activation("tanh");
  for (float v : m.normalizer.mean()) s.add_obs_mean(v);
  for (float v : m.normalizer.std()) s.add_obs_std(v);
  s.set_obs_clip(m.normalizer.clip());
  for (float v : m.options.action_scale) s.add_action_scale(v);
  for (float v : m.net.log_std) s.add_log_std(v);
  s.set_policy_version(m.version);
  s.set_config_hash(m.options.config_hash);
  if (m.options.training_config) *s.mutable_training_config() = *m.options.training_config;
  pb::TrainingSummary* t = s.mutable_summary();
  t->set_episodes(m.episodes);
  t->set_updates(m.updates);
  t->set_last_success_rate(m.last_success_rate);
  t->set_last_mean_return(m.last_mean_return);
  t->set_last_kl(m.last_kl);
  t->set_learning_rate(m.schedule.learning_rate());
  t->set_clip(m.schedule.clip());
  s.set_weights_checksum(PolicyChecksum(s));
  return s;
}

Status PpoLearner::SaveCheckpoint(const std::string& path) const {
  std::string payload;
  if (!impl_->ToCheckpoint().SerializeToString(&payload))
    return Status::Error("checkpoint " + path + ": cannot serialize");
  std::string bytes(kCheckpointMagic, sizeof kCheckpointMagic);
  PutU64(&bytes, payload.size());
  PutU64(&bytes, Fnv1a(payload));
  bytes += payload;
  if (const Status s = WriteFileAtomically(path, bytes); !s.ok())
    return Status::Error("checkpoint " + path + ": " + s.message());
  return Status::Ok();
}

Status PpoLearner::LoadCheckpoint(const std::string& path) {
  auto fail = [&](const std::string& m) { return Status::Error("checkpoint " + path + ": " + m); };
  std::string bytes;
  if (const Status s = ReadFile(path, &bytes); !s.ok()) return fail(s.message());
  if (bytes.size() < kHeaderSize || !std::equal(kCheckpointMagic, kCheckpointMagic + 8, bytes.begin()))
    return fail("not a zerog learner checkpoint (missing header; " + Str(bytes.size()) + " bytes)");
  const std::uint64_t length = GetU64(std::string_view(bytes).substr(8, 8));
  const std::uint64_t checksum = GetU64(std::string_view(bytes).substr(16, 8));
  const std::string_view payload = std::string_view(bytes).substr(kHeaderSize);
  if (payload.size() < length)
    return fail("truncated: the header promises " + Str(length) + " bytes of data, the file holds " +
                Str(payload.size()));
  if (payload.size() > length)
    return fail("corrupt: " + Str(payload.size() - length) + " unexpected bytes after the data");
  if (Fnv1a(payload) != checksum) return fail("corrupt: checksum mismatch");
  pb::LearnerCheckpoint c;
  if (!c.ParseFromArray(payload.data(), static_cast<int>(payload.size())))
    return fail("corrupt: the data does not parse as a LearnerCheckpoint");
  return impl_->FromCheckpoint(c, path);
}

Eigen::Vector3f PpoLearner::ActorMean(const Observation& raw) {
  const Observation z = impl_->normalizer.Normalize(raw);
  return impl_->net.actor.Forward(z);
}

float PpoLearner::Value(const Observation& raw) {
  const Observation z = impl_->normalizer.Normalize(raw);
  return impl_->net.critic.Forward(z)(0, 0);
}

double PpoLearner::learning_rate() const { return impl_->schedule.learning_rate(); }
double PpoLearner::clip() const { return impl_->schedule.clip(); }
std::uint64_t PpoLearner::update_count() const { return impl_->updates; }
std::uint64_t PpoLearner::episode_count() const { return impl_->episodes; }
std::uint64_t PpoLearner::policy_version() const { return impl_->version; }
const Eigen::VectorXf& PpoLearner::actor_parameters() const { return impl_->net.actor.parameters(); }
const Eigen::VectorXf& PpoLearner::critic_parameters() const { return impl_->net.critic.parameters(); }
const Eigen::VectorXf& PpoLearner::log_std() const { return impl_->net.log_std; }

}  // namespace zerog::learner
