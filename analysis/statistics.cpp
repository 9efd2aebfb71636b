// Stepwise and ensemble statistics, parabolic peak location with fit or bootstrap errors, and the
// E_eff data collapse; the exact definitions are in docs/analysis.md.
#include "analysis/statistics.hpp"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <random>
#include <set>
#include <stdexcept>
#include <string>
#include <utility>

namespace tapdem::analysis {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kAmplitudeRelTol = 1e-9;

bool same_amplitude(double a, double b) {
  return std::abs(a - b) <= kAmplitudeRelTol * std::max(std::abs(a), std::abs(b));
}

struct MeanStd {
  double mean = kNaN, std = kNaN;
  int n = 0;
};

// Two-pass mean and sample (n - 1) standard deviation of the finite values.
template <class Get>
MeanStd mean_std(std::size_t count, Get get) {
  MeanStd r;
  double sum = 0;
  for (std::size_t i = 0; i < count; ++i) {
    const double v = get(i);
    if (std::isfinite(v)) { sum += v; ++r.n; }
  }
  if (r.n == 0) return r;
  r.mean = sum / r.n;
  if (r.n < 2) return r;
  double ss = 0;
  for (std::size_t i = 0; i < count; ++i) {
    const double v = get(i);
    if (std::isfinite(v)) ss += (v - r.mean) * (v - r.mean);
  }
  r.std = std::sqrt(ss / (r.n - 1));
  return r;
}

// Weighted least-squares parabola through sorted points idx[lo..hi], in u = (x - x_c) / scale.
struct WindowFit {
  enum class Status { ok, degenerate, convex, outside } status = Status::degenerate;
  double x = kNaN, y = kNaN, sigma = kNaN;   // vertex (x also set when outside)
};

WindowFit fit_window(const std::vector<double>& x, const std::vector<double>& y,
                     const std::vector<double>& y_err, const std::vector<std::size_t>& idx,
                     std::size_t lo, std::size_t hi, std::size_t centre) {
  WindowFit f;
  const std::size_t w = hi - lo + 1;
  const double xc = x[idx[centre]];
  const double scale = std::max(xc - x[idx[lo]], x[idx[hi]] - xc);
  if (!(scale > 0)) return f;

  // Errors that are zero or missing (e.g. Delta-phi of a frozen layer) get the smallest valid
  // error of the window, so one point cannot take infinite weight.
  double min_err = std::numeric_limits<double>::infinity();
  if (!y_err.empty())
    for (std::size_t k = lo; k <= hi; ++k) {
      const double e = y_err[idx[k]];
      if (std::isfinite(e) && e > 0) min_err = std::min(min_err, e);
    }
  const bool weighted = std::isfinite(min_err);

  // Normal equations accumulated in fixed-size 3x3 form: no dynamic-size Eigen GEMM (which
  // consults OpenMP) for a five-point fit.
  std::vector<Eigen::Vector3d> phi(w);
  std::vector<double> Y(w), W(w);
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  for (std::size_t k = lo; k <= hi; ++k) {
    const std::size_t r = k - lo;
    const double u = (x[idx[k]] - xc) / scale;
    phi[r] = Eigen::Vector3d(1.0, u, u * u);
    Y[r] = y[idx[k]];
    double e = 1.0;
    if (weighted) {
      e = y_err[idx[k]];
      if (!(std::isfinite(e) && e > 0)) e = min_err;
    }
    W[r] = 1.0 / (e * e);
    A += W[r] * phi[r] * phi[r].transpose();
    rhs += W[r] * Y[r] * phi[r];
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(A, Eigen::EigenvaluesOnly);
  const double ev_max = eig.eigenvalues().maxCoeff(), ev_min = eig.eigenvalues().minCoeff();
  if (!(ev_min > 1e-12 * ev_max)) return f;   // fewer than 3 distinct x in the window
  const Eigen::Matrix3d cov = A.inverse();
  const Eigen::Vector3d c = cov * rhs;
  if (!(c(2) < 0)) {                          // not concave: no maximum to refine
    f.status = WindowFit::Status::convex;
    return f;
  }
  const double u_v = -c(1) / (2 * c(2));
  f.x = xc + scale * u_v;
  const double u_lo = (x[idx[lo]] - xc) / scale, u_hi = (x[idx[hi]] - xc) / scale;
  if (!(u_v >= u_lo && u_v <= u_hi)) {
    f.status = WindowFit::Status::outside;
    return f;
  }

  double chi2 = 0;
  for (std::size_t r = 0; r < w; ++r) chi2 += W[r] * (Y[r] - phi[r].dot(c)) * (Y[r] - phi[r].dot(c));
  const int dof = static_cast<int>(w) - 3;
  double factor = 1.0;
  if (dof > 0) factor = weighted ? std::max(1.0, chi2 / dof) : chi2 / dof;
  // Delta method on u_v = -b / (2c) with the (b, c) block of the covariance.
  const Eigen::Vector2d J(-1.0 / (2 * c(2)), c(1) / (2 * c(2) * c(2)));
  const double var_u = J.dot(cov.block<2, 2>(1, 1) * J) * factor;
  f.status = WindowFit::Status::ok;
  f.y = c(0) - c(1) * c(1) / (4 * c(2));
  // Unweighted with no residual degrees of freedom leaves no noise estimate: the caller keeps
  // the half-spacing uncertainty.
  if (weighted || dof > 0) f.sigma = scale * std::sqrt(std::max(var_u, 0.0));
  return f;
}

}  // namespace

void TapSeries::validate() const {
  const std::size_t n = amplitude.size();
  if (n_layers <= 0) throw std::invalid_argument("tap series: n_layers must be positive");
  if (gamma.size() != n) throw std::invalid_argument("tap series: gamma needs one entry per tap");
  const std::size_t nl = n * static_cast<std::size_t>(n_layers);
  if (phi.size() != nl) throw std::invalid_argument("tap series: phi needs taps * n_layers entries");
  if (!e_eff_mgd.empty() && e_eff_mgd.size() != nl)
    throw std::invalid_argument("tap series: e_eff_mgd must be empty or taps * n_layers entries");
  if (!step.empty() && step.size() != n)
    throw std::invalid_argument("tap series: step must be empty or one entry per tap");
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(amplitude[i]) || !std::isfinite(gamma[i]))
      throw std::invalid_argument("tap series: non-finite amplitude or gamma at tap " +
                                  std::to_string(i));
}

