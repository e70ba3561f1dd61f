// System identification: the platform's mass, yaw inertia, floor tilt and per-nozzle thrust, fitted to recorded
// poses and nozzle states by nonlinear least squares (Ceres) through the model of eq. (7)-(8).
//
// Multiple shooting: the recording is cut into segments of FitOptions::segment_s; each segment starts from its own
// fitted state (pose and velocities, which the recording lacks) and is integrated through the recorded nozzle
// history; every recorded pose is a residual, weighted by the motion capture's noise and robustified (Huber) one by
// one, so outliers lose their pull. Standard deviations come from Ceres' covariance at the solution.
//
// Pose alone sees thrust / mass, thrust / inertia and the tilt: scaling mass, inertia and every nozzle's thrust by
// the same factor leaves the motion unchanged. One anchor tells them apart: a weighed mass, or (default) the
// convention that the nozzles' mean thrust is nominal; then mass and inertia are the effective values that the
// MPC, which plans with nominal thrust, needs.
//
// Valve timing: with a recording's valve events (the commands and their times, common/sysid/excitation.h's ValveEvent)
// each nozzle's thrust is integrated from its commanded opening + open delay to its commanded closing + close
// delay, and the two delays (one pair for all nozzles) are estimated with the rest. Their sum shifts every
// pulse in time, their difference shortens it; the second is told from the thrust only by pulses of different
// lengths. Without events a recording's n0..n7 fractions are spread over their rows, as before, and say nothing
// about the delays.
#pragma once

#include <string>
#include <vector>

#include "calibration.pb.h"
#include "common/status.h"
#include "common/sysid/excitation.h"
#include "experiment.pb.h"

namespace zerog::sysid {

struct Recording {
  std::string source;               // file name, for messages
  std::vector<PoseSample> samples;  // strictly increasing time; theta wrapped or not
  // The commanded valve switches on the samples' time base, in time order; when present they, not the samples'
  // n0..n7, say when each nozzle was commanded open.
  std::vector<ValveEvent> events;
  std::string events_source;        // empty: no events
};

// Reads a recording CSV by header name: time_s, x, y, theta (SI, radians) and n0..n7 (fraction of the interval to
// the next row each nozzle was open, 0..1); other columns are ignored, so `zerog simulate`'s trajectory.csv and the
// edge agent's telemetry log both qualify. Errors read "FILE:LINE: column 'x': 'nan': expected ...".
Status ParseRecording(const std::string& text, const std::string& source, Recording* out);
// Reads a valve events CSV by header name: time_s (finite, never decreasing), nozzle (0..7), open (0 or 1).
// Errors read "FILE:LINE: column 'nozzle': '9': expected a nozzle 0..7" and the like.
Status ParseValveEvents(const std::string& text, const std::string& source, std::vector<ValveEvent>* out);
// The pose log, and its events file (ValveEventsPath) when one exists.
Status ReadRecording(const std::string& path, Recording* out);

struct FitOptions {
  double segment_s = 2.0;                       // multiple-shooting segment length
  double position_noise_m = 0.001;              // residual weights: the motion capture's noise (1 sigma)
  double attitude_noise_deg = 0.1;
  double huber_sigmas = 3.0;                    // robust loss: quadratic within this many sigmas, linear beyond
  double weighed_mass_kg = 0;                   // > 0: the anchor is this weighed mass (else mean nozzle scale = 1)
  double weighed_mass_std_kg = 0.005;
  double min_nozzle_open_s = 0.3;               // a nozzle open less than this is reported unobservable
  double max_relative_std = 0.2;                // mass, inertia, nozzle scales: std / value above this = unobservable
  double max_tilt_std_deg = 0.05;
  bool fit_valve_delays = true;                 // with valve events; false: thrust exactly as commanded
  double max_delay_std_s = 0.001;               // a valve delay's std dev above this = unobservable
  double min_pulse_length_spread_s = 0.02;      // the delays need one nozzle's pulses this much apart in length
  int max_iterations = 50;
  int threads = 1;

  // Ok, or the first option out of range and what it must be.
  Status IsValid() const;
};

// Options from the config: noise weights from uncertainty.sensing (when enabled).
FitOptions FitOptionsFromConfig(const pb::ExperimentConfig& config);

struct FitSummary {
  bool ok = false;                        // the calibration is usable
  std::string message;                    // why not ("parameter inertia_kgm2 is not observable: ...")
  std::vector<std::string> unobservable;  // parameter names
  pb::Calibration calibration;            // estimates, std devs, residual (filled when ok)
  double fit_seconds = 0;                 // solve + covariance
  int iterations = 0;
  std::string BriefReport() const;
};

// Fits one platform to all recordings together; config gives the nozzle layout and the nominal starting point.
// Never throws on bad data: a failed fit returns ok = false with the reason.
FitSummary Fit(const std::vector<Recording>& recordings, const pb::ExperimentConfig& config,
               const FitOptions& options);

}  // namespace zerog::sysid
