// Inputs a fuzz target once crashed on (tests/fuzz/regressions/): each must now be handled, by the same promise
// the target checks.
#include <gtest/gtest.h>

#include "common/sysid/excitation.h"
#include "common/sysid/system_id.h"
#include "tests/test_util.h"

namespace zerog {
namespace {

// valve_events_fuzz: an accepted events file with a time of about 1e70 s overflowed ValveEventsCsv's 64-byte
// line buffer (snprintf's %.9f wrote 80 digits' worth, and the append read past the buffer).
TEST(FuzzRegression, ValveEventsWithAHugeTimeWriteBackAndReadAgain) {
  const std::string text = testing::ReadText(std::string(ZEROG_SOURCE_DIR) +
                                             "/tests/fuzz/regressions/valve_events_huge_time.csv");
  std::vector<ValveEvent> events;
  Status status = sysid::ParseValveEvents(text, "valve_events_huge_time.csv", &events);
  ASSERT_TRUE(status.ok()) << status.message();
  const std::vector<ValveEvent> huge = {{1e70, 3, true}, {2e300, 7, false}};
  for (const auto& input : {events, huge}) {
    const std::string written = ValveEventsCsv(input);
    std::vector<ValveEvent> again;
    status = sysid::ParseValveEvents(written, "written", &again);
    ASSERT_TRUE(status.ok()) << status.message();
    ASSERT_EQ(again.size(), input.size());
    for (std::size_t i = 0; i < input.size(); ++i) {
      EXPECT_EQ(again[i].nozzle, input[i].nozzle);
      EXPECT_EQ(again[i].open, input[i].open);
      EXPECT_DOUBLE_EQ(again[i].time_s, input[i].time_s);
    }
  }
}

}  // namespace
}  // namespace zerog
