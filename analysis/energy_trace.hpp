// Per-layer energy traces during one tap, and the peak rules that turn a kinetic-energy trace into
// the paper's effective energy E_eff (the last kinetic-energy peak before the layer settles).
#pragma once

#include <cstddef>
#include <limits>
#include <vector>

namespace tapdem::analysis {

// Energies are means per grain of the grains labelled to a layer in the settled frame before the
// tap (the paper's labelling), in units of m g d of that grain, so one trace mixes no grain sizes.
struct EnergyTrace {
  std::vector<double> t;                // s, strictly increasing (sampling may be non-uniform)
  int n_layers = 0;
  std::vector<double> ke_trans;         // [sample * n_layers + layer], m g d
  std::vector<double> ke_rot;           // same layout, m g d; may be empty (treated as zero)
  std::vector<double> pe;               // gravitational, same layout, m g d; may be empty
  std::vector<int> grains;              // grains per layer; may be empty (layers weigh equally)

  std::size_t n_samples() const { return t.size(); }
  // Throws std::invalid_argument on inconsistent sizes, non-finite values or non-increasing t.
  void validate() const;
};

enum class KineticPart { translational, total };   // total = translational + rotational

// KE of one layer over time (m g d per grain). The default counts rotation: it is part of the
// energy the layer dissipates when it settles.
std::vector<double> kinetic_energy(const EnergyTrace& trace, int layer,
                                   KineticPart part = KineticPart::total);
// KE (total) + PE of one layer over time (m g d per grain); needs pe.
std::vector<double> mechanical_energy(const EnergyTrace& trace, int layer);
// Grain-weighted mean KE (total) of the whole pile over time (m g d per grain).
std::vector<double> pile_kinetic_energy(const EnergyTrace& trace);

// dy/dt by second-order finite differences on a non-uniform grid (three-point central stencil
// inside, three-point one-sided stencils at the ends; exact for quadratics). Needs >= 2 samples;
// with exactly 2 it is the (first-order) two-point slope.
std::vector<double> derivative(const std::vector<double>& t, const std::vector<double>& y);
// d(KE+PE)/dt of one layer, m g d per grain per second (the paper's power P, Fig. 3b).
std::vector<double> power(const EnergyTrace& trace, int layer);

// What makes a local maximum of a KE trace a "significant" peak, and when the trace has settled.
// Defaults are for layer-mean KE in m g d; the smallest physical peak in the paper's range is the
// single solid-body hump at Gamma = 0.37, (A w)^2 / (2 g d) = 0.037 m g d.
// Which peak is E_eff. `last_peak` is the paper's literal wording; `crash` is the largest peak
// after the first one (the layer's landing after free flight), which post-crash rebounds, always
// smaller than the landing itself, cannot displace. With a single peak both give that peak.
enum class EffectiveRule { last_peak, crash };

struct PeakOptions {
  EffectiveRule rule = EffectiveRule::last_peak;
  // Amplitude of KE fluctuations that are not signal (settled jitter, sampling noise): peaks
  // must reach it, and a trace that stays below it has settled.
  double noise_floor_mgd = 1e-3;
  // A peak needs prominence >= min_prominence_rel * its own value, so shoulders and small
  // ripples on a large hump are not peaks while a crash peak after a deep dip always is.
  double min_prominence_rel = 0.1;
  // ... and prominence >= min_prominence_abs_mgd. Twice the floor: noise bounded by the floor
  // has peak-to-peak swings below it, so it cannot make a peak on any trace.
  double min_prominence_abs_mgd = 2e-3;
  // The trace has settled from the first sample after which it stays below
  // max(noise_floor, settle_fraction * max(trace)); peaks after that are tail ripples.
  double settle_fraction = 0.01;
};

// The options tapdem's runs and `tapdem analyze` use for E_eff: the crash rule, defaults otherwise.
inline PeakOptions tap_peak_options() {
  PeakOptions o;
  o.rule = EffectiveRule::crash;
  return o;
}

struct Peak {
  std::size_t index = 0;   // sample index (middle of a plateau, left-middle for an even run)
  double time = 0;         // s
  double value = 0;        // same units as y
  double prominence = 0;   // topographic prominence, same units as y
};

// Significant peaks of y(t) in time order. Only interior maxima count (a trace that starts or ends
// at its maximum has no peak there); a plateau of exactly equal samples is one peak. Prominence is
// the topographic one: value minus the higher of the two lowest points between the peak and the
// nearest strictly higher sample on each side (or the trace end). Settling is not applied here.
std::vector<Peak> find_peaks(const std::vector<double>& t, const std::vector<double>& y,
                             const PeakOptions& opts = {});

// Value of the first significant peak (the tap's initial kick), NaN if there is none.
double first_peak(const std::vector<double>& t, const std::vector<double>& y,
                  const PeakOptions& opts = {});

struct EffectiveEnergy {
  double value_mgd = std::numeric_limits<double>::quiet_NaN();   // E_eff; NaN unless found
  double time = std::numeric_limits<double>::quiet_NaN();        // s
  std::ptrdiff_t index = -1;
  int n_peaks = 0;          // significant peaks before settling (1 = single solid-body hump)
  bool found = false;       // false: no significant peak (e.g. monotone decay), value is NaN
  bool settled = false;     // false: the trace ends above the settle threshold; value is the
                            // last peak seen so far and may not be final
  double settle_time = std::numeric_limits<double>::quiet_NaN();   // s, NaN if not settled
};

// E_eff of one KE trace: the last significant peak before the trace settles. A single hump (no
// free flight: the layer moves with the container) gives that hump; no peak gives NaN, because
// substituting the first sample or the maximum would silently mislabel a truncated trace.
EffectiveEnergy effective_energy(const std::vector<double>& t, const std::vector<double>& ke,
                                 const PeakOptions& opts = {});

// E_eff per layer from the total KE of each layer (NaN where a layer has no significant peak).
std::vector<double> effective_energies(const EnergyTrace& trace, const PeakOptions& opts = {});
// First significant peak per layer from the total KE (NaN where there is none).
std::vector<double> first_peaks(const EnergyTrace& trace, const PeakOptions& opts = {});

}  // namespace tapdem::analysis
