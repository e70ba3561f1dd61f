// GCC 12.2 (Debian 12) with -fsanitize=shift and -fsanitize=bounds together (both part of -fsanitize=undefined), at
// -O0 and -O1 alike, miscompiles the loop in Pack: the index its bounds check sees is garbage, so UBSan reports an
// index of about 1e9 out of bounds, and without the report the mask comes out wrong. Either sanitizer alone,
// clang, and GCC without them get all 256 right. Found when the sanitized zerog-platform-sim never opened a valve
// (deploy/platform_sim/lockstep.cpp packs the valves message with this loop). CMakeLists.txt runs this file in a sanitized
// GCC build and drops -fsanitize=shift when it fails. By hand:
//   g++ -O1 -fsanitize=shift,bounds gcc12_ubsan_shift_bounds_repro.cpp && ./a.out
#include <cstdint>
#include <cstdio>

struct Valves {
  double time_s;
  bool open[8];
  bool safe_stop;
};

struct Command {
  double from_s = 0;
  std::uint8_t open = 0;
  bool safe_stop = false;
};

__attribute__((noinline)) void Fill(Valves* v, int k) {
  for (int i = 0; i < 8; ++i) v->open[i] = (k >> i) & 1;
  v->time_s = k;
}

__attribute__((noinline)) Command Pack(const Valves& v) {
  Command c;
  c.from_s = v.time_s;
  for (int i = 0; i < 8; ++i) c.open |= (v.open[i] ? 1 : 0) << i;
  c.safe_stop = v.safe_stop;
  return c;
}

int main() {
  int wrong = 0;
  for (int k = 0; k < 256; ++k) {
    Valves v{};
    Fill(&v, k);
    if (Pack(v).open != k) ++wrong;
  }
  std::printf("%d of 256 masks wrong\n", wrong);
  return wrong != 0;
}
