// `tapdem analyze` (run directories -> analysis.h5, summary.csv, summary.md) and `tapdem report`
// (analysis made fresh if needed, then the paper's figures drawn by tools/report/tapdem_report.py).
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "host/analyze.hpp"
#include "host/errors.hpp"
#include "tools/tapdem/commands.hpp"

namespace {

using namespace tapdem;
namespace fs = std::filesystem;

struct Args {
  AnalyzeOptions o;
  std::string report_dir, analysis, python;
  bool force = false, quiet = false;
};

void add_common(CLI::App& sub, Args& a) {
  sub.add_option("RUNDIR", a.o.run_dirs, "run directories of one study (all realizations and protocols)")
      ->required();
  sub.add_option("--discard", a.o.discard,
                 "taps dropped at the start of every step (default: each leg's scene `discard`)");
  sub.add_option("--bootstrap", a.o.bootstrap,
                 "peak uncertainties from N resamples of the realizations (default 0: fit covariance)");
  sub.add_flag("--quiet", a.quiet, "no progress output");
}

// Every RUNDIR is checked before any work, so a typo fails fast with exit 2 and its name.
void check_run_dirs(const std::vector<std::string>& dirs) {
  for (const auto& d : dirs) {
    std::error_code ec;
    if (!fs::exists(d, ec)) throw InputError("RUNDIR '" + d + "': no such directory");
    if (!fs::is_directory(d, ec)) throw InputError("RUNDIR '" + d + "': not a directory");
    if (!fs::exists(fs::path(d) / "results.h5", ec))
      throw InputError("RUNDIR '" + d + "': holds no results.h5 (not a `tapdem run` directory)");
  }
  if (dirs.empty()) throw InputError("RUNDIR: at least one run directory is needed");
}

void print_summary(const std::string& path) {
  const fs::path dir = fs::path(path).parent_path();
  std::cerr << "tapdem: wrote " << path << ", " << (dir / "summary.csv").string() << ", "
            << (dir / "summary.md").string() << "\n";
}

// The report script: an explicit override first, then the source tree the binary was built in
// (build directories sit somewhere below it), then an installed copy.
std::string locate_script() {
  std::vector<fs::path> tried;
  if (const char* env = std::getenv("TAPDEM_REPORT_SCRIPT"); env && *env) {
    if (fs::is_regular_file(env)) return env;
    throw InputError(std::string("TAPDEM_REPORT_SCRIPT = '") + env + "': no such file");
  }
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const fs::path bin = exe.parent_path();
    tried.push_back(bin / "../../tools/report/tapdem_report.py");
    for (fs::path p = bin.parent_path(); !p.empty() && p != p.root_path(); p = p.parent_path())
      tried.push_back(p / "tools/report/tapdem_report.py");
    tried.push_back(bin / "../share/tapdem/tapdem_report.py");
  }
  for (const auto& p : tried)
    if (fs::is_regular_file(p, ec)) return fs::weakly_canonical(p, ec).string();
  std::string msg = "report: cannot find tapdem_report.py; set TAPDEM_REPORT_SCRIPT to its path. Tried:";
  for (const auto& p : tried) msg += " " + p.lexically_normal().string();
  throw InputError(msg);
}

// Runs argv[0] with argv, waiting for it; no shell, so paths need no quoting.
int spawn(const std::vector<std::string>& argv) {
  std::vector<char*> c;
  for (const auto& s : argv) c.push_back(const_cast<char*>(s.c_str()));
  c.push_back(nullptr);
  std::cout.flush();
  std::cerr.flush();
  const pid_t pid = fork();
  if (pid < 0) throw IoError(std::string("report: fork failed (") + std::strerror(errno) + ")");
  if (pid == 0) {
    execv(c[0], c.data());
    std::fprintf(stderr, "tapdem: cannot run %s: %s\n", c[0], std::strerror(errno));
    _exit(127);
  }
  int status = 0;
  while (waitpid(pid, &status, 0) < 0)
    if (errno != EINTR) throw IoError(std::string("report: waitpid failed (") + std::strerror(errno) + ")");
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  return 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
}

cli::Registration analyze_cmd(
    "analyze",
    "Combine run directories into analysis.h5, summary.csv and summary.md (means, SEMs, E_c, Ẽ, kinks)",
    30, [](CLI::App& sub) {
      auto a = std::make_shared<Args>();
      add_common(sub, *a);
      sub.add_option("--out", a->o.out, "analysis file (default: RUNDIR/analysis.h5 of the first RUNDIR)");
      return std::function<int()>([a] {
        check_run_dirs(a->o.run_dirs);
        const std::string path = run_analyze(a->o);
        if (!a->quiet) print_summary(path);
        return 0;
      });
    });

cli::Registration report_cmd(
    "report", "Draw the paper's figures (PNG and PDF) and index.md from the run directories", 31,
    [](CLI::App& sub) {
      auto a = std::make_shared<Args>();
      add_common(sub, *a);
      sub.add_option("--out", a->report_dir, "figure directory (default: RUNDIR/report of the first RUNDIR)");
      sub.add_option("--analysis", a->o.out, "analysis file to use or make (default: RUNDIR/analysis.h5)");
      sub.add_flag("--force", a->force, "analyse again even when analysis.h5 is up to date");
      sub.add_option("--python", a->python,
                     "Python with h5py, numpy and matplotlib (default: $TAPDEM_PYTHON or /usr/bin/python3)");
      return std::function<int()>([a] {
        check_run_dirs(a->o.run_dirs);
        const std::string path = default_analysis_path(a->o);
        const std::string why = a->force ? "--force" : analysis_staleness(path, a->o);
        if (!why.empty()) {
          if (!a->quiet) std::cerr << "tapdem: analysing (" << why << ")\n";
          run_analyze(a->o);
          if (!a->quiet) print_summary(path);
        }
        const std::string script = locate_script();
        std::string py = a->python;
        if (py.empty()) {
          const char* env = std::getenv("TAPDEM_PYTHON");
          py = env && *env ? env : "/usr/bin/python3";
        }
        if (access(py.c_str(), X_OK) != 0)
          throw InputError("--python '" + py + "': not an executable file");
        const std::string out =
            a->report_dir.empty() ? (fs::path(a->o.run_dirs.front()) / "report").string() : a->report_dir;
        std::error_code ec;
        fs::create_directories(out, ec);
        if (ec) throw IoError(out + ": cannot create the report directory (" + ec.message() + ")");
        std::vector<std::string> argv{py, script, "--analysis", path, "--out", out};
        if (a->quiet) argv.push_back("--quiet");
        const int rc = spawn(argv);
        if (rc != 0)
          throw IoError("report: " + script + " exited with status " + std::to_string(rc) +
                        " (its messages are above)");
        if (!a->quiet) std::cerr << "tapdem: report in " << (fs::path(out) / "index.md").string() << "\n";
        return 0;
      });
    });

}  // namespace
