// `tapdem sweep plan|run|aggregate|report|emit-slurm`: parameter sweeps and ensembles. `run` keeps
// J child processes busy per process, and under mpirun rank 0 hands out run indices (docs/cluster.md).
#include <fcntl.h>
#include <sched.h>
#include <signal.h>
#include <spawn.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#ifdef TAPDEM_HAVE_MPI
#define OMPI_SKIP_MPICXX 1  // the C API only: the C++ bindings would need libmpi_cxx
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif

#include "host/errors.hpp"
#include "host/results.hpp"
#include "host/scene.hpp"
#include "host/sweep.hpp"
#include "paper_scene.hpp"
#include "tools/tapdem/commands.hpp"

extern char** environ;

namespace {

using namespace tapdem;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr int kTagReport = 11, kTagAssign = 12;
constexpr auto kPoll = std::chrono::milliseconds(40);

std::string self_exe() {
  std::error_code ec;
  const fs::path p = fs::read_symlink("/proc/self/exe", ec);
  if (ec) throw IoError("cannot find the tapdem executable (/proc/self/exe: " + ec.message() + ")");
  return p.string();
}

std::string g(double v, int digits = 3) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.*g", digits, v);
  return buf;
}

Scene paper_scene() { return parse_scene(kPaperSceneToml, "<embedded scenes/paper.toml>", {}); }

// A launcher that starts ranks leaves its mark in the environment. A plain `tapdem sweep run` (a
// Slurm array element, a workstation) then never initialises MPI, which as a singleton would start
// a daemon and, in a batch step without srun, may fail outright.
bool under_launcher() {
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE", "MV2_COMM_WORLD_SIZE"})
    if (std::getenv(v)) return true;
  return false;
}

[[maybe_unused]] int env_rank() {
  for (const char* v : {"OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "MV2_COMM_WORLD_RANK"})
    if (const char* s = std::getenv(v)) return std::atoi(s);
  return 0;
}

int usable_cores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) == 0) return std::max(1, CPU_COUNT(&set));
  return std::max(1u, std::thread::hardware_concurrency());
}

// Threads per run when --threads is not given: OMP_NUM_THREADS if set (0 lets each run read it),
// else the cores this process may use, shared by its jobs and, when the launcher did not bind ranks
// to cores, by the other ranks on the node.
int default_threads(int jobs, int local_ranks) {
  if (std::getenv("OMP_NUM_THREADS")) return 0;
  const int cores = usable_cores();
  const bool bound = cores < static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  return std::max(1, cores / (jobs * (bound ? 1 : std::max(1, local_ranks))));
}

// How an attempt went, as one number for the MPI report.
int how_code(const std::string& how) {
  if (how == "fresh") return 0;
  if (how == "resumed") return 1;
  if (how == "restarted") return 2;
  if (how == "complete") return 3;
  if (how == "busy") return 4;
  return 5;
}
std::string how_name(int c) {
  static const char* n[] = {"fresh", "resumed", "restarted", "complete", "busy", "killed"};
  return c >= 0 && c <= 5 ? n[c] : "?";
}

// Runs as child processes of this one (`tapdem sweep exec`), each with its own log: a crash, an
// HDF5 error state or a leak in one run cannot touch the others, and a rank killed by the
// scheduler takes its children with it (PR_SET_PDEATHSIG in the child).
class Slots {
 public:
  Slots(std::string exe, std::string dir, int jobs, int threads, int rank)
      : exe_(std::move(exe)), dir_(std::move(dir)), jobs_(jobs), threads_(threads), rank_(rank) {}

  bool free() const { return static_cast<int>(running_.size()) < jobs_; }
  bool empty() const { return running_.empty(); }

