#include "common/sysid/excitation.h"

#include <cmath>
#include <cstdio>
#include <stdexcept>

#include "common/platform.h"

namespace zerog {
namespace {

// One doublet every 16 periods: leader on [0, 2), coast, partner on [7, 9), guard slots [9, 16); in odd rounds
// (of 8 doublets, one per nozzle) the pulses are one period long.
constexpr int kCyclePeriods = 16;
constexpr int kPulsePeriods = 2;
constexpr int kShortPulsePeriods = 1;
constexpr int kPartnerStart = 7;
constexpr int kGuardStart = 9;
// Guard: damp spin above this rate, push back when the position predicted this far ahead leaves the box.
constexpr double kGuardRateRadps = DegToRad(10);
constexpr double kGuardLookaheadS = 2.0;
constexpr double kGuardBoxM = 0.25;

long PeriodIndex(double t_s) { return static_cast<long>(std::floor(t_s / kExcitationPeriodS + 1e-6)); }

// printf-style formatting appended to `out`, at whatever length it takes (%.9f of 1e70 is 80 digits: a fixed
// buffer once let a fuzzed valve events file read past its end).
template <typename... Args>
void AppendFormatted(std::string& out, const char* format, Args... args) {
  char buf[128];
  const int n = std::snprintf(buf, sizeof buf, format, args...);
  if (n < 0) return;
  if (static_cast<std::size_t>(n) < sizeof buf) {
    out.append(buf, static_cast<std::size_t>(n));
    return;
  }
  const std::size_t at = out.size();
  out.resize(at + static_cast<std::size_t>(n) + 1);
  std::snprintf(out.data() + at, static_cast<std::size_t>(n) + 1, format, args...);
  out.resize(at + static_cast<std::size_t>(n));
}

}  // namespace

Excitation::Excitation(const ThrusterLayout& layout) {
  const double eps = 1e-9 * (1 + layout.nozzles()[0].force_n);
  for (int a = 0; a < kNozzleCount; ++a) {
    for (int b = a + 1; b < kNozzleCount; ++b) {
      const Wrench w = layout.NozzleWrench(a) + layout.NozzleWrench(b);
      const Pattern p{static_cast<std::uint8_t>((1 << a) | (1 << b)), w};
      if (std::abs(w[2]) < eps && w.head<2>().norm() > eps) pure_forces_.push_back(p);
      if (w.head<2>().norm() < eps && w[2] > eps) spin_up_ = p;
      if (w.head<2>().norm() < eps && w[2] < -eps) spin_down_ = p;
    }
  }
}

std::uint8_t Excitation::Script(double t_s) const {
  const long p = PeriodIndex(t_s);
  if (p < 0 || p * kExcitationPeriodS >= kExcitationDurationS - 1e-9) return 0;
  const long doublet = p / kCyclePeriods, slot = p % kCyclePeriods;
  const int leader = static_cast<int>(doublet % kNozzleCount);
  const int partner = leader ^ 1;  // the other nozzle of the same anchor: the opposite wrench
  const int width = (doublet / kNozzleCount) % 2 == 0 ? kPulsePeriods : kShortPulsePeriods;
  if (slot < width) return static_cast<std::uint8_t>(1 << leader);
  if (slot >= kPartnerStart && slot < kPartnerStart + width) return static_cast<std::uint8_t>(1 << partner);
  return 0;
}

std::uint8_t Excitation::Valves(double t_s, const State& s) const {
  const long p = PeriodIndex(t_s);
  if (p < 0 || p * kExcitationPeriodS >= kExcitationDurationS - 1e-9) return 0;
  if (p % kCyclePeriods < kGuardStart) return Script(t_s);
  if (std::abs(s[kOmega]) > kGuardRateRadps) return s[kOmega] > 0 ? spin_down_.valves : spin_up_.valves;
  const Eigen::Vector2d ahead = s.head<2>() + kGuardLookaheadS * s.segment<2>(kVx);
  if (ahead.norm() <= kGuardBoxM) return 0;
  // The pure-force pair whose lab-frame push points most against the predicted offset.
  const double c = std::cos(s[kTheta]), sn = std::sin(s[kTheta]);
  std::uint8_t best = 0;
  double best_dot = -0.5;
  for (const Pattern& f : pure_forces_) {
    const Eigen::Vector2d lab(c * f.wrench[0] - sn * f.wrench[1], sn * f.wrench[0] + c * f.wrench[1]);
    const double dot = -lab.normalized().dot(ahead.normalized());
    if (dot > best_dot) {
      best_dot = dot;
      best = f.valves;
    }
  }
  return best;
}

EpisodeConditions SysidScenario(const pb::ExperimentConfig& config, std::uint64_t seed) {
  EpisodeConditions c = SampleConditions(config, seed, /*training=*/false);
  c.initial = State::Zero();
  c.pushes.clear();
  c.time_limit_s = kExcitationDurationS;
  c.end_on_success = false;
  return c;
}

EpisodeConditions ScenarioByName(const std::string& name, const pb::ExperimentConfig& config, std::uint64_t seed) {
  if (name == "paper-disturbance") return PaperDisturbanceScenario(config);
  if (name == "random") return SampleConditions(config, seed, /*training=*/false);
  if (name == "sysid") return SysidScenario(config, seed);
  if (name == "hold") return HoldScenario(config, 0, 0, config.success().test_time_limit_s());
  throw std::invalid_argument("unknown scenario '" + name + "': expected paper-disturbance, hold, random or sysid");
}

std::vector<PoseSample> RecordExcitation(const pb::ExperimentConfig& config, const EpisodeConditions& cond,
                                         double pose_rate_hz, std::vector<ValveEvent>* events) {
  const double per_period = pose_rate_hz * kExcitationPeriodS;
  const long rows = std::lround(per_period);
  if (!(rows >= 1 && std::abs(per_period - rows) < 1e-6 && rows <= 10000))
    throw std::invalid_argument("pose rate " + std::to_string(pose_rate_hz) +
                                " Hz: expected a multiple of 10 Hz up to 100 kHz (whole rows per 0.1 s period)");
  const Excitation excitation{ThrusterLayout(config.thrusters())};
  PlatformSim sim(config, cond.truth);
  sim.Reset(cond.initial);
  PoseNoise noisy(cond, cond.noise_seed);
  const auto sample = [&](double t, const NozzleDuty& open) {
    const State& s = sim.state();
    const Eigen::Vector3d measured = noisy(s[kX], s[kY], s[kTheta]);
    PoseSample p;
    p.time_s = t;
    p.x = measured[0];
    p.y = measured[1];
    p.theta = WrapAngle(measured[2]);
    p.open = open;
    return p;
  };
  const long periods = std::lround(kExcitationDurationS / kExcitationPeriodS);
  const double dt = 1.0 / pose_rate_hz;
  std::vector<PoseSample> out;
  out.reserve(periods * rows + 1);
  if (events) events->clear();
  std::uint8_t previous = 0;
  const auto command = [&](std::uint8_t valves, double t) {
    for (int i = 0; events && i < kNozzleCount; ++i)
      if (((valves ^ previous) >> i) & 1) events->push_back({t, i, static_cast<bool>((valves >> i) & 1)});
    previous = valves;
  };
  for (long p = 0; p < periods; ++p) {
    const std::uint8_t valves = excitation.Valves(p * kExcitationPeriodS, sim.state());
    command(valves, static_cast<double>(p * rows) / pose_rate_hz);
    NozzleDuty open;
    for (int i = 0; i < kNozzleCount; ++i) open[i] = (valves >> i) & 1;
    for (long r = 0; r < rows; ++r) {
      out.push_back(sample(static_cast<double>(p * rows + r) / pose_rate_hz, open));
      sim.HoldValves(valves, dt);
    }
  }
  command(0, static_cast<double>(periods * rows) / pose_rate_hz);
  out.push_back(sample(static_cast<double>(periods * rows) / pose_rate_hz, NozzleDuty::Zero()));
  return out;
}

std::string ValveEventsPath(const std::string& pose_log_path) {
  const std::string ext = ".csv";
  const std::size_t slash = pose_log_path.find_last_of('/');
  const std::size_t name = slash == std::string::npos ? 0 : slash + 1;
  if (pose_log_path.size() > name + ext.size() && pose_log_path.ends_with(ext))
    return pose_log_path.substr(0, pose_log_path.size() - ext.size()) + ".valves.csv";
  return pose_log_path + ".valves.csv";
}

std::string ValveEventsCsv(const std::vector<ValveEvent>& events) {
  std::string out = "time_s,nozzle,open\n";
  for (const ValveEvent& e : events) AppendFormatted(out, "%.9f,%d,%d\n", e.time_s, e.nozzle, e.open ? 1 : 0);
  return out;
}

std::string PoseLogCsv(const std::vector<PoseSample>& samples) {
  std::string out = "time_s,x,y,theta,n0,n1,n2,n3,n4,n5,n6,n7\n";
  out.reserve(samples.size() * 64);
  for (const PoseSample& s : samples)
    AppendFormatted(out, "%.9g,%.9g,%.9g,%.9g,%g,%g,%g,%g,%g,%g,%g,%g\n", s.time_s, s.x, s.y, s.theta, s.open[0],
                    s.open[1], s.open[2], s.open[3], s.open[4], s.open[5], s.open[6], s.open[7]);
  return out;
}

}  // namespace zerog
