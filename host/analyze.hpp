// The study-level aggregation behind `tapdem analyze`: run directories -> analysis.h5, summary.csv and
// summary.md (per-step and per-tap means with SEMs, the E_eff collapse, Ẽ, kinks). Layout: docs/analysis.md.
#pragma once

#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "analysis/statistics.hpp"
#include "host/scene.hpp"

namespace tapdem {

inline constexpr const char* kAnalysisFormat = "tapdem-analysis";
inline constexpr std::int64_t kAnalysisFormatVersion = 1;
// Γ of the paper's example tap in Fig. 3a (A = 2 mm); the report's primary trace is the one nearest.
inline constexpr double kPrimaryTraceGamma = 3.65;

struct AnalyzeOptions {
  std::vector<std::string> run_dirs;
  std::string out;      // analysis.h5; empty: <first run dir>/analysis.h5
  int discard = -1;     // taps dropped at the start of every step; -1: each leg's scene `discard`
  int bootstrap = 0;    // > 0: peak uncertainties from this many resamples of the realizations
  int max_traces = 16;  // traces copied into analysis.h5, spread over Γ
};

// A leg's stepwise branch (or a fixed leg, one step) averaged over realizations. Per-layer arrays
// are [step * n_layers + layer]; `*_sem` is NaN where fewer than two realizations have a value.
struct StepBranch {
  std::string leg, direction;  // direction: "decreasing", "increasing" ("fixed" for fixed legs)
  LegKind kind = LegKind::stepwise;
  int leg_index = 0, discard = 0, n_realizations = 0;
  double mean_diameter = 0, omega = 0, gravity = 0;  // of the scene the leg came from
  std::vector<int> step;                  // step labels as stored in results (TapSpec::step)
  std::vector<double> amplitude, gamma;   // m; mean Γ over the step's taps and realizations
  std::vector<int> n_taps, n_kept;        // fewest over the realizations that reached the step
  std::vector<int> realizations;          // realizations that reached the step
  analysis::MeanSem phi, delta_phi, e_eff, first_peak;  // [S x L]
  std::vector<double> single_hump;        // [S x L] mean fraction of kept taps with E_eff == first peak
  std::vector<double> e_tilde;            // [S x L] (E_eff - E_c) / z, m g d per m
  analysis::MeanSem phi_pile, delta_phi_pile;  // [S] the whole pile (TapRecord::phi_pile)
  std::vector<double> delta_phi_layer_mean;    // [S] mean over layers of Δφ
  std::vector<double> solid_body_mgd;          // [S] (A ω)² / (2 g d)
  analysis::CollapseResult collapse;           // of this branch alone
  std::size_t n_steps() const { return amplitude.size(); }
};

// A continuous leg, per tap (taps aligned by their index in the leg), averaged over realizations.
struct ContinuousLeg {
  std::string leg, direction;
  int leg_index = 0, n_realizations = 0;
  double mean_diameter = 0, omega = 0, gravity = 0;
  double rate_gamma_per_tap = 0;          // |ΔΓ| between taps (the paper's Γ̇)
  std::vector<int> tap_in_leg;
  std::vector<double> amplitude, gamma;   // [T]
  std::vector<int> realizations;          // [T]
  analysis::MeanSem phi, e_eff, first_peak;  // [T x L]
  std::vector<double> single_hump, e_tilde;  // [T x L]
  analysis::MeanSem phi_pile;                // [T]
  std::vector<double> solid_body_mgd;        // [T]
  std::size_t n_taps() const { return amplitude.size(); }
};

// Change point of ln E_eff against ln Γ: two straight lines joined at Γ_kink, least squares.
struct KinkEstimate {
  double gamma = std::numeric_limits<double>::quiet_NaN();
  double sigma = std::numeric_limits<double>::quiet_NaN();  // half the data spacing around it
  double slope_below = std::numeric_limits<double>::quiet_NaN();  // d ln E / d ln Γ
  double slope_above = std::numeric_limits<double>::quiet_NaN();
  double rms_residual = std::numeric_limits<double>::quiet_NaN();  // of ln E
  int n_below = 0, n_above = 0;  // points strictly below / above the kink
};
// Needs at least 2 distinct Γ strictly on each side of the kink (5 points in all); points with
// non-finite or non-positive Γ or E are ignored. Otherwise the estimate is NaN.
KinkEstimate kink_estimate(const std::vector<double>& gamma, const std::vector<double>& e_eff_mgd);
// Upper end of the run of points, from the lowest Γ up, where at least half the taps are a single
// hump (E_eff == first peak: the layer moved with the container). NaN if the lowest point is not.
double solid_body_gamma(const std::vector<double>& gamma, const std::vector<double>& single_hump);

// One traced tap, with the quantities of the paper's Fig. 3a-b. Per-layer arrays [sample x layer].
struct TraceSummary {
  int source = 0;  // index into Analysis::sources
  std::string leg;
  int realization = 0;
  std::int64_t tap = 0;
  double amplitude = 0, gamma = 0;
  std::vector<double> t;                      // s
  std::vector<double> ke_mgd, ke_trans_mgd, pe_mgd;  // total and translational KE, PE (m g d)
  std::vector<double> power;                   // d(KE+PE)/dt (m g d / s)
  std::vector<int> grains;                    // [L]
  std::vector<double> e_eff_mgd, e_eff_time, first_peak_mgd, first_peak_time;  // [L]
  std::vector<int> n_peaks;                   // [L]
};

// A kept frame (side view of Fig. 1a).
struct Snapshot {
  bool present = false;
  int source = 0;
  std::int64_t tap = -1;   // frame's tap (the frame is the settled pile after it)
  std::string relation;    // to the primary trace: "before", "earlier", "after", "none"
  double container_radius = 0, floor_z = 0;
  std::vector<double> x, y, z, radius, speed;
  std::vector<std::int32_t> layer;
};

struct Analysis {
  std::vector<std::string> sources;  // canonical run directories
  int discard_option = -1, bootstrap = 0;
  int n_layers = 0;
  std::vector<double> z_low, z_high, z_centre;  // m above the floor
  double mean_diameter = 0, omega = 0, gravity = 0;  // of the first scene
  double container_radius = 0, wall_band = 0;        // m, of the first scene (for the schematic)
  std::vector<StepBranch> steps;
  std::vector<ContinuousLeg> continuous;
  int collapse_branch = -1;              // index into steps whose collapse gives E_c; -1: none
  analysis::CollapseResult collapse;
  std::vector<KinkEstimate> kinks;       // [L]
  std::vector<double> gamma_solid;       // [L]
  std::vector<TraceSummary> traces;
  int primary_trace = -1;
  Snapshot before, after;                // around the primary trace
  std::vector<std::string> missing_legs; // "leg (kind) in RUNDIR": scheduled, no taps recorded
  std::vector<std::string> warnings;
};

// Reads every run directory and aggregates. InputError for a missing directory, a directory without
// results.h5, or runs that cannot be combined (different layers, the same leg with other steps).
Analysis analyze_runs(const AnalyzeOptions& opts);

std::string default_analysis_path(const AnalyzeOptions& opts);
// Writes analysis.h5 (through a temporary, renamed into place).
void write_analysis_h5(const Analysis& a, const std::string& path);
std::string summary_csv(const Analysis& a);
std::string summary_md(const Analysis& a);
// analyze_runs, then analysis.h5 and summary.csv / summary.md beside it; returns the h5 path.
std::string run_analyze(const AnalyzeOptions& opts);

// "" when `path` is an analysis of exactly these run directories and options, newer than each
// results.h5; otherwise why it is not.
std::string analysis_staleness(const std::string& path, const AnalyzeOptions& opts);

}  // namespace tapdem
