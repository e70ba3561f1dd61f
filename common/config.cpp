#include "common/config.h"

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/tokenizer.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>
#include <google/protobuf/text_format.h>

#include <cmath>
#include <functional>
#include <iomanip>
#include <sstream>

#include "common/files.h"
#include "common/fnv.h"
#include "common/thrusters.h"

namespace zerog {
namespace {

// Collects the parser's errors with line and column, so that the message points into the file.
class TextErrors : public google::protobuf::io::ErrorCollector {
 public:
  void AddError(int line, int column, const std::string& message) override {
    if (text_.empty()) text_ = "line " + std::to_string(line + 1) + ":" + std::to_string(column + 1) + ": " + message;
  }
  void AddWarning(int, int, const std::string&) override {}
  const std::string& text() const { return text_; }

 private:
  std::string text_;
};

std::string Num(double v) {
  std::ostringstream s;
  s << std::setprecision(10) << v;
  return s.str();
}

// Accumulates the first failed check; each check names the field, its value and what is allowed.
class Checker {
 public:
  bool ok() const { return error_.empty(); }
  Status status() const { return ok() ? Status::Ok() : Status::Error(error_); }

  void Fail(const std::string& field, const std::string& value, const std::string& expected) {
    if (error_.empty()) error_ = field + ": " + value + ": expected " + expected;
  }
  void Positive(const std::string& field, double v) {
    if (!(std::isfinite(v) && v > 0)) Fail(field, Num(v), "a finite value > 0");
  }
  void NonNegative(const std::string& field, double v) {
    if (!(std::isfinite(v) && v >= 0)) Fail(field, Num(v), "a finite value >= 0");
  }
  void InRange(const std::string& field, double v, double lo, double hi) {
    if (!(std::isfinite(v) && v >= lo && v <= hi)) Fail(field, Num(v), "a value in [" + Num(lo) + ", " + Num(hi) + "]");
  }
  void Finite(const std::string& field, double v) {
    if (!std::isfinite(v)) Fail(field, Num(v), "a finite value");
  }
  template <typename Repeated>
  void PositiveList(const std::string& field, const Repeated& list, int size) {
    if (list.size() != size) {
      Fail(field, std::to_string(list.size()) + " values", std::to_string(size) + " values");
      return;
    }
    for (int i = 0; i < size; ++i) Positive(field + "[" + std::to_string(i) + "]", list[i]);
  }

