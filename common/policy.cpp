#include "common/policy.h"

#include <bit>
#include <cmath>
#include <sstream>

#include "common/files.h"
#include "common/fnv.h"

namespace zerog {

namespace {

// The checksum of a sequence of floats: FNV-1a over their little-endian bytes, whatever the host's order.
class FloatChecksum {
 public:
  void Add(float value) {
    const std::uint32_t bits = std::bit_cast<std::uint32_t>(value);
    const char bytes[4] = {static_cast<char>(bits & 0xffu), static_cast<char>((bits >> 8) & 0xffu),
                           static_cast<char>((bits >> 16) & 0xffu), static_cast<char>(bits >> 24)};
    hash_ = Fnv1a(std::string_view(bytes, 4), hash_);
  }
  template <typename Range>
  void AddAll(const Range& values) {
    for (float v : values) Add(v);
  }
  std::uint64_t hash() const { return hash_; }

 private:
  std::uint64_t hash_ = kFnvOffsetBasis;
};

template <typename Range>
std::string FirstNonFinite(const Range& values, const std::string& name) {
  int i = 0;
  for (float v : values) {
    if (!std::isfinite(v)) {
      std::ostringstream out;
      out << name << "[" << i << "] is not finite (" << v << ")";
      return out.str();
    }
    ++i;
  }
  return {};
}

}  // namespace

std::uint64_t PolicyChecksum(const pb::PolicySnapshot& s) {
  FloatChecksum h;
  for (const auto& layer : s.layers()) {
    h.AddAll(layer.weight());
    h.AddAll(layer.bias());
  }
  h.AddAll(s.obs_mean());
  h.AddAll(s.obs_std());
  h.Add(s.obs_clip());
  h.AddAll(s.action_scale());
  h.AddAll(s.log_std());
  return h.hash();
}

Status ValidatePolicySnapshot(const pb::PolicySnapshot& s) {
  auto error = [](const std::string& m) { return Status::Error("policy snapshot: " + m); };
  if (s.format_version() != kPolicyFormatVersion)
    return error("format_version " + std::to_string(s.format_version()) + ", expected " +
                 std::to_string(kPolicyFormatVersion));
  const int n_obs = s.observation_fields_size();
  bool fields_ok = n_obs == kPaperObservationSize || n_obs == kMaxObservationSize;
  for (int i = 0; fields_ok && i < n_obs; ++i) fields_ok = s.observation_fields(i) == kObservationNames[i];
  if (!fields_ok) {
    std::string got, paper, full;
    for (const auto& f : s.observation_fields()) got += (got.empty() ? "" : ", ") + f;
    for (auto f : ObservationNames(pb::STATE_AND_DISTURBANCE)) full += (full.empty() ? "" : ", ") + std::string(f);
    for (auto f : ObservationNames(pb::PAPER_STATE)) paper += (paper.empty() ? "" : ", ") + std::string(f);
    return error("observation_fields are [" + got + "], expected [" + paper + "] or [" + full + "]");
  }
  if (s.hidden_activation() != "tanh")
    return error("hidden_activation \"" + s.hidden_activation() + "\", expected \"tanh\"");
  const int n_sizes = s.layer_sizes_size();
  if (n_sizes < 2) return error("layer_sizes has " + std::to_string(n_sizes) + " entries, expected >= 2");
  if (s.layer_sizes(0) != static_cast<std::uint32_t>(n_obs) || s.layer_sizes(n_sizes - 1) != kActionSize)
    return error("layer_sizes run from " + std::to_string(s.layer_sizes(0)) + " to " +
                 std::to_string(s.layer_sizes(n_sizes - 1)) + ", expected " + std::to_string(n_obs) +
                 " inputs (one per observation field) and 3 outputs");
  if (s.layers_size() != n_sizes - 1)
    return error(std::to_string(s.layers_size()) + " layers for " + std::to_string(n_sizes) +
                 " layer_sizes, expected " + std::to_string(n_sizes - 1));
  for (int l = 0; l < s.layers_size(); ++l) {
    const auto& layer = s.layers(l);
    const std::string name = "layer " + std::to_string(l);
    const std::uint64_t rows = s.layer_sizes(l + 1), cols = s.layer_sizes(l);
    if (rows == 0 || layer.rows() != rows || layer.cols() != cols)
      return error(name + " is " + std::to_string(layer.rows()) + " x " + std::to_string(layer.cols()) +
                   ", layer_sizes say " + std::to_string(rows) + " x " + std::to_string(cols));
    if (static_cast<std::uint64_t>(layer.weight_size()) != rows * cols)
      return error(name + " weight has " + std::to_string(layer.weight_size()) + " values, expected " +
                   std::to_string(rows) + " x " + std::to_string(cols) + " = " + std::to_string(rows * cols));
    if (static_cast<std::uint64_t>(layer.bias_size()) != rows)
      return error(name + " bias has " + std::to_string(layer.bias_size()) + " values, expected " +
                   std::to_string(rows));
    if (auto m = FirstNonFinite(layer.weight(), name + " weight"); !m.empty()) return error(m);
    if (auto m = FirstNonFinite(layer.bias(), name + " bias"); !m.empty()) return error(m);
  }
  auto check_size = [](int size, int expected, const char* field) -> std::string {
    if (size == expected) return {};
    return std::string(field) + " has " + std::to_string(size) + " values, expected " + std::to_string(expected);
  };
  for (auto m : {check_size(s.obs_mean_size(), n_obs, "obs_mean"), check_size(s.obs_std_size(), n_obs, "obs_std"),
                 check_size(s.action_scale_size(), kActionSize, "action_scale"),
                 check_size(s.log_std_size(), kActionSize, "log_std"),
                 FirstNonFinite(s.obs_mean(), "obs_mean"), FirstNonFinite(s.obs_std(), "obs_std"),
                 FirstNonFinite(s.action_scale(), "action_scale"), FirstNonFinite(s.log_std(), "log_std")})
    if (!m.empty()) return error(m);
  for (int i = 0; i < n_obs; ++i)
    if (!(s.obs_std(i) > 0)) return error("obs_std[" + std::to_string(i) + "] is not > 0");
  for (int i = 0; i < kActionSize; ++i)
    if (!(s.action_scale(i) > 0)) return error("action_scale[" + std::to_string(i) + "] is not > 0");
  if (!(s.obs_clip() > 0) || !std::isfinite(s.obs_clip())) return error("obs_clip is not a finite value > 0");
  const std::uint64_t checksum = PolicyChecksum(s);
  if (s.weights_checksum() != checksum)
    return error("weights_checksum " + std::to_string(s.weights_checksum()) + " does not match the data (" +
                 std::to_string(checksum) + "): corrupted in transit or not sealed with PolicyChecksum");
  return Status::Ok();
}

pb::ObservationKind SnapshotObservationKind(const pb::PolicySnapshot& s) {
  return s.observation_fields_size() == kMaxObservationSize ? pb::STATE_AND_DISTURBANCE : pb::PAPER_STATE;
}

Status Policy::Load(const pb::PolicySnapshot& s) {
  if (Status status = ValidatePolicySnapshot(s); !status.ok()) return status;
  std::vector<Layer> layers;
  for (const auto& l : s.layers()) {
    Layer layer;
    layer.weight = Eigen::Map<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
        l.weight().data(), l.rows(), l.cols());
    layer.bias = Eigen::Map<const Eigen::VectorXf>(l.bias().data(), l.rows());
    layer.output = Eigen::VectorXf::Zero(l.rows());
    layers.push_back(std::move(layer));
  }
  layers_ = std::move(layers);
  kind_ = SnapshotObservationKind(s);
  feedforward_ = s.has_training_config() && s.training_config().estimator().enabled() &&
                 s.training_config().estimator().feedforward();
  obs_mean_ = Eigen::Map<const Eigen::VectorXf>(s.obs_mean().data(), s.obs_mean_size());
  obs_std_ = Eigen::Map<const Eigen::VectorXf>(s.obs_std().data(), s.obs_std_size());
  input_ = Eigen::VectorXf::Zero(s.obs_mean_size());
  obs_clip_ = s.obs_clip();
  log_std_ = Eigen::Map<const Eigen::Vector3f>(s.log_std().data());
  action_scale_ = Eigen::Map<const Eigen::Vector3f>(s.action_scale().data());
  policy_version_ = s.policy_version();
  return Status::Ok();
}

