// Tests of the energy-trace helpers and the E_eff peak rules on synthetic traces whose peaks,
// prominences and derivatives are known exactly.
#include "analysis/energy_trace.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

namespace ta = tapdem::analysis;

namespace {

// Every numeric check prints what it measured and the tolerance it allowed.
void expect_close(const char* what, double measured, double expected, double tol) {
  std::printf("  %-44s measured %.9g expected %.9g tol %.3g\n", what, measured, expected, tol);
  EXPECT_NEAR(measured, expected, tol) << what;
}

double gauss(double t, double t0, double h, double w) {
  return h * std::exp(-0.5 * (t - t0) * (t - t0) / (w * w));
}

std::vector<double> uniform_grid(double t_end, double dt) {
  std::vector<double> t;
  for (int i = 0; i * dt <= t_end + 1e-12; ++i) t.push_back(i * dt);
  return t;
}

// A tap as the paper describes it: the initial kick (3.65 m g d, Gamma ~ 3.65), an inter-layer
// transfer bump, free flight down to ~0, and the last crash peak (2.0 m g d at t = 40 ms).
constexpr double kKick = 3.65, kTransfer = 1.0, kCrash = 2.0, kCrashTime = 0.040;
double tap_trace(double t) {
  return gauss(t, 0.005, kKick, 0.002) + gauss(t, 0.013, kTransfer, 0.0012) +
         gauss(t, kCrashTime, kCrash, 0.001);
}

std::vector<double> sample(const std::vector<double>& t, double (*f)(double)) {
  std::vector<double> y;
  for (double ti : t) y.push_back(f(ti));
  return y;
}

}  // namespace

TEST(EffectiveEnergy, LastCrashPeakAfterFreeFlight) {
  const auto t = uniform_grid(0.1, 1e-4);
  const auto ke = sample(t, tap_trace);
  const auto e = ta::effective_energy(t, ke);
  ASSERT_TRUE(e.found);
  EXPECT_TRUE(e.settled);
  EXPECT_EQ(e.n_peaks, 3);
  expect_close("E_eff (m g d)", e.value_mgd, kCrash, 1e-6);
  expect_close("time of E_eff (s)", e.time, kCrashTime, 0.5e-4);
  expect_close("first peak (m g d)", ta::first_peak(t, ke), kKick, 1e-6);
  EXPECT_GT(e.settle_time, kCrashTime);
}

TEST(EffectiveEnergy, NoiseBelowFloorCreatesNoPeaks) {
  const ta::PeakOptions opts;
  const auto t = uniform_grid(0.1, 1e-4);
  std::mt19937_64 gen(7);
  std::uniform_real_distribution<double> below(-0.99 * opts.noise_floor_mgd, 0.99 * opts.noise_floor_mgd);
  auto ke = sample(t, tap_trace);
  std::vector<double> pure(t.size());
  for (std::size_t i = 0; i < t.size(); ++i) {
    ke[i] += below(gen);
    pure[i] = 0.01 + below(gen);   // a flat tail above the floor: only the prominence rule acts
  }
  const auto e = ta::effective_energy(t, ke, opts);
  std::printf("  noisy tap: %d peaks (expected 3)\n", e.n_peaks);
  EXPECT_EQ(e.n_peaks, 3);
  expect_close("E_eff with noise (m g d)", e.value_mgd, kCrash, opts.noise_floor_mgd);
  const auto none = ta::find_peaks(t, pure, opts);
  std::printf("  jitter below floor on a flat tail: %zu peaks (expected 0)\n", none.size());
  EXPECT_TRUE(none.empty());

  // Control: jitter five times the floor on the same flat tail does make peaks, so the check
  // above is not vacuous.
  std::uniform_real_distribution<double> above(0, 5 * opts.noise_floor_mgd);
  std::vector<double> loud(t.size());
  for (auto& v : loud) v = above(gen);
  const auto some = ta::find_peaks(t, loud, opts);
  std::printf("  jitter 5x floor: %zu peaks (expected > 0)\n", some.size());
  EXPECT_FALSE(some.empty());
}

