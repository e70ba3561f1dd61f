// The thruster chain's inner loop: PwpfModulator::Step runs 100 times per 0.1 s control step per
// environment (budget ~10 ns a call), Allocate once per control step.
#include <benchmark/benchmark.h>

#include "common/pwpf.h"
#include "common/thrusters.h"
#include "experiment.pb.h"

namespace zerog {
namespace {

pb::PwpfParams PaperPwpf() {
  pb::PwpfParams p;  // deploy/configs/paper.pbtxt
  p.set_rate_hz(1000);
  p.set_km(4.0);
  p.set_tm_s(0.1);
  p.set_u_on(0.2);
  p.set_u_off(0.1);
  return p;
}

void BM_PwpfStep(benchmark::State& state) {
  PwpfModulator pwpf(PaperPwpf());
  NozzleDuty r;
  r << 0.05, 0.1, 0.3, 0.45, 0.5, 0.7, 0.9, 1.0;
  for (auto _ : state) benchmark::DoNotOptimize(pwpf.Step(r));
}
BENCHMARK(BM_PwpfStep);

// One 0.1 s control step at 1 kHz: 100 modulation periods.
void BM_PwpfControlStep(benchmark::State& state) {
  PwpfModulator pwpf(PaperPwpf());
  NozzleDuty r;
  r << 0.05, 0.1, 0.3, 0.45, 0.5, 0.7, 0.9, 1.0;
  for (auto _ : state) {
    unsigned open = 0;
    for (int k = 0; k < 100; ++k) open += pwpf.Step(r);
    benchmark::DoNotOptimize(open);
  }
}
BENCHMARK(BM_PwpfControlStep);

void BM_Allocate(benchmark::State& state) {
  pb::ThrusterLayout t;
  t.set_nozzle_force_n(1.0);
  t.set_anchor_radius_m(0.31);
  t.set_first_anchor_deg(45);
  const ThrusterLayout layout(t);
  Wrench w(0.3, -0.7, 0.2);
  for (auto _ : state) {
    benchmark::DoNotOptimize(layout.Allocate(w));
    w[2] = -w[2];
  }
}
BENCHMARK(BM_Allocate);

}  // namespace
}  // namespace zerog
