// Parameter sweeps end to end: expansion and seeds, validation messages, plan output, a local run
// that skips finished runs, mpirun -n 2, one rank SIGKILLed and the sweep rerun (same aggregate
// bytes), the run lock and the Slurm array script.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/wait.h>
#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "host/errors.hpp"
#include "host/h5util.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"
#include "host/scene.hpp"
#include "host/sweep.hpp"
#include "test_support.hpp"

namespace tapdem {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using tapdem::testing::CommandResult;
using tapdem::testing::TempDir;

const std::string kBin = TAPDEM_BINARY;
const std::string kSrc = TAPDEM_SOURCE_DIR;
const std::string kSweepCi = kSrc + "/scenes/sweep-ci.toml";
const std::string kCi = kSrc + "/scenes/ci.toml";
// Each rank one thread; oversubscription allowed, as in CI containers that run as root. Open MPI's
// own allocations are not ours to leak-check in a sanitizer build.
const std::string kMpirun =
    "OMP_NUM_THREADS=1 OMPI_MCA_rmaps_base_oversubscribe=1 ASAN_OPTIONS=detect_leaks=0 "
    "mpirun --allow-run-as-root --oversubscribe -n 2 ";

CommandResult sh(const std::string& cmd) { return tapdem::testing::run_shell(cmd); }

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void write(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

bool have_mpirun() { return sh("command -v mpirun").rc == 0; }
bool tapdem_has_mpi() { return sh("ldd '" + kBin + "' | grep -q libmpi").rc == 0; }

// A sweep file of our own beside a scratch directory; the base scene by absolute path.
std::string sweep_file(const TempDir& d, const std::string& body, const std::string& name = "s.toml") {
  const fs::path p = d.path / name;
  write(p, "[sweep]\nscene = \"" + kCi + "\"\n" + body);
  return p.string();
}

// Every run of the plan has exactly its scheduled taps, in order, none twice.
void expect_runs_complete(const std::string& dir) {
  const SweepPlan plan = read_sweep_dir(dir);
  for (const SweepRun& r : plan.runs) {
    const auto rows = ResultsFile::read_taps(run_dir_path(dir, r) + "/results.h5");
    const auto taps = plan.points[static_cast<std::size_t>(r.point)].taps;
    ASSERT_EQ(static_cast<std::int64_t>(rows.size()), taps) << r.dir;
    for (std::size_t i = 0; i < rows.size(); ++i) {
      EXPECT_EQ(rows[i].tap, r.realization * taps + static_cast<std::int64_t>(i)) << r.dir;
      EXPECT_EQ(rows[i].realization, r.realization) << r.dir;
    }
  }
}

// The mean and SEM arrays of a point in aggregate.h5, for printing and finiteness checks.
std::vector<double> read_point(const std::string& agg, const std::string& point, const std::string& name) {
  h5::File f = h5::open_file(agg, false);
  h5::Group g = h5::open_group(f.get(), "points/" + point + "/fixed/fixed");
  return h5::read_array<double>(g.get(), name);
}

std::string join(const std::vector<double>& v) {
  std::ostringstream o;
  for (double x : v) o << x << " ";
  return o.str();
}

TEST(Sweep, ExpansionIsDeterministicAndSeedsFollowThePosition) {
  const SweepPlan a = load_sweep(kSweepCi), b = load_sweep(kSweepCi);
  EXPECT_EQ(a.plan_toml, b.plan_toml);
  ASSERT_EQ(a.points.size(), 2u);
  ASSERT_EQ(a.runs.size(), 4u);
  EXPECT_EQ(a.base_seed, 7u);
  EXPECT_EQ(a.points[0].label, "grains.material.friction=0.3");
  EXPECT_EQ(a.points[1].label, "grains.material.friction=0.5");
  EXPECT_DOUBLE_EQ(a.points[0].scene.grain.friction, 0.3);
  EXPECT_DOUBLE_EQ(a.points[1].scene.grain.friction, 0.5);
  EXPECT_EQ(a.points[0].scene.realizations, 2);
  EXPECT_EQ(a.points[0].taps, 3);  // the fixed leg of sweep-ci.toml
  EXPECT_NE(a.points[0].seed, a.points[1].seed);
  for (const SweepPoint& p : a.points) {
    EXPECT_EQ(p.scene.seed, p.seed);
    EXPECT_EQ(p.overrides.back(), "run.seed=" + std::to_string(p.seed));
    std::printf("[sweep] point %d (%s): seed %llu, %d realizations, %lld taps each, %.4g particle-steps\n",
                p.index, p.label.c_str(), static_cast<unsigned long long>(p.seed), p.realizations,
                static_cast<long long>(p.taps), p.particle_steps);
  }
  for (std::size_t i = 0; i < a.runs.size(); ++i) {
    EXPECT_EQ(a.runs[i].point, static_cast<int>(i / 2));
    EXPECT_EQ(a.runs[i].realization, static_cast<int>(i % 2));
  }
  // A point's seed depends on the base seed and its position, not on the other points: a value
  // appended to the first (here the only) axis keeps the existing points' seeds.
  TempDir d("tapdem-sweep-expand");
  const SweepPlan c = load_sweep(sweep_file(d, "seed = 7\nrealizations = 2\n[fixed]\n"
                                            "protocol.leg.0 = { kind = \"fixed\", name = \"fixed\", taps = 3, amplitude = 0.0005 }\n"
                                            "output.checkpoint_every = 1\n[axes]\ngrains.material.friction = [0.3, 0.5, 0.7]\n"));
  ASSERT_EQ(c.points.size(), 3u);
  EXPECT_EQ(c.points[0].seed, a.points[0].seed);
  EXPECT_EQ(c.points[1].seed, a.points[1].seed);
  // Two axes and a named-variant axis: file order, the last axis varies fastest.
  const SweepPlan v = load_sweep(sweep_file(d,
                                            "seeds = \"shared\"\n"
                                            "[axes]\n"
                                            "grains.material.restitution = [0.4, 0.6]\n"
                                            "[variants.protocol]\n"
                                            "slow = { protocol.leg.0.taps_per_step = 3 }\n"
                                            "fast = { protocol.leg.0.taps_per_step = 2, protocol.leg.0.discard = 0 }\n",
                                            "v.toml"));
  ASSERT_EQ(v.points.size(), 4u);
  EXPECT_EQ(v.points[0].label, "grains.material.restitution=0.4, protocol=slow");
  EXPECT_EQ(v.points[1].label, "grains.material.restitution=0.4, protocol=fast");
  EXPECT_EQ(v.points[2].label, "grains.material.restitution=0.6, protocol=slow");
  EXPECT_EQ(v.points[1].scene.protocol[0].taps_per_step, 2);
  EXPECT_EQ(v.points[1].scene.protocol[0].discard, 0);
  EXPECT_EQ(v.points[2].scene.protocol[0].taps_per_step, 3);
  for (const auto& p : v.points) EXPECT_EQ(p.seed, 3u);  // shared: ci.toml's run.seed
  // The recorded scene does not depend on where the sweep file was read from.
  EXPECT_EQ(a.points[0].scene.source, "ci.toml");
}

TEST(Sweep, BadAxesAndKeysAreRefusedNamingKeyValueAndRule) {
  TempDir d("tapdem-sweep-bad");
  struct Case {
    std::string body, want;
  };
  const std::vector<Case> cases = {
      {"[axes]\ngrains.material.restitution = [0.5, 1.5]\n", "s.toml:4: grains.material.restitution = 1.5: must be in (0, 1]"},
      {"[axes]\ngrains.material.frictoin = [0.1]\n", "did you mean 'grains.material.friction'?"},
      {"[axes]\ngrains.count = 100\n", "s.toml:4: axes.grains.count = 100: must be an array of the values to sweep"},
      {"[axes]\nrun.seed = [1, 2]\n", "axes.run.seed = [1, 2]: the seeds of the points are derived"},
      {"[axes]\ngrains.material.friction = [0.1, 0.1]\n", "axes.grains.material.friction.1 = 0.1: appears twice"},
      {"realisations = 2\n", "s.toml:3: sweep.realisations = 2: unknown key of a sweep file; did you mean 'sweep.realizations'?"},
      {"[fixed]\ncontainer.diameter = -1\n", "s.toml:4: container.diameter = -1: must be > 0"},
      {"[axis]\nx = [1]\n", "unknown key of a sweep file; did you mean 'axes'?"},
      {"[variants.p]\na = { protocol.leg.0.taps_per_step = 0 }\n",
       "s.toml:4: protocol.leg.0.taps_per_step = 0: must be an integer in [1, 5000000] (sweep point 0: p=a)"},
  };
  for (const Case& c : cases) {
    const std::string f = sweep_file(d, c.body);
    const CommandResult r = sh("'" + kBin + "' sweep plan '" + f + "'");
    std::printf("[sweep] %s-> exit %d: %s", c.body.c_str(), r.rc, r.out.c_str());
    EXPECT_EQ(r.rc, 2) << r.out;
    EXPECT_NE(r.out.find(c.want), std::string::npos) << "want: " << c.want << "\ngot: " << r.out;
  }
  // A missing base scene, and `sweep run` with a bad sweep writes nothing at all.
  write(d.path / "m.toml", "[sweep]\nscene = \"nowhere.toml\"\n");
  CommandResult r = sh("'" + kBin + "' sweep run '" + (d.path / "m.toml").string() + "' --out '" + (d.path / "out").string() + "'");
  EXPECT_EQ(r.rc, 2) << r.out;
  EXPECT_NE(r.out.find("sweep.scene = \"nowhere.toml\": no such scene file"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(d.path / "out"));
  EXPECT_THROW(parse_run_list("1,x", 4, "--only"), InputError);
  EXPECT_THROW(parse_run_list("4", 4, "--only"), InputError);
  EXPECT_EQ(parse_run_list("3,0-1,1", 4, "--only"), (std::vector<int>{3, 0, 1}));
}

TEST(Sweep, PlanPrintsRunsTheirCostAndTheTotal) {
  const CommandResult r = sh("'" + kBin + "' sweep plan '" + kSweepCi + "'");
  std::printf("%s\n", r.out.substr(r.out.find("# ---- runs")).c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  // The same cost as `tapdem check` computes for each point's scene.
  const SweepPlan p = load_sweep(kSweepCi);
  double total = 0;
  for (const SweepPoint& pt : p.points) {
    const Scene s = parse_scene(pt.scene_toml, "point", {});
    const double ps = estimate_cost(s, scene_time_step(s)).particle_steps;
    EXPECT_DOUBLE_EQ(ps, pt.particle_steps);
    total += ps;
  }
  EXPECT_DOUBLE_EQ(total, p.particle_steps);
  char buf[64];
  std::snprintf(buf, sizeof buf, "# total: 4 runs, %.4g particle-steps", total);
  EXPECT_NE(r.out.find(buf), std::string::npos) << buf;
  for (const char* want : {"p0000/r0000", "p0000/r0001", "p0001/r0000", "p0001/r0001", "grains.material.friction=0.5",
                           "format = \"tapdem-sweep-plan\""})
    EXPECT_NE(r.out.find(want), std::string::npos) << want;
}

TEST(Sweep, LocalRunSkipsFinishedRunsAggregatesAndRefusesAnotherSweep) {
  TempDir d("tapdem-sweep-local");
  const std::string out = (d.path / "sw").string();
  auto t0 = Clock::now();
  CommandResult r = sh("'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + out + "' --jobs 2 --threads 1");
  const double wall = seconds_since(t0);
  std::printf("[sweep] local run, 2 jobs x 1 thread: %.1f s wall\n%s", wall, r.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("throughput: 4 runs"), std::string::npos);
  EXPECT_NE(r.out.find("one H100 at 2e+09 particle-steps/s, the target of the performance work (not a measurement)"),
            std::string::npos);
  expect_runs_complete(out);
  // Every run directory is an ordinary one.
  const CommandResult info = sh("'" + kBin + "' info '" + out + "/p0001/r0001'");
  EXPECT_NE(info.out.find("progress: 3 of 3 taps (100.0 %), finished"), std::string::npos) << info.out;
  const std::string status = slurp(status_path(out, 2));
  // The same command again: nothing to do, nothing rewritten.
  t0 = Clock::now();
  r = sh("'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + out + "' --jobs 2 --threads 1");
  std::printf("[sweep] rerun: %.2f s wall\n%s", seconds_since(t0), r.out.c_str());
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("4 complete, 0 to run"), std::string::npos) << r.out;
  EXPECT_EQ(slurp(status_path(out, 2)), status);
  // Aggregate: per point, mean and SEM over the two realizations.
  r = sh("'" + kBin + "' sweep aggregate '" + out + "'");
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("paper data set (scenes/paper.toml"), std::string::npos);
  const std::string agg = out + "/aggregate.h5";
  for (const char* p : {"p0000", "p0001"}) {
    for (const char* q : {"phi", "phi_sem", "delta_phi", "delta_phi_sem", "e_eff_mgd", "e_eff_mgd_sem"}) {
      const auto v = read_point(agg, p, q);
      std::printf("[sweep] %s %s: %s\n", p, q, join(v).c_str());
      ASSERT_EQ(v.size(), 2u);  // one step x two layers
      for (double x : v) EXPECT_TRUE(std::isfinite(x)) << p << " " << q;
    }
    h5::File f = h5::open_file(agg, false);
    h5::Group g = h5::open_group(f.get(), std::string("points/") + p);
    EXPECT_EQ(h5::read_attr_string(g.get(), "format"), "tapdem-analysis");
    EXPECT_EQ(h5::read_attr_string(g.get(), "sources"), std::string(p) + "/r0000\n" + p + "/r0001");
    EXPECT_EQ(h5::read_attr<std::int64_t>(g.get(), "n_runs"), 2);
  }
  // `tapdem report` draws the ensemble's figures from the point's analysis, without redoing it.
  r = sh("'" + kBin + "' sweep report '" + out + "' --point 1");
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_EQ(r.out.find("analysing"), std::string::npos) << r.out;
  EXPECT_TRUE(fs::exists(out + "/p0001/report/fig2_layers_gamma.png"));
  // The same directory from another sweep file content is refused before anything runs.
  const fs::path other = d.path / "sweep-ci.toml";
  write(other, slurp(kSweepCi) + "# edited\n");
  fs::copy_file(kCi, d.path / "ci.toml");
  r = sh("'" + kBin + "' sweep run '" + other.string() + "' --out '" + out + "'");
  EXPECT_EQ(r.rc, 2) << r.out;
  EXPECT_NE(r.out.find("this sweep directory was made from another sweep file"), std::string::npos) << r.out;
  EXPECT_EQ(slurp(status_path(out, 2)), status);
}

TEST(Sweep, MpirunWithTwoRanksGivesTheSameAggregateAsOneProcess) {
  if (!have_mpirun()) GTEST_SKIP() << "mpirun not found";
  if (!tapdem_has_mpi()) GTEST_SKIP() << "tapdem was built without MPI";
  TempDir d("tapdem-sweep-mpi");
  const std::string ref = (d.path / "ref").string(), mpi = (d.path / "mpi").string();
  auto t0 = Clock::now();
  // One process with two child runs at a time: another layout, the same numbers.
  CommandResult r = sh("'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + ref + "' --jobs 2 --threads 1 --quiet");
  std::printf("[sweep] one process, 2 jobs x 1 thread: %.1f s wall\n", seconds_since(t0));
  ASSERT_EQ(r.rc, 0) << r.out;
  t0 = Clock::now();
  r = sh(kMpirun + "'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + mpi + "'");
  std::printf("[sweep] mpirun -n 2, 1 thread each: %.1f s wall\n%s", seconds_since(t0), r.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("2 processes (MPI, rank 0 coordinates and runs too)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("[rank 1]"), std::string::npos) << "rank 1 ran nothing:\n" << r.out;
  expect_runs_complete(mpi);
  ASSERT_EQ(sh("'" + kBin + "' sweep aggregate '" + ref + "' --quiet").rc, 0);
  ASSERT_EQ(sh("'" + kBin + "' sweep aggregate '" + mpi + "' --quiet").rc, 0);
  const std::string a = slurp(ref + "/aggregate.h5"), b = slurp(mpi + "/aggregate.h5");
  std::printf("[sweep] aggregate.h5: %zu and %zu bytes, %s\n", a.size(), b.size(), a == b ? "identical" : "DIFFERENT");
  EXPECT_TRUE(a == b);
}

// Process ids whose command line contains every one of `parts` (NUL-separated argv), and, if given,
// whose environment has `env`.
std::vector<pid_t> find_processes(const std::vector<std::string>& parts, const std::string& env = "") {
  std::vector<pid_t> out;
  for (const auto& e : fs::directory_iterator("/proc")) {
    const std::string name = e.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    const std::string cmd = slurp(e.path().string() + "/cmdline");
    bool all = !cmd.empty();
    for (const auto& p : parts) all = all && cmd.find(p) != std::string::npos;
    if (!all) continue;
    if (!env.empty()) {
      const std::string en = slurp(e.path().string() + "/environ");
      if (en.find(std::string(1, '\0') + env + std::string(1, '\0')) == std::string::npos && en.rfind(env + '\0', 0) != 0)
        continue;
    }
    out.push_back(static_cast<pid_t>(std::stoi(name)));
  }
  return out;
}

TEST(Sweep, OneRankKilledMidSweepThenRerunGivesTheSameAggregate) {
  if (!have_mpirun()) GTEST_SKIP() << "mpirun not found";
  if (!tapdem_has_mpi()) GTEST_SKIP() << "tapdem was built without MPI";
  TempDir d("tapdem-sweep-kill");
  const std::string ref = (d.path / "ref").string(), cut = (d.path / "cut").string();
  auto t0 = Clock::now();
  CommandResult r = sh("'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + ref + "' --jobs 2 --threads 1 --quiet");
  std::printf("[sweep] uninterrupted reference, 2 jobs: %.1f s wall\n", seconds_since(t0));
  ASSERT_EQ(r.rc, 0) << r.out;
  ASSERT_EQ(sh("'" + kBin + "' sweep aggregate '" + ref + "' --quiet").rc, 0);

  // mpirun in the background; once a run is finished and rank 1 is inside another one, SIGKILL rank 1.
  const std::string log = (d.path / "mpirun.log").string();
  const std::string cmd = kMpirun + "'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + cut + "' > '" + log + "' 2>&1";
  t0 = Clock::now();
  const pid_t shell = fork();
  if (shell == 0) {
    execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // The moment: some run is finished (so the rerun has one to skip) and the run rank 1 is inside
  // has its first tap checkpointed (so the rerun resumes it from a tap, not from the start).
  pid_t victim = -1;
  int victim_run = -1;
  bool finished_early = false;
  const std::string exec_arg = std::string("exec\0", 5) + cut + std::string(1, '\0');
  while (seconds_since(t0) < 600) {
    int st;
    if (waitpid(shell, &st, WNOHANG) == shell) {
      finished_early = true;
      break;
    }
    bool one_done = false;
    for (int i = 0; i < 4; ++i) one_done = one_done || fs::exists(status_path(cut, i));
    const auto rank1 = find_processes({"sweep", "run", cut}, "OMPI_COMM_WORLD_RANK=1");
    const auto child = find_processes({"sweep", exec_arg, std::string("--rank\0" "1\0", 9)});
    if (one_done && rank1.size() == 1 && child.size() == 1) {
      const std::string cmd = slurp("/proc/" + std::to_string(child[0]) + "/cmdline");
      const int run = std::atoi(cmd.c_str() + cmd.find(exec_arg) + exec_arg.size());
      const SweepPlan plan = read_sweep_dir(cut);
      if (fs::exists(run_dir_path(cut, plan.runs.at(static_cast<std::size_t>(run))) + "/checkpoint-000001.h5")) {
        victim = rank1[0];
        victim_run = run;
        kill(victim, SIGKILL);
        break;
      }
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_FALSE(finished_early) << "the sweep ended before a rank could be killed:\n" << slurp(log);
  ASSERT_GT(victim, 0) << slurp(log);
  int st = 0;
  waitpid(shell, &st, 0);
  const double cut_wall = seconds_since(t0);
  std::printf("[sweep] rank 1 (pid %d) SIGKILLed inside run %d; mpirun exited with %d after %.1f s:\n%s", victim,
              victim_run, WIFEXITED(st) ? WEXITSTATUS(st) : -1, cut_wall, slurp(log).c_str());
  EXPECT_NE(WIFEXITED(st) ? WEXITSTATUS(st) : -1, 0);
  // The killed rank's run went with it (PR_SET_PDEATHSIG), and so did the others' once mpirun aborted.
  // Polled: on a loaded machine the children's exits can trail mpirun's by more than a fixed wait.
  std::vector<pid_t> left = find_processes({"sweep", std::string("exec\0", 5) + cut});
  for (const auto w0 = Clock::now(); !left.empty() && seconds_since(w0) < 10;) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    left = find_processes({"sweep", std::string("exec\0", 5) + cut});
  }
  EXPECT_TRUE(left.empty()) << left.size() << " child run(s) still alive 10 s after mpirun exited";
  const SweepPlan plan = read_sweep_dir(cut);
  int unfinished = 0;
  for (const SweepRun& run : plan.runs) {
    const RunProgress p = run_progress(plan, cut, run.index);
    std::printf("[sweep] after the kill: %s %lld of %lld taps\n", run.dir.c_str(), static_cast<long long>(p.completed_taps),
                static_cast<long long>(p.total_taps));
    unfinished += p.state != RunState::complete;
  }
  EXPECT_GT(unfinished, 0);

  // The same command again finishes the sweep: finished runs skipped, the others resumed, here with
  // two threads per run where the interrupted attempts had one (the results must not care).
  t0 = Clock::now();
  r = sh(kMpirun + "'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + cut + "' --threads 2");
  std::printf("[sweep] rerun under mpirun -n 2, 2 threads per run: %.1f s wall\n%s", seconds_since(t0), r.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("] run " + std::to_string(victim_run) + " ("), std::string::npos) << r.out;
  EXPECT_NE(r.out.find(" resumed, done"), std::string::npos) << r.out;
  const auto attempts = read_run_status(cut, victim_run);
  ASSERT_FALSE(attempts.empty());
  EXPECT_EQ(attempts.back().how, "resumed");
  EXPECT_GE(attempts.back().taps_before, 1);  // continued from a checkpointed tap
  std::printf("[sweep] run %d resumed at tap %lld of 3\n", victim_run, static_cast<long long>(attempts.back().taps_before));
  expect_runs_complete(cut);
  ASSERT_EQ(sh("'" + kBin + "' sweep aggregate '" + cut + "' --quiet").rc, 0);
  const std::string a = slurp(ref + "/aggregate.h5"), b = slurp(cut + "/aggregate.h5");
  std::printf("[sweep] aggregate.h5 after kill and rerun: %zu bytes, reference %zu bytes, %s\n", b.size(), a.size(),
              a == b ? "identical" : "DIFFERENT");
  EXPECT_TRUE(a == b);
}

TEST(Sweep, ARunHeldByAnotherProcessIsLeftAlone) {
  TempDir d("tapdem-sweep-lock");
  const std::string out = (d.path / "sw").string();
  record_sweep_dir(load_sweep(kSweepCi), out);
  const int fd = open((status_path(out, 0) + ".lock").c_str(), O_RDWR | O_CREAT, 0644);
  ASSERT_GE(fd, 0);
  ASSERT_EQ(flock(fd, LOCK_EX | LOCK_NB), 0);
  const CommandResult r = sh("'" + kBin + "' sweep run '" + kSweepCi + "' --out '" + out + "' --only 0");
  close(fd);
  std::printf("%s", r.out.c_str());
  EXPECT_NE(r.rc, 0);
  EXPECT_NE(r.out.find("held by another process"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(out + "/p0000/r0000/results.h5"));
}

TEST(Sweep, EmitSlurmWritesAJobArrayWhoseElementsRunTheirRuns) {
  TempDir d("tapdem-sweep-slurm");
  const std::string out = (d.path / "sw").string(), script = (d.path / "sweep.sbatch").string();
  CommandResult r = sh("'" + kBin + "' sweep emit-slurm '" + kSweepCi + "' --out '" + out +
                       "' --per-task 3 --threads 2 --partition short --script '" + script + "'");
  ASSERT_EQ(r.rc, 0) << r.out;
  const std::string text = slurp(script);
  std::printf("%s", text.c_str());
  for (const char* want : {"#!/bin/bash", "#SBATCH --array=0-1\n", "#SBATCH --cpus-per-task=2\n",
                           "#SBATCH --partition=short\n", "#SBATCH --time=", "PER_TASK=3\n", "RUNS=4\n",
                           "sweep run \"$SWEEP\" --out \"$OUT\" --only \"${first}-${last}\"", "sweep aggregate"})
    EXPECT_NE(text.find(want), std::string::npos) << want;
  EXPECT_NE(text.find("OUT=" + fs::absolute(out).lexically_normal().string() + "\n"), std::string::npos);
  EXPECT_TRUE((fs::status(script).permissions() & fs::perms::owner_exec) != fs::perms::none);
  // An existing script is never replaced.
  r = sh("'" + kBin + "' sweep emit-slurm '" + kSweepCi + "' --script '" + script + "'");
  EXPECT_EQ(r.rc, 2) << r.out;
  // Element 1 of the array holds run 3 alone; run it as Slurm would.
  const auto t0 = Clock::now();
  r = sh("SLURM_ARRAY_TASK_ID=1 SLURM_CPUS_PER_TASK=1 TAPDEM='" + kBin + "' bash '" + script + "'");
  std::printf("[sweep] array element 1: %.1f s wall\n%s", seconds_since(t0), r.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  const SweepPlan plan = read_sweep_dir(out);
  for (const SweepRun& run : plan.runs)
    EXPECT_EQ(run_progress(plan, out, run.index).state == RunState::complete, run.index == 3) << run.dir;
}

}  // namespace
}  // namespace tapdem
