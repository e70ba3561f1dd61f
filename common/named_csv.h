// Rows of numbers from a CSV text whose header row names the columns: the edge agent's telemetry log and a
// motion-capture recording are both read this way. Columns are found by name in any order, others are ignored,
// blank lines are skipped, and every error names the source, the line and what was expected.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/status.h"

namespace zerog {

class NamedCsv {
 public:
  // Finds `columns` in the header and sets *out (empty on an error). `expected` says what the header should name,
  // for the errors.
  static Status Open(std::string text, const std::string& source, const std::vector<std::string>& columns,
                     const std::string& expected, std::optional<NamedCsv>* out);

  // From now on column k must strictly increase from row to row (`what` names it in the error: "time").
  void RequireIncreasing(std::size_t k, std::string what) { increasing_ = k, increasing_what_ = std::move(what); }

  // The next row's values of the columns, in the order Open was given them; each a finite number. *got_row is
  // true when a good row was read, false at the end (Ok) and at a bad row (the error).
  Status Next(std::vector<double>* values, bool* got_row);

  // "SOURCE:LINE: " of the row just read, and its cell under column k as written: for the caller's own checks.
  std::string Where() const;
  const std::string& Cell(std::size_t k) const { return cells_[index_[k]]; }
  // The row just read as written, and its cell under any header column (nullptr when the header has no `name`):
  // for columns that may be empty.
  std::string_view Row() const { return std::string_view(text_).substr(row_at_, row_size_); }
  const std::string* CellNamed(const std::string& name) const;
  const std::string& Column(std::size_t k) const { return columns_[k]; }

 private:
  NamedCsv() = default;

  std::string text_, source_;
  std::size_t at_ = 0;  // where the next line starts
  int line_ = 0;
  std::vector<std::string> columns_;
  std::vector<std::size_t> index_;  // of each column in the header
  std::vector<std::string> header_;
  std::size_t row_at_ = 0, row_size_ = 0;  // the row just read, in text_
  std::size_t header_size_ = 0;
  std::vector<std::string> cells_;
  std::optional<std::size_t> increasing_;
  std::string increasing_what_;
  std::optional<double> previous_;  // the increasing column's value in the row before
};

}  // namespace zerog
