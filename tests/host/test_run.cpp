// End-to-end runs of the CI scene through the tapdem binary: results, bad input that writes
// nothing, and SIGKILL at random moments followed by resume, identical to an uninterrupted run.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <string>
#include <thread>

#include "host/checkpoint.hpp"
#include "test_support.hpp"
#include "host/results.hpp"
#include "host/runner.hpp"

namespace fs = std::filesystem;

namespace {

const std::string kBin = TAPDEM_BINARY;
const std::string kScene = std::string(TAPDEM_SOURCE_DIR) + "/scenes/ci.toml";

using Out = tapdem::testing::CommandResult;
inline Out sh(const std::string& cmd) { return tapdem::testing::run_shell(cmd); }

std::string tmpdir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("tapdem-test-" + name + "-" + std::to_string(getpid()));
  fs::remove_all(d);
  return d.string();
}

// Starts `tapdem ARGS` in the background, its output discarded.
pid_t spawn(const std::vector<std::string>& args) {
  const pid_t pid = fork();
  if (pid == 0) {
    std::vector<char*> argv;
    argv.push_back(const_cast<char*>(kBin.c_str()));
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    const int devnull = open("/dev/null", 1);
    dup2(devnull, 1);
    dup2(devnull, 2);
    execv(kBin.c_str(), argv.data());
    _exit(127);
  }
  return pid;
}

