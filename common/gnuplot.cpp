#include "common/gnuplot.h"

#include <unistd.h>

#include <cstdio>
#include <filesystem>

#include "common/files.h"

namespace zerog {

Status RunGnuplot(const std::string& script) {
  namespace fs = std::filesystem;
  const std::string path = (fs::temp_directory_path() / ("zerog_plot_" + std::to_string(::getpid()) + ".gp")).string();
  WriteFileOrThrow(path, script);
  const std::string cmd = "gnuplot " + path + " 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  std::string out;
  char buf[512];
  while (p && std::fgets(buf, sizeof buf, p)) out += buf;
  const int status = p ? pclose(p) : -1;
  fs::remove(path);
  if (status != 0) return Status::Error("gnuplot failed (is gnuplot-nox installed?): " + out);
  return Status::Ok();
}

}  // namespace zerog
