#include "common/thrusters.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace zerog {
namespace {

// In the 45-deg-aligned frame (e1 = (1,1)/sqrt2, e2 = (-1,1)/sqrt2) each nozzle pushes along +-e1 or +-e2
// with torque +-rF. Per group, the nozzles with (force sign, torque sign) = (+,+), (+,-), (-,+), (-,-):
//   anchor 1 (135 deg): 2 = -e1 +, 3 = +e1 -;  anchor 3 (315 deg): 6 = +e1 +, 7 = -e1 -;
//   anchor 0 (45 deg):  0 = +e2 +, 1 = -e2 -;  anchor 2 (225 deg): 4 = -e2 +, 5 = +e2 -.
constexpr std::array<int, 4> kGroup1 = {6, 3, 2, 7};
constexpr std::array<int, 4> kGroup2 = {0, 5, 4, 1};

// Group-frame components of a wrench, in units of one nozzle: f1, f2 (force / F), m (torque / (r F)).
struct GroupWrench {
  double f1, f2, m;
};

}  // namespace

ThrusterLayout::ThrusterLayout(const pb::ThrusterLayout& config)
    : rotation_rad_(DegToRad(config.first_anchor_deg() - 45.0)),
      cos_rotation_(std::cos(rotation_rad_)),
      sin_rotation_(std::sin(rotation_rad_)),
      radius_m_(config.anchor_radius_m()),
      force_n_(config.nozzle_force_n()) {
  for (int k = 0; k < 4; ++k) {
    const double phi = DegToRad(config.first_anchor_deg() + 90.0 * k);
    const Eigen::Vector2d position = radius_m_ * Eigen::Vector2d(std::cos(phi), std::sin(phi));
    const Eigen::Vector2d tangent(-std::sin(phi), std::cos(phi));
    nozzles_[2 * k] = {position, tangent, force_n_};
    nozzles_[2 * k + 1] = {position, -tangent, force_n_};
  }
}

Wrench ThrusterLayout::NozzleWrench(int i) const {
  const Nozzle& n = nozzles_[i];
  const Eigen::Vector2d f = n.force_n * n.direction;
  return {f.x(), f.y(), n.position_m.x() * f.y() - n.position_m.y() * f.x()};
}

Wrench ThrusterLayout::WrenchOf(const NozzleDuty& duty) const {
  Wrench w = Wrench::Zero();
  for (int i = 0; i < kNozzleCount; ++i) w += duty[i] * NozzleWrench(i);
  return w;
}

namespace {

// Body force rotated back by the layout's rotation (c, s = its cosine, sine), then projected on e1, e2.
GroupWrench ToGroups(const Wrench& w, double c, double s, double radius_m, double force_n) {
  const double x = c * w[0] + s * w[1];
  const double y = -s * w[0] + c * w[1];
  return {(x + y) / (std::numbers::sqrt2 * force_n), (y - x) / (std::numbers::sqrt2 * force_n),
          w[2] / (radius_m * force_n)};
}

// Largest s with s * g realizable: |f1| <= 2, |f2| <= 2, |f1| + |f2| + |m| <= 4 (nozzle units).
double Fraction(const GroupWrench& g) {
  const double a = std::abs(g.f1), b = std::abs(g.f2), m = std::abs(g.m);
  double s = 1.0;
  if (a > 2.0) s = std::min(s, 2.0 / a);
  if (b > 2.0) s = std::min(s, 2.0 / b);
  if (a + b + m > 4.0) s = std::min(s, 4.0 / (a + b + m));
  return s;
}

// Torque t1 of group 1 (t2 = m - t1) with least gas. A group's duty is max(|f_i|, |t_i|), so the cost is
// convex piecewise linear in t1; its minimizers form an interval, projected onto the feasible interval
// |t1| <= 2 - |f1|, |m - t1| <= 2 - |f2|. The middle of the optimal set keeps the split symmetric and
// continuous in the wrench.
double SplitTorque(double f1, double f2, double m) {
  const double a = std::abs(f1), b = std::abs(f2);
  const double sign = m < 0 ? -1.0 : 1.0;
  const double am = std::abs(m);
  // Minimizers for m >= 0 (mirrored for m < 0).
  double lo_opt, hi_opt;
  if (am <= a + b) {
    lo_opt = std::max(-a, am - b);
    hi_opt = std::min(a, am + b);
  } else {
    lo_opt = a;
    hi_opt = am - b;
  }
  const double lo_feas = std::max(-(2.0 - a), am - (2.0 - b));
  const double hi_feas = std::min(2.0 - a, am + (2.0 - b));
  const double mid = 0.5 * (std::max(lo_opt, lo_feas) + std::min(hi_opt, hi_feas));
  // min/max rather than std::clamp: rounding can leave lo_feas a hair above hi_feas on the boundary.
  return sign * std::max(lo_feas, std::min(mid, hi_feas));
}

// Least-gas duties of one group for (f, t): a - d = p, b - c = q, only one of each pair open.
void GroupDuties(double f, double t, const std::array<int, 4>& idx, NozzleDuty& duty) {
  const double p = std::clamp(0.5 * (f + t), -1.0, 1.0);
  const double q = std::clamp(0.5 * (f - t), -1.0, 1.0);
  duty[idx[0]] = std::max(p, 0.0);
  duty[idx[1]] = std::max(q, 0.0);
  duty[idx[2]] = std::max(-q, 0.0);
  duty[idx[3]] = std::max(-p, 0.0);
}

// With one nozzle failed, its group can push only one way along its pair (p or q of GroupDuties keeps a sign):
// a half-line for group 1's torque t1. The interval [lo, hi] of t1 that the working nozzles realize (empty when
// lo > hi), and the least-gas t1 in it.
struct T1Range {
  double lo, hi;
};

T1Range FeasibleT1(const GroupWrench& g, int failed) {
  const double a = std::abs(g.f1), b = std::abs(g.f2);
  T1Range r{std::max(-(2.0 - a), g.m - (2.0 - b)), std::min(2.0 - a, g.m + (2.0 - b))};
  for (int pos = 0; pos < 4; ++pos) {
    // Group 1: t = t1 for force f1; group 2: t = m - t1 for force f2. Position 0 makes p > 0, 1 q > 0, 2 q < 0,
    // 3 p < 0, with p = (f + t) / 2, q = (f - t) / 2.
    if (kGroup1[pos] == failed) {
      if (pos == 0) r.hi = std::min(r.hi, -g.f1);  // p <= 0
      if (pos == 3) r.lo = std::max(r.lo, -g.f1);  // p >= 0
      if (pos == 1) r.lo = std::max(r.lo, g.f1);   // q <= 0
      if (pos == 2) r.hi = std::min(r.hi, g.f1);   // q >= 0
    }
    if (kGroup2[pos] == failed) {
      if (pos == 0) r.lo = std::max(r.lo, g.m + g.f2);  // m - t1 <= -f2
      if (pos == 3) r.hi = std::min(r.hi, g.m + g.f2);
      if (pos == 1) r.hi = std::min(r.hi, g.m - g.f2);  // m - t1 >= f2
      if (pos == 2) r.lo = std::max(r.lo, g.m - g.f2);
    }
  }
  return r;
}

constexpr double kSplitTolerance = 1e-12;

// Largest s in [0, 1] with s * g realizable without `failed`: the realizable set is convex and holds 0, so
// feasibility along s is an interval from 0, found by bisection below the all-nozzle bound.
double FractionWithout(const GroupWrench& g, int failed) {
  auto feasible = [&](double s) {
    const T1Range r = FeasibleT1({s * g.f1, s * g.f2, s * g.m}, failed);
    return r.lo <= r.hi + kSplitTolerance;
  };
  double hi = Fraction(g);
  if (feasible(hi)) return hi;
  double lo = 0.0;
  for (int i = 0; i < 60; ++i) {
    const double mid = 0.5 * (lo + hi);
    (feasible(mid) ? lo : hi) = mid;
  }
  return lo;
}

// Least-gas t1 within the failed layout's range: the cost is convex in t1, so the unconstrained minimizer
// clamped into the range is a minimizer there.
double SplitTorqueWithout(const GroupWrench& g, int failed) {
  const T1Range r = FeasibleT1(g, failed);
  const double t1 = SplitTorque(g.f1, g.f2, g.m);
  return std::max(r.lo, std::min(t1, r.hi));
}

}  // namespace