StepStats stepwise_statistics(const TapSeries& series, int discard) {
  series.validate();
  if (discard < 0) throw std::invalid_argument("stepwise_statistics: discard must be >= 0");
  const std::size_t n = series.n_taps();
  const std::size_t nl = static_cast<std::size_t>(series.n_layers);

  // Step boundaries: a new step starts where the label (or the amplitude) changes.
  std::vector<std::size_t> starts;
  std::set<int> seen;
  for (std::size_t i = 0; i < n; ++i) {
    bool new_step = i == 0;
    if (i > 0) new_step = series.step.empty() ? !same_amplitude(series.amplitude[i], series.amplitude[i - 1])
                                              : series.step[i] != series.step[i - 1];
    if (!new_step) continue;
    if (!series.step.empty() && !seen.insert(series.step[i]).second)
      throw std::invalid_argument("stepwise_statistics: step " + std::to_string(series.step[i]) +
                                  " is not contiguous");
    starts.push_back(i);
  }

  StepStats out;
  out.n_layers = series.n_layers;
  const bool has_e = !series.e_eff_mgd.empty();
  for (std::size_t s = 0; s < starts.size(); ++s) {
    const std::size_t first = starts[s];
    const std::size_t end = s + 1 < starts.size() ? starts[s + 1] : n;
    const std::size_t count = end - first;
    const std::size_t kept_first = std::min(end, first + static_cast<std::size_t>(discard));
    const std::size_t kept = end - kept_first;
    out.amplitude.push_back(series.amplitude[first]);
    out.gamma.push_back(mean_std(count, [&](std::size_t i) { return series.gamma[first + i]; }).mean);
    out.first_tap.push_back(first);
    out.n_taps.push_back(static_cast<int>(count));
    out.n_kept.push_back(static_cast<int>(kept));
    for (std::size_t l = 0; l < nl; ++l) {
      const auto phi = mean_std(kept, [&](std::size_t i) { return series.phi[(kept_first + i) * nl + l]; });
      out.phi_mean.push_back(phi.mean);
      out.delta_phi.push_back(phi.std);
      if (has_e) {
        const auto e = mean_std(kept, [&](std::size_t i) { return series.e_eff_mgd[(kept_first + i) * nl + l]; });
        out.e_eff_mean.push_back(e.mean);
        out.e_eff_std.push_back(e.std);
      }
    }
  }
  return out;
}