TEST(EffectiveEnergy, PlateauTopIsOnePeakAtItsMiddle) {
  const auto t = uniform_grid(0.05, 1e-4);
  std::vector<double> y;
  for (double ti : t) y.push_back(std::min(gauss(ti, 0.02, 3.0, 0.004), 1.5));   // clipped hump
  const auto peaks = ta::find_peaks(t, y);
  ASSERT_EQ(peaks.size(), 1u);
  std::size_t first = 0, last = 0;
  for (std::size_t i = 0; i < y.size(); ++i)
    if (y[i] == 1.5) { if (!first) first = i; last = i; }
  expect_close("plateau peak value", peaks[0].value, 1.5, 0);
  expect_close("plateau peak index", double(peaks[0].index), double(first + (last - first) / 2), 0);
  expect_close("plateau prominence", peaks[0].prominence, 1.5 - std::max(y.front(), y.back()), 1e-12);

  // A plateau on a rising staircase is a step, not a peak.
  const std::vector<double> ts{0, 1, 2, 3, 4, 5, 6};
  const std::vector<double> stair{0, 1, 1, 1, 2, 3, 0};
  const auto sp = ta::find_peaks(ts, stair);
  ASSERT_EQ(sp.size(), 1u);
  expect_close("staircase peak index", double(sp[0].index), 5, 0);
}

TEST(EffectiveEnergy, MonotoneDecayHasNoPeakAndGivesNaN) {
  const auto t = uniform_grid(0.05, 1e-4);
  std::vector<double> y;
  for (double ti : t) y.push_back(3.0 * std::exp(-ti / 0.005));
  const auto e = ta::effective_energy(t, y);
  std::printf("  monotone decay: found=%d n_peaks=%d value=%g (expected 0, 0, nan)\n", e.found,
              e.n_peaks, e.value_mgd);
  EXPECT_FALSE(e.found);
  EXPECT_EQ(e.n_peaks, 0);
  EXPECT_TRUE(std::isnan(e.value_mgd));
  EXPECT_EQ(e.index, -1);
  EXPECT_TRUE(e.settled);
  EXPECT_TRUE(std::isnan(ta::first_peak(t, y)));
}

TEST(EffectiveEnergy, SingleHumpIsItsOwnEffectiveEnergy) {
  // Low Gamma: the layer moves with the container, so kick and crash are one hump.
  const double h = 0.0375;   // (A w)^2 / (2 g d) at Gamma = 0.37
  const auto t = uniform_grid(0.05, 1e-4);
  std::vector<double> y;
  for (double ti : t) y.push_back(gauss(ti, 0.012, h, 0.004));
  const auto e = ta::effective_energy(t, y);
  ASSERT_TRUE(e.found);
  EXPECT_EQ(e.n_peaks, 1);
  expect_close("single-hump E_eff (m g d)", e.value_mgd, h, 1e-12);
  expect_close("single hump = first peak", ta::first_peak(t, y), e.value_mgd, 0);
}

TEST(EffectiveEnergy, LowProminenceShoulderIsIgnored) {
  // Piecewise linear: hump to 2.0, falls to 1.0, a ripple up to 1.05, then to 0. The ripple's
  // prominence is exactly 0.05 = 4.8 % of its value, below min_prominence_rel = 0.1.
  const std::vector<double> t{0, 1, 2, 3, 4, 5};
  const std::vector<double> y{0, 2.0, 1.0, 1.05, 0.5, 0};
  const auto peaks = ta::find_peaks(t, y);
  ASSERT_EQ(peaks.size(), 1u);
  expect_close("kept peak value", peaks[0].value, 2.0, 0);
  expect_close("kept peak prominence", peaks[0].prominence, 2.0, 1e-12);
  const auto e = ta::effective_energy(t, y);
  expect_close("E_eff ignores the shoulder", e.value_mgd, 2.0, 0);

  ta::PeakOptions loose;
  loose.min_prominence_rel = 0.01;
  const auto all = ta::find_peaks(t, y, loose);
  ASSERT_EQ(all.size(), 2u);
  expect_close("ripple prominence with a loose rule", all[1].prominence, 0.05, 1e-12);
}

TEST(EffectiveEnergy, TailRippleAfterSettlingIsIgnored) {
  const auto t = uniform_grid(0.1, 1e-4);
  auto ke = sample(t, tap_trace);
  // A deep, clean ripple of 0.02 m g d at 80 ms: prominent, but below 1 % of the 3.65 maximum.
  for (std::size_t i = 0; i < t.size(); ++i) ke[i] += gauss(t[i], 0.080, 0.02, 0.001);
  const auto e = ta::effective_energy(t, ke);
  EXPECT_EQ(e.n_peaks, 3);
  expect_close("E_eff with a tail ripple", e.value_mgd, kCrash, 1e-6);
  ta::PeakOptions no_settle;
  no_settle.settle_fraction = 0;
  const auto e2 = ta::effective_energy(t, ke, no_settle);
  expect_close("control: without the settle rule", e2.value_mgd, 0.02, 1e-6);
}

