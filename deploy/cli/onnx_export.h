// A policy snapshot as an ONNX model (zerog export): its graph is described in deploy/cli/export.cpp.
#pragma once

#include <string>

#include "policy.pb.h"

namespace zerog::cli {

// The serialized onnx.ModelProto of a valid snapshot (ValidatePolicySnapshot).
std::string OnnxModelBytes(const pb::PolicySnapshot& snapshot);

}  // namespace zerog::cli