MeanSem mean_and_sem(const std::vector<std::vector<double>>& realizations) {
  MeanSem out;
  if (realizations.empty()) return out;
  const std::size_t m = realizations.front().size();
  for (const auto& r : realizations)
    if (r.size() != m) throw std::invalid_argument("mean_and_sem: realizations differ in length");
  out.mean.resize(m);
  out.sem.resize(m);
  out.n.resize(m);
  for (std::size_t k = 0; k < m; ++k) {
    const auto ms = mean_std(realizations.size(), [&](std::size_t r) { return realizations[r][k]; });
    out.mean[k] = ms.mean;
    out.sem[k] = ms.n >= 2 ? ms.std / std::sqrt(static_cast<double>(ms.n)) : kNaN;
    out.n[k] = ms.n;
  }
  return out;
}

EnsembleStepStats ensemble_step_statistics(const std::vector<StepStats>& realizations) {
  if (realizations.empty()) throw std::invalid_argument("ensemble_step_statistics: no realizations");
  const StepStats& ref = realizations.front();
  bool has_e = true;
  for (const StepStats& r : realizations) {
    if (r.n_layers != ref.n_layers || r.n_steps() != ref.n_steps())
      throw std::invalid_argument("ensemble_step_statistics: realizations differ in steps or layers");
    for (std::size_t s = 0; s < ref.n_steps(); ++s)
      if (!same_amplitude(r.amplitude[s], ref.amplitude[s]))
        throw std::invalid_argument("ensemble_step_statistics: step " + std::to_string(s) +
                                    " has different amplitudes across realizations");
    has_e = has_e && !r.e_eff_mean.empty();
  }
  EnsembleStepStats out;
  out.n_layers = ref.n_layers;
  out.n_realizations = static_cast<int>(realizations.size());
  out.amplitude = ref.amplitude;
  std::vector<std::vector<double>> g, phi, dphi, e;
  for (const StepStats& r : realizations) {
    g.push_back(r.gamma);
    phi.push_back(r.phi_mean);
    dphi.push_back(r.delta_phi);
    if (has_e) e.push_back(r.e_eff_mean);
  }
  out.gamma = mean_and_sem(g).mean;
  out.phi = mean_and_sem(phi);
  out.delta_phi = mean_and_sem(dphi);
  if (has_e) out.e_eff = mean_and_sem(e);
  return out;
}

PeakPosition peak_position(const std::vector<double>& x, const std::vector<double>& y,
                           const std::vector<double>& y_err, const PeakFitOptions& opts) {
  if (x.size() != y.size() || (!y_err.empty() && y_err.size() != y.size()))
    throw std::invalid_argument("peak_position: x, y and y_err differ in length");
  if (opts.window < 3) throw std::invalid_argument("peak_position: window must be >= 3");

  // Finite points in x order; the window is taken in x, not in caller order.
  std::vector<std::size_t> idx;
  for (std::size_t i = 0; i < x.size(); ++i)
    if (std::isfinite(x[i]) && std::isfinite(y[i])) idx.push_back(i);
  PeakPosition out;
  if (idx.empty()) return out;
  std::stable_sort(idx.begin(), idx.end(), [&](std::size_t a, std::size_t b) { return x[a] < x[b]; });
  const std::size_t n = idx.size();
  std::size_t p = 0;
  for (std::size_t k = 1; k < n; ++k)
    if (y[idx[k]] > y[idx[p]]) p = k;

  out.i_max = static_cast<std::ptrdiff_t>(idx[p]);
  out.x = x[idx[p]];
  out.y = y[idx[p]];
  // Fallback uncertainty: half the mean spacing to the neighbours of the discrete maximum.
  if (n >= 2) {
    const double lo = x[idx[p > 0 ? p - 1 : p]], hi = x[idx[p + 1 < n ? p + 1 : p]];
    const int gaps = (p > 0) + (p + 1 < n);
    out.sigma_x = 0.5 * (hi - lo) / gaps;
  }

  const std::size_t w = std::min(static_cast<std::size_t>(opts.window), n);
  if (w < 3) return out;
  // The window starts centred on the maximum; when noise puts the argmax one point off the true
  // top, the vertex lands just outside, so the window may slide toward the vertex, but never so
  // far that it loses the discrete maximum.
  const std::size_t half = (w - 1) / 2;
  const std::size_t c_min = p - std::min(p, half), c_max = std::min(n - 1, p + half);
  std::size_t centre = p;
  for (int attempt = 0; attempt < 3; ++attempt) {
    const std::size_t lo = std::min(centre - std::min(centre, half), n - w);
    const WindowFit f = fit_window(x, y, y_err, idx, lo, lo + w - 1, centre);
    if (f.status == WindowFit::Status::ok) {
      out.fitted = true;
      out.x = f.x;
      out.y = f.y;
      if (std::isfinite(f.sigma)) out.sigma_x = f.sigma;
      return out;
    }
    if (f.status != WindowFit::Status::outside) return out;
    std::size_t next = centre;
    double best = std::numeric_limits<double>::infinity();
    for (std::size_t k = c_min; k <= c_max; ++k)
      if (std::abs(x[idx[k]] - f.x) < best) { best = std::abs(x[idx[k]] - f.x); next = k; }
    const std::size_t next_lo = std::min(next - std::min(next, half), n - w);
    if (next_lo == lo) return out;   // cannot move further toward the vertex
    centre = next;
  }
  return out;
}

