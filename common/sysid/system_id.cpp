#include "common/sysid/system_id.h"

#include <ceres/ceres.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <memory>
#include <sstream>

#include "common/files.h"
#include "common/named_csv.h"
#include "common/platform.h"
#include "common/thrusters.h"

namespace zerog::sysid {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr int kGlobalCount = 14;          // mass, inertia, 8 scales, 2 tilt components, 2 valve delays
constexpr int kTimingGlobals = 12;        // the valve delays' index
constexpr double kMaxDelayS = 0.05;       // the fit's bound on a valve delay's magnitude
constexpr double kMaxSubstepS = 1.0 / 200;  // a 240 Hz row is one sub-step; a 10 Hz row is split in 20
constexpr double kMaxGapS = 0.5;          // a longer gap between rows ends a segment
constexpr int kMinSegmentSamples = 5;
constexpr int kMinSamples = 10;

const char* const kRequired[] = {"time_s", "x", "y", "theta", "n0", "n1", "n2", "n3", "n4", "n5", "n6", "n7"};

std::string Fmt(double v, const char* format = "%.4g") {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

std::string GlobalName(int j) {
  if (j == 0) return "mass_kg";
  if (j == 1) return "inertia_kgm2";
  if (j < 10) return "force_scale[" + std::to_string(j - 2) + "]";
  if (j < 12) return j == 10 ? "tilt_x_deg" : "tilt_y_deg";
  return j == 12 ? "valve_open_delay_s" : "valve_close_delay_s";
}

// sign(r) sqrt(2 rho(r^2)) for Huber's rho: the sum of squares of these is the robust cost, so that each pose
// is robustified alone although a segment is one residual block.
template <typename T>
T Robust(const T& r, double delta) {
  using std::abs;
  using std::sqrt;
  if (abs(r) <= T(delta)) return r;
  const T s = sqrt(2.0 * delta * abs(r) - delta * delta);
  return r < T(0) ? -s : s;
}

// Each nozzle's commanded on-intervals [open, close), from a recording's valve events.
struct Pulses {
  std::array<std::vector<std::array<double, 2>>, kNozzleCount> on;
};

Pulses PulsesFromEvents(const std::vector<ValveEvent>& events, double end_s) {
  Pulses p;
  std::array<double, kNozzleCount> since{};
  std::array<bool, kNozzleCount> open{};
  for (const ValveEvent& e : events) {
    const int i = e.nozzle;
    if (e.open && !open[i]) {
      open[i] = true;
      since[i] = e.time_s;
    } else if (!e.open && open[i]) {
      open[i] = false;
      if (e.time_s > since[i]) p.on[i].push_back({since[i], e.time_s});
    }
  }
  for (int i = 0; i < kNozzleCount; ++i)  // still open when the recording ends
    if (open[i]) p.on[i].push_back({since[i], std::max(end_s, since[i]) + 1});
  return p;
}

inline double Value(double v) { return v; }
template <typename J>
double Value(const J& j) {
  return j.a;
}

// One edge of a nozzle's thrust: base + delay[which] (which = -1: no delay, a sub-step's own edge).
struct Edge {
  double base;
  int which;
  double value;
};

// One multiple-shooting segment: its start state is a parameter; the recorded nozzle history drives eq. (7)-(8)
// and every recorded pose is compared with the prediction. With pulses (valve events), nozzle i's thrust in a
// sub-step is its overlap with [open + open delay, close + close delay); without, the row's n_i.
class SegmentCost {
 public:
  // *huber_delta is read at every evaluation: the fit first runs without it (delta huge), then robust.
  SegmentCost(const PoseSample* samples, int count, const std::array<Wrench, kNozzleCount>& nozzles,
              const FitOptions& o, const double* huber_delta, const Pulses* pulses)
      : s_(samples),
        n_(count),
        nozzles_(nozzles),
        inv_sp_(1.0 / o.position_noise_m),
        inv_sa_(1.0 / (o.attitude_noise_deg * kDeg)),
        delta_(huber_delta),
        pulses_(pulses) {
    if (!pulses_) return;
    for (int i = 0; i < kNozzleCount; ++i) {  // the first pulse that may reach into the segment
      const auto& on = pulses_->on[i];
      first_[i] = std::lower_bound(on.begin(), on.end(), s_[0].time_s - kMaxDelayS,
                                   [](const std::array<double, 2>& p, double t) { return p[1] < t; }) -
                  on.begin();
    }
  }

  template <typename T>
  bool operator()(const T* state, const T* mass, const T* inertia, const T* scale, const T* tilt_deg, const T* delay,
                  T* r) const {
    using std::cos;
    using std::sin;
    T x = state[0], y = state[1], vx = state[2], vy = state[3], th = state[4], w = state[5];
    const double delta = *delta_;
    const T inv_m = 1.0 / mass[0], inv_j = 1.0 / inertia[0];
    const T gx = kGravityMps2 * sin(tilt_deg[0] * kDeg), gy = kGravityMps2 * sin(tilt_deg[1] * kDeg);
    const double delay_value[2] = {Value(delay[0]), Value(delay[1])};
    std::array<std::size_t, kNozzleCount> cursor = first_;
    const auto edge = [&](double base, int which) {
      return Edge{base, which, which < 0 ? base : base + delay_value[which]};
    };
    const auto at = [&](const Edge& e) { return e.which < 0 ? T(e.base) : T(e.base) + delay[e.which]; };
    for (int k = 0; k < n_; ++k) {
      const PoseSample& p = s_[k];
      r[3 * k] = Robust(T((x - p.x) * inv_sp_), delta);
      r[3 * k + 1] = Robust(T((y - p.y) * inv_sp_), delta);
      r[3 * k + 2] = Robust(T((th - p.theta) * inv_sa_), delta);
      if (k + 1 == n_) break;
      const double dt = s_[k + 1].time_s - p.time_s;
      const int sub = std::max(1, static_cast<int>(std::ceil(dt / kMaxSubstepS - 1e-9)));
      const double h = dt / sub;
      for (int j = 0; j < sub; ++j) {
        T fx(0.0), fy(0.0), m(0.0);
        bool any = false;
        for (int i = 0; i < kNozzleCount; ++i) {
          T f;
          if (!pulses_) {
            if (p.open[i] == 0) continue;
            f = p.open[i] * scale[i];
          } else {
            // Overlap of [a, b) with the nozzle's delayed pulses, each starting no earlier than the one before ends
            // (a gap shorter than the delays' difference never closes the valve).
            const double a = p.time_s + j * h, b = a + h;
            const auto& on = pulses_->on[i];
            std::size_t& q0 = cursor[i];
            while (q0 < on.size() && on[q0][1] + delay_value[1] <= a) ++q0;
            double whole = 0;
            T part(0.0);
            bool partial = false;
            for (std::size_t q = q0; q < on.size() && on[q][0] + delay_value[0] < b; ++q) {
              Edge start = edge(a, -1);
              for (const Edge& c : {edge(on[q][0], 0), q > 0 ? edge(on[q - 1][1], 1) : edge(a, -1)})
                if (c.value > start.value) start = c;
              Edge end = edge(b, -1);
              if (const Edge c = edge(on[q][1], 1); c.value < end.value) end = c;
              if (!(end.value > start.value)) continue;
              if (start.which < 0 && end.which < 0) {
                whole += end.base - start.base;
              } else {
                part += at(end) - at(start);
                partial = true;
              }
            }
            if (whole == 0 && !partial) continue;
            f = (partial ? part + whole : T(whole)) * (1.0 / h) * scale[i];
          }
          fx += f * nozzles_[i][0];
          fy += f * nozzles_[i][1];
          m += f * nozzles_[i][2];
          any = true;
        }
        const T alpha = m * inv_j;
        T ax = gx, ay = gy;
        if (any) {  // thrust rotated B -> I at the sub-step's midpoint orientation, as the simulator does
          const T mid = th + 0.5 * h * w + 0.125 * h * h * alpha;
          const T c = cos(mid), sn = sin(mid);
          ax += (c * fx - sn * fy) * inv_m;
          ay += (sn * fx + c * fy) * inv_m;
        }
        AdvanceSubstep(ax, ay, alpha, h, x, y, vx, vy, th, w);
      }
    }
    return true;
  }

 private:
  const PoseSample* s_;
  int n_;
  std::array<Wrench, kNozzleCount> nozzles_;
  double inv_sp_, inv_sa_;
  const double* delta_;
  const Pulses* pulses_;
  std::array<std::size_t, kNozzleCount> first_{};
};

struct MassPrior {
  double mass, inv_std;
  template <typename T>
  bool operator()(const T* m, T* r) const {
    r[0] = (m[0] - mass) * inv_std;
    return true;
  }
};

// The mean nozzle scale is 1 (to 1e-6): the anchor when the platform was not weighed.
struct MeanScalePrior {
  template <typename T>
  bool operator()(const T* scale, T* r) const {
    T sum(0.0);
    for (int i = 0; i < kNozzleCount; ++i) sum += scale[i];
    r[0] = (sum / double(kNozzleCount) - 1.0) * 1e6;
    return true;
  }
};

struct Segment {
  const PoseSample* first;
  int count;
  std::array<double, 6> state;  // x, y, vx, vy, theta, omega at the first sample
  const Pulses* pulses;         // the recording's valve commands, or null: its n0..n7
};

// Least-squares slope of v(t) over the first samples of a segment.
double Slope(const PoseSample* s, int n, double PoseSample::*field) {
  double st = 0, sv = 0, stt = 0, stv = 0;
  for (int k = 0; k < n; ++k) {
    const double t = s[k].time_s - s[0].time_s, v = s[k].*field;
    st += t, sv += v, stt += t * t, stv += t * v;
  }
  const double den = n * stt - st * st;
  return den > 0 ? (n * stv - st * sv) / den : 0.0;
}

// Names the parameters in near-null directions of the globals' information (Schur complement of the
// segment states); empty when every direction is constrained. `globals` are the global blocks in GlobalName
// order, `count` their total size.
std::vector<int> NullDirections(ceres::Problem& problem, std::vector<Segment>& segments,
                                const std::vector<double*>& globals, int count) {
  using Matrix = Eigen::MatrixXd;
  ceres::Problem::EvaluateOptions eo;
  for (auto& s : segments) eo.parameter_blocks.push_back(s.state.data());
  const int g0 = 6 * static_cast<int>(segments.size());
  eo.parameter_blocks.insert(eo.parameter_blocks.end(), globals.begin(), globals.end());
  ceres::CRSMatrix jac;
  problem.Evaluate(eo, nullptr, nullptr, nullptr, &jac);
  std::vector<Eigen::Matrix<double, 6, 6>> a(segments.size(), Eigen::Matrix<double, 6, 6>::Zero());
  std::vector<Matrix> b(segments.size(), Matrix::Zero(6, count));
  Matrix c = Matrix::Zero(count, count);
  for (int row = 0; row < jac.num_rows; ++row) {
    Eigen::Matrix<double, 6, 1> js = Eigen::Matrix<double, 6, 1>::Zero();
    Eigen::VectorXd jg = Eigen::VectorXd::Zero(count);
    int seg = -1;
    for (int e = jac.rows[row]; e < jac.rows[row + 1]; ++e) {
      const int col = jac.cols[e];
      if (col >= g0) {
        jg[col - g0] = jac.values[e];
      } else {
        seg = col / 6;
        js[col % 6] = jac.values[e];
      }
    }
    c += jg * jg.transpose();
    if (seg >= 0) {
      a[seg] += js * js.transpose();
      b[seg] += js * jg.transpose();
    }
  }
  for (std::size_t s = 0; s < segments.size(); ++s) c -= b[s].transpose() * a[s].ldlt().solve(b[s]);
  std::vector<int> names;
  Eigen::VectorXd d(count);
  for (int j = 0; j < count; ++j) d[j] = c(j, j) > 0 ? 1.0 / std::sqrt(c(j, j)) : 0.0;
  for (int j = 0; j < count; ++j)
    if (d[j] == 0) names.push_back(j);
  if (!names.empty()) return names;
  const Matrix n = d.asDiagonal() * c * d.asDiagonal();
  Eigen::SelfAdjointEigenSolver<Matrix> eig(n);
  for (int k = 0; k < count; ++k) {
    if (eig.eigenvalues()[k] > 1e-9) continue;
    for (int j = 0; j < count; ++j)
      if (std::abs(eig.eigenvectors()(j, k)) > 0.25 && std::find(names.begin(), names.end(), j) == names.end())
        names.push_back(j);
  }
  std::sort(names.begin(), names.end());
  return names;
}

// "parameter X is not observable: why", with the parameters that share a reason named together.
std::string Unobservable(const std::vector<std::pair<std::string, std::string>>& found) {
  std::vector<std::pair<std::vector<std::string>, std::string>> groups;
  for (const auto& entry : found) {
    const std::string &name = entry.first, &why = entry.second;  // not a structured binding: clang 14 can't capture one
    auto it = std::find_if(groups.begin(), groups.end(), [&](const auto& g) { return g.second == why; });
    if (it == groups.end()) groups.push_back({{name}, why});
    else it->first.push_back(name);
  }
  std::string out;
  for (const auto& [names, why] : groups) {
    std::string list;
    for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
    out += (out.empty() ? "" : "; ") + std::string(names.size() == 1 ? "parameter " : "parameters ") + list +
           (names.size() == 1 ? " is" : " are") + " not observable: " + why;
  }
  return out;
}

void SetEstimate(pb::Estimate* e, double value, double std_dev) {
  e->set_value(value);
  e->set_std_dev(std_dev);
}

}  // namespace

Status ParseRecording(const std::string& text, const std::string& source, Recording* out) {
  out->source = source;
  out->samples.clear();
  std::optional<NamedCsv> csv;
  if (Status s = NamedCsv::Open(text, source, {std::begin(kRequired), std::end(kRequired)},
                                "time_s, x, y, theta, n0..n7", &csv);
      !s.ok())
    return s;
  csv->RequireIncreasing(0, "time");
  std::vector<double> v;
  bool got_row = false;
  Status status = Status::Ok();
  while ((status = csv->Next(&v, &got_row)).ok() && got_row) {
    for (std::size_t k = 4; k < v.size(); ++k) {
      if (!(v[k] >= 0 && v[k] <= 1))
        return Status::Error(csv->Where() + "column '" + csv->Column(k) + "': '" + csv->Cell(k) +
                             "': expected a fraction in [0, 1]");
    }
    PoseSample p;
    p.time_s = v[0], p.x = v[1], p.y = v[2], p.theta = v[3];
    for (int i = 0; i < kNozzleCount; ++i) p.open[i] = v[4 + i];
    out->samples.push_back(p);
  }
  if (!status.ok()) return status;
  if (out->samples.size() < static_cast<std::size_t>(kMinSamples))
    return Status::Error(source + ": " + std::to_string(out->samples.size()) + " pose rows: expected at least " +
                         std::to_string(kMinSamples));
  return Status::Ok();
}

Status ParseValveEvents(const std::string& text, const std::string& source, std::vector<ValveEvent>* out) {
  out->clear();
  std::optional<NamedCsv> csv;
  if (Status s = NamedCsv::Open(text, source, {"time_s", "nozzle", "open"}, "time_s, nozzle, open", &csv); !s.ok())
    return s;
  std::vector<double> v;
  bool got_row = false;
  Status status = Status::Ok();
  while ((status = csv->Next(&v, &got_row)).ok() && got_row) {
    const auto fail = [&](std::size_t k, const std::string& expected) {
      return Status::Error(csv->Where() + "column '" + csv->Column(k) + "': '" + csv->Cell(k) + "': expected " +
                           expected);
    };
    if (!out->empty() && v[0] < out->back().time_s)
      return fail(0, "events in time order (the event before is at " + Fmt(out->back().time_s, "%.9g") + " s)");
    if (!(v[1] >= 0 && v[1] < kNozzleCount && v[1] == std::floor(v[1])))
      return fail(1, "a nozzle 0.." + std::to_string(kNozzleCount - 1));
    if (!(v[2] == 0 || v[2] == 1)) return fail(2, "0 (closed) or 1 (open)");
    out->push_back({v[0], static_cast<int>(v[1]), v[2] == 1});
  }
  return status;
}

Status ReadRecording(const std::string& path, Recording* out) {
  std::string text;
  if (Status s = ReadFile(path, &text); !s.ok()) return s;
  if (Status s = ParseRecording(text, path, out); !s.ok()) return s;
  const std::string events = ValveEventsPath(path);
  if (!std::filesystem::exists(events)) return Status::Ok();
  if (Status s = ReadFile(events, &text); !s.ok()) return s;
  if (Status s = ParseValveEvents(text, events, &out->events); !s.ok()) return s;
  out->events_source = events;
  return Status::Ok();
}

Status FitOptions::IsValid() const {
  if (!(segment_s > 0)) return Status::Error("segment_s: expected > 0");
  if (!(position_noise_m > 0) || !(attitude_noise_deg > 0)) return Status::Error("noise: expected > 0");
  if (!(huber_sigmas > 0)) return Status::Error("huber_sigmas: expected > 0");
  if (!(weighed_mass_kg >= 0) || !(weighed_mass_std_kg > 0))
    return Status::Error("weighed mass: expected >= 0, std > 0");
  if (max_iterations < 1 || threads < 1) return Status::Error("max_iterations, threads: expected >= 1");
  return Status::Ok();
}

FitOptions FitOptionsFromConfig(const pb::ExperimentConfig& config) {
  FitOptions o;
  const auto& s = config.uncertainty().sensing();
  if (s.enabled() && s.position_noise_m() > 0) o.position_noise_m = s.position_noise_m();
  if (s.enabled() && s.attitude_noise_deg() > 0) o.attitude_noise_deg = s.attitude_noise_deg();
  return o;
}

std::string FitSummary::BriefReport() const {
  if (!ok) return "fit failed: " + message;
  const auto& c = calibration;
  std::ostringstream s;
  const auto est = [&](const char* name, const pb::Estimate& e, const char* f) {
    s << name << " " << Fmt(e.value(), f) << " +- " << Fmt(e.std_dev(), "%.2g") << "\n";
  };
  est("mass_kg       ", c.mass_kg(), "%.4f");
  est("inertia_kgm2  ", c.inertia_kgm2(), "%.5f");
  est("tilt_x_deg    ", c.tilt_x_deg(), "%.5f");
  est("tilt_y_deg    ", c.tilt_y_deg(), "%.5f");
  for (int i = 0; i < c.force_scale_size(); ++i)
    est(("force_scale[" + std::to_string(i) + "]").c_str(), c.force_scale(i), "%.4f");
  if (c.has_valve_open_delay_s()) {
    const auto ms = [&](const char* name, const pb::Estimate& e) {
      s << name << " " << Fmt(1e3 * e.value(), "%.2f") << " +- " << Fmt(1e3 * e.std_dev(), "%.2g") << " ms\n";
    };
    ms("open_delay    ", c.valve_open_delay_s());
    ms("close_delay   ", c.valve_close_delay_s());
  }
  s << "valve timing   " << c.valve_timing() << "\n";
  s << "anchor         " << c.anchor() << "\n";
  s << "residual       position " << Fmt(c.residual_position_m() * 1000, "%.3f") << " mm, attitude "
    << Fmt(c.residual_attitude_deg(), "%.3f") << " deg (robust RMS over " << c.samples() << " poses)\n";
  s << "fit            " << Fmt(fit_seconds, "%.3f") << " s, " << iterations << " iterations";
  return s.str();
}

FitSummary Fit(const std::vector<Recording>& recordings, const pb::ExperimentConfig& config,
               const FitOptions& options) {
  FitSummary out;
  const auto start = std::chrono::steady_clock::now();
  if (const Status valid = options.IsValid(); !valid.ok()) {
    out.message = valid.message();
    return out;
  }
  if (recordings.empty()) {
    out.message = "no recordings";
    return out;
  }
  try {
    const ThrusterLayout layout(config.thrusters());
    std::array<Wrench, kNozzleCount> nozzles;
    for (int i = 0; i < kNozzleCount; ++i) nozzles[i] = layout.NozzleWrench(i);

    // Unwrapped attitude (the fit's angles are continuous) and what the recordings excite.
    std::vector<std::vector<PoseSample>> data;
    std::vector<std::unique_ptr<Pulses>> pulses;  // per recording, null without valve events
    std::array<double, kNozzleCount> open_s{};
    std::array<double, kNozzleCount> shortest, longest;  // commanded pulse lengths, from valve events
    shortest.fill(std::numeric_limits<double>::infinity());
    longest.fill(0);
    std::vector<std::string> timed_sources;
    double total_s = 0;
    std::size_t sample_count = 0;
    for (const Recording& r : recordings) {
      if (r.samples.size() < static_cast<std::size_t>(kMinSamples)) {
        out.message = r.source + ": " + std::to_string(r.samples.size()) + " pose rows: expected at least " +
                      std::to_string(kMinSamples);
        return out;
      }
      auto s = r.samples;
      for (std::size_t k = 1; k < s.size(); ++k) {
        s[k].theta = s[k - 1].theta + WrapAngle(s[k].theta - s[k - 1].theta);
        const double dt = s[k].time_s - s[k - 1].time_s;
        if (dt > kMaxGapS) continue;
        total_s += dt;
        if (r.events_source.empty())
          for (int i = 0; i < kNozzleCount; ++i) open_s[i] += s[k - 1].open[i] * dt;
      }
      std::unique_ptr<Pulses> timed;
      if (!r.events_source.empty()) {
        timed = std::make_unique<Pulses>(PulsesFromEvents(r.events, s.back().time_s));
        timed_sources.push_back(r.events_source);
        for (int i = 0; i < kNozzleCount; ++i) {
          for (const auto& on : timed->on[i]) {
            const double inside = std::min(on[1], s.back().time_s) - std::max(on[0], s.front().time_s);
            if (inside <= 0) continue;
            open_s[i] += inside;
            shortest[i] = std::min(shortest[i], on[1] - on[0]);
            longest[i] = std::max(longest[i], on[1] - on[0]);
          }
        }
      }
      sample_count += s.size();
      data.push_back(std::move(s));
      pulses.push_back(std::move(timed));
    }
    // A nozzle that hardly fired says nothing about its thrust; with the mean-scale anchor it also leaves mass
    // and inertia free.
    for (int i = 0; i < kNozzleCount; ++i) {
      if (open_s[i] < options.min_nozzle_open_s) {
        out.unobservable.push_back(GlobalName(2 + i));
        out.message += std::string(out.message.empty() ? "" : "; ") + "parameter " + GlobalName(2 + i) +
                       " is not observable: nozzle " + std::to_string(i) + " was open " + Fmt(open_s[i], "%.2f") +
                       " s (expected >= " + Fmt(options.min_nozzle_open_s, "%.2f") + " s)";
      }
    }
    if (!out.unobservable.empty()) {
      if (out.unobservable.size() == kNozzleCount) {
        out.unobservable.insert(out.unobservable.begin(), {"mass_kg", "inertia_kgm2"});
        out.message = "parameters mass_kg, inertia_kgm2 and force_scale[0..7] are not observable: no nozzle was open "
                      "in " + Fmt(total_s, "%.1f") + " s of recording (record an excitation: zerog simulate "
                      "--scenario sysid, or the edge agent's sysid sequence)";
      }
      return out;
    }
    // The delays' difference shortens every pulse by the same time: with one pulse length per nozzle that is
    // indistinguishable from weaker thrust.
    const bool fit_delays = options.fit_valve_delays && !timed_sources.empty();
    if (fit_delays) {
      double spread = 0;
      for (int i = 0; i < kNozzleCount; ++i)
        if (longest[i] > 0) spread = std::max(spread, longest[i] - shortest[i]);
      if (spread < options.min_pulse_length_spread_s) {
        out.unobservable = {GlobalName(kTimingGlobals), GlobalName(kTimingGlobals + 1)};
        out.message = "parameters valve_open_delay_s, valve_close_delay_s are not observable: each nozzle's "
                      "commanded pulses differ in length by at most " + Fmt(spread, "%.3f") + " s (expected >= " +
                      Fmt(options.min_pulse_length_spread_s, "%.3f") + " s: pulses of two lengths tell the valves' "
                      "pulse shortening from weaker thrust; zerog simulate --scenario sysid fires 0.1 s and 0.2 s; "
                      "or fit without them: --no-valve-delays)";
        return out;
      }
    }

    // Segments: about segment_s each, cut at gaps.
    std::vector<Segment> segments;
    for (std::size_t rec = 0; rec < data.size(); ++rec) {
      const auto& s = data[rec];
      std::size_t a = 0;
      while (a + 1 < s.size()) {
        std::size_t b = a;
        while (b + 1 < s.size() && s[b + 1].time_s - s[b].time_s <= kMaxGapS &&
               s[b].time_s - s[a].time_s < options.segment_s)
          ++b;
        const int n = static_cast<int>(b - a + 1);
        if (n >= kMinSegmentSamples) {
          Segment seg{&s[a], n, {}, pulses[rec].get()};
          int m = 1;
          while (m < n && s[a + m].time_s - s[a].time_s < 0.25) ++m;
          m = std::max(m, std::min(n, 3));
          seg.state = {s[a].x, s[a].y, Slope(&s[a], m, &PoseSample::x), Slope(&s[a], m, &PoseSample::y), s[a].theta,
                       Slope(&s[a], m, &PoseSample::theta)};
          segments.push_back(seg);
        }
        if (b == a) {  // a gap right after a
          ++a;
          continue;
        }
        a = (b + 1 < s.size() && s[b + 1].time_s - s[b].time_s > kMaxGapS) ? b + 1 : b;
      }
    }
    if (segments.empty()) {
      out.message = "no segment of at least " + std::to_string(kMinSegmentSamples) + " rows without a gap over " +
                    Fmt(kMaxGapS) + " s";
      return out;
    }

    double mass = options.weighed_mass_kg > 0 ? options.weighed_mass_kg : config.platform().mass_kg();
    double inertia = config.platform().inertia_kgm2();
    std::array<double, kNozzleCount> scale;
    scale.fill(1.0);
    std::array<double, 2> tilt{0.0, 0.0};
    // Open and close delay, started inside a pose interval (a start on the commands' own grid would sit on a kink
    // of the overlap, where one side's derivative is zero).
    std::array<double, 2> delay{0.0, 0.0};
    if (fit_delays) delay = {0.0025, 0.0015};

    // Plain least squares first: from the nominal start most poses lie many sigmas off, where the robust loss
    // has little gradient and would crawl; then robust from there.
    double huber_delta = 1e6;
    ceres::Problem problem;
    for (auto& seg : segments) {
      auto* cost = new ceres::AutoDiffCostFunction<SegmentCost, ceres::DYNAMIC, 6, 1, 1, kNozzleCount, 2, 2>(
          new SegmentCost(seg.first, seg.count, nozzles, options, &huber_delta, seg.pulses), 3 * seg.count);
      problem.AddResidualBlock(cost, nullptr, seg.state.data(), &mass, &inertia, scale.data(), tilt.data(),
                               delay.data());
    }
    if (fit_delays) {
      for (int k = 0; k < 2; ++k) {
        problem.SetParameterLowerBound(delay.data(), k, -kMaxDelayS);
        problem.SetParameterUpperBound(delay.data(), k, kMaxDelayS);
      }
    } else {
      problem.SetParameterBlockConstant(delay.data());
    }
    if (options.weighed_mass_kg > 0) {
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<MassPrior, 1, 1>(
                                   new MassPrior{options.weighed_mass_kg, 1.0 / options.weighed_mass_std_kg}),
                               nullptr, &mass);
    } else {
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<MeanScalePrior, 1, kNozzleCount>(new MeanScalePrior),
                               nullptr, scale.data());
    }
    problem.SetParameterLowerBound(&mass, 0, 1e-3);
    problem.SetParameterLowerBound(&inertia, 0, 1e-6);
    for (int i = 0; i < kNozzleCount; ++i) problem.SetParameterLowerBound(scale.data(), i, 0.0);

