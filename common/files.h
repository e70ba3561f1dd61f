// Whole-file reads and crash-safe writes: a reader sees the old file or the new one, never half of one.
#pragma once

#include <string>
#include <string_view>

namespace zerog {

// Writes to a temporary file in the same directory, fsyncs it, renames it over `path` and fsyncs the
// directory. On failure returns false, leaves `path` untouched and sets *error (naming the file). `mode`: the
// file's permissions (0600 for secrets: the temporary file is never readable by others either).
bool WriteFileAtomically(const std::string& path, std::string_view bytes, std::string* error, unsigned mode = 0644);

// The same, creating missing parent folders; throws std::runtime_error with the message instead.
void WriteFileOrThrow(const std::string& path, std::string_view bytes);

// Reads the whole file; on failure returns false and sets *error (naming the file and the cause).
bool ReadFile(const std::string& path, std::string* bytes, std::string* error);

}  // namespace zerog