PeakPosition peak_position_bootstrap(const std::vector<std::vector<double>>& x_by_real,
                                     const std::vector<std::vector<double>>& y_by_real,
                                     const PeakFitOptions& opts) {
  if (x_by_real.size() != y_by_real.size() || x_by_real.empty())
    throw std::invalid_argument("peak_position_bootstrap: need the same, non-zero number of x and y curves");
  const MeanSem mx = mean_and_sem(x_by_real), my = mean_and_sem(y_by_real);
  if (mx.mean.size() != my.mean.size())
    throw std::invalid_argument("peak_position_bootstrap: x and y curves differ in length");
  PeakPosition out = peak_position(mx.mean, my.mean, my.sem, opts);
  out.sigma_x = kNaN;
  const std::size_t R = x_by_real.size();
  if (R < 2 || opts.n_bootstrap < 2) return out;

  // mt19937_64's output sequence is fixed by the standard; the index map is ours (multiply-shift),
  // because std::uniform_int_distribution differs between standard libraries.
  std::mt19937_64 gen(opts.seed);
  std::vector<std::vector<double>> xs(R), ys(R);
  std::vector<double> positions;
  for (int b = 0; b < opts.n_bootstrap; ++b) {
    for (std::size_t r = 0; r < R; ++r) {
      const auto pick = static_cast<std::size_t>((static_cast<unsigned __int128>(gen()) * R) >> 64);
      xs[r] = x_by_real[pick];
      ys[r] = y_by_real[pick];
    }
    // The full-sample SEM weights every resample alike: a resample's own SEM is 0 wherever it
    // drew one realization R times.
    const PeakPosition pb = peak_position(mean_and_sem(xs).mean, mean_and_sem(ys).mean, my.sem, opts);
    if (!pb.fitted) ++out.n_bootstrap_fallback;
    if (std::isfinite(pb.x)) positions.push_back(pb.x);
  }
  out.sigma_x = mean_std(positions.size(), [&](std::size_t i) { return positions[i]; }).std;
  return out;
}

std::vector<LayerCurve> layer_curves(const std::vector<StepStats>& realizations) {
  const EnsembleStepStats ens = ensemble_step_statistics(realizations);
  if (ens.e_eff.mean.empty())
    throw std::invalid_argument("layer_curves: the step statistics carry no E_eff");
  const std::size_t nl = static_cast<std::size_t>(ens.n_layers), ns = ens.n_steps();
  std::vector<LayerCurve> curves(nl);
  for (std::size_t l = 0; l < nl; ++l) {
    LayerCurve& c = curves[l];
    c.gamma = ens.gamma;
    for (std::size_t s = 0; s < ns; ++s) {
      c.e_eff_mgd.push_back(ens.e_eff.mean[s * nl + l]);
      c.delta_phi.push_back(ens.delta_phi.mean[s * nl + l]);
      c.delta_phi_err.push_back(ens.delta_phi.sem[s * nl + l]);
    }
    for (const StepStats& r : realizations) {
      c.gamma_by_real.push_back(r.gamma);
      std::vector<double> e(ns), d(ns);
      for (std::size_t s = 0; s < ns; ++s) {
        e[s] = r.e_eff_mean[s * nl + l];
        d[s] = r.delta_phi[s * nl + l];
      }
      c.e_eff_by_real.push_back(std::move(e));
      c.delta_phi_by_real.push_back(std::move(d));
    }
  }
  return curves;
}