  void spawn(int run) {
    const std::string log = log_path(dir_, run);
    std::size_t attempts_before = 0;
    try {
      attempts_before = read_run_status(dir_, run).size();
    } catch (const std::exception&) {
    }
    std::vector<std::string> args{exe_, "sweep", "exec", dir_, std::to_string(run), "--threads",
                                  std::to_string(threads_), "--rank", std::to_string(rank_), "--parent",
                                  std::to_string(getpid())};
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    posix_spawn_file_actions_adddup2(&fa, 1, 2);
    posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
    pid_t pid = -1;
    std::cout.flush();
    std::cerr.flush();
    const int rc = posix_spawn(&pid, exe_.c_str(), &fa, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&fa);
    if (rc != 0) throw IoError("cannot start " + exe_ + " for run " + std::to_string(run) + " (" + std::strerror(rc) + ")");
    running_.push_back({run, pid, Clock::now(), attempts_before});
  }

  // Children that have ended, with what their status file says about the attempt.
  std::vector<RunAttempt> reap() {
    std::vector<RunAttempt> out;
    for (auto it = running_.begin(); it != running_.end();) {
      int st = 0;
      const pid_t r = waitpid(it->pid, &st, WNOHANG);
      if (r == 0) {
        ++it;
        continue;
      }
      const int code = r < 0 ? 1 : WIFEXITED(st) ? WEXITSTATUS(st) : 128 + (WIFSIGNALED(st) ? WTERMSIG(st) : 0);
      const double wall = std::chrono::duration<double>(Clock::now() - it->start).count();
      RunAttempt a;
      bool found = false;
      if (code != kExitBusy) {
        try {
          auto all = read_run_status(dir_, it->run);
          // The attempt is the child's if it appended one (only the lock holder appends).
          if (all.size() > it->attempts_before) {
            a = all.back();
            found = true;
          }
        } catch (const std::exception&) {
        }
      }
      if (!found) {
        a.run = it->run;
        a.wall_s = wall;
        // Code 0 without a new record: the run was found complete (finished by another process).
        a.how = code == kExitBusy ? "busy" : code == 0 ? "complete" : "killed";
        if (code != 0)
          a.message = code == kExitBusy ? "held by another process"
                                        : "ended without a status record (see " + log_path(dir_, it->run) + ")";
      }
      a.code = code;
      a.run = it->run;
      out.push_back(a);
      it = running_.erase(it);
    }
    return out;
  }

 private:
  struct Job {
    int run;
    pid_t pid;
    Clock::time_point start;
    std::size_t attempts_before;  // in the status file when the child started
  };
  std::string exe_, dir_;
  int jobs_, threads_, rank_;
  std::vector<Job> running_;
};

struct RunArgs {
  std::string sweep, out, only;
  int jobs = 1, threads = -1;
  bool quiet = false, no_mpi = false;
};

// MPI when launched by mpirun/srun; one process otherwise. The library never sees MPI.
class World {
 public:
  explicit World(bool allow) {
#ifdef TAPDEM_HAVE_MPI
    if (allow && under_launcher()) {
      int provided = 0;
      MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided);
      active_ = true;
      MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
      MPI_Comm_size(MPI_COMM_WORLD, &size_);
      MPI_Comm node;
      MPI_Comm_split_type(MPI_COMM_WORLD, MPI_COMM_TYPE_SHARED, 0, MPI_INFO_NULL, &node);
      MPI_Comm_size(node, &local_);
      MPI_Comm_free(&node);
    }
#else
    (void)allow;
#endif
  }
  ~World() {
#ifdef TAPDEM_HAVE_MPI
    if (active_) MPI_Finalize();
#endif
  }
  World(const World&) = delete;
  World& operator=(const World&) = delete;
  bool active() const { return active_; }
  int rank() const { return rank_; }
  int size() const { return size_; }
  int local() const { return local_; }

  // The largest of every rank's code (so that one rank's bad input stops all of them).
  int agree(int code) const {
#ifdef TAPDEM_HAVE_MPI
    if (active_) {
      int out = code;
      MPI_Allreduce(&code, &out, 1, MPI_INT, MPI_MAX, MPI_COMM_WORLD);
      return out;
    }
#endif
    return code;
  }
  // Rank 0's value, on every rank.
  int from_root(int v) const {
#ifdef TAPDEM_HAVE_MPI
    if (active_) MPI_Bcast(&v, 1, MPI_INT, 0, MPI_COMM_WORLD);
#endif
    return v;
  }

 private:
  bool active_ = false;
  int rank_ = 0, size_ = 1, local_ = 1;
};

