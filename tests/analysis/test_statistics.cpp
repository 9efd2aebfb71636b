// Tests of the stepwise, ensemble and peak statistics and of the E_eff data collapse on synthetic
// data whose truth (step means, SEMs, peak positions, E_c) is known.
#include "analysis/statistics.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

namespace ta = tapdem::analysis;

namespace {

void expect_close(const char* what, double measured, double expected, double tol) {
  std::printf("  %-48s measured %.9g expected %.9g tol %.3g\n", what, measured, expected, tol);
  EXPECT_NEAR(measured, expected, tol) << what;
}

double gauss(double x, double x0, double h, double w) {
  return h * std::exp(-0.5 * (x - x0) * (x - x0) / (w * w));
}

// Kept taps of a step: phi = base + 0.01 * (i % 3), i = 0..5 -> mean base + 0.01, sample std
// sqrt(4 * 1e-4 / 5) = 0.0089443 (population std would be 0.0081650).
constexpr int kDiscard = 4, kPerStep = 10;
ta::TapSeries three_steps(bool with_labels) {
  ta::TapSeries s;
  s.n_layers = 2;
  const double amps[3] = {0.002, 0.00196, 0.00194};
  for (int st = 0; st < 3; ++st)
    for (int i = 0; i < kPerStep; ++i) {
      // A text round trip leaves a relative 1e-12 wobble in the amplitude; it is still one step.
      s.amplitude.push_back(amps[st] * (1 + 1e-12 * (i % 2)));
      s.gamma.push_back(amps[st] * 1821.776155);
      if (with_labels) s.step.push_back(st);
      for (int l = 0; l < 2; ++l) {
        const double base = 0.60 + 0.01 * st + 0.002 * l;
        const bool transient = i < kDiscard;
        s.phi.push_back(transient ? 0.50 : base + 0.01 * ((i - kDiscard) % 3));
        s.e_eff_mgd.push_back(transient ? 100.0 : 1.0 + st + l + 0.1 * ((i - kDiscard) % 2));
      }
    }
  return s;
}

}  // namespace

TEST(Stepwise, GroupsStepsAndDiscardsTransients) {
  for (bool labels : {false, true}) {
    const auto st = ta::stepwise_statistics(three_steps(labels), kDiscard);
    ASSERT_EQ(st.n_steps(), 3u);
    for (std::size_t s = 0; s < 3; ++s) {
      EXPECT_EQ(st.n_taps[s], kPerStep);
      EXPECT_EQ(st.n_kept[s], kPerStep - kDiscard);
      EXPECT_EQ(st.first_tap[s], s * kPerStep);
      for (int l = 0; l < 2; ++l) {
        const std::size_t k = s * 2 + l;
        expect_close("step mean phi", st.phi_mean[k], 0.61 + 0.01 * s + 0.002 * l, 1e-12);
        expect_close("Delta phi (sample std, n-1)", st.delta_phi[k], std::sqrt(4e-4 / 5), 1e-12);
        expect_close("step mean E_eff", st.e_eff_mean[k], 1.05 + s + l, 1e-12);
        expect_close("E_eff std", st.e_eff_std[k], std::sqrt(6 * 0.0025 / 5), 1e-12);
      }
    }
    expect_close("step gamma", st.gamma[1], 0.00196 * 1821.776155, 1e-12);
  }
}

TEST(Stepwise, DiscardingEverythingGivesNaNAndBadLabelsThrow) {
  const auto st = ta::stepwise_statistics(three_steps(false), kPerStep);
  std::printf("  discard all: n_kept %d, mean %g, Delta phi %g (expected 0, nan, nan)\n", st.n_kept[0],
              st.phi_mean[0], st.delta_phi[0]);
  EXPECT_EQ(st.n_kept[0], 0);
  EXPECT_TRUE(std::isnan(st.phi_mean[0]));
  EXPECT_TRUE(std::isnan(st.delta_phi[0]));
  const auto one = ta::stepwise_statistics(three_steps(false), kPerStep - 1);
  EXPECT_FALSE(std::isnan(one.phi_mean[0]));
  EXPECT_TRUE(std::isnan(one.delta_phi[0]));   // one kept tap has no spread
  auto bad = three_steps(true);
  bad.step[25] = 0;   // step 0 again inside step 2
  EXPECT_THROW(ta::stepwise_statistics(bad, kDiscard), std::invalid_argument);
  EXPECT_THROW(ta::stepwise_statistics(three_steps(false), -1), std::invalid_argument);
}