double ThrusterLayout::RealizableFraction(const Wrench& wrench_body, int failed) const {
  if (!wrench_body.allFinite()) return 0.0;
  if (wrench_body.isZero(0.0)) return 1.0;
  if (!(force_n_ > 0.0 && radius_m_ > 0.0)) return 0.0;
  const GroupWrench g = ToGroups(wrench_body, cos_rotation_, sin_rotation_, radius_m_, force_n_);
  return failed < 0 || failed >= kNozzleCount ? Fraction(g) : FractionWithout(g, failed);
}

NozzleDuty ThrusterLayout::Allocate(const Wrench& wrench_body, int failed) const {
  if (failed < 0 || failed >= kNozzleCount) return Allocate(wrench_body);
  NozzleDuty duty = NozzleDuty::Zero();
  if (!wrench_body.allFinite() || !(force_n_ > 0.0 && radius_m_ > 0.0)) return duty;
  GroupWrench g = ToGroups(wrench_body, cos_rotation_, sin_rotation_, radius_m_, force_n_);
  const double s = FractionWithout(g, failed);
  g = {s * g.f1, s * g.f2, s * g.m};
  const double t1 = SplitTorqueWithout(g, failed);
  GroupDuties(g.f1, t1, kGroup1, duty);
  GroupDuties(g.f2, g.m - t1, kGroup2, duty);
  duty[failed] = 0.0;  // rounding on the boundary may leave a hair
  return duty;
}

NozzleDuty ThrusterLayout::Allocate(const Wrench& wrench_body) const {
  NozzleDuty duty = NozzleDuty::Zero();
  if (!wrench_body.allFinite() || !(force_n_ > 0.0 && radius_m_ > 0.0)) return duty;
  GroupWrench g = ToGroups(wrench_body, cos_rotation_, sin_rotation_, radius_m_, force_n_);
  const double s = Fraction(g);
  g = {s * g.f1, s * g.f2, s * g.m};
  const double t1 = SplitTorque(g.f1, g.f2, g.m);
  GroupDuties(g.f1, t1, kGroup1, duty);
  GroupDuties(g.f2, g.m - t1, kGroup2, duty);
  return duty;
}

bool ThrusterLayout::RealizesBox(double force_n, double torque_nm) const {
  // The realizable set is convex, so the box's corners suffice.
  constexpr double kTolerance = 1e-12;
  for (int sx : {-1, 1})
    for (int sy : {-1, 1})
      for (int sm : {-1, 1})
        if (RealizableFraction(Wrench(sx * force_n, sy * force_n, sm * torque_nm)) < 1.0 - kTolerance)
          return false;
  return true;
}

Wrench WrenchLimits(const pb::ExperimentConfig& config) {
  return Wrench(config.limits().force_n(), config.limits().force_n(), config.limits().torque_nm());
}

Actuation Actuator::operator()(const Action& action, int failed) const {
  Actuation a;
  a.action = ClipAction(action);
  a.wrench = a.action.cwiseProduct(limits_);
  a.duty = layout_.Allocate(a.wrench, failed);
  return a;
}

}  // namespace zerog