Eigen::Vector3f Policy::Mean(const Observation& raw) {
  // Nothing to run, or an observation of another kind: no thrust.
  if (!loaded() || raw.size() != obs_mean_.size()) return Eigen::Vector3f::Zero();
  input_ = ((raw - obs_mean_).cwiseQuotient(obs_std_)).cwiseMax(-obs_clip_).cwiseMin(obs_clip_);
  const Eigen::VectorXf* h = &input_;
  for (std::size_t l = 0; l < layers_.size(); ++l) {
    Layer& layer = layers_[l];
    layer.output.noalias() = layer.weight * *h;
    layer.output += layer.bias;
    if (l + 1 < layers_.size()) layer.output.array() = layer.output.array().tanh();
    h = &layer.output;
  }
  return *h;
}

Eigen::Vector3d Policy::Feedforward(const State& s, const Disturbance& d) const {
  if (!feedforward_) return Eigen::Vector3d::Zero();
  const double c = std::cos(s[kTheta]), sn = std::sin(s[kTheta]);
  const Eigen::Vector3d body(c * d[0] + sn * d[1], -sn * d[0] + c * d[1], d[2]);
  return -body.cwiseQuotient(action_scale_.cast<double>());
}

Eigen::Vector3d Policy::UnclippedAction(const State& state, const Disturbance& disturbance) {
  return Mean(Observe(kind_, state, disturbance)).cast<double>() + Feedforward(state, disturbance);
}

Eigen::Vector3d Policy::Act(const State& state, const Disturbance& disturbance) {
  return ClipAction(UnclippedAction(state, disturbance));
}

Status WritePolicy(const std::string& path, const pb::PolicySnapshot& snapshot) {
  std::string bytes;
  if (!snapshot.SerializeToString(&bytes)) return Status::Error("policy " + path + ": cannot serialize");
  if (Status s = WriteFileAtomically(path, bytes); !s.ok()) return Status::Error("policy " + path + ": " + s.message());
  return Status::Ok();
}

Status ParsePolicy(const std::string& bytes, const std::string& path, pb::PolicySnapshot* snapshot) {
  pb::PolicySnapshot parsed;
  if (!parsed.ParseFromString(bytes))
    return Status::Error("policy " + path + ": not a PolicySnapshot (cannot parse; truncated or corrupt)");
  if (Status status = ValidatePolicySnapshot(parsed); !status.ok())
    return Status::Error(path + ": " + status.message());
  *snapshot = std::move(parsed);
  return Status::Ok();
}

Status ReadPolicy(const std::string& path, pb::PolicySnapshot* snapshot) {
  std::string bytes;
  if (Status s = ReadFile(path, &bytes); !s.ok()) return Status::Error("policy " + path + ": " + s.message());
  return ParsePolicy(bytes, path, snapshot);
}

}  // namespace zerog