TEST(Ensemble, MeanAndSemOfKnownSamples) {
  const auto r = ta::mean_and_sem({{1.0, 5.0, 1.0}, {2.0, 5.0, NAN}, {3.0, 5.0, NAN}, {4.0, 5.0, NAN}});
  expect_close("mean of 1..4", r.mean[0], 2.5, 1e-15);
  expect_close("SEM of 1..4 = sqrt(5/3)/2", r.sem[0], std::sqrt(5.0 / 3.0) / 2.0, 1e-15);
  expect_close("SEM of identical samples", r.sem[1], 0.0, 0);
  EXPECT_EQ(r.n[2], 1);
  expect_close("mean with NaNs skipped", r.mean[2], 1.0, 0);
  EXPECT_TRUE(std::isnan(r.sem[2]));
  const auto single = ta::mean_and_sem({{0.6, 0.7}});
  std::printf("  R = 1: sem = %g (expected nan)\n", single.sem[0]);
  EXPECT_TRUE(std::isnan(single.sem[0]));
  EXPECT_THROW(ta::mean_and_sem({{1.0}, {1.0, 2.0}}), std::invalid_argument);
}

TEST(Ensemble, StepStatisticsAcrossRealizations) {
  std::vector<ta::StepStats> reals;
  for (int r = 0; r < 4; ++r) {
    auto s = three_steps(false);
    for (auto& p : s.phi) p += 0.001 * r;   // shifts means, not spreads
    reals.push_back(ta::stepwise_statistics(s, kDiscard));
  }
  const auto ens = ta::ensemble_step_statistics(reals);
  EXPECT_EQ(ens.n_realizations, 4);
  expect_close("ensemble phi", ens.phi.mean[0], 0.61 + 0.0015, 1e-12);
  expect_close("ensemble phi SEM", ens.phi.sem[0], 0.001 * std::sqrt(5.0 / 3.0) / 2.0, 1e-12);
  expect_close("ensemble Delta phi", ens.delta_phi.mean[3], std::sqrt(4e-4 / 5), 1e-12);
  expect_close("ensemble Delta phi SEM", ens.delta_phi.sem[3], 0, 1e-12);
  auto other = reals;
  other[2].amplitude[1] *= 1.01;
  EXPECT_THROW(ta::ensemble_step_statistics(other), std::invalid_argument);
}

TEST(PeakPosition, ExactParabolaAndUnsortedInput) {
  // Decreasing x, as a stepwise protocol records Gamma.
  std::vector<double> x, y;
  for (int i = 0; i < 20; ++i) {
    x.push_back(4.0 - 0.1 * i);
    y.push_back(1.0 - 2.0 * (x.back() - 2.437) * (x.back() - 2.437));
  }
  const auto p = ta::peak_position(x, y, {});
  EXPECT_TRUE(p.fitted);
  expect_close("vertex of an exact parabola", p.x, 2.437, 1e-9);
  expect_close("its sigma (no residual)", p.sigma_x, 0, 1e-7);
  expect_close("peak height", p.y, 1.0, 1e-9);
  EXPECT_EQ(p.i_max, 16);   // x = 2.4 in caller order
}

namespace {

struct FitCampaign {
  double fitted_fraction, mean_dev_over_sigma, coverage;
};

// 400 noisy copies of a Gaussian Delta-phi peak (height 0.004 on 0.001, width 0.3 in Gamma) on
// the stepwise grid; the noise is per point, known, and passed as the error.
FitCampaign fit_campaign(double noise, std::uint64_t seed) {
  const double x0 = 2.137, w = 0.3, h = 0.004;
  std::mt19937_64 gen(seed);
  std::normal_distribution<double> nd(0, noise);
  int covered = 0, n = 0, fitted = 0;
  double sum_dev = 0, sum_sigma = 0;
  for (int rep = 0; rep < 400; ++rep) {
    std::vector<double> x, y, e;
    for (double g = 0.37; g < 4.0; g += 0.0364) {
      x.push_back(g);
      y.push_back(0.001 + gauss(g, x0, h, w) + nd(gen));
      e.push_back(noise);
    }
    const auto p = ta::peak_position(x, y, e);
    fitted += p.fitted;
    ++n;
    sum_dev += p.x - x0;
    sum_sigma += p.sigma_x;
    covered += std::abs(p.x - x0) <= p.sigma_x;
  }
  return {double(fitted) / n, sum_dev / sum_sigma, double(covered) / n};
}

}  // namespace

TEST(PeakPosition, NoisyGaussianWithinStatedUncertainty) {
  // Noise 1 % of the height, a third of the drop across the 5-point window: the fit must be
  // unbiased at the 0.15-sigma level and its sigma must cover the truth about 68 % of the time.
  const auto c = fit_campaign(0.00004, 42);
  expect_close("fits that succeeded", c.fitted_fraction, 1.0, 0.02);
  expect_close("mean deviation from truth / mean sigma", c.mean_dev_over_sigma, 0.0, 0.15);
  expect_close("1-sigma coverage", c.coverage, 0.68, 0.08);
  // Noise as large as the drop across the window: the argmax is often a point off the top. The
  // sliding window keeps most fits (94.75 % with a window fixed on the argmax, same seed).
  const auto hard = fit_campaign(0.0001, 42);
  std::printf("  noisy case: fitted %.4f (required >= 0.96)\n", hard.fitted_fraction);
  EXPECT_GE(hard.fitted_fraction, 0.96);
}

