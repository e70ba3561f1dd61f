#include "common/uncertainty.h"

#include <algorithm>
#include <random>
#include <stdexcept>


namespace zerog {
namespace {

std::uint64_t SplitMix(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}

class Draw {
 public:
  explicit Draw(std::uint64_t seed) : rng_(SplitMix(seed)) {}
  double Uniform(double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(rng_); }
  double Symmetric(double half) { return half > 0 ? Uniform(-half, half) : 0.0; }
  std::uint64_t Bits() { return rng_(); }
  int Integer(int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng_); }
  Eigen::Vector2d Direction() {
    const double a = Uniform(-std::numbers::pi, std::numbers::pi);
    return {std::cos(a), std::sin(a)};
  }

 private:
  std::mt19937_64 rng_;
};

Eigen::Vector2d TiltAcceleration(double magnitude_deg, double direction_deg) {
  const double a = DegToRad(direction_deg);
  return kGravityMps2 * std::sin(DegToRad(magnitude_deg)) * Eigen::Vector2d(std::cos(a), std::sin(a));
}

void ApplySensing(const pb::ExperimentConfig& config, EpisodeConditions& c) {
  const auto& s = config.uncertainty().sensing();
  if (!s.enabled()) return;
  c.position_noise_m = s.position_noise_m();
  c.attitude_noise_rad = DegToRad(s.attitude_noise_deg());
  c.actuation_delay = s.actuation_delay();
}

}  // namespace

std::uint64_t EpisodeSeed(std::uint64_t run_seed, std::uint64_t stream, std::uint64_t episode) {
  return SplitMix(SplitMix(SplitMix(run_seed) ^ stream) ^ episode);
}

EpisodeConditions SampleConditions(const pb::ExperimentConfig& config, std::uint64_t seed, bool training) {
  const auto& u = config.uncertainty();
  Draw draw(seed);
  EpisodeConditions c;
  c.truth = PlatformTruth::Nominal(config);
  c.time_limit_s = training ? config.success().train_time_limit_s() : config.success().test_time_limit_s();
  c.end_on_success = true;
  if (training) {
    c.hold_s = config.success().train_hold_s();
    c.exit_ends = config.success().train_exit_ends();
  }

  const auto& i = u.initial();
  c.initial << draw.Symmetric(i.max_position_m()), draw.Symmetric(i.max_position_m()),
      draw.Symmetric(i.max_velocity_mps()), draw.Symmetric(i.max_velocity_mps()),
      draw.Symmetric(DegToRad(i.max_attitude_deg())), draw.Symmetric(DegToRad(i.max_rate_degps()));

  if (u.tilt().enabled()) {
    const double beta = draw.Uniform(0, u.tilt().max_deg());
    c.truth.tilt_accel_mps2 = kGravityMps2 * std::sin(DegToRad(beta)) * draw.Direction();
    // A measured tilt (zerog sysid) centres the draw; zero by default.
    c.truth.tilt_accel_mps2 += kGravityMps2 * Eigen::Vector2d(std::sin(DegToRad(u.tilt().centre_x_deg())),
                                                          std::sin(DegToRad(u.tilt().centre_y_deg())));
  }
  if (u.pushes().enabled()) {
    const auto& p = u.pushes();
    const int count = draw.Integer(0, static_cast<int>(p.max_count()));
    for (int k = 0; k < count; ++k) {
      Push push;
      push.time_s = draw.Uniform(p.earliest_s(), std::max(p.earliest_s(), p.latest_s()));
      push.dv_mps = draw.Uniform(0, p.max_dv_mps()) * draw.Direction();
      push.dw_radps = draw.Symmetric(DegToRad(p.max_dw_degps()));
      c.pushes.push_back(push);
    }
    std::sort(c.pushes.begin(), c.pushes.end(), [](const Push& a, const Push& b) { return a.time_s < b.time_s; });
  }
  if (u.model_error().enabled()) {
    c.truth.mass_kg *= 1.0 + draw.Symmetric(u.model_error().mass_frac());
    c.truth.inertia_kgm2 *= 1.0 + draw.Symmetric(u.model_error().inertia_frac());
  }
  if (u.nozzles().enabled()) {
    const auto& n = u.nozzles();
    for (int k = 0; k < kNozzleCount; ++k) {
      c.truth.force_scale[k] = draw.Uniform(n.min_force_scale(), std::max(n.min_force_scale(), n.max_force_scale()));
      if (n.force_scale_centre_size() == kNozzleCount) c.truth.force_scale[k] *= n.force_scale_centre(k);
      c.truth.misalignment_rad[k] = draw.Symmetric(DegToRad(n.max_misalignment_deg()));
    }
    if (draw.Uniform(0, 1) < n.failed_probability()) c.truth.failed_nozzle = draw.Integer(0, kNozzleCount - 1);
  }
  ApplySensing(config, c);
  c.noise_seed = draw.Bits();
  // Drawn last, so that a config without valve timing draws every other quantity as before.
  if (u.valve_timing().enabled()) {
    const auto& v = u.valve_timing();
    for (int k = 0; k < kNozzleCount; ++k) {
      c.truth.open_delay_s[k] = 1e-3 * draw.Uniform(v.min_open_delay_ms(), v.max_open_delay_ms());
      c.truth.close_delay_s[k] = 1e-3 * draw.Uniform(v.min_close_delay_ms(), v.max_close_delay_ms());
    }
  }
  // Also last, for the same reason.
  if (u.nozzles().enabled() && u.nozzles().weak_probability() > 0) {
    const auto& n = u.nozzles();
    if (draw.Uniform(0, 1) < n.weak_probability()) {
      const int weak = draw.Integer(0, kNozzleCount - 1);
      c.truth.force_scale[weak] *= draw.Uniform(n.weak_min_scale(), std::max(n.weak_min_scale(), n.weak_max_scale()));
    }
  }
  return c;
}

EpisodeConditions PaperDisturbanceScenario(const pb::ExperimentConfig& config) {
  EpisodeConditions c;
  c.truth = PlatformTruth::Nominal(config);
  c.truth.tilt_accel_mps2 = TiltAcceleration(0.03, 30);  // a slight incline of the lab floor
  c.time_limit_s = config.success().test_time_limit_s();
  c.end_on_success = false;
  // Like the paper's four manual disturbances: mostly translational, the second mostly rotational.
  c.pushes = {
      {5.0, {0.15, 0.05}, DegToRad(3)},
      {30.0, {0.02, -0.03}, DegToRad(25)},
      {55.0, {-0.12, -0.10}, DegToRad(-5)},
      {80.0, {-0.05, 0.15}, DegToRad(4)},
  };
  ApplySensing(config, c);
  c.noise_seed = 20240214;
  return c;
}

EpisodeConditions HoldScenario(const pb::ExperimentConfig& config, double tilt_deg, double tilt_direction_deg,
                               double duration_s) {
  EpisodeConditions c;
  c.truth = PlatformTruth::Nominal(config);
  c.truth.tilt_accel_mps2 = TiltAcceleration(tilt_deg, tilt_direction_deg);
  c.time_limit_s = duration_s;
  c.end_on_success = false;
  ApplySensing(config, c);
  c.noise_seed = 20261216;
  return c;
}

}  // namespace zerog
