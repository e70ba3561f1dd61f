// zerog export POLICY --onnx FILE: the deterministic policy as an ONNX model, for tools that run ONNX (onnxruntime
// and the lab's own stack). zerog act POLICY (--observations CSV | --states CSV | --fields): the same policy's
// clipped mean action, computed by zerog, to check an export against.
//
// The model (written with protobuf from ONNX's own onnx.proto, IR 7, opset 13):
//   input  obs     float32 [N, D]: the raw observation, in the snapshot's observation_fields order (zerog act
//                  --fields lists them)
//   output action  float32 [N, 3]: clip(mean, -1, 1), the normalized body-frame wrench [Fx, Fy, M] / action_scale
//   graph  clip((obs - obs_mean) / obs_std, -obs_clip, obs_clip), then Gemm + Tanh per hidden layer, Gemm, Clip.
// Not in the model: the feedforward of a policy trained with estimator.feedforward (minus the estimated load, in
// the body frame over action_scale, added before the clip), since the observation need not carry the load. The
// metadata says whether the policy has one.
#include <chrono>
#include <optional>
#include <cstdio>
#include <string>
#include <vector>

#include "common/args.h"
#include "common/files.h"
#include "common/named_csv.h"
#include "common/observation.h"
#include "common/policy.h"
#include "common/state_csv.h"
#include "deploy/cli/commands.h"
#include "deploy/cli/onnx_export.h"
#include "onnx/onnx.pb.h"

