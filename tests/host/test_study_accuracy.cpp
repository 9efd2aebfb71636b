// `tapdem study accuracy --quick` end to end on a tiny pile: every line is a JSON object with the
// cost and observables tools/accuracy-study reads, and halving dt shrinks the restitution error.
#include <gtest/gtest.h>

#include <cctype>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "test_json.hpp"
#include "test_support.hpp"

namespace tapdem {
namespace {

using testing::Json;
using testing::JsonParser;

const std::string kScene = std::string(TAPDEM_SOURCE_DIR) + "/scenes/accuracy.toml";

// The quick mode shrunk further (150 grains in a 7 mm silo, taps cut at 0.08 s, after the crash) so
// the test runs in seconds; the two settings differ only in dt, 0.05 and 0.025 of the Rayleigh time.
TEST(StudyAccuracy, QuickLinesParseAndHalvingDtReducesRestitutionError) {
  // Progress goes to stderr, kept apart so that stdout holds only the JSON lines.
  tapdem::testing::TempDir dir("tapdem_study_accuracy");
  const std::string err = (dir.path / "stderr.txt").string();
  const auto r = tapdem::testing::run_shell(
      "cd '" + dir.str() + "' && { '" + std::string(TAPDEM_BINARY) + "' study accuracy '" + kScene +
      "' --quick --set grains.count=150 --set container.diameter=0.007 --set settle.max_time=0.08 "
      "--set pour.settle.threshold=1e-3 --set pour.settle.max_time=0.08 --setting 0.05:0.25 --setting 0.025 "
      "2>'" + err + "'; }");
  const auto progress = tapdem::testing::run_shell("cat '" + err + "'");
  std::printf("%s", progress.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out << progress.out;
  std::vector<Json> lines;
  std::istringstream in(r.out);
  for (std::string line; std::getline(in, line);) {
    if (line.empty()) continue;
    SCOPED_TRACE(line.substr(0, 200));
    ASSERT_NO_THROW(lines.push_back(JsonParser(line).document()));
  }
  ASSERT_EQ(lines.size(), 2u) << r.out;
  EXPECT_EQ(lines[0]["setting"].str(), "0.05:0.25");
  EXPECT_EQ(lines[1]["setting"].str(), "0.025:0.05");
  for (const Json& j : lines) {
    EXPECT_EQ(j["study"].str(), "accuracy");
    EXPECT_EQ(j["grains"].number(), 150);
    EXPECT_GT(j["wall_s"].number(), 0);
    EXPECT_GT(j["particle_steps"].number(), 0);
    EXPECT_GT(j["particle_steps_per_s"].number(), 0);
    EXPECT_FALSE(j["failed"].boolean());
    EXPECT_EQ(j["impacts"].array().size(), 8u);
    EXPECT_EQ(j["ke_trace_t"].array().size(), j["ke_trace_mgd"].array().size());
    EXPECT_GT(j["ke_trace_t"].array().size(), 10u);
    ASSERT_EQ(j["taps"].array().size(), 1u);  // --quick: one tap
    const Json& tap = j["taps"].array()[0];
    EXPECT_EQ(tap["e_eff_mgd"].array().size(), 3u);
    EXPECT_EQ(tap["phi_layers"].array().size(), 3u);
    ASSERT_TRUE(tap["phi"].is_number());
    EXPECT_GT(tap["phi"].number(), 0.4);
    EXPECT_LT(tap["phi"].number(), 0.75);
  }
  EXPECT_NEAR(lines[0]["dt_fraction"].number(), 0.05, 1e-9);
  EXPECT_NEAR(lines[1]["dt_fraction"].number(), 0.025, 1e-9);

  // The half-step damping velocity makes the restitution low by ~k beta^2 dt / t_c (first order,
  // docs/physics.md). Where the step grid's phase against the contact adds an oscillating O(dt)
  // part of the same size (e >= 0.5: -0.65 % at both 0.1 and 0.05 T_R grain-grain), one halving
  // need not help, so the check is on e = 0.1, where the first-order term dominates (ratios
  // measured 0.36 wall, 0.41 grain-grain): halving dt must take at least a quarter off the error.
  const double tol_ratio = 0.75;
  for (std::size_t c = 0; c < lines[0]["impacts"].array().size(); ++c) {
    const Json& a = lines[0]["impacts"].array()[c];
    const Json& b = lines[1]["impacts"].array()[c];
    ASSERT_EQ(a["case"].str(), b["case"].str());
    if (!a["expected_normal"].is_number()) continue;
    const double e = a["expected_normal"].number();
    const double err_dt = std::fabs(a["restitution_normal"].number() / e - 1);
    const double err_half = std::fabs(b["restitution_normal"].number() / e - 1);
    const bool checked = e < 0.2;
    std::printf("[study accuracy] %s: restitution error %.4g at dt = 0.05 T_R, %.4g at 0.025 T_R, ratio %.3f ",
                a["case"].str().c_str(), err_dt, err_half, err_half / err_dt);
    if (checked) std::printf("(tolerance: ratio <= %.2f)\n", tol_ratio);
    else std::printf("(printed only)\n");
    if (checked) EXPECT_LE(err_half, tol_ratio * err_dt) << a["case"].str();
  }
}

TEST(StudyAccuracy, BadSettingNamesTheOptionAndRule) {
  const auto r = tapdem::testing::run_tapdem("study accuracy '" + kScene + "' --quick --setting 0.1:3");
  EXPECT_EQ(r.rc, 2) << r.out;
  EXPECT_NE(r.out.find("--setting = 0.1:3: must be DT[:SKIN]"), std::string::npos) << r.out;
}

}  // namespace
}  // namespace tapdem
