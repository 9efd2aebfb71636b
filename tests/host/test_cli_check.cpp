// `tapdem check` end to end: the paper scene validates and prints its schedule and cost, a bad
// scene exits 2 naming the key, and check writes nothing anywhere.
#include <gtest/gtest.h>

#include "test_support.hpp"
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>

#include "host/scene.hpp"

namespace tapdem {
namespace {

namespace fs = std::filesystem;

using Result = tapdem::testing::CommandResult;
inline Result run(const std::string& args, const fs::path& cwd = fs::temp_directory_path()) {
  return tapdem::testing::run_tapdem(args, cwd);
}

std::set<std::string> listing(const fs::path& dir) {
  std::set<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    out.insert(e.path().string() + " " + std::to_string(e.is_regular_file() ? e.file_size() : 0));
  return out;
}

struct TempDir : tapdem::testing::TempDir {
  TempDir() : tapdem::testing::TempDir("tapdem_check") {}
  const fs::path& path() const { return tapdem::testing::TempDir::path; }
};

const std::string kPaper = std::string(TAPDEM_SOURCE_DIR) + "/scenes/paper.toml";

TEST(CliCheck, PaperScenePrintsGrainsScheduleAndCost) {
  const Result r = run("check '" + kPaper + "'");
  std::printf("%s\n", r.out.substr(r.out.find("# ---- derived")).c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  for (const char* want :
       {"count = 60000", "# grains: 60000", "d = 0.001 m: 30000 grains", "d = 0.00102 m: 30000 grains",
        "m g d = 1.33666e-08 J", "Rayleigh time", "time step: dt = ", "expected pile height at phi = 0.6: 0.119",
        "leg 0 \"gamma_dot_1\" continuous (fresh pile): 200 taps", "dGamma 0.0364355 per tap",
        "leg 1 \"gamma_dot_2\" continuous (fresh pile): 797 taps", "dGamma 0.00910888 per tap",
        "leg 2 \"gamma_dot_3\" continuous (fresh pile): 1593 taps", "dGamma 0.00455444 per tap",
        "leg 3 \"stepwise\" stepwise (fresh pile): 183000 taps, 366 steps, Gamma 7.2871 -> 0.400791 -> 7.2871",
        "500 taps per step (first 250 discarded)", "total taps: 185590 per realization x 16 realizations = 2969440",
        "estimated cost: ", "particle-steps"})
    EXPECT_NE(r.out.find(want), std::string::npos) << "missing: " << want;
  // The whole output is TOML (derived lines are comments) and reads back to the scene itself.
  EXPECT_TRUE(parse_scene(r.out, "stdout", {}) == load_scene(kPaper, {}));
}

TEST(CliCheck, OverridesAreAppliedAndRecorded) {
  const Result r = run("check '" + kPaper + "' --set grains.count=1000 --set 'scene.name=\"small\"'");
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("count = 1000\n"), std::string::npos);
  EXPECT_NE(r.out.find("name = \"small\""), std::string::npos);
  EXPECT_NE(r.out.find("overrides = [\"grains.count=1000\", \"scene.name=\\\"small\\\"\"]"), std::string::npos)
      << r.out.substr(0, 600);
  const Result bad = run("check '" + kPaper + "' --set grains.count=0");
  EXPECT_EQ(bad.rc, 2) << bad.out;
  EXPECT_NE(bad.out.find("--set grains.count=0: grains.count = 0: must be an integer"), std::string::npos) << bad.out;
}

TEST(CliCheck, BadSceneExitsTwoNamingTheKeyAndNothingIsWritten) {
  TempDir dir;
  const fs::path scene = dir.path() / "bad.toml";
  std::ifstream in(kPaper);
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  text.replace(text.find("restitution = 0.5"), 17, "restitution = 1.5");  // container.wall
  std::ofstream(scene) << text;
  const fs::path work = dir.path() / "cwd";
  fs::create_directory(work);
  const auto before = listing(dir.path());
  const auto src_before = listing(std::string(TAPDEM_SOURCE_DIR) + "/scenes");

  const Result r = run("check bad.toml", dir.path());
  std::printf("  %s", r.out.c_str());
  EXPECT_EQ(r.rc, 2);
  EXPECT_NE(r.out.find("bad.toml:22: container.wall.restitution = 1.5: must be in (0, 1]"), std::string::npos) << r.out;

  const Result ok = run("check '" + kPaper + "'", work);
  EXPECT_EQ(ok.rc, 0);
  const Result missing = run("check nowhere.toml", work);
  EXPECT_EQ(missing.rc, 2);
  EXPECT_NE(missing.out.find("nowhere.toml"), std::string::npos) << missing.out;
  EXPECT_EQ(listing(dir.path()), before);
  EXPECT_EQ(listing(std::string(TAPDEM_SOURCE_DIR) + "/scenes"), src_before);
}

// The force-loop switch: an unknown instruction set exits 2 naming the option, the value and what
// this build and CPU have; a known one runs (on either side of the subcommand, or from TAPDEM_ISA).
TEST(CliCheck, ForceInstructionSetIsValidated) {
  TempDir dir;
  const Result bad = run("--isa sse9 check '" + kPaper + "'", dir.path());
  EXPECT_EQ(bad.rc, 2);
  EXPECT_NE(bad.out.find("--isa (or TAPDEM_ISA) = sse9: must be auto or an instruction set this build and CPU have (base"),
            std::string::npos) << bad.out;
  EXPECT_EQ(run("check '" + kPaper + "' --isa base", dir.path()).rc, 0);
  EXPECT_EQ(run("check '" + kPaper + "' --isa auto", dir.path()).rc, 0);
}

}  // namespace
}  // namespace tapdem