TEST(EffectiveEnergy, UnsettledTraceIsFlagged) {
  const auto t = uniform_grid(0.045, 1e-4);   // cut just after the crash, still high
  auto ke = sample(t, tap_trace);
  for (auto& v : ke) v += 0.5;
  const auto e = ta::effective_energy(t, ke);
  std::printf("  cut trace: settled=%d n_peaks=%d (expected 0, 3)\n", e.settled, e.n_peaks);
  EXPECT_FALSE(e.settled);
  EXPECT_TRUE(std::isnan(e.settle_time));
  EXPECT_EQ(e.n_peaks, 3);
  expect_close("E_eff of an unsettled trace", e.value_mgd, kCrash + 0.5, 1e-6);
}

TEST(EffectiveEnergy, NonUniformSamplingFindsTheSameCrash) {
  std::vector<double> t{0};
  std::mt19937_64 gen(3);
  std::uniform_real_distribution<double> step(0.3e-4, 1.7e-4);
  while (t.back() < 0.1) t.push_back(t.back() + step(gen));
  t.push_back(kCrashTime);   // make sure the exact crash instant is sampled
  std::sort(t.begin(), t.end());
  const auto e = ta::effective_energy(t, sample(t, tap_trace));
  EXPECT_EQ(e.n_peaks, 3);
  expect_close("E_eff, non-uniform grid (m g d)", e.value_mgd, kCrash, 1e-9);
  expect_close("time of E_eff, non-uniform grid (s)", e.time, kCrashTime, 1e-15);
}

TEST(Power, LinearRampGivesItsSlopeOnANonUniformGrid) {
  ta::EnergyTrace tr;
  tr.n_layers = 2;
  tr.t = {0, 0.001, 0.0013, 0.004, 0.0041, 0.009, 0.02};
  for (double ti : tr.t)
    for (int l = 0; l < 2; ++l) {
      tr.ke_trans.push_back(1.0 + (l + 1) * 50.0 * ti);
      tr.ke_rot.push_back(0.2 - 10.0 * ti);
      tr.pe.push_back(5.0 + 30.0 * ti);
    }
  for (int l = 0; l < 2; ++l) {
    const double slope = (l + 1) * 50.0 - 10.0 + 30.0;
    for (double p : ta::power(tr, l)) expect_close("power of a linear ramp (m g d / s)", p, slope, 1e-9 * slope);
  }
}

TEST(Power, DerivativeIsExactForQuadraticsAndSecondOrder) {
  std::vector<double> t{0};
  std::mt19937_64 gen(11);
  std::uniform_real_distribution<double> step(0.5, 1.5);
  for (int i = 0; i < 40; ++i) t.push_back(t.back() + step(gen));
  std::vector<double> y;
  for (double ti : t) y.push_back(3.0 - 2.0 * ti + 0.25 * ti * ti);
  const auto d = ta::derivative(t, y);
  double worst = 0;
  for (std::size_t i = 0; i < t.size(); ++i) worst = std::max(worst, std::abs(d[i] - (-2.0 + 0.5 * t[i])));
  expect_close("worst error, quadratic on non-uniform grid", worst, 0, 1e-9);

  // sin on a grid alternating spacings h and 1.7 h: halving h keeps the pattern, so the worst
  // error (ends included) must fall by 4 (order 2).
  auto worst_err = [](double h) {
    std::vector<double> tt{0};
    while (tt.back() < 3.0) tt.push_back(tt.back() + h * (tt.size() % 2 ? 1.7 : 1.0));
    std::vector<double> yy;
    for (double x : tt) yy.push_back(std::sin(x));
    const auto dd = ta::derivative(tt, yy);
    double w = 0;
    for (std::size_t i = 0; i < tt.size(); ++i) w = std::max(w, std::abs(dd[i] - std::cos(tt[i])));
    return w;
  };
  const double order = std::log2(worst_err(0.02) / worst_err(0.01));
  expect_close("convergence order on a non-uniform grid", order, 2.0, 0.15);
}

