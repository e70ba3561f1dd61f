// The outcome of an operation that can be refused: ok, or the reason, naming what was wrong and what was expected.
// Loading, reading and checking policies, snapshots and messages return it.
#pragma once

#include <string>
#include <utility>

namespace zerog {

class [[nodiscard]] Status {
 public:
  static Status Ok() { return Status(); }
  static Status Error(std::string message) { return Status(std::move(message)); }
  bool ok() const { return ok_; }
  const std::string& message() const { return message_; }

 private:
  Status() = default;
  explicit Status(std::string message) : ok_(false), message_(std::move(message)) {}
  bool ok_ = true;
  std::string message_;
};

}  // namespace zerog
