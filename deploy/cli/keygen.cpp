// zerog keygen: two CURVE keypairs (zmq_curve_keypair), one for the learner and one shared by the workers.
// Secret keys are written with mode 0600, every file atomically, so a crash never leaves half a key.
#include "deploy/cli/commands.h"

#include <zmq.h>

#include <cstdio>
#include <filesystem>

#include "common/curve_keys.h"
#include "common/files.h"
#include "common/args.h"

namespace zerog::cli {

int Keygen(const std::vector<std::string>& argv) {
  namespace fs = std::filesystem;
  const Args args(argv, {"out"}, {"force"});
  const fs::path dir = args.Require("out");
  if (zmq_has("curve") != 1) throw std::runtime_error("this libzmq was built without CURVE (libsodium)");
  // Checked before writing anything: a kept learner key with a new worker key would be a confusing mix.
  if (!args.Has("force"))
    for (const char* name : {"learner.key", "learner.pub", "worker.key", "worker.pub"})
      if (fs::exists(dir / name))
        throw UsageError((dir / name).string() + ": exists; expected a folder without keys (or --force to replace)");
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw UsageError("--out " + dir.string() + ": cannot create the folder: " + ec.message());
  for (const std::string role : {"learner", "worker"}) {
    char pub[41] = {}, secret[41] = {};
    if (zmq_curve_keypair(pub, secret) != 0) throw std::runtime_error("zmq_curve_keypair failed");
    const std::string who = role == "learner" ? "the learner (zerog-learner --curve-secret)"
                                              : "the workers (zerog-worker --curve-secret)";
    const std::string pub_use = role == "learner" ? "zerog-worker --curve-server-pub"
                                                  : "zerog-worker --curve-public; zerog-learner --curve-authorized";
    const std::string key_path = (dir / (role + ".key")).string(), pub_path = (dir / (role + ".pub")).string();
    Status written = WriteFileAtomically(
        key_path, CurveKeyFileText(secret, "CURVE secret key of " + who + ", Z85; keep private"), 0600);
    if (written.ok())
      written = WriteFileAtomically(
          pub_path, CurveKeyFileText(pub, "CURVE public key of the " + role + " (" + pub_use + "), Z85"), 0644);
    if (!written.ok()) throw std::runtime_error(written.message());
    std::printf("%s: %s (secret, mode 0600), %s (public %s)\n", role.c_str(), key_path.c_str(), pub_path.c_str(), pub);
  }
  return 0;
}

}  // namespace zerog::cli
