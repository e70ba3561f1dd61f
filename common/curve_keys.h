// CURVE key files (ZeroMQ's CurveZMQ keys; `zerog keygen` writes them) and the authorized-workers list.
//
// Format: UTF-8 text. Blank lines and comment lines ("#" alone or "# " first: a key may start with '#', never
// with "# ") are ignored; every other line is one key: 40 Z85 characters (ZeroMQ's zmq_z85_encode of the 32
// key bytes), surrounding spaces ignored. A secret key file (*.key, mode 0600) and a public key file (*.pub)
// hold exactly one key; an authorized-workers file may list several public keys, and an authorized-workers
// folder means every *.pub file in it.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "common/status.h"

namespace zerog {

constexpr std::size_t kZ85KeyLength = 40;

// 40 Z85 characters whose groups decode (each 5-character group is below 2^32).
bool IsZ85Key(std::string_view text);

// The keys in a key file. An error naming the file and what was expected when it cannot be read, holds no key,
// or has a line that is not a key.
Status ReadCurveKeys(const std::string& path, std::vector<std::string>* keys);

// A file holding exactly one key (`what`, e.g. "secret key", goes into the error).
Status ReadCurveKey(const std::string& path, const std::string& what, std::string* key);

// A key file, or a folder of *.pub files; at least one key.
Status ReadAuthorizedKeys(const std::string& file_or_dir, std::vector<std::string>* keys);

// The text of a key file: the comment, then the key.
std::string CurveKeyFileText(std::string_view key, std::string_view comment);

}  // namespace zerog
