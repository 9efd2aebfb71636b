// Energy-trace helpers, finite-difference power, and topographic-prominence peak finding for the
// effective energy E_eff; the rules are defined in docs/analysis.md.
#include "analysis/energy_trace.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace tapdem::analysis {

namespace {

void check_layer(const EnergyTrace& trace, int layer) {
  if (layer < 0 || layer >= trace.n_layers)
    throw std::out_of_range("energy trace: layer " + std::to_string(layer) + " not in [0, " +
                            std::to_string(trace.n_layers) + ")");
}

void check_field(const std::vector<double>& f, std::size_t expected, const char* name,
                 bool may_be_empty) {
  if (f.empty() && may_be_empty) return;
  if (f.size() != expected)
    throw std::invalid_argument(std::string("energy trace: ") + name + " has " +
                                std::to_string(f.size()) + " entries, expected " +
                                std::to_string(expected));
  for (double v : f)
    if (!std::isfinite(v))
      throw std::invalid_argument(std::string("energy trace: ") + name + " holds a non-finite value");
}

void check_series(const std::vector<double>& t, const std::vector<double>& y) {
  if (t.size() != y.size())
    throw std::invalid_argument("series: t and y differ in length");
  for (std::size_t i = 1; i < t.size(); ++i)
    if (!(t[i] > t[i - 1]))
      throw std::invalid_argument("series: t must be strictly increasing");
}

}  // namespace

void EnergyTrace::validate() const {
  if (n_layers <= 0) throw std::invalid_argument("energy trace: n_layers must be positive");
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i])) throw std::invalid_argument("energy trace: non-finite time");
    if (i > 0 && !(t[i] > t[i - 1]))
      throw std::invalid_argument("energy trace: t must be strictly increasing");
  }
  const std::size_t n = t.size() * static_cast<std::size_t>(n_layers);
  check_field(ke_trans, n, "ke_trans", false);
  check_field(ke_rot, n, "ke_rot", true);
  check_field(pe, n, "pe", true);
  if (!grains.empty()) {
    if (grains.size() != static_cast<std::size_t>(n_layers))
      throw std::invalid_argument("energy trace: grains must have one entry per layer");
    for (int g : grains)
      if (g < 0) throw std::invalid_argument("energy trace: negative grain count");
  }
}

std::vector<double> kinetic_energy(const EnergyTrace& trace, int layer, KineticPart part) {
  trace.validate();
  check_layer(trace, layer);
  const std::size_t nl = static_cast<std::size_t>(trace.n_layers);
  const bool rot = part == KineticPart::total && !trace.ke_rot.empty();
  std::vector<double> ke(trace.n_samples());
  for (std::size_t s = 0; s < ke.size(); ++s) {
    const std::size_t k = s * nl + static_cast<std::size_t>(layer);
    ke[s] = trace.ke_trans[k] + (rot ? trace.ke_rot[k] : 0.0);
  }
  return ke;
}

std::vector<double> mechanical_energy(const EnergyTrace& trace, int layer) {
  if (trace.pe.empty()) throw std::invalid_argument("energy trace: no potential energy recorded");
  std::vector<double> e = kinetic_energy(trace, layer, KineticPart::total);
  const std::size_t nl = static_cast<std::size_t>(trace.n_layers);
  for (std::size_t s = 0; s < e.size(); ++s) e[s] += trace.pe[s * nl + static_cast<std::size_t>(layer)];
  return e;
}

std::vector<double> pile_kinetic_energy(const EnergyTrace& trace) {
  trace.validate();
  const std::size_t nl = static_cast<std::size_t>(trace.n_layers);
  double w_sum = 0;
  for (std::size_t l = 0; l < nl; ++l) w_sum += trace.grains.empty() ? 1.0 : trace.grains[l];
  if (!(w_sum > 0)) throw std::invalid_argument("energy trace: no grains in any layer");
  std::vector<double> ke(trace.n_samples(), 0.0);
  for (std::size_t s = 0; s < ke.size(); ++s) {
    double acc = 0;
    for (std::size_t l = 0; l < nl; ++l) {
      const double w = trace.grains.empty() ? 1.0 : trace.grains[l];
      const std::size_t k = s * nl + l;
      acc += w * (trace.ke_trans[k] + (trace.ke_rot.empty() ? 0.0 : trace.ke_rot[k]));
    }
    ke[s] = acc / w_sum;
  }
  return ke;
}

