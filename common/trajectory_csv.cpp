#include "common/trajectory_csv.h"

#include <cstdio>

namespace zerog {

std::string TrajectoryCsv(const EpisodeResult& result) {
  std::string out =
      "time_s,x,y,vx,vy,theta,omega,Fx,Fy,M,n0,n1,n2,n3,n4,n5,n6,n7,"
      "r_derivative,r_action,r_attitude_bonus,r_position_bonus,r_total,pushed,load_Fx,load_Fy,load_M\n";
  char buf[64];
  const auto put = [&](double v) {
    std::snprintf(buf, sizeof buf, "%.9g,", v);
    out += buf;
  };
  for (const StepRecord& s : result.steps) {
    put(s.time_s);
    for (int i = 0; i < 6; ++i) put(s.state[i]);
    for (int i = 0; i < 3; ++i) put(s.wrench_body[i]);
    for (int i = 0; i < kNozzleCount; ++i) put(s.nozzle_open[i]);
    put(s.reward.derivative);
    put(s.reward.action);
    put(s.reward.attitude_bonus);
    put(s.reward.position_bonus);
    put(s.reward.total);
    out += s.pushed ? "1," : "0,";
    for (int i = 0; i < 3; ++i) put(s.disturbance[i]);
    out.back() = '\n';
  }
  return out;
}

std::string EpisodeSummaryLine(const EpisodeResult& r) {
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "success=%s stabilize_time_s=%.1f final_position_error_m=%.4f final_attitude_error_deg=%.2f "
                "final_speed_mps=%.4f final_rate_degps=%.3f nozzle_seconds=%.2f return=%.3f duration_s=%.1f",
                r.success ? "yes" : "no", r.stabilize_time_s, r.final_position_error_m, r.final_attitude_error_deg,
                r.final_state.segment<2>(kVx).norm(), RadToDeg(std::abs(r.final_state[kOmega])), r.nozzle_seconds,
                r.total_reward, r.duration_s);
  return buf;
}

}  // namespace zerog