TEST(EnergyTrace, LayersKineticPartsAndPileAverage) {
  ta::EnergyTrace tr;
  tr.n_layers = 3;
  tr.grains = {100, 300, 0};
  tr.t = uniform_grid(0.1, 1e-4);
  for (double ti : tr.t) {
    tr.ke_trans.push_back(0.8 * tap_trace(ti));                 // layer 0: crash 1.6 + rot
    tr.ke_trans.push_back(gauss(ti, 0.01, 0.5, 0.003));         // layer 1: single hump
    tr.ke_trans.push_back(3.0 * std::exp(-ti / 0.004));         // layer 2: no peak
    tr.ke_rot.push_back(0.2 * tap_trace(ti));
    tr.ke_rot.push_back(0);
    tr.ke_rot.push_back(0);
  }
  const auto e = ta::effective_energies(tr);
  ASSERT_EQ(e.size(), 3u);
  expect_close("layer 0 E_eff counts rotation", e[0], kCrash, 1e-6);
  expect_close("layer 1 single hump", e[1], 0.5, 1e-9);
  EXPECT_TRUE(std::isnan(e[2]));
  const auto f = ta::first_peaks(tr);
  expect_close("layer 0 first peak", f[0], kKick, 1e-6);
  expect_close("layer 1 first peak = its single hump", f[1], 0.5, 1e-9);
  EXPECT_TRUE(std::isnan(f[2]));
  const auto trans = ta::kinetic_energy(tr, 0, ta::KineticPart::translational);
  expect_close("translational part at the crash", trans[400], 0.8 * kCrash, 1e-6);
  const auto pile = ta::pile_kinetic_energy(tr);
  const std::size_t s = 100;   // t = 10 ms
  const double expected = (100 * tap_trace(tr.t[s]) + 300 * 0.5) / 400.0;
  expect_close("grain-weighted pile KE", pile[s], expected, 1e-12);
}

TEST(EnergyTrace, RejectsInconsistentInput) {
  ta::EnergyTrace tr;
  tr.n_layers = 2;
  tr.t = {0, 1, 2};
  tr.ke_trans = {0, 0, 1, 1, 0, 0};
  EXPECT_NO_THROW(tr.validate());
  EXPECT_THROW(ta::kinetic_energy(tr, 2), std::out_of_range);
  EXPECT_THROW(ta::power(tr, 0), std::invalid_argument);   // no potential energy
  tr.pe = {0, 0};
  EXPECT_THROW(tr.validate(), std::invalid_argument);
  tr.pe.clear();
  tr.t = {0, 2, 1};
  EXPECT_THROW(tr.validate(), std::invalid_argument);
  EXPECT_THROW(ta::derivative({0.0}, {1.0}), std::invalid_argument);
}

// A landing followed by two rebounds of 5 % and 3 % of the trace maximum (as measured in the
// demo scene's traces): the literal last-peak rule takes the last rebound, the crash rule the landing.
double rebounding_tap(double t) {
  return gauss(t, 0.005, kKick, 0.002) + gauss(t, kCrashTime, kCrash, 0.001) +
         gauss(t, 0.046, 0.05 * kKick, 0.0008) + gauss(t, 0.051, 0.03 * kKick, 0.0008);
}

TEST(EffectiveEnergy, CrashRuleIgnoresReboundsAfterTheLanding) {
  const auto t = uniform_grid(0.1, 1e-4);
  const auto ke = sample(t, rebounding_tap);
  ta::PeakOptions last, crash;
  crash.rule = ta::EffectiveRule::crash;
  const auto a = ta::effective_energy(t, ke, last), b = ta::effective_energy(t, ke, crash);
  std::printf("  last-peak rule: %.4f at %.4f s (%d peaks); crash rule: %.4f at %.4f s\n", a.value_mgd,
              a.time, a.n_peaks, b.value_mgd, b.time);
  EXPECT_EQ(a.n_peaks, 4);
  EXPECT_LT(a.value_mgd, 0.2);  // a rebound
  expect_close("crash rule E_eff (m g d)", b.value_mgd, kCrash, 1e-3);
  expect_close("crash rule time (s)", b.time, kCrashTime, 0.5e-4);
  // With a single hump (a layer that never leaves the container) both rules agree.
  const auto hump = sample(t, [](double x) { return gauss(x, 0.01, 0.3, 0.003); });
  EXPECT_EQ(ta::effective_energy(t, hump, crash).value_mgd, ta::effective_energy(t, hump, last).value_mgd);
}
