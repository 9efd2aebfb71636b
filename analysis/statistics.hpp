// Statistics of the tapping protocols: per-step means and density fluctuations, averages across
// realizations, peak positions with uncertainties, and the E_eff data collapse (E_c, Ẽ).
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

namespace tapdem::analysis {

// Per-tap record of one realization. Arrays over [tap * n_layers + layer].
struct TapSeries {
  std::vector<double> amplitude;   // m, per tap
  std::vector<double> gamma;       // A w^2 / g, per tap
  int n_layers = 0;
  std::vector<double> phi;         // packing fraction after the tap
  std::vector<double> e_eff_mgd;   // E_eff of the tap (m g d), may be empty
  // Optional step label per tap; empty: a step is a run of consecutive taps whose amplitudes are
  // equal to a relative 1e-9 (tolerates amplitudes that went through a text file).
  std::vector<int> step;
  std::size_t n_taps() const { return amplitude.size(); }
  void validate() const;   // throws std::invalid_argument
};

// One realization, per step. Per-layer arrays over [step * n_layers + layer].
struct StepStats {
  int n_layers = 0;
  std::vector<double> amplitude;      // m, first tap of the step
  std::vector<double> gamma;          // mean Gamma over the step's taps
  std::vector<std::size_t> first_tap; // index of the step's first tap
  std::vector<int> n_taps;            // taps in the step
  std::vector<int> n_kept;            // taps averaged (n_taps - discard, at least 0)
  std::vector<double> phi_mean;       // mean phi over kept taps (NaN if none kept)
  std::vector<double> delta_phi;      // sample standard deviation (n - 1) of phi over kept taps
  std::vector<double> e_eff_mean;     // empty if the series had no E_eff
  std::vector<double> e_eff_std;      // sample standard deviation of E_eff over kept taps
  std::size_t n_steps() const { return amplitude.size(); }
};

// Groups taps into steps and drops the first `discard` taps of each (the paper keeps the last
// 250 of 500). Fewer than 2 kept taps give NaN for the standard deviations; 0 kept gives NaN means.
StepStats stepwise_statistics(const TapSeries& series, int discard);

// Element-wise mean and standard error of the mean over realizations.
struct MeanSem {
  std::vector<double> mean;   // mean of the finite values
  std::vector<double> sem;    // sample std (n - 1) / sqrt(n); NaN when fewer than 2 finite values
  std::vector<int> n;         // finite values that entered
};
// Each inner vector is one realization's per-step (or per-tap, when taps align by index) values;
// all must have the same length. Non-finite entries are skipped, not propagated.
MeanSem mean_and_sem(const std::vector<std::vector<double>>& realizations);

// StepStats averaged over realizations with identical step schedules.
struct EnsembleStepStats {
  int n_layers = 0;
  int n_realizations = 0;
  std::vector<double> amplitude, gamma;   // per step (mean Gamma over realizations)
  MeanSem phi, delta_phi, e_eff;          // [step * n_layers + layer]; e_eff empty if absent
  std::size_t n_steps() const { return amplitude.size(); }
};
// Throws if the realizations differ in step count, layer count or step amplitudes (rel. 1e-9).
EnsembleStepStats ensemble_step_statistics(const std::vector<StepStats>& realizations);

struct PeakFitOptions {
  int window = 5;                // points around the discrete maximum fitted by the parabola (>= 3)
  int n_bootstrap = 1000;        // resamples of the realizations in the bootstrap variant
  std::uint64_t seed = 20240601; // fixed so results are reproducible run to run
};

struct PeakPosition {
  double x = std::numeric_limits<double>::quiet_NaN();        // peak position
  double sigma_x = std::numeric_limits<double>::quiet_NaN();  // its 1-sigma uncertainty
  double y = std::numeric_limits<double>::quiet_NaN();        // curve value at the peak
  bool fitted = false;           // false: fell back to the discrete argmax, sigma_x = half spacing
  std::ptrdiff_t i_max = -1;     // index (in the caller's arrays) of the discrete maximum
  int n_bootstrap_fallback = 0;  // bootstrap resamples whose fit fell back to the argmax
};

// Peak of y(x): the discrete maximum, refined by a weighted least-squares parabola through the
// `window` points nearest to it in x order (x need not be sorted or uniform). sigma_x propagates
// the fit covariance to the vertex; the covariance uses 1/y_err^2 weights and is inflated by the
// reduced chi^2 when that exceeds 1 (y_err empty: unweighted, scaled by the residual variance).
// A vertex outside the window slides the window toward it (keeping the maximum inside) and refits.
// Falls back to the argmax when the fit is degenerate, not concave, or its vertex stays outside.
PeakPosition peak_position(const std::vector<double>& x, const std::vector<double>& y,
                           const std::vector<double>& y_err, const PeakFitOptions& opts = {});

// Bootstrap variant: x_by_real[r][i], y_by_real[r][i] are realization r's curve, index-aligned
// over r. The position is that of the realization-mean curve (SEM weights); sigma_x is the
// standard deviation of the positions of n_bootstrap resampled mean curves (NaN for R < 2).
PeakPosition peak_position_bootstrap(const std::vector<std::vector<double>>& x_by_real,
                                     const std::vector<std::vector<double>>& y_by_real,
                                     const PeakFitOptions& opts = {});

// One layer's Delta-phi curve over the steps, against Gamma and against E_eff.
struct LayerCurve {
  std::vector<double> gamma;          // per step
  std::vector<double> e_eff_mgd;      // per step
  std::vector<double> delta_phi;      // per step
  std::vector<double> delta_phi_err;  // per step, may be empty
  // Per-realization curves [r][step] for the bootstrap; may be empty.
  std::vector<std::vector<double>> gamma_by_real, e_eff_by_real, delta_phi_by_real;
};
// Layer curves from per-realization StepStats (ensemble means, SEM errors, and the per-realization
// curves for the bootstrap). Needs E_eff in the StepStats.
std::vector<LayerCurve> layer_curves(const std::vector<StepStats>& realizations);

struct CollapseOptions {
  PeakFitOptions fit;
  bool weighted_e_c = true;   // E_c as the 1/sigma^2-weighted mean of the layers' E_eff peaks
  bool bootstrap = false;     // peak uncertainties by bootstrap (needs the *_by_real curves)
};

struct CollapseResult {
  std::vector<PeakPosition> gamma_peaks;   // per layer, x = Gamma at the Delta-phi peak
  std::vector<PeakPosition> e_eff_peaks;   // per layer, x = E_eff (m g d) at the Delta-phi peak
  int n_layers_used = 0;                   // layers with a finite peak in both curves
  double e_c_mgd = std::numeric_limits<double>::quiet_NaN();        // transition energy
  double e_c_spread_mgd = std::numeric_limits<double>::quiet_NaN(); // std of peaks across layers
  double e_c_sigma_mgd = std::numeric_limits<double>::quiet_NaN();  // uncertainty of E_c
  double gamma_rel_spread = std::numeric_limits<double>::quiet_NaN(); // std/mean of Gamma peaks
  double e_eff_rel_spread = std::numeric_limits<double>::quiet_NaN(); // std/mean of E_eff peaks
  // gamma_rel_spread / e_eff_rel_spread: > 1 means E_eff aligns the peaks better than Gamma.
  double alignment_gain = std::numeric_limits<double>::quiet_NaN();
};
CollapseResult data_collapse(const std::vector<LayerCurve>& layers, const CollapseOptions& opts = {});

// Ẽ = (E_eff - E_c) / z, in m g d per metre, for the layer-centre height z (m) above the floor.
double rescaled_energy(double e_eff_mgd, double e_c_mgd, double z);
std::vector<double> rescaled_energy(const std::vector<double>& e_eff_mgd, double e_c_mgd, double z);

}  // namespace tapdem::analysis
