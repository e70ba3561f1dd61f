#include "common/curve_keys.h"

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <sstream>

#include "common/files.h"

namespace zerog {
namespace {

constexpr std::string_view kZ85 =
    "0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ.-:+=^!/*?&<>()[]{}@%$#";
const std::string kExpected = "expected one key per line, 40 Z85 characters (zerog keygen writes them)";

std::string Trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r");
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(" \t\r") - b + 1);
}

}  // namespace

bool IsZ85Key(std::string_view text) {
  if (text.size() != kZ85KeyLength) return false;
  for (std::size_t g = 0; g < text.size(); g += 5) {
    std::uint64_t value = 0;
    for (std::size_t i = g; i < g + 5; ++i) {
      const auto digit = kZ85.find(text[i]);
      if (digit == std::string_view::npos) return false;
      value = value * 85 + digit;
    }
    if (value >> 32) return false;
  }
  return true;
}

Status ReadCurveKeys(const std::string& path, std::vector<std::string>* keys) {
  std::string text;
  if (Status s = ReadFile(path, &text); !s.ok()) return s;
  keys->clear();
  std::istringstream lines(text);
  std::string line;
  for (int number = 1; std::getline(lines, line); ++number) {
    const std::string t = Trim(line);
    if (t.empty() || t == "#" || t.rfind("# ", 0) == 0) continue;
    if (!IsZ85Key(t))
      return Status::Error(path + ":" + std::to_string(number) + ": not a CURVE key (" + std::to_string(t.size()) +
                           " characters); " + kExpected);
    keys->push_back(t);
  }
  if (keys->empty()) return Status::Error(path + ": no CURVE key; " + kExpected);
  return Status::Ok();
}

Status ReadCurveKey(const std::string& path, const std::string& what, std::string* key) {
  std::vector<std::string> keys;
  if (Status s = ReadCurveKeys(path, &keys); !s.ok()) return s;
  if (keys.size() != 1)
    return Status::Error(path + ": " + std::to_string(keys.size()) + " keys, expected one " + what +
                         " (40 Z85 characters, as zerog keygen writes)");
  *key = keys[0];
  return Status::Ok();
}

Status ReadAuthorizedKeys(const std::string& file_or_dir, std::vector<std::string>* keys) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(file_or_dir, ec)) return ReadCurveKeys(file_or_dir, keys);
  std::vector<std::string> files;
  for (const auto& entry : fs::directory_iterator(file_or_dir, ec))
    if (entry.path().extension() == ".pub" && entry.is_regular_file()) files.push_back(entry.path().string());
  if (ec) return Status::Error("cannot list " + file_or_dir + ": " + ec.message());
  if (files.empty())
    return Status::Error(file_or_dir +
                         ": no *.pub file; expected the authorized workers' public keys (zerog keygen writes them)");
  std::sort(files.begin(), files.end());
  keys->clear();
  for (const auto& f : files) {
    std::vector<std::string> some;
    if (Status s = ReadCurveKeys(f, &some); !s.ok()) return s;
    keys->insert(keys->end(), some.begin(), some.end());
  }
  return Status::Ok();
}

std::string CurveKeyFileText(std::string_view key, std::string_view comment) {
  return "# " + std::string(comment) + "\n" + std::string(key) + "\n";
}

}  // namespace zerog
