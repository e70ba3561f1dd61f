#include "common/named_csv.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <utility>

namespace zerog {
namespace {

std::string Trim(std::string_view s) {
  const auto b = s.find_first_not_of(" \t\r");
  if (b == std::string_view::npos) return "";
  const auto e = s.find_last_not_of(" \t\r");
  return std::string(s.substr(b, e - b + 1));
}

void SplitCells(std::string_view line, std::vector<std::string>* cells) {
  cells->clear();
  for (std::size_t start = 0;;) {
    const auto comma = line.find(',', start);
    const auto length = comma == std::string_view::npos ? std::string_view::npos : comma - start;
    cells->push_back(Trim(line.substr(start, length)));
    if (comma == std::string_view::npos) return;
    start = comma + 1;
  }
}

// The next non-blank line of `text` from `*at`, counting lines; false at the end.
bool NextLine(std::string_view text, std::size_t* at, int* line, std::string_view* out) {
  while (*at < text.size()) {
    const auto end = std::min(text.find('\n', *at), text.size());
    *out = text.substr(*at, end - *at);
    *at = end + 1;
    ++*line;
    if (!Trim(*out).empty()) return true;
  }
  return false;
}

}  // namespace

Status NamedCsv::Open(std::string text, const std::string& source, const std::vector<std::string>& columns,
                      const std::string& expected, std::optional<NamedCsv>* out) {
  out->reset();
  NamedCsv csv;
  csv.text_ = std::move(text);
  csv.source_ = source;
  csv.columns_ = columns;
  std::string_view header;
  if (!NextLine(csv.text_, &csv.at_, &csv.line_, &header))
    return Status::Error(source + ": empty: expected a header row naming " + expected + ", then rows of numbers");
  SplitCells(header, &csv.cells_);
  csv.header_size_ = csv.cells_.size();
  csv.header_ = csv.cells_;
  for (const std::string& name : columns) {
    const auto it = std::find(csv.cells_.begin(), csv.cells_.end(), name);
    if (it == csv.cells_.end())
      return Status::Error(csv.Where() + "header has no column '" + name + "': expected a header row naming " +
                           expected + " (by name, any order)");
    csv.index_.push_back(static_cast<std::size_t>(it - csv.cells_.begin()));
  }
  *out = std::move(csv);
  return Status::Ok();
}

Status NamedCsv::Next(std::vector<double>* values, bool* got_row) {
  *got_row = false;
  std::string_view line;
  if (!NextLine(text_, &at_, &line_, &line)) return Status::Ok();
  row_at_ = static_cast<std::size_t>(line.data() - text_.data());
  row_size_ = line.size();
  SplitCells(line, &cells_);
  if (cells_.size() < header_size_)
    return Status::Error(Where() + "truncated row: " + std::to_string(cells_.size()) + " of " +
                         std::to_string(header_size_) + " columns");
  values->resize(columns_.size());
  for (std::size_t k = 0; k < columns_.size(); ++k) {
    const std::string& cell = Cell(k);
    double& v = (*values)[k];
    const auto [end, ec] = std::from_chars(cell.data(), cell.data() + cell.size(), v);
    if (ec != std::errc() || end != cell.data() + cell.size() || !std::isfinite(v))
      return Status::Error(Where() + "column '" + columns_[k] + "': '" + cell + "': expected a finite number");
  }
  if (increasing_) {
    const double now = (*values)[*increasing_];
    if (previous_ && !(now > *previous_)) {
      char before[32];
      std::snprintf(before, sizeof before, "%.9g", *previous_);
      return Status::Error(Where() + "column '" + columns_[*increasing_] + "': " + Cell(*increasing_) + " after " +
                           before + ": expected strictly increasing " + increasing_what_);
    }
    previous_ = now;
  }
  *got_row = true;
  return Status::Ok();
}

const std::string* NamedCsv::CellNamed(const std::string& name) const {
  const auto it = std::find(header_.begin(), header_.end(), name);
  if (it == header_.end()) return nullptr;
  const auto k = static_cast<std::size_t>(it - header_.begin());
  return k < cells_.size() ? &cells_[k] : nullptr;
}

std::string NamedCsv::Where() const { return source_ + ":" + std::to_string(line_) + ": "; }

}  // namespace zerog