#ifdef TAPDEM_HAVE_MPI
// Waits for a request while sleeping between tests: a blocking MPI call would spin on a core that
// a run needs.
void wait_sleeping(MPI_Request& req) {
  for (;;) {
    int done = 0;
    MPI_Test(&req, &done, MPI_STATUS_IGNORE);
    if (done) return;
    std::this_thread::sleep_for(kPoll);
  }
}
#endif

// A worker's report to rank 0: {has report, run, code, particle-steps, wall s, wants work, how, threads}.
struct Report {
  double v[8] = {0, -1, 0, 0, 0, 0, 0, 0};
};

class Sweep {
 public:
  Sweep(const SweepPlan& plan, RunArgs args, const World& world, int threads)
      : plan_(plan), a_(std::move(args)), w_(world), threads_(threads) {}

  // Rank 0 (or the only process): decides what to run, runs its share, hands out the rest.
  int coordinate(const std::vector<int>& selected) {
    const auto t0 = Clock::now();
    std::vector<int> pending;
    int complete = 0;
    for (int i : selected) {
      if (run_progress(plan_, a_.out, i).state == RunState::complete) ++complete;
      else pending.push_back(i);
    }
    // Costliest first, so that the longest runs do not start last (dynamic assignment then evens out).
    std::stable_sort(pending.begin(), pending.end(), [&](int x, int y) {
      return plan_.runs[static_cast<std::size_t>(x)].particle_steps > plan_.runs[static_cast<std::size_t>(y)].particle_steps;
    });
    std::deque<int> queue(pending.begin(), pending.end());
    total_ = static_cast<int>(selected.size());
    done_ = complete;
    note("sweep " + plan_.name + ": " + std::to_string(selected.size()) + " of " + std::to_string(plan_.runs.size()) +
         " runs selected, " + std::to_string(complete) + " complete, " + std::to_string(pending.size()) +
         " to run on " + std::to_string(w_.size()) + " process" + (w_.size() > 1 ? "es" : "") +
         (w_.active() ? " (MPI" + std::string(w_.size() > 1 ? ", rank 0 coordinates and runs too" : "") + ")" :
#ifdef TAPDEM_HAVE_MPI
                      std::string(" (not under mpirun)")
#else
                      std::string(" (this tapdem was built without MPI)")
#endif
                      ) +
         " x " + std::to_string(a_.jobs) + " job" + (a_.jobs > 1 ? "s" : "") + " x " +
         (threads_ > 0 ? std::to_string(threads_) : std::string("OMP_NUM_THREADS")) + " thread" +
         (threads_ == 1 ? "" : "s") + "; logs in " + (fs::path(a_.out) / "logs").string());
    Slots slots(self_exe(), a_.out, a_.jobs, threads_, 0);
#ifdef TAPDEM_HAVE_MPI
    int outstanding = 0;
    bool barrier = false;
    MPI_Request breq = MPI_REQUEST_NULL;
#endif
    for (;;) {
      bool busy = false;
      for (const RunAttempt& r : slots.reap()) {
        record(r, 0);
        busy = true;
      }
      while (slots.free() && !queue.empty()) {
        const int i = queue.front();
        queue.pop_front();
        started(i, 0);
        if (!spawn(slots, i)) record(failed_start(i), 0);
        busy = true;
      }
#ifdef TAPDEM_HAVE_MPI
      if (w_.active() && w_.size() > 1) {
        for (;;) {
          int flag = 0;
          MPI_Status st;
          MPI_Iprobe(MPI_ANY_SOURCE, kTagReport, MPI_COMM_WORLD, &flag, &st);
          if (!flag) break;
          Report m;
          MPI_Recv(m.v, 8, MPI_DOUBLE, st.MPI_SOURCE, kTagReport, MPI_COMM_WORLD, MPI_STATUS_IGNORE);
          busy = true;
          if (m.v[0] != 0) {
            RunAttempt r;
            r.run = static_cast<int>(m.v[1]);
            r.code = static_cast<int>(m.v[2]);
            r.particle_steps = m.v[3];
            r.wall_s = m.v[4];
            r.how = how_name(static_cast<int>(m.v[6]));
            r.threads = static_cast<int>(m.v[7]);
            r.rank = st.MPI_SOURCE;
            --outstanding;
            record(r, st.MPI_SOURCE);
          }
          if (m.v[5] != 0) {
            long long next = -1;
            if (!queue.empty()) {
              next = queue.front();
              queue.pop_front();
              ++outstanding;
              started(static_cast<int>(next), st.MPI_SOURCE);
            }
            MPI_Send(&next, 1, MPI_LONG_LONG, st.MPI_SOURCE, kTagAssign, MPI_COMM_WORLD);
          }
        }
        if (!barrier && queue.empty() && slots.empty() && outstanding == 0) {
          MPI_Ibarrier(MPI_COMM_WORLD, &breq);
          barrier = true;
        }
        if (barrier) {
          int done = 0;
          MPI_Test(&breq, &done, MPI_STATUS_IGNORE);
          if (done) break;
        }
      } else
#endif
          if (queue.empty() && slots.empty()) {
        break;
      }
      if (!busy) std::this_thread::sleep_for(kPoll);
    }
    const double wall = std::chrono::duration<double>(Clock::now() - t0).count();
    // The summary is the result of the command: stdout. Progress went to stderr.
    const Throughput t = throughput_of(plan_, attempts_, wall,
                                       "this invocation, " + std::to_string(w_.size()) + " process(es) x " +
                                           std::to_string(a_.jobs) + " job(s)");
    std::cout << throughput_summary(t, paper_scene());
    int incomplete = 0, worst = 0;
    for (int i : selected)
      if (run_progress(plan_, a_.out, i).state != RunState::complete) {
        ++incomplete;
        worst = std::max(worst, codes_.count(i) ? codes_[i] : kExitRuntime);
      }
    if (incomplete == 0) {
      note("all " + std::to_string(selected.size()) + " selected runs are complete; aggregate with `tapdem sweep aggregate " +
           a_.out + "`");
      return kExitOk;
    }
    note(std::to_string(incomplete) + " of " + std::to_string(selected.size()) +
         " selected runs are not complete (see above and " + (fs::path(a_.out) / "logs").string() +
         "); run the same command again to retry them");
    return worst == kExitBadInput || worst == kExitIo ? worst : kExitRuntime;
  }

#ifdef TAPDEM_HAVE_MPI
  // Ranks > 0: ask rank 0 for a run whenever a slot is free, report each one when it ends.
  int work() {
    Slots slots(self_exe(), a_.out, a_.jobs, threads_, w_.rank());
    std::deque<RunAttempt> outs;
    bool stop = false;
    for (;;) {
      for (RunAttempt& r : slots.reap()) outs.push_back(std::move(r));
      const bool want = !stop && slots.free();
      if (!outs.empty() || want) {
        Report m;
        if (!outs.empty()) {
          const RunAttempt& r = outs.front();
          m.v[0] = 1;
          m.v[1] = r.run;
          m.v[2] = r.code;
          m.v[3] = r.particle_steps;
          m.v[4] = r.wall_s;
          m.v[6] = how_code(r.how);
          m.v[7] = threads_;
          outs.pop_front();
        }
        m.v[5] = want ? 1 : 0;
        MPI_Send(m.v, 8, MPI_DOUBLE, 0, kTagReport, MPI_COMM_WORLD);
        if (want) {
          long long next = -1;
          MPI_Request req;
          MPI_Irecv(&next, 1, MPI_LONG_LONG, 0, kTagAssign, MPI_COMM_WORLD, &req);
          wait_sleeping(req);
          if (next < 0) stop = true;
          else if (!spawn(slots, static_cast<int>(next))) outs.push_back(failed_start(static_cast<int>(next)));
        }
        continue;
      }
      if (stop && slots.empty()) break;
      std::this_thread::sleep_for(kPoll);
    }
    MPI_Request breq;
    MPI_Ibarrier(MPI_COMM_WORLD, &breq);
    wait_sleeping(breq);
    return kExitOk;
  }
#endif

