// File output that never leaves a half-written file behind: write a temp file beside the target, flush it
// to disk, then rename it over the target.
#pragma once

#include <string>

namespace zerog {

// Throws std::runtime_error naming the path and the OS error.
void WriteFileAtomically(const std::string& path, const std::string& content);

// Reads a whole file; false with *error naming the path when it cannot be read.
bool ReadFile(const std::string& path, std::string* content, std::string* error);

}  // namespace zerog
