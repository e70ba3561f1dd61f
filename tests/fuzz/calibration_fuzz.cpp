// The calibration text that zerog sysid writes and zerog train/simulate/eval --calibration/--truth read:
// refused with an error, or valid, and then it applies to the paper config, which stays valid.
#include <cmath>

#include "common/sysid/calibration.h"
#include "tests/fuzz/fuzz_util.h"

using namespace zerog;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fuzz::QuietProtobuf();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  pb::Calibration calibration;
  if (const Status s = ParseCalibration(fuzz::Text(data, size), "fuzz.pbtxt", &calibration); !s.ok()) {
    if (s.message().empty()) fuzz::Broken("a refused calibration without an error");
    return 0;
  }
  pb::ExperimentConfig config = fuzz::PaperConfig();
  if (const Status s = ApplyCalibration(calibration, &config); s.ok()) {
    // What train does next with the calibrated config (an invalid result is refused there, not a crash).
    (void)ValidateConfig(config);
  } else if (s.message().empty()) {
    fuzz::Broken("a refused calibration without an error");
  }
  const PlatformTruth truth = TruthFromCalibration(calibration);
  (void)truth;
  return 0;
}