    ceres::Solver::Options so;
    so.linear_solver_type = ceres::DENSE_SCHUR;
    auto ordering = std::make_shared<ceres::ParameterBlockOrdering>();
    for (auto& seg : segments) ordering->AddElementToGroup(seg.state.data(), 0);
    for (double* p : {&mass, &inertia, scale.data(), tilt.data(), delay.data()}) ordering->AddElementToGroup(p, 1);
    so.linear_solver_ordering = ordering;
    so.max_num_iterations = options.max_iterations;
    so.num_threads = options.threads;
    so.parameter_tolerance = 1e-9;
    so.logging_type = ceres::SILENT;
    ceres::Solver::Summary summary;
    so.function_tolerance = 1e-6;
    ceres::Solve(so, &problem, &summary);
    out.iterations = static_cast<int>(summary.iterations.size());
    huber_delta = options.huber_sigmas;
    so.function_tolerance = 1e-9;
    ceres::Solve(so, &problem, &summary);
    out.iterations += static_cast<int>(summary.iterations.size());
    if (!summary.IsSolutionUsable()) {
      out.message = "the solver found no usable solution: " + summary.message;
      return out;
    }

    std::vector<double*> globals = {&mass, &inertia, scale.data(), tilt.data()};
    if (fit_delays) globals.push_back(delay.data());
    const int global_count = fit_delays ? kGlobalCount : kTimingGlobals;
    const std::vector<int> null = NullDirections(problem, segments, globals, global_count);
    std::vector<std::pair<std::string, std::string>> found;
    for (int j : null) {
      out.unobservable.push_back(GlobalName(j));
      found.push_back({GlobalName(j),
                       "the recording cannot separate their effect from the other parameters' (fire each nozzle "
                       "alone, as zerog simulate --scenario sysid does)"});
    }
    if (!null.empty()) {
      out.message = Unobservable(found);
      return out;
    }

