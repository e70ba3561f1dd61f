// A measured platform (protos/calibration.proto, written by zerog sysid) applied to the experiment config: the
// MPC's nominal model becomes the measured one and the randomization is centred on the estimates. The same
// message read as a true platform drives `zerog simulate --truth` and `zerog eval --truth`.
#pragma once

#include <string>

#include "calibration.pb.h"
#include "common/platform.h"
#include "common/status.h"
#include "experiment.pb.h"

namespace zerog {

// Widths of the randomization around the estimates: 3 sigma, never below a floor (gas burns a percent of the
// mass in a run; 0.01 deg is as fine as the fit resolves the tilt).
constexpr double kCalibrationSigmas = 3;
constexpr double kMinMassFrac = 0.01, kMinInertiaFrac = 0.02, kMinTiltDeg = 0.01, kMinForceScaleFrac = 0.02;
// Valve delays: the randomization's half-width floor (nozzles differ by about this), and the largest accepted.
constexpr double kMinValveDelayS = 0.0005, kMaxValveDelayS = 0.05;

// Every estimate finite, mass and inertia > 0, 8 nozzle scales >= 0 (0: failed), std devs >= 0; else
// "field: value: expected".
Status ValidateCalibration(const pb::Calibration& calibration);
// Reads and validates a calibration in protobuf text format; the error names the file.
Status ReadCalibration(const std::string& path, pb::Calibration* out);
// Same for text already in memory; `source` names it in the error.
Status ParseCalibration(const std::string& text, const std::string& source, pb::Calibration* out);

// platform.mass_kg and inertia_kgm2 := the estimates (the MPC's model); model_error, tilt and nozzle ranges
// centred on the estimates with half-widths max(3 sigma, floor); measured valve delays turn on
// uncertainty.valve_timing around them. Misalignment and failure odds stay as they were. An invalid calibration
// (ValidateCalibration's error) leaves the config untouched.
Status ApplyCalibration(const pb::Calibration& calibration, pb::ExperimentConfig* config);

// The platform the calibration describes, taken as the truth (no misalignment, no failed nozzle; the valve
// delays, when measured, on every nozzle, negative ones as 0).
PlatformTruth TruthFromCalibration(const pb::Calibration& calibration);

}  // namespace zerog