 private:
  std::string error_;
};

void CheckUncertainty(const pb::Uncertainty& u, Checker& c) {
  const auto& i = u.initial();
  c.NonNegative("uncertainty.initial.max_position_m", i.max_position_m());
  c.NonNegative("uncertainty.initial.max_velocity_mps", i.max_velocity_mps());
  c.InRange("uncertainty.initial.max_attitude_deg", i.max_attitude_deg(), 0, 180);
  c.NonNegative("uncertainty.initial.max_rate_degps", i.max_rate_degps());
  if (u.tilt().enabled()) {
    c.InRange("uncertainty.tilt.max_deg", u.tilt().max_deg(), 0, 5);
    c.InRange("uncertainty.tilt.centre_x_deg", u.tilt().centre_x_deg(), -5, 5);
    c.InRange("uncertainty.tilt.centre_y_deg", u.tilt().centre_y_deg(), -5, 5);
  }
  if (u.pushes().enabled()) {
    const auto& p = u.pushes();
    c.InRange("uncertainty.pushes.max_count", p.max_count(), 0, 100);
    c.NonNegative("uncertainty.pushes.max_dv_mps", p.max_dv_mps());
    c.NonNegative("uncertainty.pushes.max_dw_degps", p.max_dw_degps());
    c.NonNegative("uncertainty.pushes.earliest_s", p.earliest_s());
    if (!(p.latest_s() >= p.earliest_s()))
      c.Fail("uncertainty.pushes.latest_s", Num(p.latest_s()), ">= earliest_s (" + Num(p.earliest_s()) + ")");
  }
  if (u.model_error().enabled()) {
    c.InRange("uncertainty.model_error.mass_frac", u.model_error().mass_frac(), 0, 0.9);
    c.InRange("uncertainty.model_error.inertia_frac", u.model_error().inertia_frac(), 0, 0.9);
  }
  if (u.nozzles().enabled()) {
    const auto& n = u.nozzles();
    c.InRange("uncertainty.nozzles.min_force_scale", n.min_force_scale(), 0, 2);
    if (!(n.max_force_scale() >= n.min_force_scale() && n.max_force_scale() <= 2))
      c.Fail("uncertainty.nozzles.max_force_scale", Num(n.max_force_scale()),
             "a value in [min_force_scale (" + Num(n.min_force_scale()) + "), 2]");
    c.InRange("uncertainty.nozzles.max_misalignment_deg", n.max_misalignment_deg(), 0, 45);
    c.InRange("uncertainty.nozzles.failed_probability", n.failed_probability(), 0, 1);
    if (n.force_scale_centre_size() > 0 && n.force_scale_centre_size() != kNozzleCount)
      c.Fail("uncertainty.nozzles.force_scale_centre", std::to_string(n.force_scale_centre_size()) + " values",
             "0 or " + std::to_string(kNozzleCount) + " values");
    for (int k = 0; k < n.force_scale_centre_size(); ++k)  // 0 = a failed nozzle, as measured
      c.InRange("uncertainty.nozzles.force_scale_centre[" + std::to_string(k) + "]", n.force_scale_centre(k), 0, 2);
    c.InRange("uncertainty.nozzles.weak_probability", n.weak_probability(), 0, 1);
    if (n.weak_probability() > 0) {
      c.InRange("uncertainty.nozzles.weak_min_scale", n.weak_min_scale(), 0, 1);
      if (!(n.weak_max_scale() >= n.weak_min_scale() && n.weak_max_scale() <= 1))
        c.Fail("uncertainty.nozzles.weak_max_scale", Num(n.weak_max_scale()),
               "a value in [weak_min_scale (" + Num(n.weak_min_scale()) + "), 1]");
    }
  }
  if (u.sensing().enabled()) {
    c.NonNegative("uncertainty.sensing.position_noise_m", u.sensing().position_noise_m());
    c.NonNegative("uncertainty.sensing.attitude_noise_deg", u.sensing().attitude_noise_deg());
  }
  if (u.valve_timing().enabled()) {
    const auto& v = u.valve_timing();
    c.InRange("uncertainty.valve_timing.min_open_delay_ms", v.min_open_delay_ms(), 0, 100);
    if (!(v.max_open_delay_ms() >= v.min_open_delay_ms() && v.max_open_delay_ms() <= 100))
      c.Fail("uncertainty.valve_timing.max_open_delay_ms", Num(v.max_open_delay_ms()),
             "a value in [min_open_delay_ms (" + Num(v.min_open_delay_ms()) + "), 100]");
    c.InRange("uncertainty.valve_timing.min_close_delay_ms", v.min_close_delay_ms(), 0, 100);
    if (!(v.max_close_delay_ms() >= v.min_close_delay_ms() && v.max_close_delay_ms() <= 100))
      c.Fail("uncertainty.valve_timing.max_close_delay_ms", Num(v.max_close_delay_ms()),
             "a value in [min_close_delay_ms (" + Num(v.min_close_delay_ms()) + "), 100]");
  }
}

void CheckMpc(const pb::ExperimentConfig& config, Checker& c) {
  const auto& m = config.mpc();
  c.InRange("mpc.horizon_steps", m.horizon_steps(), 1, 1000);
  c.Positive("mpc.step_s", m.step_s());
  c.PositiveList("mpc.state_weight", m.state_weight(), 6);
  c.PositiveList("mpc.input_weight", m.input_weight(), 3);
  if (m.units() == pb::MpcParams::SCALED) {
    c.Positive("mpc.position_scale_m", m.position_scale_m());
    c.Positive("mpc.velocity_scale_mps", m.velocity_scale_mps());
    c.Positive("mpc.attitude_scale_deg", m.attitude_scale_deg());
    c.Positive("mpc.rate_scale_degps", m.rate_scale_degps());
  } else if (m.units() != pb::MpcParams::SI_LITERAL) {
    c.Fail("mpc.units", pb::MpcParams::Units_Name(m.units()), "SCALED or SI_LITERAL");
  }
  if (m.walls()) {
    const double r = config.platform().radius_m();
    if (!(m.floor_x_m() > 2 * r)) c.Fail("mpc.floor_x_m", Num(m.floor_x_m()), "> twice platform.radius_m");
    if (!(m.floor_y_m() > 2 * r)) c.Fail("mpc.floor_y_m", Num(m.floor_y_m()), "> twice platform.radius_m");
  }
}

void CheckEstimator(const pb::ExperimentConfig& config, Checker& c) {
  const auto& e = config.estimator();
  if (e.enabled()) {
    c.InRange("estimator.pose_rate_hz", e.pose_rate_hz(), 1, 10000);
    if (c.ok() && !(e.pose_rate_hz() * config.control_period_s() >= 1))
      c.Fail("estimator.pose_rate_hz", Num(e.pose_rate_hz()),
             "at least one pose per control_period_s (" + Num(config.control_period_s()) + " s)");
    c.Positive("estimator.position_noise_m", e.position_noise_m());
    c.Positive("estimator.attitude_noise_deg", e.attitude_noise_deg());
    c.Positive("estimator.force_noise_n", e.force_noise_n());
    c.Positive("estimator.torque_noise_nm", e.torque_noise_nm());
    c.Positive("estimator.force_drift_n", e.force_drift_n());
    c.Positive("estimator.torque_drift_nm", e.torque_drift_nm());
    c.Positive("estimator.initial_force_n", e.initial_force_n());
    c.Positive("estimator.initial_torque_nm", e.initial_torque_nm());
    c.NonNegative("estimator.integral_gain", e.integral_gain());
    c.NonNegative("estimator.integral_torque_gain", e.integral_torque_gain());
    c.NonNegative("estimator.integral_limit_n", e.integral_limit_n());
    c.NonNegative("estimator.integral_limit_nm", e.integral_limit_nm());
    c.NonNegative("estimator.integral_zone_m", e.integral_zone_m());
    c.NonNegative("estimator.integral_zone_deg", e.integral_zone_deg());
    c.NonNegative("estimator.integral_zone_mps", e.integral_zone_mps());
    c.NonNegative("estimator.integral_zone_degps", e.integral_zone_degps());
    c.NonNegative("estimator.failed_nozzle_evidence", e.failed_nozzle_evidence());
    if (e.failed_nozzle_evidence() > 0) c.Positive("estimator.failed_nozzle_memory_s", e.failed_nozzle_memory_s());
    // 1 would be the all-work hypothesis again; 0 is none.
    c.InRange("estimator.failed_nozzle_weak_scale", e.failed_nozzle_weak_scale(), 0, 0.99);
    c.NonNegative("estimator.jump_threshold", e.jump_threshold());
    if (e.jump_threshold() > 0) {
      c.NonNegative("estimator.jump_slack", e.jump_slack());
      c.Positive("estimator.jump_rate_mps", e.jump_rate_mps());
      c.Positive("estimator.jump_rate_degps", e.jump_rate_degps());
    }
  }
  if (e.feedforward() && !e.enabled())
    c.Fail("estimator.feedforward", "true", "estimator.enabled (it cancels the estimator's disturbance)");
  if (config.mpc().offset_free() && !e.enabled())
    c.Fail("mpc.offset_free", "true", "estimator.enabled (the offset-free MPC plans with its disturbance)");
  const auto kind = config.observation();
  if (kind != pb::OBSERVATION_UNSPECIFIED && kind != pb::PAPER_STATE && kind != pb::STATE_AND_DISTURBANCE)
    c.Fail("observation", std::to_string(kind), "PAPER_STATE or STATE_AND_DISTURBANCE");
  if (kind == pb::STATE_AND_DISTURBANCE && !e.enabled())
    c.Fail("observation", "STATE_AND_DISTURBANCE", "estimator.enabled (the disturbance comes from the estimator)");
}

void CheckReward(const pb::RewardParams& r, Checker& c) {
  if (r.reference() != pb::RewardParams::MPC && r.reference() != pb::RewardParams::ZERO)
    c.Fail("reward.reference", pb::RewardParams::Reference_Name(r.reference()), "MPC or ZERO");
  if (r.error_units() != pb::RewardParams::MPC_SCALED && r.error_units() != pb::RewardParams::SI)
    c.Fail("reward.error_units", pb::RewardParams::ErrorUnits_Name(r.error_units()), "MPC_SCALED or SI");
  c.PositiveList("reward.derivative_weight", r.derivative_weight(), 3);
  c.PositiveList("reward.action_weight", r.action_weight(), 3);
  c.NonNegative("reward.attitude_bonus", r.attitude_bonus());
  c.NonNegative("reward.position_bonus", r.position_bonus());
  c.Positive("reward.k_initial", r.k_initial());
  c.NonNegative("reward.k_rate", r.k_rate());  // k(t) must not decrease
  c.Positive("reward.scale", r.scale());
}

void CheckPpo(const pb::PpoParams& p, Checker& c) {
  c.InRange("ppo.episodes_per_batch", p.episodes_per_batch(), 1, 1e6);
  c.InRange("ppo.total_episodes", static_cast<double>(p.total_episodes()), 1, 1e9);
  if (!(p.gamma() > 0 && p.gamma() < 1)) c.Fail("ppo.gamma", Num(p.gamma()), "a value in (0, 1)");
  c.InRange("ppo.gae_lambda", p.gae_lambda(), 0, 1);
  c.Positive("ppo.kl_target", p.kl_target());
  if (!(p.kl_adapt_factor() > 1)) c.Fail("ppo.kl_adapt_factor", Num(p.kl_adapt_factor()), "a value > 1");
  c.InRange("ppo.clip_min", p.clip_min(), 1e-6, 1);
  c.InRange("ppo.clip_max", p.clip_max(), p.clip_min(), 1);
  c.InRange("ppo.clip_initial", p.clip_initial(), p.clip_min(), p.clip_max());
  c.Positive("ppo.lr_min", p.lr_min());
  c.InRange("ppo.lr_max", p.lr_max(), p.lr_min(), 1);
  c.InRange("ppo.lr_initial", p.lr_initial(), p.lr_min(), p.lr_max());
  c.Positive("ppo.critic_lr", p.critic_lr());
  c.InRange("ppo.epochs", p.epochs(), 1, 1000);
  c.InRange("ppo.minibatch_size", p.minibatch_size(), 1, 1e7);
  if (!(p.kl_early_stop() > 1)) c.Fail("ppo.kl_early_stop", Num(p.kl_early_stop()), "a value > 1 (times kl_target)");
  c.InRange("ppo.initial_log_std", p.initial_log_std(), -10, 2);
  c.InRange("ppo.checkpoint_every", p.checkpoint_every(), 1, 1e6);
  c.InRange("ppo.eval_every", p.eval_every(), 1, 1e6);
  c.InRange("ppo.eval_episodes", p.eval_episodes(), 1, 1e6);
  if (!pb::UpdatePrecision_IsValid(p.update_precision()))
    c.Fail("ppo.update_precision", std::to_string(p.update_precision()), "FLOAT32 or BFLOAT16_HIDDEN");
  // ppo.overlap_collection needs no check: it works with any batch size and budget (a budget of one batch just has
  // nothing to overlap, and --episodes may raise it on a resume), and the decoupled loss with any epochs, minibatch,
  // clip and KL settings; a worker process's --max-lag only adds to its lag, which the loss's weights account for.
}

}  // namespace

Status ValidateConfig(const pb::ExperimentConfig& config) {
  Checker c;
  if (config.name().empty()) c.Fail("name", "\"\"", "a non-empty run name");
  c.Positive("control_period_s", config.control_period_s());

  c.Positive("platform.mass_kg", config.platform().mass_kg());
  c.Positive("platform.inertia_kgm2", config.platform().inertia_kgm2());
  c.Positive("platform.radius_m", config.platform().radius_m());

  const auto& t = config.thrusters();
  c.Positive("thrusters.nozzle_force_n", t.nozzle_force_n());
  c.Positive("thrusters.anchor_radius_m", t.anchor_radius_m());
  c.InRange("thrusters.first_anchor_deg", t.first_anchor_deg(), -360, 360);

  const auto& p = config.pwpf();
  c.Positive("pwpf.rate_hz", p.rate_hz());
  if (c.ok()) {
    const double substeps = config.control_period_s() * p.rate_hz();
    if (std::abs(substeps - std::round(substeps)) > 1e-6 || std::round(substeps) < 1 || std::round(substeps) > 255)
      c.Fail("pwpf.rate_hz", Num(p.rate_hz()), "a whole number (1..255) of modulation periods per control_period_s (" +
                                                   Num(config.control_period_s()) + " s)");
  }
  c.Positive("pwpf.km", p.km());
  c.Positive("pwpf.tm_s", p.tm_s());
  c.Positive("pwpf.u_on", p.u_on());
  if (!(p.u_off() >= 0 && p.u_off() < p.u_on()))
    c.Fail("pwpf.u_off", Num(p.u_off()), "a value in [0, u_on) (u_on = " + Num(p.u_on()) + ")");
  if (c.ok() && !(p.u_on() < p.km()))
    c.Fail("pwpf.u_on", Num(p.u_on()), "< km (" + Num(p.km()) + "), or the nozzle never fires");

  c.Positive("limits.force_n", config.limits().force_n());
  c.Positive("limits.torque_nm", config.limits().torque_nm());
  if (c.ok() && !ThrusterLayout(t).RealizesBox(config.limits().force_n(), config.limits().torque_nm()))
    c.Fail("limits", "force_n " + Num(config.limits().force_n()) + ", torque_nm " + Num(config.limits().torque_nm()),
           "a wrench box the 8 nozzles can realize (sqrt(2) force_n + torque_nm / anchor_radius_m <= "
           "4 nozzle_force_n)");

  CheckUncertainty(config.uncertainty(), c);
  CheckMpc(config, c);
  CheckEstimator(config, c);
  CheckReward(config.reward(), c);

  const auto& s = config.success();
  c.Positive("success.position_m", s.position_m());
  c.Positive("success.velocity_mps", s.velocity_mps());
  c.Positive("success.attitude_deg", s.attitude_deg());
  c.Positive("success.rate_degps", s.rate_degps());
  c.Positive("success.train_time_limit_s", s.train_time_limit_s());
  c.Positive("success.test_time_limit_s", s.test_time_limit_s());
  c.InRange("success.train_hold_s", s.train_hold_s(), 0, s.train_time_limit_s());

  CheckPpo(config.ppo(), c);
  return c.status();
}

Status ValidatePpoParams(const pb::PpoParams& ppo) {
  Checker c;
  CheckPpo(ppo, c);
  return c.status();
}

pb::ExperimentConfig ParseConfig(const std::string& text, const std::string& source) {
  pb::ExperimentConfig config;
  google::protobuf::TextFormat::Parser parser;
  TextErrors errors;
  parser.RecordErrorsTo(&errors);
  if (!parser.ParseFromString(text, &config))
    throw ConfigError(source + ": " + (errors.text().empty() ? "not a valid ExperimentConfig" : errors.text()));
  if (const Status s = ValidateConfig(config); !s.ok()) throw ConfigError(source + ": " + s.message());
  return config;
}

pb::ExperimentConfig LoadConfig(const std::string& path) {
  std::string text;
  if (const Status s = ReadFile(path, &text); !s.ok())
    throw ConfigError(s.message() + " (expected a readable text-format ExperimentConfig)");
  return ParseConfig(text, path);
}

std::string ConfigToText(const pb::ExperimentConfig& config) {
  std::string text;
  google::protobuf::TextFormat::PrintToString(config, &text);
  return text;
}

std::string ConfigHash(const pb::ExperimentConfig& config) {
  // FNV-1a (common/fnv.h) over the deterministic binary form: stable for equal configs on one build.
  std::string bytes;
  google::protobuf::io::StringOutputStream stream(&bytes);
  {
    google::protobuf::io::CodedOutputStream out(&stream);
    out.SetSerializationDeterministic(true);
    config.SerializeToCodedStream(&out);
  }
  // The first release started from this basis, a digit short of FNV's; kept so that the config_hash of older
  // snapshots still matches.
  constexpr std::uint64_t kConfigHashBasis = 1469598103934665603ull;
  const std::uint64_t h = Fnv1a(bytes, kConfigHashBasis);
  std::ostringstream s;
  s << std::hex << std::setw(16) << std::setfill('0') << h;
  return s.str();
}

}  // namespace zerog
