#include "common/pwpf.h"

#include <algorithm>
#include <cmath>
#include <limits>

#if defined(__AVX512F__) || defined(__AVX__)
#include <immintrin.h>
#endif

namespace zerog {
namespace {

// Bit i set when valve i is open (v[i] = 1). GCC does not turn the plain loop into a movemask, and its
// scalar reads of the vector just stored stall on store forwarding, so use the instruction where it exists.
inline std::uint8_t PackOpen(const std::array<double, kNozzleCount>& v) {
#if defined(__AVX512F__)
  return _mm512_cmp_pd_mask(_mm512_loadu_pd(v.data()), _mm512_set1_pd(0.5), _CMP_GT_OQ);
#elif defined(__AVX__)
  const __m256d half = _mm256_set1_pd(0.5);
  const int lo = _mm256_movemask_pd(_mm256_cmp_pd(_mm256_loadu_pd(v.data()), half, _CMP_GT_OQ));
  const int hi = _mm256_movemask_pd(_mm256_cmp_pd(_mm256_loadu_pd(v.data() + 4), half, _CMP_GT_OQ));
  return static_cast<std::uint8_t>(lo | hi << 4);
#else
  std::uint8_t mask = 0;
  for (int i = 0; i < kNozzleCount; ++i) mask |= static_cast<std::uint8_t>(v[i] > 0.5) << i;
  return mask;
#endif
}

}  // namespace

PwpfModulator::PwpfModulator(const pb::PwpfParams& params)
    : decay_(std::exp(-1.0 / (params.rate_hz() * params.tm_s()))),
      gain_(params.km() * (1.0 - decay_)),
      u_on_(params.u_on()),
      u_off_(params.u_off()),
      period_s_(1.0 / params.rate_hz()),
      // An open valve stays open while f > u_off, i.e. f >= the next double: one compare for both states.
      keep_open_(std::nextafter(params.u_off(), std::numeric_limits<double>::infinity())) {}

std::uint8_t PwpfModulator::Step(const NozzleDuty& r) {
  // Called at the modulation rate for every nozzle: selects over fixed-size arrays, so that all eight
  // channels stay in vector lanes. Only one multiply-add and one compare depend on the previous valve
  // state, which is the chain that carries from one call to the next.
  for (int i = 0; i < kNozzleCount; ++i) {
    // max(0, NaN) is 0: a NaN command becomes 0.
    const double ri = std::min(std::max(0.0, r[i]), 1.0);
    const double y = open_[i];
    const double drive = decay_ * filter_[i] + gain_ * ri;
    const double f = drive - gain_ * y;
    filter_[i] = f;
    const double threshold = y > 0.5 ? keep_open_ : u_on_;
    open_[i] = f >= threshold ? 1.0 : 0.0;
  }
  valves_ = PackOpen(open_);
  return valves_;
}

void PwpfModulator::Reset() {
  filter_.fill(0.0);
  open_.fill(0.0);
  valves_ = 0;
}

PwpfModulator::PulseTimes PwpfModulator::StaticPulse(const pb::PwpfParams& params, double r) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  r = r > 0.0 ? (r < 1.0 ? r : 1.0) : 0.0;
  const double km = params.km(), tm = params.tm_s(), u_on = params.u_on(), u_off = params.u_off();
  // Off: f rises from u_off toward km r and must reach u_on; on: f falls from u_on toward km (r - 1).
  if (km * r <= u_on) return {0.0, kInf, 0.0};
  if (km * (r - 1.0) >= u_off) return {kInf, 0.0, 1.0};
  const double off_s = tm * std::log((km * r - u_off) / (km * r - u_on));
  const double on_s = tm * std::log((u_on - km * (r - 1.0)) / (u_off - km * (r - 1.0)));
  return {on_s, off_s, on_s / (on_s + off_s)};
}

}  // namespace zerog
