#include "deploy/edge/pose_filter.h"

#include <cmath>

namespace zerog::edge {

void PoseFilter::Add(double t, double x, double y, double theta) {
  if (count_ > 0 && t <= ring_[head_].t) count_ = 0;  // time went back: the source restarted
  head_ = (head_ + 1) % kCapacity;
  ring_[head_] = {t, x, y, theta};
  if (count_ < kCapacity) ++count_;
}

bool PoseFilter::Estimate(State* state) const {
  if (count_ < 2) return false;
  const Sample& newest = ring_[head_];
  // Sums for the fit v(t) = a + b (t - t_newest), the angle unwrapped relative to the newest.
  double n = 0, st = 0, stt = 0, sx = 0, sxt = 0, sy = 0, syt = 0, sa = 0, sat = 0;
  for (int i = 0; i < count_; ++i) {
    const Sample& s = ring_[(head_ - i + kCapacity) % kCapacity];
    const double t = s.t - newest.t;
    if (t < -window_s_ && n >= 2) break;
    const double a = WrapAngle(s.theta - newest.theta);
    n += 1;
    st += t;
    stt += t * t;
    sx += s.x;
    sxt += s.x * t;
    sy += s.y;
    syt += s.y * t;
    sa += a;
    sat += a * t;
  }
  const double det = n * stt - st * st;
  if (!(det > 0)) return false;
  const auto fit = [&](double sv, double svt, double* at_newest, double* slope) {
    *slope = (n * svt - st * sv) / det;
    *at_newest = (sv - *slope * st) / n;
  };
  double x, vx, y, vy, a, w;
  fit(sx, sxt, &x, &vx);
  fit(sy, syt, &y, &vy);
  fit(sa, sat, &a, &w);
  *state << x, y, vx, vy, WrapAngle(newest.theta + a), w;
  return true;
}

}  // namespace zerog::edge