// Starts `tapdem ARGS` and kills it with SIGKILL after `ms` milliseconds; true if it was killed.
bool run_and_kill(const std::vector<std::string>& args, int ms) {
  const pid_t pid = spawn(args);
  for (int waited = 0; waited < ms; waited += 5) {
    int st;
    if (waitpid(pid, &st, WNOHANG) == pid) return false;  // finished before the kill
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  kill(pid, SIGKILL);
  int st;
  waitpid(pid, &st, 0);
  return true;
}

void expect_same_taps(const std::string& a, const std::string& b, bool any_order = false) {
  auto ra = tapdem::ResultsFile::read_taps(a), rb = tapdem::ResultsFile::read_taps(b);
  if (any_order) {  // a batched run commits rows in the order its piles finish them
    auto by_tap = [](const auto& x, const auto& y) { return x.tap < y.tap; };
    std::sort(ra.begin(), ra.end(), by_tap);
    std::sort(rb.begin(), rb.end(), by_tap);
  }
  ASSERT_EQ(ra.size(), rb.size());
  std::size_t differ = 0;
  for (std::size_t k = 0; k < ra.size(); ++k) {
    EXPECT_EQ(ra[k].tap, rb[k].tap);
    differ += ra[k].realization != rb[k].realization || ra[k].settle_time != rb[k].settle_time ||
              ra[k].steps != rb[k].steps || ra[k].ke_final != rb[k].ke_final ||
              ra[k].phi != rb[k].phi || ra[k].phi_pile != rb[k].phi_pile;
    for (std::size_t l = 0; l < ra[k].e_eff_mgd.size(); ++l)
      differ += !(ra[k].e_eff_mgd[l] == rb[k].e_eff_mgd[l] ||
                  (std::isnan(ra[k].e_eff_mgd[l]) && std::isnan(rb[k].e_eff_mgd[l])));
  }
  EXPECT_EQ(differ, 0u) << "rows differ between " << a << " and " << b;
  for (auto t : tapdem::ResultsFile::frame_taps(a)) {
    const auto fa = tapdem::ResultsFile::read_frame(a, t), fb = tapdem::ResultsFile::read_frame(b, t);
    EXPECT_EQ(fa.x, fb.x) << "frame " << t;
    EXPECT_EQ(fa.z, fb.z) << "frame " << t;
    // A batch's piles keep their own clocks; rebased at every batch and extraction, they differ
    // from a run alone's by round-off (1e-9 s: a million steps of 1e-6 s summed in any order).
    EXPECT_NEAR(fa.time, fb.time, 1e-9) << "frame " << t;
  }
}

TEST(Run, CiSceneEndToEnd) {
  const std::string dir = tmpdir("e2e");
  const Out o = sh(kBin + " run " + kScene + " --out " + dir + " --quiet");
  ASSERT_EQ(o.rc, 0) << o.out;
  const std::string h5 = dir + "/results.h5";
  const auto rows = tapdem::ResultsFile::read_taps(h5);
  ASSERT_EQ(rows.size(), 4u);
  for (const auto& r : rows) {
    ASSERT_EQ(r.phi.size(), 2u);
    std::cout << "[run] tap " << r.tap << " Gamma " << r.gamma << " phi_pile " << r.phi_pile
              << " settle " << r.settle_time << " s, E_eff layer 0/1 " << r.e_eff_mgd[0] << "/"
              << r.e_eff_mgd[1] << " m g d\n";
    EXPECT_GT(r.phi_pile, 0.50);  // random packings of spheres lie between 0.55 and 0.64;
    EXPECT_LT(r.phi_pile, 0.66);  // a 6 mm silo's wall layer loosens it (band 0.50..0.66)
    EXPECT_GT(r.steps, 0);
  }
  EXPECT_FALSE(tapdem::ResultsFile::trace_taps(h5).empty());
  EXPECT_TRUE(fs::exists(dir + "/results.xmf"));
  const Out info = sh(kBin + " info " + dir);
  EXPECT_EQ(info.rc, 0);
  EXPECT_NE(info.out.find("completed taps: 4"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("progress: 4 of 4 taps (100.0 %), finished"), std::string::npos) << info.out;
  fs::remove_all(dir);
}

TEST(Run, ExistingOrUnwritableDirectoryIsRefusedAndNothingIsWritten) {
  const std::string dir = tmpdir("exists");
  fs::create_directories(dir);
  { std::ofstream(dir + "/precious.txt") << "keep me"; }
  const Out o = sh(kBin + " run " + kScene + " --out " + dir);
  EXPECT_EQ(o.rc, 2) << o.out;
  EXPECT_NE(o.out.find("--out = " + dir + ": the run directory exists"), std::string::npos) << o.out;
  EXPECT_EQ(std::distance(fs::directory_iterator(dir), fs::directory_iterator{}), 1);
  const Out u = sh(kBin + " run " + kScene + " --out " + dir + "/precious.txt/sub");
  EXPECT_EQ(u.rc, 4) << u.out;
  EXPECT_NE(u.out.find("cannot create run directory"), std::string::npos) << u.out;
  const Out bad = sh(kBin + " run " + kScene + " --out " + dir + "/new --set grains.restitution=1.5");
  EXPECT_EQ(bad.rc, 2) << bad.out;
  EXPECT_NE(bad.out.find("restitution"), std::string::npos) << bad.out;
  EXPECT_FALSE(fs::exists(dir + "/new"));
  const Out badk = sh(kBin + " run " + kScene + " --out " + dir + "/new2 --realization 5");
  EXPECT_EQ(badk.rc, 2) << badk.out;
  EXPECT_FALSE(fs::exists(dir + "/new2"));
  fs::remove_all(dir);
}

TEST(Run, BadEnginesOptionExitsTwoNamingTheRuleAndWritesNothing) {
  const std::string dir = tmpdir("engines-bad");
  const struct {
    std::string args, says;
  } cases[] = {
      {"--batch 4 --engines -1", "--engines = -1: must be >= 0"},
      {"--engines 2", "--engines = 2 with --batch = 1: engines share out a batch"},
      {"--batch 2 --engines 3", "--engines = 3 with --batch = 2: must be at most the batch"},
  };
  for (const auto& c : cases) {
    const Out o = sh(kBin + " run " + kScene + " --set run.realizations=4 --out " + dir + " " + c.args);
    EXPECT_EQ(o.rc, 2) << c.args << ": " << o.out;
    EXPECT_NE(o.out.find(c.says), std::string::npos) << c.args << ": " << o.out;
    EXPECT_FALSE(fs::exists(dir)) << c.args;
  }
  // A run that was not batched has no batch to deal out: its resume refuses --engines, touching nothing.
  const Out run = sh(kBin + " run " + kScene + " --out " + dir + " --quiet");
  ASSERT_EQ(run.rc, 0) << run.out;
  const Out r = sh(kBin + " resume " + dir + " --engines 2");
  EXPECT_EQ(r.rc, 2) << r.out;
  EXPECT_NE(r.out.find("--engines = 2: RUNDIR = " + dir + " was not run batched"), std::string::npos) << r.out;
  EXPECT_EQ(tapdem::ResultsFile::read_taps(dir + "/results.h5").size(), 4u);
  fs::remove_all(dir);
}

TEST(Run, KilledAtRandomMomentsAndResumedEqualsUninterrupted) {
  const std::string ref = tmpdir("ref"), cut = tmpdir("cut");
  // Ten taps, a checkpoint after the pour and after every tap.
  const std::vector<std::string> common = {"--set", "output.checkpoint_every=1", "--set",
                                           "protocol.leg.0.taps_per_step=5", "--quiet",
                                           "--threads", "2"};
  std::vector<std::string> args = {"run", kScene, "--out", ref};
  args.insert(args.end(), common.begin(), common.end());
  const auto t0 = std::chrono::steady_clock::now();
  {
    std::string cmd = kBin;
    for (const auto& a : args) cmd += " " + a;
    const Out o = sh(cmd);
    ASSERT_EQ(o.rc, 0) << o.out;
  }
  const auto n_taps = tapdem::ResultsFile::completed_taps(ref + "/results.h5");
  ASSERT_EQ(n_taps, 10);
  // Kill moments are drawn relative to one segment (pour or tap) of the uninterrupted run, so
  // kills land before, inside and after checkpoints however loaded the machine is.
  const double full_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const double segment = full_ms / static_cast<double>(n_taps + 1);
  std::mt19937 gen(2024);
  std::uniform_int_distribution<int> delay(std::max(30, int(0.25 * segment)), std::max(60, int(1.2 * segment)));
  args = {"run", kScene, "--out", cut};
  args.insert(args.end(), common.begin(), common.end());
  const int kMinKills = 10;
  int kills = 0, completions = 0;
  auto resumable = [&]() {
    return fs::exists(cut + "/results.h5") && !tapdem::list_checkpoints(cut).empty();
  };
  auto step = [&](int ms) {  // one start (fresh or resume); true if it was killed
    if (!resumable()) fs::remove_all(cut);  // killed before the first checkpoint: start over
    return resumable() ? run_and_kill({"resume", cut, "--quiet", "--threads", "2"}, ms)
                       : run_and_kill(args, ms);
  };
  for (int round = 0; kills < kMinKills && round < 200; ++round) {
    if (step(delay(gen))) {
      ++kills;
      // After every kill the results file is readable and ends at a completed tap.
      if (fs::exists(cut + "/results.h5")) {
        const auto n = tapdem::ResultsFile::completed_taps(cut + "/results.h5");
        EXPECT_LE(n, n_taps);
        EXPECT_EQ(tapdem::ResultsFile::read_taps(cut + "/results.h5").size(), static_cast<std::size_t>(n));
      }
    } else {
      // A start outran its kill: the run is complete; check it, then begin a new one.
      expect_same_taps(ref + "/results.h5", cut + "/results.h5");
      ++completions;
      fs::remove_all(cut);
    }
  }
  ASSERT_FALSE(step(3600000));  // the last start runs to the end
  std::cout << "[run] SIGKILLed " << kills << " times; " << completions + 1
            << " interrupted runs completed by resume, each identical to the uninterrupted one\n";
  EXPECT_GE(kills, kMinKills);
  expect_same_taps(ref + "/results.h5", cut + "/results.h5");
  fs::remove_all(ref);
  fs::remove_all(cut);
}

// Starts `tapdem ARGS` and kills it with SIGKILL `ms` milliseconds after a checkpoint newer than
// the newest in `dir` at the start appears; true if it was killed, false if it finished first.
bool run_and_kill_after_checkpoint(const std::vector<std::string>& args, const std::string& dir, int ms) {
  auto newest = [&] {
    const auto c = tapdem::list_checkpoints(dir);
    return c.empty() ? std::string() : *std::max_element(c.begin(), c.end());
  };
  const std::string before = newest();
  const pid_t pid = spawn(args);
  int st;
  for (;;) {
    if (waitpid(pid, &st, WNOHANG) == pid) return false;
    if (newest() != before) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  for (int waited = 0; waited < ms; waited += 2) {
    if (waitpid(pid, &st, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  kill(pid, SIGKILL);
  waitpid(pid, &st, 0);
  return true;
}

// R realizations one at a time, then as a batch (`batch_args`) killed at a random moment and then
// resumed and killed again each time a little after a new checkpoint, so every resume makes
// progress and is cut short, the k-th with resume_args[k % size]: rows and frames must be the same.
void batched_run_equals_one_at_a_time(const std::string& name, int realizations,
                                      const std::vector<std::string>& batch_args,
                                      const std::vector<std::vector<std::string>>& resume_args) {
  const std::string ref = tmpdir(name + "-ref"), cut = tmpdir(name + "-cut");
  const std::vector<std::string> common = {"--set", "run.realizations=" + std::to_string(realizations),
                                           "--set", "output.checkpoint_every=1", "--quiet"};
  std::vector<std::string> args = {"run", kScene, "--out", ref, "--threads", "1"};
  args.insert(args.end(), common.begin(), common.end());
  const auto t0 = std::chrono::steady_clock::now();
  {
    std::string cmd = kBin;
    for (const auto& a : args) cmd += " " + a;
    const Out o = sh(cmd);
    ASSERT_EQ(o.rc, 0) << o.out;
  }
  const double full_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const auto n_taps = tapdem::ResultsFile::completed_taps(ref + "/results.h5");
  ASSERT_EQ(n_taps, 4 * realizations);
  args = {"run", kScene, "--out", cut};
  args.insert(args.end(), batch_args.begin(), batch_args.end());
  args.insert(args.end(), common.begin(), common.end());
  std::mt19937 gen(77);
  std::uniform_int_distribution<int> delay(std::max(50, int(0.1 * full_ms)), std::max(100, int(0.35 * full_ms)));
  auto resumable = [&]() {
    return fs::exists(cut + "/results.h5") && !tapdem::list_checkpoints(cut).empty();
  };
  int kills = 0, resumes = 0, killed_resumes = 0;
  std::uniform_int_distribution<int> after(0, std::max(10, int(0.03 * full_ms)));
  auto resume = [&](bool to_the_end) {
    std::vector<std::string> r = {"resume", cut, "--quiet"};
    const auto& extra = resume_args[static_cast<std::size_t>(resumes++) % resume_args.size()];
    r.insert(r.end(), extra.begin(), extra.end());
    return to_the_end ? run_and_kill(r, 3600000) : run_and_kill_after_checkpoint(r, cut, after(gen));
  };
  // The first start, killed at a random moment (again while that leaves no checkpoint).
  for (int round = 0; !resumable() && round < 40; ++round) {
    fs::remove_all(cut);
    if (!run_and_kill(args, delay(gen))) break;  // it outran its kill: nothing to resume
    ++kills;
  }
  for (int round = 0; resumable() && round < 40 && killed_resumes < std::max(3, static_cast<int>(resume_args.size()));
       ++round) {
    if (!resume(false)) break;
    ++kills;
    ++killed_resumes;
  }
  if (resumable()) {
    ASSERT_FALSE(resume(true));
  } else {
    fs::remove_all(cut);
    ASSERT_FALSE(run_and_kill(args, 3600000));
  }
  std::cout << "[run] batched run (" << realizations << " realizations) SIGKILLed " << kills << " times and resumed "
            << resumes << " times; rows and frame positions compared with one-at-a-time realizations (tolerance 0), "
               "frame times to 1e-9 s\n";
  // Every resume variant was cut short at least once, mid-run.
  EXPECT_GE(killed_resumes, static_cast<int>(resume_args.size()));
  expect_same_taps(ref + "/results.h5", cut + "/results.h5", true);
  fs::remove_all(ref);
  fs::remove_all(cut);
}

TEST(Run, BatchedRealizationsEqualOneAtATimeAndSurviveKills) {
  // Three realizations in one batched engine on one thread.
  batched_run_equals_one_at_a_time("batch", 3, {"--batch", "3", "--threads", "1"}, {{"--threads", "1"}});
}

TEST(Run, ResumingAFinishedBatchAddsNothing) {
  // Every pile's schedule is done: a resume must launch none of them again (before 2026-12-24 a
  // resumed batch relaunched its finished piles past the end of their schedules).
  const std::string dir = tmpdir("batch-done");
  const std::string run = kBin + " run " + kScene + " --out " + dir +
                          " --set run.realizations=2 --batch 2 --threads 2";
  const Out o = sh(run);
  ASSERT_EQ(o.rc, 0) << o.out;
  // The log says how the batch was stepped (the automatic choice: the threads divide the piles).
  EXPECT_NE(o.out.find("tapdem: realizations 0-1: 2 engines stepped side by side on 2 threads"), std::string::npos)
      << o.out;
  const auto rows = tapdem::ResultsFile::read_taps(dir + "/results.h5");
  ASSERT_EQ(rows.size(), 8u);
  // Every frame has its row, in whatever order the piles committed them. The info check means
  // something only where the last row committed is not the last tap's (in double builds,
  // realization 0 finishes last); tapdem info once counted the frames past that row's tap as dropped.
  std::int64_t last_frame = -1;
  for (auto t : tapdem::ResultsFile::frame_taps(dir + "/results.h5")) last_frame = std::max(last_frame, t);
  // Which pile finishes last is the physics': in the mixed build realization 1 does, so a float
  // build leaves out the info check alone and still checks the resumes below.
  const bool out_of_order = rows.back().tap < last_frame;
  if (sizeof(tapdem::real) == 8)
    ASSERT_TRUE(out_of_order) << "the piles finished in tap order: the info check below tests nothing";
  if (out_of_order) {
    const Out info = sh(kBin + " info " + dir);
    EXPECT_EQ(info.out.find("dropped on resume"), std::string::npos) << info.out;
  } else {
    std::cout << "[run] this float build's piles finished in tap order: the info check is left out\n";
  }
  for (const char* engines : {"1", "2"}) {
    const Out r = sh(kBin + " resume " + dir + " --threads 2 --engines " + engines);
    ASSERT_EQ(r.rc, 0) << r.out;
    EXPECT_NE(r.out.find(std::string(engines) == "1" ? "realizations 0-1: one batched engine on 2 threads"
                                                     : "realizations 0-1: 2 engines stepped side by side on 2 threads"),
              std::string::npos)
        << r.out;
    EXPECT_EQ(tapdem::ResultsFile::read_taps(dir + "/results.h5").size(), 8u) << "--engines " << engines;
  }
  fs::remove_all(dir);
}

TEST(Run, AutomaticEnginesFollowTheThreadsAndThePileSize) {
  constexpr std::int64_t kMin = 2000;  // EngineConfig::parallel_min_grains
  const struct {
    int piles;
    std::int64_t grains;
    int threads, requested;
    bool offload;
    int engines;
    const char* why;
  } cases[] = {
      {4, 10000, 2, 0, false, 2, "threads that divide the piles: one engine each"},
      {16, 60000, 16, 0, false, 16, "threads that divide the piles: one engine each"},
      {3, 2000, 2, 0, false, 1, "an uneven deal of big piles: one engine on every thread"},
      {4, 10000, 16, 0, false, 1, "an uneven deal of big piles: one engine on every thread"},
      {3, 200, 2, 0, false, 2, "a batch one engine would step on one thread: engines anyway"},
      {3, 200, 16, 0, false, 3, "the same, capped at the piles"},
      {3, 666, 2, 0, false, 2, "1,998 grains in all: under the threshold"},
      {3, 667, 2, 0, false, 1, "2,001 grains in all: over it"},
      {4, 200, 1, 0, false, 1, "one thread"},
      {4, 200, 2, 0, true, 1, "offload"},
      {4, 200, 2, 4, true, 1, "offload, whatever is asked"},
      {4, 10000, 2, 4, false, 4, "asked for"},
      {4, 10000, 2, 1, false, 1, "asked for"},
      {3, 10000, 2, 2, false, 2, "asked for"},
      {2, 10000, 2, 8, false, 2, "asked for: at most the piles"},
  };
  for (const auto& c : cases)
    EXPECT_EQ(tapdem::batch_engines(c.piles, c.grains, c.threads, c.requested, kMin, c.offload), c.engines)
        << c.piles << " piles of " << c.grains << " grains, " << c.threads << " threads, --engines "
        << c.requested << (c.offload ? ", offload" : "") << ": " << c.why;
}

TEST(Run, BatchDealtOutToEnginesEqualsOneAtATimeWhateverTheEnginesOnResume) {
  // Four realizations dealt out to two engines stepped side by side (the default on two threads),
  // resumed in turn as four engines, one batched engine on both threads, and two engines again:
  // how a batch is dealt out changes no number, nor does changing it between kills.
  batched_run_equals_one_at_a_time("engines", 4, {"--batch", "4", "--threads", "2"},
                                   {{"--threads", "2", "--engines", "4"},
                                    {"--threads", "2", "--engines", "1"},
                                    {"--threads", "2"}});
}

}  // namespace
