// The outcome of an operation that can be refused: ok, or the reason, naming what was wrong and what was expected.
//
// The project's rule: a function that can refuse its input or fail returns Status, its outputs are out-parameters
// (never a bool and an error string). Exceptions are only for a program's usage errors (cli::UsageError, ConfigError
// from LoadConfig), for constructors, and for failures in the middle of a run that cannot return a value.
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