TEST(PeakPosition, FallsBackToTheArgmax) {
  const std::vector<double> x{1, 2, 3, 4, 5, 6};
  // Maximum at the edge: the fitted vertex would leave the window.
  const auto p = ta::peak_position(x, {0, 1, 2, 3, 4, 5}, {});
  EXPECT_FALSE(p.fitted);
  expect_close("edge fallback x", p.x, 6, 0);
  expect_close("edge fallback sigma = half spacing", p.sigma_x, 0.5, 1e-15);
  // A spike between two higher shoulders: the window is convex, there is no vertex to refine.
  const auto c = ta::peak_position({0, 1, 2, 3, 4, 5, 6}, {0, 3, 0.2, 3.1, 0.2, 3, 0}, {});
  EXPECT_FALSE(c.fitted);
  expect_close("convex-window fallback x", c.x, 3, 0);
  expect_close("interior fallback sigma = half spacing", c.sigma_x, 0.5, 1e-15);
  // No distinct x: degenerate normal equations.
  const auto d = ta::peak_position({2, 2, 2, 2, 2}, {0, 1, 3, 1, 0}, {});
  EXPECT_FALSE(d.fitted);
  expect_close("degenerate fallback x", d.x, 2, 0);
  EXPECT_TRUE(std::isnan(ta::peak_position({}, {}, {}).x));
  EXPECT_THROW(ta::peak_position(x, {1, 2}, {}), std::invalid_argument);
}

TEST(PeakPosition, BootstrapOverRealizationsIsDeterministicAndCalibrated) {
  const double x0 = 1.8, w = 0.25, h = 0.004, noise = 0.0004;
  std::mt19937_64 gen(9);
  std::normal_distribution<double> nd(0, noise);
  std::vector<std::vector<double>> xs, ys;
  for (int r = 0; r < 16; ++r) {
    std::vector<double> x, y;
    for (double g = 0.4; g < 3.5; g += 0.0364) {
      x.push_back(g);
      y.push_back(gauss(g, x0, h, w) + nd(gen));
    }
    xs.push_back(x);
    ys.push_back(y);
  }
  ta::PeakFitOptions opts;
  opts.n_bootstrap = 500;
  const auto a = ta::peak_position_bootstrap(xs, ys, opts);
  const auto b = ta::peak_position_bootstrap(xs, ys, opts);
  expect_close("bootstrap is reproducible", b.sigma_x, a.sigma_x, 0);
  // Fit sigma of the mean curve with its SEM errors, the independent estimate.
  const auto mx = ta::mean_and_sem(xs), my = ta::mean_and_sem(ys);
  const auto f = ta::peak_position(mx.mean, my.mean, my.sem, opts);
  std::printf("  bootstrap x=%.5f sigma=%.5f (fallbacks %d); fit sigma=%.5f\n", a.x, a.sigma_x,
              a.n_bootstrap_fallback, f.sigma_x);
  expect_close("bootstrap sigma / fit sigma", a.sigma_x / f.sigma_x, 1.0, 0.5);
  expect_close("bootstrap centre", a.x, x0, 4 * a.sigma_x);
  const auto one = ta::peak_position_bootstrap({xs[0]}, {ys[0]}, opts);
  EXPECT_TRUE(std::isnan(one.sigma_x));
}

namespace {

// Layers whose Delta-phi peaks sit at different Gamma_l but at one E_eff = E_c, with the layer's
// E_eff(Gamma) = E_c (Gamma / Gamma_l)^2, like the paper's E_eff rising with Gamma and height.
std::vector<ta::LayerCurve> aligned_layers(double e_c, bool align_in_e, double noise, std::uint64_t seed) {
  const double gamma_peak[5] = {1.4, 1.9, 2.3, 2.8, 3.3};
  std::mt19937_64 gen(seed);
  std::normal_distribution<double> nd(0, noise > 0 ? noise : 1);
  std::vector<ta::LayerCurve> layers;
  for (double gl : gamma_peak) {
    ta::LayerCurve c;
    for (double g = 4.0; g > 0.36; g -= 0.0364) {
      const double e = align_in_e ? e_c * (g / gl) * (g / gl) : e_c * g / 2.0;
      c.gamma.push_back(g);
      c.e_eff_mgd.push_back(e);
      // Gaussian in log E: symmetric in the variable that aligns, so the peak is at E_c exactly.
      const double dphi = 0.002 + gauss(std::log(g / gl), 0.0, 0.004, 0.15);
      c.delta_phi.push_back(dphi + (noise > 0 ? nd(gen) : 0.0));
      c.delta_phi_err.push_back(noise > 0 ? noise : 0.0);
    }
    layers.push_back(c);
  }
  return layers;
}

}  // namespace