std::vector<double> derivative(const std::vector<double>& t, const std::vector<double>& y) {
  check_series(t, y);
  const std::size_t n = t.size();
  if (n < 2) throw std::invalid_argument("derivative: needs at least 2 samples");
  std::vector<double> d(n);
  if (n == 2) {
    d[0] = d[1] = (y[1] - y[0]) / (t[1] - t[0]);
    return d;
  }
  // Lagrange-polynomial weights of the three-point stencils on spacings h1 (left), h2 (right).
  for (std::size_t i = 1; i + 1 < n; ++i) {
    const double h1 = t[i] - t[i - 1], h2 = t[i + 1] - t[i];
    d[i] = -h2 / (h1 * (h1 + h2)) * y[i - 1] + (h2 - h1) / (h1 * h2) * y[i] +
           h1 / (h2 * (h1 + h2)) * y[i + 1];
  }
  {
    const double h1 = t[1] - t[0], h2 = t[2] - t[1];
    d[0] = -(2 * h1 + h2) / (h1 * (h1 + h2)) * y[0] + (h1 + h2) / (h1 * h2) * y[1] -
           h1 / (h2 * (h1 + h2)) * y[2];
  }
  {
    const double h1 = t[n - 2] - t[n - 3], h2 = t[n - 1] - t[n - 2];
    d[n - 1] = h2 / (h1 * (h1 + h2)) * y[n - 3] - (h1 + h2) / (h1 * h2) * y[n - 2] +
               (2 * h2 + h1) / (h2 * (h1 + h2)) * y[n - 1];
  }
  return d;
}

std::vector<double> power(const EnergyTrace& trace, int layer) {
  return derivative(trace.t, mechanical_energy(trace, layer));
}

std::vector<Peak> find_peaks(const std::vector<double>& t, const std::vector<double>& y,
                             const PeakOptions& opts) {
  check_series(t, y);
  for (double v : y)
    if (!std::isfinite(v)) throw std::invalid_argument("find_peaks: non-finite sample");
  const std::size_t n = y.size();
  std::vector<Peak> peaks;
  std::size_t i = 1;
  while (i + 1 < n) {
    if (!(y[i] > y[i - 1])) { ++i; continue; }
    // Walk over a plateau of exactly equal samples; it is a peak only if it then falls.
    std::size_t j = i;
    while (j + 1 < n && y[j + 1] == y[i]) ++j;
    if (j + 1 >= n) break;            // rises into the trace end: not a peak
    if (y[j + 1] < y[i]) {
      const double v = y[i];
      // Lowest point between the peak and the nearest strictly higher sample on each side.
      double left_min = v;
      for (std::size_t k = i; k-- > 0;) {
        if (y[k] > v) break;
        left_min = std::min(left_min, y[k]);
      }
      double right_min = v;
      for (std::size_t k = j + 1; k < n; ++k) {
        if (y[k] > v) break;
        right_min = std::min(right_min, y[k]);
      }
      const double prominence = v - std::max(left_min, right_min);
      const std::size_t mid = i + (j - i) / 2;
      const bool significant = v >= opts.noise_floor_mgd &&
                               prominence >= opts.min_prominence_abs_mgd &&
                               prominence >= opts.min_prominence_rel * v;
      if (significant) peaks.push_back({mid, t[mid], v, prominence});
    }
    i = j + 1;
  }
  return peaks;
}

double first_peak(const std::vector<double>& t, const std::vector<double>& y,
                  const PeakOptions& opts) {
  const auto peaks = find_peaks(t, y, opts);
  return peaks.empty() ? std::numeric_limits<double>::quiet_NaN() : peaks.front().value;
}

EffectiveEnergy effective_energy(const std::vector<double>& t, const std::vector<double>& ke,
                                 const PeakOptions& opts) {
  const auto peaks = find_peaks(t, ke, opts);
  EffectiveEnergy out;
  if (ke.empty()) return out;
  const double y_max = *std::max_element(ke.begin(), ke.end());
  const double threshold = std::max(opts.noise_floor_mgd, opts.settle_fraction * y_max);
  // settle_index = first sample of the final run below the threshold (n if the trace ends above).
  std::size_t settle_index = ke.size();
  while (settle_index > 0 && ke[settle_index - 1] < threshold) --settle_index;
  out.settled = settle_index < ke.size();
  if (out.settled) out.settle_time = t[settle_index];
  for (const Peak& p : peaks) {
    if (p.index >= settle_index) break;
    ++out.n_peaks;
    // crash: after the first peak keep the largest; last_peak: keep the latest.
    const bool take = !out.found || opts.rule == EffectiveRule::last_peak || out.n_peaks == 2 ||
                      p.value > out.value_mgd;
    out.found = true;
    if (!take) continue;
    out.value_mgd = p.value;
    out.time = p.time;
    out.index = static_cast<std::ptrdiff_t>(p.index);
  }
  return out;
}

std::vector<double> effective_energies(const EnergyTrace& trace, const PeakOptions& opts) {
  std::vector<double> e(static_cast<std::size_t>(std::max(trace.n_layers, 0)));
  for (int l = 0; l < trace.n_layers; ++l)
    e[static_cast<std::size_t>(l)] = effective_energy(trace.t, kinetic_energy(trace, l), opts).value_mgd;
  return e;
}

std::vector<double> first_peaks(const EnergyTrace& trace, const PeakOptions& opts) {
  std::vector<double> e(static_cast<std::size_t>(std::max(trace.n_layers, 0)));
  for (int l = 0; l < trace.n_layers; ++l)
    e[static_cast<std::size_t>(l)] = first_peak(trace.t, kinetic_energy(trace, l), opts);
  return e;
}

}  // namespace tapdem::analysis