 private:
  // A run that could not even be started counts as a failed attempt, never as a lost rank.
  bool spawn(Slots& slots, int i) {
    try {
      slots.spawn(i);
      return true;
    } catch (const IoError& e) {
      spawn_error_ = e.what();
      return false;
    }
  }
  RunAttempt failed_start(int i) const {
    RunAttempt r;
    r.run = i;
    r.code = kExitIo;
    r.how = "killed";
    r.message = spawn_error_;
    return r;
  }

  void note(const std::string& s) const {
    if (!a_.quiet) std::cerr << "tapdem sweep: " << s << std::endl;
  }

  std::string describe(int i) const {
    const SweepRun& r = plan_.runs[static_cast<std::size_t>(i)];
    return "run " + std::to_string(i) + " (" + r.dir + ": " + plan_.points[static_cast<std::size_t>(r.point)].label + ")";
  }

  void started(int i, int rank) const {
    note(describe(i) + " starts" + (w_.size() > 1 ? " on rank " + std::to_string(rank) : std::string()));
  }

  void record(const RunAttempt& r, int rank) {
    codes_[r.run] = r.code;
    if (r.code == 0) ++done_;
    attempts_.push_back(r);
    std::string msg = "[" + std::to_string(done_) + "/" + std::to_string(total_) + "] " + describe(r.run) + " ";
    if (r.code == 0) {
      msg += r.how + ", done in " + g(r.wall_s) + " s";
      if (r.particle_steps > 0 && r.wall_s > 0) msg += ", " + g(r.particle_steps / r.wall_s) + " particle-steps/s";
    } else {
      std::string why = r.message;
      if (why.empty() && r.code != kExitBusy) {
        // Reported by another rank: its status file (shared with the run directory) says why.
        try {
          const auto all = read_run_status(a_.out, r.run);
          if (!all.empty() && all.back().code == r.code) why = all.back().message;
        } catch (const std::exception&) {
        }
      }
      const bool held = r.code == kExitBusy;
      msg += "FAILED (" + std::string(held ? "held by another process" : "exit " + std::to_string(r.code)) +
             (why.empty() || held ? "" : ": " + why) + "); log " + log_path(a_.out, r.run);
    }
    if (w_.size() > 1) msg += " [rank " + std::to_string(rank) + "]";
    if (r.code == 0) note(msg);
    else std::cerr << "tapdem sweep: " << msg << std::endl;  // failures are shown even with --quiet
  }