TEST(Collapse, PeaksAlignedInEnergyButNotInGamma) {
  const auto res = ta::data_collapse(aligned_layers(2.0, true, 0.0, 1));
  ASSERT_EQ(res.n_layers_used, 5);
  for (int l = 0; l < 5; ++l) std::printf("  layer %d: Gamma peak %.4f  E_eff peak %.5f\n", l,
                                          res.gamma_peaks[l].x, res.e_eff_peaks[l].x);
  expect_close("E_c (m g d)", res.e_c_mgd, 2.0, 0.01);
  expect_close("spread of E_eff peaks (m g d)", res.e_c_spread_mgd, 0.0, 0.01);
  expect_close("Gamma peak of layer 0", res.gamma_peaks[0].x, 1.4, 0.01);
  std::printf("  alignment gain %.3g (required > 20)\n", res.alignment_gain);
  EXPECT_GT(res.alignment_gain, 20.0);

  // Control: an E_eff that is just Gamma rescaled aligns nothing, gain ~ 1.
  const auto ctl = ta::data_collapse(aligned_layers(2.0, false, 0.0, 1));
  expect_close("gain when E_eff is proportional to Gamma", ctl.alignment_gain, 1.0, 0.05);
}

TEST(Collapse, NoisyCurvesGiveECWithinItsUncertainty) {
  const auto res = ta::data_collapse(aligned_layers(2.0, true, 0.0001, 77));
  std::printf("  E_c = %.4f +- %.4f (spread %.4f)\n", res.e_c_mgd, res.e_c_sigma_mgd, res.e_c_spread_mgd);
  expect_close("E_c with noise (m g d)", res.e_c_mgd, 2.0, 3 * res.e_c_sigma_mgd);
  EXPECT_GT(res.e_c_sigma_mgd, 0.0);
  EXPECT_GT(res.alignment_gain, 3.0);
  ta::CollapseOptions unweighted;
  unweighted.weighted_e_c = false;
  const auto u = ta::data_collapse(aligned_layers(2.0, true, 0.0001, 77), unweighted);
  expect_close("unweighted sigma = spread / sqrt(5)", u.e_c_sigma_mgd, u.e_c_spread_mgd / std::sqrt(5.0), 1e-12);
}

TEST(Collapse, FromStepStatsWithBootstrap) {
  // 8 realizations of a 2-layer stepwise run, Delta-phi peaked at E_eff = 2 in both layers.
  std::vector<ta::StepStats> reals;
  std::mt19937_64 gen(5);
  std::normal_distribution<double> nd(0, 0.0002);
  const double gl[2] = {1.6, 2.6};
  for (int r = 0; r < 8; ++r) {
    ta::StepStats s;
    s.n_layers = 2;
    for (double g = 4.0; g > 0.36; g -= 0.0364) {
      s.amplitude.push_back(g / 1821.776155);
      s.gamma.push_back(g);
      for (int l = 0; l < 2; ++l) {
        s.e_eff_mean.push_back(2.0 * (g / gl[l]) * (g / gl[l]));
        s.delta_phi.push_back(0.002 + gauss(std::log(g / gl[l]), 0, 0.004, 0.15) + nd(gen));
        s.phi_mean.push_back(0.6);
      }
    }
    reals.push_back(s);
  }
  const auto curves = ta::layer_curves(reals);
  ASSERT_EQ(curves.size(), 2u);
  ta::CollapseOptions opts;
  opts.bootstrap = true;
  opts.fit.n_bootstrap = 300;
  const auto res = ta::data_collapse(curves, opts);
  std::printf("  bootstrap E_c = %.4f +- %.4f\n", res.e_c_mgd, res.e_c_sigma_mgd);
  EXPECT_TRUE(std::isfinite(res.e_c_sigma_mgd));
  expect_close("E_c from bootstrap (m g d)", res.e_c_mgd, 2.0, std::max(0.02, 4 * res.e_c_sigma_mgd));
}

TEST(Collapse, RescaledEnergy) {
  expect_close("E~ = (3 - 2) / 0.05 m", ta::rescaled_energy(3.0, 2.0, 0.05), 20.0, 1e-12);
  const auto v = ta::rescaled_energy(std::vector<double>{1.0, 2.0}, 2.0, 0.1);
  expect_close("E~ below E_c", v[0], -10.0, 1e-12);
  EXPECT_THROW(ta::rescaled_energy(1.0, 2.0, 0.0), std::invalid_argument);
}