    ceres::Covariance::Options co;
    co.num_threads = options.threads;
    co.algorithm_type = ceres::SPARSE_QR;  // rank-deficient Jacobians fail, as they should
    ceres::Covariance covariance(co);
    std::vector<std::pair<const double*, const double*>> blocks = {
        {&mass, &mass}, {&inertia, &inertia}, {scale.data(), scale.data()}, {tilt.data(), tilt.data()}};
    if (fit_delays) blocks.push_back({delay.data(), delay.data()});
    if (!covariance.Compute(blocks, &problem)) {
      out.message = "the covariance is rank-deficient: some parameters are not observable from this recording";
      return out;
    }
    // Noise weights may understate the misfit (unmodelled effects): scale by the reduced chi-square when > 1.
    const int residual_count = problem.NumResiduals();
    const int parameter_count = problem.NumParameters();
    const double chi2 = 2 * summary.final_cost / std::max(1, residual_count - parameter_count);
    const double inflate = std::max(1.0, chi2);
    const auto sd = [&](const double* p, int size, int k) {
      std::vector<double> cov(size * size);
      covariance.GetCovarianceBlock(p, p, cov.data());
      return std::sqrt(std::max(0.0, cov[k * size + k]) * inflate);
    };
    std::array<double, kGlobalCount> value{}, std_dev{};
    value[0] = mass, std_dev[0] = sd(&mass, 1, 0);
    value[1] = inertia, std_dev[1] = sd(&inertia, 1, 0);
    for (int i = 0; i < kNozzleCount; ++i) value[2 + i] = scale[i], std_dev[2 + i] = sd(scale.data(), kNozzleCount, i);
    for (int i = 0; i < 2; ++i) value[10 + i] = tilt[i], std_dev[10 + i] = sd(tilt.data(), 2, i);
    for (int i = 0; i < 2 && fit_delays; ++i)
      value[kTimingGlobals + i] = delay[i], std_dev[kTimingGlobals + i] = sd(delay.data(), 2, i);
    for (int j = 0; j < global_count; ++j) {
      if (j >= kTimingGlobals) {
        if (std_dev[j] <= options.max_delay_std_s) continue;
        out.unobservable.push_back(GlobalName(j));
        found.push_back({GlobalName(j), "std dev " + Fmt(1e3 * std_dev[j]) + " ms (expected <= " +
                                            Fmt(1e3 * options.max_delay_std_s) + " ms)"});
        continue;
      }
      const bool tilt_param = j >= 10;
      // A failed nozzle is measured too (scale 0): nozzle scales are judged against the nominal 1.
      const double reference = j >= 2 && j < 10 ? 1.0 : std::abs(value[j]);
      const bool weak = tilt_param ? !(std_dev[j] <= options.max_tilt_std_deg)
                                   : !(std_dev[j] <= options.max_relative_std * reference);
      if (!weak) continue;
      out.unobservable.push_back(GlobalName(j));
      found.push_back({GlobalName(j), std::string("std dev ") + Fmt(std_dev[j]) +
                     (tilt_param ? " deg (expected <= " + Fmt(options.max_tilt_std_deg) + ")"
                                 : " is " + Fmt(100 * std_dev[j] / reference, "%.0f") + " % of " +
                                       Fmt(reference) + " (expected <= " +
                                       Fmt(100 * options.max_relative_std, "%.0f") + " %)")});
    }
    if (!out.unobservable.empty()) {
      out.message = Unobservable(found);
      return out;
    }

