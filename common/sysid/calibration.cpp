#include "common/sysid/calibration.h"

#include <google/protobuf/text_format.h>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <tuple>

#include "common/files.h"

namespace zerog {
namespace {

std::string Num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

enum class Sign { kAny, kPositive, kNonNegative };

Status Check(const std::string& name, const pb::Estimate& e, Sign sign) {
  const double v = e.value();
  const bool ok = std::isfinite(v) && (sign == Sign::kAny || (sign == Sign::kPositive ? v > 0 : v >= 0));
  if (!ok)
    return Status::Error(name + ": " + Num(v) + ": expected a finite value" +
                         (sign == Sign::kAny ? "" : sign == Sign::kPositive ? " > 0" : " >= 0"));
  if (!(std::isfinite(e.std_dev()) && e.std_dev() >= 0))
    return Status::Error(name + ".std_dev: " + Num(e.std_dev()) + ": expected a finite value >= 0");
  return Status::Ok();
}

}  // namespace

Status ValidateCalibration(const pb::Calibration& c) {
  for (const auto& [name, e, sign] : {std::tuple{"mass_kg", &c.mass_kg(), Sign::kPositive},
                                      std::tuple{"inertia_kgm2", &c.inertia_kgm2(), Sign::kPositive},
                                      std::tuple{"tilt_x_deg", &c.tilt_x_deg(), Sign::kAny},
                                      std::tuple{"tilt_y_deg", &c.tilt_y_deg(), Sign::kAny}})
    if (Status s = Check(name, *e, sign); !s.ok()) return s;
  if (std::abs(c.tilt_x_deg().value()) > 5 || std::abs(c.tilt_y_deg().value()) > 5)
    return Status::Error("tilt_x_deg, tilt_y_deg: " + Num(c.tilt_x_deg().value()) + ", " +
                         Num(c.tilt_y_deg().value()) + ": expected values in [-5, 5]");
  if (c.force_scale_size() != kNozzleCount)
    return Status::Error("force_scale: " + std::to_string(c.force_scale_size()) + " values: expected " +
                         std::to_string(kNozzleCount));
  for (int i = 0; i < kNozzleCount; ++i)
    // 0 is a failed nozzle, measured as such.
    if (Status s = Check("force_scale[" + std::to_string(i) + "]", c.force_scale(i), Sign::kNonNegative); !s.ok())
      return s;
  if (c.has_valve_open_delay_s() != c.has_valve_close_delay_s())
    return Status::Error("valve_open_delay_s, valve_close_delay_s: expected both or neither");
  for (const auto& [name, e] : {std::pair{"valve_open_delay_s", &c.valve_open_delay_s()},
                                std::pair{"valve_close_delay_s", &c.valve_close_delay_s()}}) {
    if (Status s = Check(name, *e, Sign::kAny); !s.ok()) return s;
    if (std::abs(e->value()) > kMaxValveDelayS)
      return Status::Error(std::string(name) + ": " + Num(e->value()) + ": expected a value in [-" +
                           Num(kMaxValveDelayS) + ", " + Num(kMaxValveDelayS) + "] s");
  }
  return Status::Ok();
}

Status ReadCalibration(const std::string& path, pb::Calibration* out) {
  std::string text;
  if (Status s = ReadFile(path, &text); !s.ok()) return s;
  return ParseCalibration(text, path, out);
}

Status ParseCalibration(const std::string& text, const std::string& source, pb::Calibration* out) {
  if (!google::protobuf::TextFormat::ParseFromString(text, out))
    return Status::Error(source + ": not a zerog.pb.Calibration in protobuf text format");
  if (Status s = ValidateCalibration(*out); !s.ok()) return Status::Error(source + ": " + s.message());
  return Status::Ok();
}

Status ApplyCalibration(const pb::Calibration& c, pb::ExperimentConfig* config) {
  if (Status s = ValidateCalibration(c); !s.ok()) return s;
  const double m = c.mass_kg().value(), j = c.inertia_kgm2().value();
  config->mutable_platform()->set_mass_kg(m);
  config->mutable_platform()->set_inertia_kgm2(j);
  auto* u = config->mutable_uncertainty();
  auto* me = u->mutable_model_error();
  me->set_enabled(true);
  me->set_mass_frac(std::max(kMinMassFrac, kCalibrationSigmas * c.mass_kg().std_dev() / m));
  me->set_inertia_frac(std::max(kMinInertiaFrac, kCalibrationSigmas * c.inertia_kgm2().std_dev() / j));
  auto* tilt = u->mutable_tilt();
  tilt->set_enabled(true);
  tilt->set_centre_x_deg(c.tilt_x_deg().value());
  tilt->set_centre_y_deg(c.tilt_y_deg().value());
  tilt->set_max_deg(
      std::max(kMinTiltDeg, kCalibrationSigmas * std::max(c.tilt_x_deg().std_dev(), c.tilt_y_deg().std_dev())));
  auto* n = u->mutable_nozzles();
  if (!n->enabled()) {  // keep a config's misalignment and failure odds; none when it had no nozzle randomization
    n->set_max_misalignment_deg(0);
    n->set_failed_probability(0);
  }
  n->set_enabled(true);
  double frac = kMinForceScaleFrac;
  n->clear_force_scale_centre();
  for (int i = 0; i < kNozzleCount; ++i) {
    frac = std::max(frac, kCalibrationSigmas * c.force_scale(i).std_dev() / std::max(c.force_scale(i).value(), 0.1));
    n->add_force_scale_centre(c.force_scale(i).value());
  }
  frac = std::min(frac, 0.9);
  n->set_min_force_scale(1 - frac);
  n->set_max_force_scale(1 + frac);
  if (c.has_valve_open_delay_s()) {  // every nozzle's delays drawn around the measured pair (never below 0)
    auto* v = u->mutable_valve_timing();
    v->set_enabled(true);
    const auto range = [](const pb::Estimate& e, double* lo, double* hi) {
      const double half = std::max(kMinValveDelayS, kCalibrationSigmas * e.std_dev());
      *lo = 1e3 * std::max(0.0, e.value() - half);
      *hi = 1e3 * std::max(0.0, e.value() + half);
    };
    double lo, hi;
    range(c.valve_open_delay_s(), &lo, &hi);
    v->set_min_open_delay_ms(lo);
    v->set_max_open_delay_ms(hi);
    range(c.valve_close_delay_s(), &lo, &hi);
    v->set_min_close_delay_ms(lo);
    v->set_max_close_delay_ms(hi);
  }
  return Status::Ok();
}

PlatformTruth TruthFromCalibration(const pb::Calibration& c) {
  PlatformTruth t;
  t.mass_kg = c.mass_kg().value();
  t.inertia_kgm2 = c.inertia_kgm2().value();
  t.tilt_accel_mps2 = kGravityMps2 * Eigen::Vector2d(std::sin(DegToRad(c.tilt_x_deg().value())),
                                                 std::sin(DegToRad(c.tilt_y_deg().value())));
  for (int i = 0; i < kNozzleCount && i < c.force_scale_size(); ++i) t.force_scale[i] = c.force_scale(i).value();
  if (c.has_valve_open_delay_s()) {
    t.open_delay_s.fill(std::max(0.0, c.valve_open_delay_s().value()));
    t.close_delay_s.fill(std::max(0.0, c.valve_close_delay_s().value()));
  }
  return t;
}

}  // namespace zerog
