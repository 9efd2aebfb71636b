// Helpers shared by the host tests: running a command and capturing its output, and scratch
// directories that clean up after themselves.
#pragma once

#include <stdlib.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <stdexcept>
#include <string>

namespace tapdem::testing {

struct CommandResult {
  int rc;           // exit status, -1 if the command did not exit normally
  std::string out;  // stdout and stderr together
};

inline CommandResult run_shell(const std::string& cmd) {
  CommandResult r{-1, ""};
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  std::size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int status = pclose(p);
  r.rc = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

// `tapdem ARGS` run from `cwd`.
inline CommandResult run_tapdem(const std::string& args,
                                const std::filesystem::path& cwd = std::filesystem::temp_directory_path()) {
  return run_shell("cd '" + cwd.string() + "' && '" + std::string(TAPDEM_BINARY) + "' " + args);
}

// A fresh directory under the system temp dir, removed at scope exit unless
// TAPDEM_KEEP_TEST_OUTPUT is set (to look at what a test wrote).
class TempDir {
 public:
  explicit TempDir(const std::string& tag = "tapdem") {
    std::string tmpl = (std::filesystem::temp_directory_path() / (tag + "-XXXXXX")).string();
    if (!mkdtemp(tmpl.data())) throw std::runtime_error("mkdtemp failed for " + tmpl);
    path = tmpl;
  }
  ~TempDir() {
    if (std::getenv("TAPDEM_KEEP_TEST_OUTPUT")) {
      std::printf("kept %s\n", path.c_str());
      return;
    }
    std::error_code ec;
    std::filesystem::permissions(path, std::filesystem::perms::owner_all,
                                 std::filesystem::perm_options::add, ec);
    std::filesystem::remove_all(path, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string str() const { return path.string(); }
  std::string h5() const { return (path / "results.h5").string(); }
  std::filesystem::path path;
};

}  // namespace tapdem::testing