  const SweepPlan& plan_;
  RunArgs a_;
  const World& w_;
  int threads_;
  int total_ = 0, done_ = 0;
  std::vector<RunAttempt> attempts_;
  std::map<int, int> codes_;
  std::string spawn_error_;
};

int sweep_run(const RunArgs& a) {
  if (a.out.empty()) throw InputError("--out = '': must name the sweep directory");
  if (a.jobs < 1) throw InputError("--jobs = " + std::to_string(a.jobs) + ": must be >= 1");
  if (a.threads < -1) throw InputError("--threads = " + std::to_string(a.threads) + ": must be >= 0 (0: OpenMP default)");
#ifndef TAPDEM_HAVE_MPI
  if (!a.no_mpi && under_launcher() && env_rank() != 0) {
    std::cerr << "tapdem sweep: this tapdem was built without MPI; rank " << env_rank()
              << " leaves the whole sweep to rank 0\n";
    return kExitOk;
  }
#endif
  World w(!a.no_mpi);
  // Every rank expands and validates the sweep itself (it is deterministic); a bad input anywhere
  // stops every rank before anything is written.
  SweepPlan plan;
  int code = kExitOk;
  std::string error;
  try {
    plan = load_sweep(a.sweep);
  } catch (const InputError& e) {
    code = kExitBadInput;
    error = e.what();
  }
  if (w.agree(code) != kExitOk) {
    // Rank 0 speaks for everyone; another rank only when its own view differs (e.g. a file system).
    const int root = w.from_root(code);
    if (code != kExitOk && (w.rank() == 0 || root == kExitOk)) throw InputError(error);
    return kExitBadInput;
  }
  std::vector<int> selected;
  if (a.only.empty())
    for (int i = 0; i < static_cast<int>(plan.runs.size()); ++i) selected.push_back(i);
  else
    selected = parse_run_list(a.only, static_cast<int>(plan.runs.size()), "--only");
  // Rank 0 records (or checks) the sweep directory; the others wait for its verdict.
  code = kExitOk;
  std::string why;
  int why_code = 0;
  if (w.rank() == 0) {
    try {
      record_sweep_dir(plan, a.out);
    } catch (const InputError& e) {
      why = e.what(), why_code = kExitBadInput;
    } catch (const IoError& e) {
      why = e.what(), why_code = kExitIo;
    }
  }
  code = w.agree(why_code);
  if (code != kExitOk) {
    if (w.rank() != 0) return code;
    if (code == kExitBadInput) throw InputError(why);
    throw IoError(why);
  }
  const int threads = a.threads >= 0 ? a.threads : default_threads(a.jobs, w.local());
  Sweep s(plan, a, w, threads);
#ifdef TAPDEM_HAVE_MPI
  if (w.active() && w.size() > 1) {
    // Past this point the ranks wait on each other: an unexpected error must end them all, not hang.
    try {
      return w.rank() == 0 ? s.coordinate(selected) : s.work();
    } catch (const std::exception& e) {
      std::cerr << "tapdem sweep: rank " << w.rank() << ": " << e.what() << "; aborting every rank\n";
      MPI_Abort(MPI_COMM_WORLD, kExitRuntime);
    }
  }
#endif
  return s.coordinate(selected);
}

