// tools/liggghts-compare at tiny sizes: tapdem and LIGGGHTS 3.8 side by side must produce one JSON
// object with both codes' speeds and physics; skipped where LIGGGHTS or MPI is not installed.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "test_support.hpp"

namespace {

namespace fs = std::filesystem;
using tapdem::testing::run_shell;
using tapdem::testing::TempDir;

// The script's own few JSON needs: find "key": number after a path of keys, by plain search.
double number_after(const std::string& json, const std::vector<std::string>& path) {
  std::size_t at = 0;
  for (const auto& k : path) {
    at = json.find("\"" + k + "\":", at);
    if (at == std::string::npos) return NAN;
    at += k.size() + 3;
  }
  while (at < json.size() && json[at] == ' ') ++at;
  if (json.compare(at, 4, "null") == 0) return NAN;
  try {
    return std::stod(json.substr(at));
  } catch (...) {
    return NAN;
  }
}

bool peer_available(std::string& why) {
  if (access("/usr/bin/liggghts", X_OK) != 0) return why = "/usr/bin/liggghts is not installed", false;
  if (run_shell("command -v mpirun").rc != 0) return why = "mpirun is not on PATH", false;
  if (run_shell("/usr/bin/python3 -c 'import numpy, matplotlib'").rc != 0)
    return why = "/usr/bin/python3 lacks numpy or matplotlib", false;
  return true;
}

// Shared between the tests (each runs in its own process): the cache is written atomically.
std::string cache_dir() { return (fs::temp_directory_path() / "tapdem_liggghts_compare_cache").string(); }

std::string compare(const TempDir& dir, const std::string& args) {
  return "'" + std::string(TAPDEM_SOURCE_DIR) + "/tools/liggghts-compare' '" + std::string(TAPDEM_SOURCE_DIR) +
         "/scenes/ci.toml' --tapdem '" + TAPDEM_BINARY + "' --cache '" + cache_dir() + "' --out '" + dir.str() +
         "' --json " + args + " 2>/dev/null";
}

// A call with one bad option (and nothing else that could fail) into an empty work directory.
tapdem::testing::CommandResult refused(const TempDir& dir, const std::string& option) {
  return run_shell("'" + std::string(TAPDEM_SOURCE_DIR) + "/tools/liggghts-compare' '" + std::string(TAPDEM_SOURCE_DIR) +
                   "/scenes/ci.toml' --tapdem '" + TAPDEM_BINARY + "' --out '" + dir.str() + "' " + option + " 2>&1");
}

// One rank: two ranks on a 300-grain pile spend most of their time communicating.
TEST(LiggghtsCompare, PourAndSettledPileSideBySide) {
  std::string why;
  if (!peer_available(why)) GTEST_SKIP() << why;
  TempDir dir("tapdem_lcmp");
  const auto r = run_shell(compare(dir, "--grains 300 --steps 200 --np 1"));
  ASSERT_EQ(r.rc, 0) << r.out;
  const std::string& j = r.out;
  const double t = number_after(j, {"steady", "tapdem", "particle_steps_per_s"});
  const double l = number_after(j, {"steady", "liggghts", "particle_steps_per_s"});
  const double ratio = number_after(j, {"steady", "ratio_tapdem_over_liggghts"});
  std::printf("settled pile: tapdem %.3g, LIGGGHTS %.3g particle-steps/s, ratio %.3g\n", t, l, ratio);
  EXPECT_GT(t, 0);
  EXPECT_GT(l, 0);
  EXPECT_NEAR(ratio, t / l, 1e-9 * ratio);
  EXPECT_EQ(number_after(j, {"skin", "tapdem"}), number_after(j, {"skin", "liggghts"}));
  EXPECT_EQ(number_after(j, {"n_particles"}), 300);
  const double pt = number_after(j, {"phi_after_pour", "tapdem"}), pl = number_after(j, {"phi_after_pour", "liggghts"});
  std::printf("bulk phi after the pour: tapdem %.4f, LIGGGHTS %.4f (expected within 0.03 of each other)\n", pt, pl);
  EXPECT_GE(pt, 0.5);
  EXPECT_LE(pt, 0.7);
  EXPECT_GE(pl, 0.5);
  EXPECT_LE(pl, 0.7);
  EXPECT_LT(std::fabs(pt - pl), 0.03);
  for (const char* f : {"in.pour", "in.bench", "silo.stl", "log.bench", "tapdem-pile.data", "liggghts-pour.dump"})
    EXPECT_TRUE(fs::exists(dir.path / f)) << f;
}

TEST(LiggghtsCompare, TapKineticEnergyTracesAndSpeeds) {
  std::string why;
  if (!peer_available(why)) GTEST_SKIP() << why;
  TempDir dir("tapdem_lcmp");
  const auto r = run_shell(compare(dir, "--grains 300 --steps 100 --tap --amplitude 0.0005 --np 1 --no-pour"));
  ASSERT_EQ(r.rc, 0) << r.out;
  const std::string& j = r.out;
  const double ratio = number_after(j, {"tap", "ratio_tapdem_over_liggghts"});
  const double diff = number_after(j, {"tap", "ke", "max_abs_diff_over_peak"});
  const double pt = number_after(j, {"tap", "phi_after_tap", "tapdem"}), pl = number_after(j, {"tap", "phi_after_tap", "liggghts"});
  std::printf("tap: speed ratio %.3g, max |dKE| / peak in flight %.3g, phi tapdem %.4f LIGGGHTS %.4f\n", ratio, diff, pt,
              pl);
  EXPECT_GT(ratio, 0);
  EXPECT_GT(number_after(j, {"tap", "liggghts", "steps"}), 0);
  EXPECT_GT(number_after(j, {"tap", "liggghts", "settle_time_s"}), M_PI / 133.68479376977842);
  // Same pile, same launch: the traces must at least be of one order (docs/liggghts.md gives the
  // measured difference and its cause).
  EXPECT_GE(diff, 0);
  EXPECT_LT(diff, 1.0);
  EXPECT_GE(pt, 0.5);
  EXPECT_LE(pt, 0.7);
  EXPECT_GE(pl, 0.5);
  EXPECT_LE(pl, 0.7);
  EXPECT_TRUE(fs::exists(dir.path / "ke_tap.png"));
}

// The peer at a skin of its own (its usual 0.5 mm, say): the input and the JSON carry it, tapdem
// keeps its own, and a skin that is not a length fails before anything runs. The work directory
// holds an earlier run's tap dump, which a run without --tap must not report as its own.
TEST(LiggghtsCompare, PeerSkinOfItsOwn) {
  std::string why;
  if (!peer_available(why)) GTEST_SKIP() << why;
  TempDir dir("tapdem_lcmp");
  std::ofstream(dir.path / "tapdem-tap.dump") << "ITEM: TIMESTEP\n0\n";
  const auto r = run_shell(compare(dir, "--grains 300 --steps 50 --np 1 --no-pour --liggghts-skin 0.0005"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_EQ(number_after(r.out, {"skin", "liggghts"}), 0.0005);
  const double own = number_after(r.out, {"skin", "tapdem"});
  EXPECT_GT(own, 0);
  EXPECT_LT(own, 0.0005);
  EXPECT_GT(number_after(r.out, {"steady", "liggghts", "particle_steps_per_s"}), 0);
  EXPECT_EQ(r.out.find("\"tapdem_tap\""), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("\"liggghts_pour\""), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("\"tapdem_pour\""), std::string::npos) << r.out;
  std::ifstream in(dir.path / "in.bench");
  const std::string input((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(input.find("neighbor 0.0005 bin"), std::string::npos);
  for (const char* bad : {"0", "-1e-4", "nan"}) {
    TempDir none("tapdem_lcmp_bad");
    const auto e = refused(none, std::string("--liggghts-skin=") + bad);
    EXPECT_EQ(e.rc, 2) << bad << ": " << e.out;
    EXPECT_NE(e.out.find("--liggghts-skin"), std::string::npos) << e.out;
    EXPECT_NE(e.out.find("must be a finite length > 0"), std::string::npos) << e.out;
    EXPECT_FALSE(fs::exists(none.path / "in.bench"));
  }
}

// Timings repeated in interleaved rounds: one entry a round, alternating which code goes first,
// and the median of their ratios; a count below one fails before anything runs.
TEST(LiggghtsCompare, RoundsInterleaveTheSettledTimings) {
  std::string why;
  if (!peer_available(why)) GTEST_SKIP() << why;
  TempDir dir("tapdem_lcmp");
  const auto r = run_shell(compare(dir, "--grains 300 --steps 50 --np 1 --no-pour --rounds 3"));
  ASSERT_EQ(r.rc, 0) << r.out;
  const std::string& j = r.out;
  const std::size_t at = j.find("\"rounds\":"), end = j.find(']', at);
  ASSERT_NE(at, std::string::npos) << j;
  const std::string list = j.substr(at, end - at);
  std::vector<double> ratios;
  std::vector<std::string> first;
  for (std::size_t p = list.find('{'); p != std::string::npos; p = list.find('{', p + 1)) {
    const std::string entry = list.substr(p, list.find('}', p) - p);
    const double t = number_after(entry, {"tapdem"}), l = number_after(entry, {"liggghts"});
    ratios.push_back(number_after(entry, {"ratio"}));
    EXPECT_GT(t, 0) << entry;
    EXPECT_GT(l, 0) << entry;
    EXPECT_NEAR(ratios.back(), t / l, 1e-9 * ratios.back()) << entry;
    const std::size_t q = entry.find("\"first\": \"") + 10;
    first.push_back(entry.substr(q, entry.find('"', q) - q));
  }
  ASSERT_EQ(ratios.size(), 3u) << list;
  EXPECT_EQ(first, (std::vector<std::string>{"tapdem", "liggghts", "tapdem"}));
  // The first round is the run's own steady timing.
  EXPECT_EQ(ratios[0], number_after(j, {"steady", "ratio_tapdem_over_liggghts"}));
  std::vector<double> sorted = ratios;
  std::sort(sorted.begin(), sorted.end());
  EXPECT_DOUBLE_EQ(number_after(j, {"steady", "ratio_median"}), sorted[1]);
  std::printf("3 rounds: ratios %.3g, %.3g, %.3g, median %.3g\n", ratios[0], ratios[1], ratios[2], sorted[1]);
  for (const char* bad : {"0", "-2"}) {
    TempDir none("tapdem_lcmp_bad");
    const auto e = refused(none, std::string("--rounds=") + bad);
    EXPECT_EQ(e.rc, 2) << bad << ": " << e.out;
    EXPECT_NE(e.out.find("--rounds = " + std::string(bad) + ": must be >= 1"), std::string::npos) << e.out;
    EXPECT_FALSE(fs::exists(none.path / "in.bench"));
  }
}

// --pile reaches tapdem: the pile that tapdem's own cache holds, given as another build's, is
// re-settled and reported as the source (tapdem_pile_from); a --pile that is no file, or one
// without --no-pour (whose pour comparison would set another build's pour against LIGGGHTS's), is
// refused with exit 2 before anything runs.
TEST(LiggghtsCompare, PileIsPassedToTapdem) {
  std::string why;
  if (!peer_available(why)) GTEST_SKIP() << why;
  TempDir dir("tapdem_lcmp");
  const auto b = run_shell("'" + std::string(TAPDEM_BINARY) + "' bench '" + std::string(TAPDEM_SOURCE_DIR) +
                           "/scenes/ci.toml' --grains 300 --steps 10 --set engine.liggghts_tangential=true --json "
                           "--cache '" + cache_dir() + "' 2>/dev/null");
  ASSERT_EQ(b.rc, 0) << b.out;
  const auto at = b.out.find("\"cache_file\": \"");
  ASSERT_NE(at, std::string::npos) << b.out;
  const std::string file = b.out.substr(at + 15, b.out.find('"', at + 15) - at - 15);
  const auto r = run_shell(compare(dir, "--grains 300 --steps 50 --np 1 --no-pour --pile '" + file + "'"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("\"tapdem_pile_from\": {\"file\": \"" + file + "\""), std::string::npos) << r.out;
  EXPECT_GT(number_after(r.out, {"steady", "ratio_tapdem_over_liggghts"}), 0);
  TempDir none("tapdem_lcmp_bad");
  struct Case {
    std::string args, expect;
  };
  for (const Case& c : std::vector<Case>{
           {"--no-pour --pile '" + none.str() + "/no-pile.h5'",
            "--pile = " + none.str() + "/no-pile.h5: no such regular file"},
           {"--pile '" + file + "'", "--pile = " + file + ": needs --no-pour"}}) {
    const auto e = refused(none, c.args);
    EXPECT_EQ(e.rc, 2) << c.args << ": " << e.out;
    EXPECT_NE(e.out.find(c.expect), std::string::npos) << e.out;
    EXPECT_FALSE(fs::exists(none.path / "in.bench"));
  }
}

}  // namespace