namespace zerog::cli {
namespace {

constexpr std::int64_t kOnnxIrVersion = 7;  // the IR that goes with opset 13
constexpr std::int64_t kOnnxOpset = 13;

pb::PolicySnapshot LoadPolicyOrThrow(const std::string& path) {
  pb::PolicySnapshot snapshot;
  const Status read = ReadPolicy(path, &snapshot);
  if (!read.ok()) throw UsageError(read.message());
  return snapshot;
}

bool HasFeedforward(const pb::PolicySnapshot& s) {
  return s.has_training_config() && s.training_config().estimator().enabled() &&
         s.training_config().estimator().feedforward();
}

// A float32 initializer of the given dims.
void AddTensor(onnx::GraphProto* graph, const std::string& name, const std::vector<std::int64_t>& dims,
               const std::vector<float>& values) {
  onnx::TensorProto* t = graph->add_initializer();
  t->set_name(name);
  t->set_data_type(onnx::TensorProto::FLOAT);
  for (std::int64_t d : dims) t->add_dims(d);
  for (float v : values) t->add_float_data(v);
}

template <typename Repeated>
std::vector<float> Floats(const Repeated& values) {
  return std::vector<float>(values.begin(), values.end());
}

onnx::NodeProto* AddNode(onnx::GraphProto* graph, const std::string& op, const std::vector<std::string>& inputs,
                         const std::string& output) {
  onnx::NodeProto* node = graph->add_node();
  node->set_op_type(op);
  node->set_name(output);
  for (const auto& in : inputs) node->add_input(in);
  node->add_output(output);
  return node;
}

// [N, D] float32, N free.
void SetBatchShape(onnx::ValueInfoProto* value, const std::string& name, std::int64_t width) {
  value->set_name(name);
  auto* tensor = value->mutable_type()->mutable_tensor_type();
  tensor->set_elem_type(onnx::TensorProto::FLOAT);
  tensor->mutable_shape()->add_dim()->set_dim_param("N");
  tensor->mutable_shape()->add_dim()->set_dim_value(width);
}

onnx::ModelProto PolicyToOnnx(const pb::PolicySnapshot& s) {
  onnx::ModelProto model;
  model.set_ir_version(kOnnxIrVersion);
  model.add_opset_import()->set_version(kOnnxOpset);
  model.set_producer_name("zerog");
  model.set_model_version(static_cast<std::int64_t>(s.policy_version()));
  model.set_doc_string("zerog policy version " + std::to_string(s.policy_version()) +
                       ": the clipped mean action [Fx, Fy, M] / action_scale for a raw observation");
  const auto meta = [&](const std::string& key, const std::string& value) {
    auto* p = model.add_metadata_props();
    p->set_key(key);
    p->set_value(value);
  };
  std::string fields, scale;
  for (const auto& f : s.observation_fields()) fields += (fields.empty() ? "" : ",") + f;
  for (float a : s.action_scale()) scale += (scale.empty() ? "" : ",") + std::to_string(a);
  meta("observation_fields", fields);
  meta("action_scale", scale);
  meta("policy_version", std::to_string(s.policy_version()));
  meta("weights_checksum", std::to_string(s.weights_checksum()));
  meta("feedforward", HasFeedforward(s) ? "add minus the body-frame load over action_scale before the clip" : "none");

  onnx::GraphProto* g = model.mutable_graph();
  g->set_name("zerog_policy");
  const auto inputs = static_cast<std::int64_t>(s.observation_fields_size());
  SetBatchShape(g->add_input(), "obs", inputs);
  SetBatchShape(g->add_output(), "action", kActionSize);

  AddTensor(g, "obs_mean", {inputs}, Floats(s.obs_mean()));
  AddTensor(g, "obs_std", {inputs}, Floats(s.obs_std()));
  AddTensor(g, "obs_clip_low", {}, {-s.obs_clip()});
  AddTensor(g, "obs_clip_high", {}, {s.obs_clip()});
  AddTensor(g, "action_low", {}, {-1.0f});
  AddTensor(g, "action_high", {}, {1.0f});
  AddNode(g, "Sub", {"obs", "obs_mean"}, "centred");
  AddNode(g, "Div", {"centred", "obs_std"}, "scaled");
  std::string h = "normalized";
  AddNode(g, "Clip", {"scaled", "obs_clip_low", "obs_clip_high"}, h);
  for (int l = 0; l < s.layers_size(); ++l) {
    const auto& layer = s.layers(l);
    const std::string w = "layer" + std::to_string(l) + "_weight", b = "layer" + std::to_string(l) + "_bias";
    AddTensor(g, w, {static_cast<std::int64_t>(layer.rows()), static_cast<std::int64_t>(layer.cols())},
              Floats(layer.weight()));  // out x in, row-major, as the snapshot stores it
    AddTensor(g, b, {static_cast<std::int64_t>(layer.rows())}, Floats(layer.bias()));
    const bool last = l + 1 == s.layers_size();
    const std::string affine = last ? "mean" : "layer" + std::to_string(l) + "_affine";
    onnx::NodeProto* gemm = AddNode(g, "Gemm", {h, w, b}, affine);
    auto* trans_b = gemm->add_attribute();  // h [N, in] x weight^T [in, out]
    trans_b->set_name("transB");
    trans_b->set_type(onnx::AttributeProto::INT);
    trans_b->set_i(1);
    h = affine;
    if (!last) {
      h = "layer" + std::to_string(l) + "_tanh";
      AddNode(g, "Tanh", {affine}, h);
    }
  }
  AddNode(g, "Clip", {"mean", "action_low", "action_high"}, "action");
  return model;
}

// One observation per CSV row, its columns named by the policy's observation_fields (in any order).
std::vector<Observation> ReadObservations(const std::string& path, const pb::PolicySnapshot& s) {
  std::string text;
  if (const Status read = ReadFile(path, &text); !read.ok()) throw UsageError(read.message());
  const std::vector<std::string> fields(s.observation_fields().begin(), s.observation_fields().end());
  std::string expected;
  for (const auto& f : fields) expected += (expected.empty() ? "" : ", ") + f;
  std::optional<NamedCsv> csv;
  if (const Status open = NamedCsv::Open(std::move(text), path, fields, expected + " (zerog act POLICY --fields)", &csv);
      !open.ok())
    throw UsageError(open.message());
  std::vector<Observation> out;
  std::vector<double> values;
  bool got_row = false;
  Status status = Status::Ok();
  while ((status = csv->Next(&values, &got_row)).ok() && got_row) {
    Observation o(static_cast<int>(values.size()));
    for (std::size_t k = 0; k < values.size(); ++k) o[static_cast<int>(k)] = static_cast<float>(values[k]);
    out.push_back(o);
  }
  if (!status.ok()) throw UsageError(status.message());
  if (out.empty()) throw UsageError(path + ": no observation rows after the header");
  return out;
}

}  // namespace

std::string OnnxModelBytes(const pb::PolicySnapshot& snapshot) {
  std::string bytes;
  if (!PolicyToOnnx(snapshot).SerializeToString(&bytes)) throw std::runtime_error("cannot serialize the ONNX model");
  return bytes;
}

int Export(const std::vector<std::string>& argv) {
  const Args args(argv, {"onnx"}, {});
  if (args.positional().size() != 1) throw UsageError("expected one POLICY file (a policy.pb that zerog train wrote)");
  const auto start = std::chrono::steady_clock::now();
  const pb::PolicySnapshot snapshot = LoadPolicyOrThrow(args.positional()[0]);
  const std::string out = args.Require("onnx");
  const std::string bytes = OnnxModelBytes(snapshot);
  WriteFileOrThrow(out, bytes);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("wrote %s: policy version %llu, input obs [N, %d] (%s), output action [N, 3], opset %lld, %zu bytes, "
              "%.3f s%s\n",
              out.c_str(), static_cast<unsigned long long>(snapshot.policy_version()),
              snapshot.observation_fields_size(), args.positional()[0].c_str(), static_cast<long long>(kOnnxOpset),
              bytes.size(), seconds,
              HasFeedforward(snapshot) ? "; the policy's feedforward is not in the model (see its metadata)" : "");
  return 0;
}

int Act(const std::vector<std::string>& argv) {
  const Args args(argv, {"observations", "states"}, {"fields"});
  if (args.positional().size() != 1) throw UsageError("expected one POLICY file (a policy.pb that zerog train wrote)");
  const pb::PolicySnapshot snapshot = LoadPolicyOrThrow(args.positional()[0]);
  const int sources = args.Has("fields") + args.Get("observations").has_value() + args.Get("states").has_value();
  if (sources != 1) throw UsageError("give one of --fields, --observations CSV or --states CSV");
  if (args.Has("fields")) {
    for (const auto& f : snapshot.observation_fields()) std::printf("%s\n", f.c_str());
    return 0;
  }
  Policy policy;
  if (const Status loaded = policy.Load(snapshot); !loaded.ok()) throw UsageError(loaded.message());
  std::vector<Observation> observations;
  if (const auto path = args.Get("observations")) {
    observations = ReadObservations(*path, snapshot);
  } else {
    if (policy.observation_kind() != pb::PAPER_STATE)
      throw UsageError("--states: this policy also observes the estimated load (" +
                       std::to_string(snapshot.observation_fields_size()) +
                       " fields); give --observations CSV with the columns zerog act --fields lists");
    std::string text;
    std::vector<State> states;
    Status read = ReadFile(*args.Get("states"), &text);
    if (read.ok()) read = ParseStates(text, *args.Get("states"), &states);
    if (!read.ok()) throw UsageError(read.message());
    for (const State& s : states) observations.push_back(Observe(pb::PAPER_STATE, s, Disturbance::Zero()));
  }
  std::printf("a_fx,a_fy,a_m\n");
  for (const Observation& o : observations) {
    const Action a = ClipAction(policy.Mean(o).cast<double>());
    std::printf("%.9g,%.9g,%.9g\n", a[0] + 0.0, a[1] + 0.0, a[2] + 0.0);  // + 0.0 prints -0 as 0
  }
  return 0;
}

}  // namespace zerog::cli
