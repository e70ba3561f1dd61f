// Whole-file reads and crash-safe writes: a reader sees the old file or the new one, never half of one.
#pragma once

#include <string>
#include <string_view>

#include "common/status.h"

namespace zerog {

// Writes to a temporary file in the same directory, fsyncs it, renames it over `path` and fsyncs the
// directory. On failure leaves `path` untouched and returns the error (naming the file and the cause). `mode`: the
// file's permissions (0600 for secrets: the temporary file is never readable by others either).
Status WriteFileAtomically(const std::string& path, std::string_view bytes, unsigned mode = 0644);

// The same, creating missing parent folders; throws std::runtime_error with the message instead.
void WriteFileOrThrow(const std::string& path, std::string_view bytes);

// Reads the whole file into *bytes; on failure the error names the file and the cause.
Status ReadFile(const std::string& path, std::string* bytes);

}  // namespace zerog
