#include "deploy/edge/telemetry_log.h"

#include <charconv>
#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace zerog::edge {
namespace {

std::vector<std::string> Split(const std::string& line) {
  std::vector<std::string> out;
  std::string cell;
  std::istringstream in(line);
  while (std::getline(in, cell, ',')) out.push_back(cell);
  return out;
}

}  // namespace

EpisodeResult EpisodeFromTelemetryLog(const std::string& path, double dt) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open the telemetry log");
  std::string line;
  if (!std::getline(in, line)) throw std::runtime_error(path + ": empty (expected a header time_s,x,y,theta,n0..n7,...)");
  const auto names = Split(line);
  std::map<std::string, int> column;
  for (int i = 0; i < static_cast<int>(names.size()); ++i) column[names[i]] = i;
  const auto need = [&](const std::string& name) {
    const auto it = column.find(name);
    if (it == column.end()) throw std::runtime_error(path + ": no column '" + name + "' in the header");
    return it->second;
  };
  const int ct = need("time_s"), cx = need("x"), cy = need("y"), cth = need("theta");
  const int cvx = need("est_vx"), cvy = need("est_vy"), cw = need("est_omega");
  int cn[kNozzleCount];
  for (int i = 0; i < kNozzleCount; ++i) cn[i] = need("n" + std::to_string(i));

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
  for (int number = 2; std::getline(in, line); ++number) {
    if (line.empty()) continue;
    const auto cells = Split(line);
    const auto value = [&](int c) {
      double v = 0;
      if (c >= static_cast<int>(cells.size()) ||
          std::from_chars(cells[c].data(), cells[c].data() + cells[c].size(), v).ec != std::errc())
        throw std::runtime_error(path + ":" + std::to_string(number) + ": column '" + names[c] +
                                 "': expected a number");
      return v;
    };
    const double t = value(ct);
    if (r.duration_s > 0 || !r.steps.empty()) r.nozzle_seconds += last_open.sum() * (t - last_t);
    last << value(cx), value(cy), value(cvx), value(cvy), value(cth), value(cw);
    NozzleDuty n;
    for (int i = 0; i < kNozzleCount; ++i) n[i] = value(cn[i]);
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
  close_step();
  if (r.steps.empty()) throw std::runtime_error(path + ": no rows after the header");
  r.final_state = last;
  r.final_position_error_m = last.head<2>().norm();
  r.final_attitude_error_deg = std::abs(last[kTheta]) * 180.0 / M_PI;
  r.step_count = static_cast<int>(r.steps.size());
  return r;
}

}  // namespace zerog::edge
