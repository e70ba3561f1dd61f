// GCC 12.2 (Debian 12) at -O2 counts 0 pulses here; -O1, -O3, -O2 -fno-tree-vrp and clang count 442.
// Found when the sanitized build (then -O2) failed PlatformSimValves.StepDelaysTheModulatedThrust, whose loop this
// is. Not part of the build: g++ -O2 gcc12_vrp_repro.cpp && ./a.out
#include <algorithm>
#include <array>
#include <cstdint>
#include <cstdio>

__attribute__((noinline)) std::uint8_t Next(int n) {
  asm("");
  return n < 2000 ? ((n % 7 == 2) ? 16 : (n % 11 == 4 ? 2 : 0)) : 0;
}

int main() {
  std::uint8_t before = 0;
  std::array<int, 8> run{};
  int pulses = 0, shortest = 1 << 30;
  double commanded_s = 0;
  for (int k = 0; k < 30; ++k) {
    for (int j = 0; j < 100; ++j) {
      const std::uint8_t v = Next(k * 100 + j);
      for (int i = 0; i < 8; ++i) {
        const bool on = (v >> i) & 1, was = (before >> i) & 1;
        if (on != was) {
          if (k > 0 || j > 0) shortest = std::min(shortest, run[i]);
          run[i] = 0;
          pulses += on;
        }
        ++run[i];
        commanded_s += on * 0.001;
      }
      before = v;
    }
  }
  std::printf("pulses=%d (expected 442) shortest=%d commanded=%g\n", pulses, shortest, commanded_s);
  return pulses == 442 ? 0 : 1;
}
