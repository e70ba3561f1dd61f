#include "deploy/edge/telemetry_log.h"

#include <cmath>
#include <stdexcept>
#include <utility>
#include <vector>

#include "common/files.h"
#include "common/named_csv.h"

namespace zerog::edge {

EpisodeResult EpisodeFromTelemetryLog(const std::string& path, double dt) {
  std::string text;
  if (const Status s = ReadFile(path, &text); !s.ok()) throw std::runtime_error(s.message());
  return EpisodeFromTelemetryText(std::move(text), path, dt);
}

EpisodeResult EpisodeFromTelemetryText(std::string text, const std::string& path, double dt) {
  std::vector<std::string> columns = {"time_s", "x", "y", "theta", "est_vx", "est_vy", "est_omega"};
  for (int i = 0; i < kNozzleCount; ++i) columns.push_back("n" + std::to_string(i));
  std::optional<NamedCsv> csv;
  if (const Status s = NamedCsv::Open(std::move(text), path, columns,
                                      "time_s, x, y, theta, est_vx, est_vy, est_omega, n0..n7", &csv);
      !s.ok())
    throw std::runtime_error(s.message());
  csv->RequireIncreasing(0, "time");

  EpisodeResult r;
  StepRecord step;
  int rows_in_step = 0;
  double step_end = -1;
  const auto close_step = [&] {
    if (rows_in_step == 0) return;
    step.nozzle_open /= rows_in_step;
    r.steps.push_back(step);
  };
  State last = State::Zero();
  NozzleDuty last_open = NozzleDuty::Zero();
  double last_t = 0;
  std::vector<double> v;
  bool got_row = false;
  Status status = Status::Ok();
  while ((status = csv->Next(&v, &got_row)).ok() && got_row) {
    const double t = v[0];
    r.nozzle_seconds += last_open.sum() * (t - last_t);  // nothing open before the first row
    last << v[1], v[2], v[4], v[5], v[3], v[6];
    const NozzleDuty n = Eigen::Map<const NozzleDuty>(v.data() + 7);
    if (t >= step_end) {
      close_step();
      step = StepRecord{};
      step.time_s = t;
      step.state = step.observed = last;
      step.nozzle_open.setZero();
      rows_in_step = 0;
      step_end = (std::floor(t / dt + 1e-9) + 1) * dt;
    }
    step.nozzle_open += n;
    last_open = n;
    last_t = t;
    ++rows_in_step;
    r.duration_s = t;
  }
  if (!status.ok()) throw std::runtime_error(status.message());
  close_step();
  if (r.steps.empty()) throw std::runtime_error(path + ": no rows after the header");
  r.final_state = last;
  r.final_position_error_m = last.head<2>().norm();
  r.final_attitude_error_deg = std::abs(last[kTheta]) * 180.0 / M_PI;
  r.step_count = static_cast<int>(r.steps.size());
  return r;
}

}  // namespace zerog::edge