// The status file's wall-clock span of the recorded attempts: the sweep's wall time when it ran in
// one go (an interrupted sweep includes the pause).
double attempts_span(const std::vector<RunAttempt>& att) {
  double lo = INFINITY, hi = -INFINITY;
  for (const auto& a : att)
    if (a.code == 0 && a.how != "complete" && a.start_unix > 0) {
      lo = std::min(lo, a.start_unix);
      hi = std::max(hi, a.end_unix);
    }
  return hi > lo ? hi - lo : 0;
}

cli::Registration sweep_cmd(
    "sweep", "Parameter sweeps and ensembles: plan, run (locally or under mpirun), aggregate, emit-slurm", 25,
    [](CLI::App& sub) {
      sub.require_subcommand(1);
      auto action = std::make_shared<std::function<int()>>();

      {
        auto path = std::make_shared<std::string>();
        CLI::App* c = sub.add_subcommand("plan", "Expand and validate a sweep file; print its runs and their estimated cost");
        c->add_option("SWEEP", *path, "sweep file (TOML)")->required();
        c->callback([action, path] {
          *action = [path] {
            std::cout << sweep_plan_report(load_sweep(*path));
            return kExitOk;
          };
        });
      }

      {
        auto a = std::make_shared<RunArgs>();
        CLI::App* c = sub.add_subcommand("run", "Run the sweep's runs into DIR (skips finished runs, resumes interrupted ones)");
        c->add_option("SWEEP", a->sweep, "sweep file (TOML)")->required();
        c->add_option("--out", a->out, "sweep directory (one run directory per run inside it)")->required();
        c->add_option("--jobs", a->jobs, "runs at a time in each process (default 1)");
        c->add_option("--threads", a->threads,
                      "OpenMP threads per run (default: OMP_NUM_THREADS, else the usable cores / jobs)");
        c->add_option("--only", a->only, "only these run indices, e.g. 3,5,7-9 (Slurm array elements)");
        c->add_flag("--no-mpi", a->no_mpi, "do not initialise MPI even under a launcher");
        c->add_flag("--quiet", a->quiet, "no progress lines (failures and the summary are still printed)");
        c->callback([action, a] { *action = [a] { return sweep_run(*a); }; });
      }

      {
        struct ExecArgs {
          std::string dir;
          int run = -1, threads = 0, rank = 0;
          long parent = 0;
        };
        auto a = std::make_shared<ExecArgs>();
        CLI::App* c = sub.add_subcommand("exec", "One run of a recorded sweep (started by `sweep run`)");
        c->group("");  // internal: `sweep run` starts it
        c->add_option("DIR", a->dir, "sweep directory")->required();
        c->add_option("RUN", a->run, "run index")->required();
        c->add_option("--threads", a->threads, "OpenMP threads");
        c->add_option("--rank", a->rank, "rank of the process that started it");
        c->add_option("--parent", a->parent, "die with this process");
        c->callback([action, a] {
          *action = [a] {
            if (a->parent > 0) {
              prctl(PR_SET_PDEATHSIG, SIGKILL);
              if (getppid() != static_cast<pid_t>(a->parent)) return kExitRuntime;  // it is already gone
            }
            const SweepPlan plan = read_sweep_dir(a->dir);
            ExecOptions o;
            o.threads = a->threads;
            o.rank = a->rank;
            const RunAttempt r = execute_run(plan, a->dir, a->run, o);
            if (r.code != 0) std::cerr << "tapdem: run " << a->run << " failed (exit " << r.code << "): " << r.message << "\n";
            else std::cerr << "tapdem: run " << a->run << " " << r.how << ", " << r.taps_after << " taps, " << g(r.wall_s)
                           << " s\n";
            return r.code;
          };
        });
      }

      {
        struct AggArgs {
          std::string dir;
          AggregateOptions o;
        };
        auto a = std::make_shared<AggArgs>();
        CLI::App* c = sub.add_subcommand(
            "aggregate", "Mean and SEM across realizations per sweep point: DIR/aggregate.h5 and DIR/pNNNN/analysis.h5");
        c->add_option("DIR", a->dir, "sweep directory")->required();
        c->add_flag("--partial", a->o.partial, "aggregate the finished taps of an unfinished sweep");
        c->add_flag("--quiet", a->o.quiet, "only the summary");
        c->callback([action, a] {
          *action = [a] {
            const AggregateResult r = aggregate_sweep(a->dir, a->o);
            if (!a->o.quiet) {
              for (const auto& w : r.warnings) std::cerr << "tapdem sweep: warning: " << w << "\n";
              std::cerr << "tapdem sweep: wrote " << r.path << " and " << r.point_files.size()
                        << " per-point analyses (DIR/pNNNN/analysis.h5, summary.csv, summary.md)\n";
            }
            const SweepPlan plan = read_sweep_dir(a->dir);
            const Throughput t = throughput_of(plan, r.attempts, attempts_span(r.attempts),
                                               "span from the first recorded run's start to the last one's end");
            std::cout << throughput_summary(t, paper_scene());
            return kExitOk;
          };
        });
      }

      {
        struct ReportArgs {
          std::string dir, python;
          int point = -1;
          bool quiet = false;
        };
        auto a = std::make_shared<ReportArgs>();
        CLI::App* c = sub.add_subcommand("report", "`tapdem report` of every sweep point (or one) from its realizations");
        c->add_option("DIR", a->dir, "sweep directory")->required();
        c->add_option("--point", a->point, "only this point");
        c->add_option("--python", a->python, "Python with h5py, numpy and matplotlib");
        c->add_flag("--quiet", a->quiet, "no progress output");
        c->callback([action, a] {
          *action = [a] {
            const SweepPlan plan = read_sweep_dir(a->dir);
            if (a->point >= static_cast<int>(plan.points.size()))
              throw InputError("--point = " + std::to_string(a->point) + ": must be < " + std::to_string(plan.points.size()));
            const std::string exe = self_exe();
            for (const SweepPoint& pt : plan.points) {
              if (a->point >= 0 && pt.index != a->point) continue;
              std::vector<std::string> args{exe, "report"};
              for (const SweepRun& r : plan.runs)
                if (r.point == pt.index) args.push_back(run_dir_path(a->dir, r));
              const fs::path pd = fs::path(a->dir) / pt.dir;
              for (const std::string& x : {std::string("--analysis"), (pd / "analysis.h5").string(), std::string("--out"),
                                           (pd / "report").string()})
                args.push_back(x);
              if (!a->python.empty()) args.insert(args.end(), {"--python", a->python});
              if (a->quiet) args.push_back("--quiet");
              std::vector<char*> argv;
              for (auto& s : args) argv.push_back(s.data());
              argv.push_back(nullptr);
              std::cout.flush();
              std::cerr.flush();
              pid_t pid = -1;
              if (const int rc = posix_spawn(&pid, exe.c_str(), nullptr, nullptr, argv.data(), environ); rc != 0)
                throw IoError("cannot start " + exe + " report (" + std::strerror(rc) + ")");
              int st = 0;
              while (waitpid(pid, &st, 0) < 0)
                if (errno != EINTR) throw IoError(std::string("waitpid failed (") + std::strerror(errno) + ")");
              const int rc = WIFEXITED(st) ? WEXITSTATUS(st) : kExitRuntime;
              if (rc != 0) return rc;
            }
            return kExitOk;
          };
        });
      }

      {
        struct SlurmArgs {
          std::string sweep, out, script;
          SlurmOptions o;
        };
        auto a = std::make_shared<SlurmArgs>();
        CLI::App* c = sub.add_subcommand("emit-slurm", "Write a Slurm job-array script that runs the sweep");
        c->add_option("SWEEP", a->sweep, "sweep file (TOML)")->required();
        c->add_option("--out", a->out, "sweep directory the array writes (default: runs/<sweep name>)");
        c->add_option("--per-task", a->o.per_task, "runs per array element (default 1)");
        c->add_option("--threads", a->o.threads, "OpenMP threads per element, its --cpus-per-task (default 1)");
        c->add_option("--time", a->o.time, "Slurm --time (default: from the estimated cost)");
        c->add_option("--rate", a->o.rate, "particle-steps/s per element assumed for --time (default 4e6 x threads)");
        c->add_option("--partition", a->o.partition, "Slurm partition");
        c->add_option("--account", a->o.account, "Slurm account");
        c->add_option("--max-parallel", a->o.max_parallel, "at most this many elements at once (%N)");
        c->add_option("--script", a->script, "write the script here (default: stdout); an existing file is refused");
        c->callback([action, a] {
          *action = [a] {
            if (a->o.per_task < 1) throw InputError("--per-task = " + std::to_string(a->o.per_task) + ": must be >= 1");
            if (a->o.threads < 1) throw InputError("--threads = " + std::to_string(a->o.threads) + ": must be >= 1");
            if (a->o.max_parallel < 0) throw InputError("--max-parallel = " + std::to_string(a->o.max_parallel) + ": must be >= 0");
            if (!(a->o.rate >= 0)) throw InputError("--rate = " + g(a->o.rate) + ": must be > 0 (particle-steps/s)");
            const SweepPlan plan = load_sweep(a->sweep);
            SlurmOptions o = a->o;
            o.sweep_path = fs::absolute(a->sweep).lexically_normal().string();
            o.out_dir = fs::absolute(a->out.empty() ? "runs/" + plan.name : a->out).lexically_normal().string();
            o.tapdem = self_exe();
            const std::string text = slurm_script(plan, o);
            if (a->script.empty()) {
              std::cout << text;
              return kExitOk;
            }
            std::error_code ec;
            if (fs::exists(a->script, ec))
              throw InputError("--script = " + a->script + ": exists; it is not replaced (remove it or name another)");
            write_text_atomically(a->script, text);
            fs::permissions(a->script, fs::perms::owner_exec | fs::perms::group_exec, fs::perm_options::add, ec);
            std::cerr << "tapdem sweep: wrote " << a->script << " (" << plan.runs.size() << " runs); submit with sbatch "
                      << a->script << "\n";
            return kExitOk;
          };
        });
      }

      return std::function<int()>([action] { return *action ? (*action)() : kExitBadInput; });
    });

}  // namespace
