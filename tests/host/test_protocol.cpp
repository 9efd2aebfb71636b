// Tap schedules against the paper's protocols (continuous rates Gamma_dot_1..3, the stepwise
// protocol and its reverse) and the step-count rules of docs/scenes.md.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "host/protocol.hpp"
#include "host/scene.hpp"

namespace tapdem {
namespace {

const std::string kScenes = std::string(TAPDEM_SOURCE_DIR) + "/scenes/";
constexpr double kOmega2g = 1821.776155;  // omega^2/g for omega = 2 pi / 0.047 (physics-reference)

const std::string kBase =
    "[container]\ndiameter = 0.01\nheight = 0.05\n[grains]\ncount = 100\ndiameters = [0.001]\n"
    "[tap]\nperiod = 0.047\n";

Scene with_legs(const std::string& legs) { return parse_scene(kBase + legs, "p.toml", {}); }

std::vector<TapSpec> leg_taps(const std::vector<TapSpec>& all, int leg) {
  std::vector<TapSpec> out;
  for (const TapSpec& t : all)
    if (t.leg == leg) out.push_back(t);
  return out;
}

TEST(Protocol, ContinuousRatesMatchThePaper) {
  const Scene s = load_scene(kScenes + "paper.toml", {});
  const std::vector<TapSpec> all = build_schedule(s);
  const double rate1 = 0.00002 * kOmega2g;  // Gamma_dot_1 = 0.00002 m omega^2/g per tap
  std::printf("  Gamma_dot_1 = %.6f per tap (ref 0.036436)\n", rate1);
  EXPECT_NEAR(rate1, 0.036436, 5e-7);
  const struct {
    int leg;
    double rate;
    std::size_t taps;
  } expect[] = {{0, rate1, 200}, {1, rate1 / 4, 797}, {2, rate1 / 8, 1593}};
  for (const auto& e : expect) {
    const std::vector<TapSpec> t = leg_taps(all, e.leg);
    ASSERT_EQ(t.size(), e.taps) << "leg " << e.leg;
    EXPECT_NEAR(t.front().gamma, 7.2871, 1e-4);
    EXPECT_NEAR(t.front().amplitude, 0.004, 1e-15);
    EXPECT_NEAR(t.back().amplitude, 2e-5, 1e-15);  // the end, reached exactly
    double worst = 0;
    for (std::size_t i = 1; i < t.size(); ++i) {
      worst = std::max(worst, std::fabs((t[i - 1].gamma - t[i].gamma) - e.rate));
      EXPECT_EQ(t[i].step, static_cast<int>(i));
      EXPECT_FALSE(t[i].discard);
    }
    std::printf("  leg %d: %zu taps, Gamma %.5f -> %.5f, worst |dGamma - %.6f| = %.2e\n", e.leg,
                t.size(), t.front().gamma, t.back().gamma, e.rate, worst);
    EXPECT_LT(worst, 1e-9);
  }
}

TEST(Protocol, StepwiseMatchesThePaperAndItsReverseMirrorsIt) {
  const Scene s = load_scene(kScenes + "paper.toml", {});
  const std::vector<TapSpec> t = leg_taps(build_schedule(s), 3);
  const double a_end = 0.37 / kOmega2g;  // Gamma = 0.37 <-> A = 2.030985e-4 m
  EXPECT_NEAR(a_end, 2.030985e-4, 1e-9);
  ASSERT_EQ(t.size() % 500, 0u);
  const std::size_t steps = t.size() / 500;
  ASSERT_EQ(steps % 2, 0u);
  const std::size_t down = steps / 2;
  // 0.004 - 7 x 4e-5 = 0.00372, then 175 steps of 2e-5 to 2.2e-4 (the next, 2.0e-4, is below the end).
  EXPECT_EQ(down, 183u);
  std::vector<double> a(steps);
  for (std::size_t j = 0; j < steps; ++j) {
    for (int k = 0; k < 500; ++k) {
      const TapSpec& x = t[j * 500 + static_cast<std::size_t>(k)];
      ASSERT_EQ(x.step, static_cast<int>(j));
      ASSERT_EQ(x.tap_in_step, k);
      ASSERT_EQ(x.discard, k < 250) << "step " << j << " tap " << k;
      ASSERT_EQ(x.reverse, j >= down);
      ASSERT_EQ(x.amplitude, t[j * 500].amplitude);
    }
    a[j] = t[j * 500].amplitude;
  }
  EXPECT_EQ(a[0], 0.004);
  for (std::size_t j = 1; j <= 7; ++j) EXPECT_NEAR(a[j - 1] - a[j], 4e-5, 1e-15) << j;
  for (std::size_t j = 8; j < down; ++j) EXPECT_NEAR(a[j - 1] - a[j], 2e-5, 1e-15) << j;
  EXPECT_NEAR(a[7], 0.00372, 1e-15);
  EXPECT_NEAR(a[down - 1], 2.2e-4, 1e-15);
  EXPECT_GE(a[down - 1], a_end);
  EXPECT_LT(a[down - 1] - 2e-5, a_end);  // one more step would fall below Gamma = 0.37
  std::printf("  stepwise: %zu steps down, Gamma %.5f -> %.5f, then back up to %.5f\n", down,
              a[0] * kOmega2g, a[down - 1] * kOmega2g, a[steps - 1] * kOmega2g);
  EXPECT_NEAR(a[0] * kOmega2g, 7.2871, 1e-4);
  EXPECT_NEAR(a[1] * kOmega2g - a[2] * kOmega2g, 0.072871, 1e-6);
  EXPECT_NEAR(a[20] * kOmega2g - a[21] * kOmega2g, 0.036436, 1e-6);
  for (std::size_t j = 0; j < down; ++j) EXPECT_EQ(a[down + j], a[down - 1 - j]) << j;
  // The schedule's counts agree with the analytic ones used by validation and cost.
  const LegSummary m = summarize_leg(s, 3);
  EXPECT_EQ(m.taps, static_cast<std::int64_t>(t.size()));
  EXPECT_EQ(m.steps, static_cast<std::int64_t>(steps));
  EXPECT_EQ(total_taps(s), static_cast<double>(build_schedule(s).size()));
  EXPECT_EQ(total_taps(s), 200 + 797 + 1593 + 183000);
}

TEST(Protocol, AmplitudesComeFromIntegerCountsNotRepeatedSubtraction) {
  // (0.003 - 0.001) / 1e-4 = 19.999999999999996 in doubles: the end still counts as reached.
  const Scene s = with_legs(
      "[[protocol.leg]]\nkind = \"continuous\"\namplitude_start = 0.003\namplitude_end = 0.001\n"
      "delta_amplitude = 1e-4\n");
  const std::vector<TapSpec> t = build_schedule(s);
  ASSERT_EQ(t.size(), 21u);
  double repeated = 0.003;
  for (std::size_t i = 0; i < t.size(); ++i) {
    EXPECT_EQ(t[i].amplitude, 0.003 - static_cast<double>(i) * 1e-4);
    if (i > 0) repeated -= 1e-4;
  }
  std::printf("  last: %.17g (repeated subtraction: %.17g)\n", t.back().amplitude, repeated);
  EXPECT_NEAR(t.back().amplitude, 0.001, 1e-18);
}

TEST(Protocol, FixedIncreasingAndGammaGivenLegs) {
  const Scene s = with_legs(
      "[[protocol.leg]]\nkind = \"fixed\"\ntaps = 5\ngamma = 2.0\ndiscard = 2\n"
      "[[protocol.leg]]\nkind = \"continuous\"\ngamma_start = 1.0\ngamma_end = 2.0\ndelta_gamma = 0.25\n");
  const std::vector<TapSpec> t = build_schedule(s);
  ASSERT_EQ(t.size(), 10u);
  for (int i = 0; i < 5; ++i) {
    EXPECT_EQ(t[i].leg, 0);
    EXPECT_EQ(t[i].step, 0);
    EXPECT_EQ(t[i].tap_in_step, i);
    EXPECT_EQ(t[i].discard, i < 2);
    EXPECT_NEAR(t[i].gamma, 2.0, 1e-12);
    EXPECT_NEAR(t[i].amplitude, 2.0 * 9.81 / (s.omega * s.omega), 1e-15);
  }
  for (int i = 0; i < 5; ++i) {
    EXPECT_EQ(t[5 + i].leg, 1);
    EXPECT_NEAR(t[5 + i].gamma, 1.0 + 0.25 * i, 1e-12);  // increasing, both ends included
  }
}

TEST(Protocol, CoarseStepsThatOvershootTheEndStopAtIt) {
  const Scene s = with_legs(
      "[[protocol.leg]]\nkind = \"stepwise\"\namplitude_start = 0.001\namplitude_end = 0.0008\n"
      "delta_amplitude = 1e-4\ndelta_steps = 5\ndelta_amplitude_2 = 5e-5\ntaps_per_step = 1\n");
  const std::vector<TapSpec> t = build_schedule(s);
  ASSERT_EQ(t.size(), 3u);
  EXPECT_NEAR(t[2].amplitude, 0.0008, 1e-18);
  // With the switch inside the range, the fine steps take over after delta_steps decrements.
  const Scene f = with_legs(
      "[[protocol.leg]]\nkind = \"stepwise\"\namplitude_start = 0.001\namplitude_end = 0.0006\n"
      "delta_amplitude = 1e-4\ndelta_steps = 2\ndelta_amplitude_2 = 5e-5\ntaps_per_step = 1\n"
      "reverse = true\n");
  const std::vector<TapSpec> u = build_schedule(f);
  const double want[] = {0.001, 0.0009, 0.0008, 0.00075, 0.0007, 0.00065, 0.0006};
  ASSERT_EQ(u.size(), 14u);
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(u[i].amplitude, want[i], 1e-18) << i;
    EXPECT_EQ(u[13 - i].amplitude, u[i].amplitude) << i;
    EXPECT_TRUE(u[13 - i].reverse);
  }
}

TEST(Protocol, CostEstimateFollowsTheDocumentedRule) {
  const Scene s = with_legs("[[protocol.leg]]\nkind = \"fixed\"\ntaps = 4\namplitude = 0.001\n");
  const double dt = 1e-6;
  const CostEstimate c = estimate_cost(s, dt);
  const double tap = kPi / s.omega + 2 * 0.001 * s.omega / 9.81 + kSettleAllowance;
  const double pour = std::sqrt(2 * pour_z_top(s) / 9.81) + kSettleAllowance;
  EXPECT_NEAR(c.tap_time, 4 * tap, 1e-12);
  EXPECT_NEAR(c.pour_time, pour, 1e-12);
  EXPECT_NEAR(c.particle_steps, 100 * (4 * tap + pour) / dt, 1e-3);
  // Capped by the settle limits.
  const Scene capped = parse_scene(kBase + "[settle]\nmax_time = 0.03\n[pour.settle]\nmax_time = 0.01\n"
                                           "[[protocol.leg]]\nkind = \"fixed\"\ntaps = 4\namplitude = 0.001\n",
                                   "c.toml", {});
  EXPECT_NEAR(estimate_cost(capped, dt).tap_time, 4 * 0.03, 1e-12);
  EXPECT_NEAR(estimate_cost(capped, dt).pour_time, 0.01, 1e-12);
}

}  // namespace
}  // namespace tapdem