CollapseResult data_collapse(const std::vector<LayerCurve>& layers, const CollapseOptions& opts) {
  CollapseResult out;
  for (const LayerCurve& c : layers) {
    if (opts.bootstrap) {
      if (c.delta_phi_by_real.empty())
        throw std::invalid_argument("data_collapse: bootstrap needs per-realization curves");
      out.gamma_peaks.push_back(peak_position_bootstrap(c.gamma_by_real, c.delta_phi_by_real, opts.fit));
      out.e_eff_peaks.push_back(peak_position_bootstrap(c.e_eff_by_real, c.delta_phi_by_real, opts.fit));
    } else {
      out.gamma_peaks.push_back(peak_position(c.gamma, c.delta_phi, c.delta_phi_err, opts.fit));
      out.e_eff_peaks.push_back(peak_position(c.e_eff_mgd, c.delta_phi, c.delta_phi_err, opts.fit));
    }
  }
  std::vector<double> g, e, se;
  for (std::size_t l = 0; l < layers.size(); ++l)
    if (std::isfinite(out.gamma_peaks[l].x) && std::isfinite(out.e_eff_peaks[l].x)) {
      g.push_back(out.gamma_peaks[l].x);
      e.push_back(out.e_eff_peaks[l].x);
      se.push_back(out.e_eff_peaks[l].sigma_x);
    }
  const std::size_t L = e.size();
  out.n_layers_used = static_cast<int>(L);
  if (L == 0) return out;

  const auto ge = mean_std(L, [&](std::size_t i) { return g[i]; });
  const auto ee = mean_std(L, [&](std::size_t i) { return e[i]; });
  out.e_c_spread_mgd = ee.std;
  const double external = L >= 2 ? ee.std / std::sqrt(static_cast<double>(L)) : kNaN;
  const bool can_weight =
      opts.weighted_e_c && std::all_of(se.begin(), se.end(), [](double s) { return std::isfinite(s) && s > 0; });
  if (can_weight) {
    double sw = 0, swe = 0;
    for (std::size_t i = 0; i < L; ++i) {
      const double wi = 1.0 / (se[i] * se[i]);
      sw += wi;
      swe += wi * e[i];
    }
    out.e_c_mgd = swe / sw;
    // Layers scattering beyond their own errors make the internal error too small: take the larger.
    const double internal = 1.0 / std::sqrt(sw);
    out.e_c_sigma_mgd = std::isfinite(external) ? std::max(internal, external) : internal;
  } else {
    out.e_c_mgd = ee.mean;
    out.e_c_sigma_mgd = external;
  }
  out.gamma_rel_spread = ge.std / std::abs(ge.mean);
  out.e_eff_rel_spread = ee.std / std::abs(ee.mean);
  if (std::isfinite(out.gamma_rel_spread) && std::isfinite(out.e_eff_rel_spread)) {
    if (out.e_eff_rel_spread > 0)
      out.alignment_gain = out.gamma_rel_spread / out.e_eff_rel_spread;
    else if (out.gamma_rel_spread > 0)
      out.alignment_gain = std::numeric_limits<double>::infinity();
  }
  return out;
}

double rescaled_energy(double e_eff_mgd, double e_c_mgd, double z) {
  if (!(std::isfinite(z) && z > 0))
    throw std::invalid_argument("rescaled_energy: layer height z must be positive (m)");
  return (e_eff_mgd - e_c_mgd) / z;
}

std::vector<double> rescaled_energy(const std::vector<double>& e_eff_mgd, double e_c_mgd, double z) {
  std::vector<double> out(e_eff_mgd.size());
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = rescaled_energy(e_eff_mgd[i], e_c_mgd, z);
  return out;
}

}  // namespace tapdem::analysis