    // Robust RMS of the pose residuals, in SI units (the anchor's residual is the last block, left out).
    std::vector<double> res;
    double cost = 0;
    problem.Evaluate(ceres::Problem::EvaluateOptions(), &cost, &res, nullptr, nullptr);
    double sp = 0, sa = 0;
    std::size_t poses = 0;
    for (std::size_t k = 0; k + 2 < res.size(); k += 3, ++poses) {
      sp += res[k] * res[k] + res[k + 1] * res[k + 1];
      sa += res[k + 2] * res[k + 2];
    }
    pb::Calibration& c = out.calibration;
    SetEstimate(c.mutable_mass_kg(), value[0], std_dev[0]);
    SetEstimate(c.mutable_inertia_kgm2(), value[1], std_dev[1]);
    SetEstimate(c.mutable_tilt_x_deg(), value[10], std_dev[10]);
    SetEstimate(c.mutable_tilt_y_deg(), value[11], std_dev[11]);
    for (int i = 0; i < kNozzleCount; ++i) SetEstimate(c.add_force_scale(), value[2 + i], std_dev[2 + i]);
    if (fit_delays) {
      SetEstimate(c.mutable_valve_open_delay_s(), value[kTimingGlobals], std_dev[kTimingGlobals]);
      SetEstimate(c.mutable_valve_close_delay_s(), value[kTimingGlobals + 1], std_dev[kTimingGlobals + 1]);
      std::string files;
      for (const auto& f : timed_sources) files += (files.empty() ? "" : ", ") + f;
      c.set_valve_timing("fitted: one open and one close delay for all nozzles, from the commands in " + files);
    } else {
      c.set_valve_timing(timed_sources.empty()
                             ? "not fitted: no valve events (thrust taken from n0..n7, without delay)"
                             : "not fitted (--no-valve-delays): thrust exactly as the valve events command it");
    }
    c.set_anchor(options.weighed_mass_kg > 0 ? "weighed mass " + Fmt(options.weighed_mass_kg, "%.4f") + " +- " +
                                                   Fmt(options.weighed_mass_std_kg, "%.2g") + " kg"
                                             : "mean nozzle scale = 1 (mass and inertia as seen through nominal thrust)");
    c.set_residual_position_m(std::sqrt(sp / std::max<std::size_t>(1, 2 * poses)) * options.position_noise_m);
    c.set_residual_attitude_deg(std::sqrt(sa / std::max<std::size_t>(1, poses)) * options.attitude_noise_deg);
    c.set_final_cost(summary.final_cost);
    c.set_samples(sample_count);
    for (const Recording& r : recordings) c.add_source_logs(r.source);
    c.set_solver_report(summary.BriefReport());
    out.ok = true;
  } catch (const std::exception& e) {
    out.message = e.what();
    out.ok = false;
  }
  out.fit_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace zerog::sysid
