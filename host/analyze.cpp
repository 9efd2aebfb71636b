// `tapdem analyze`: combines run directories into per-step / per-tap ensemble statistics, the E_eff data
// collapse, Ẽ and the kink of E_eff(Γ), and writes analysis.h5 with summary.csv and summary.md beside it.
#include "host/analyze.hpp"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <numeric>
#include <set>
#include <sstream>
#include <stdexcept>
#include <tuple>

#include "analysis/energy_trace.hpp"
#include "host/errors.hpp"
#include "host/h5util.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"

namespace tapdem {

namespace fs = std::filesystem;
using analysis::MeanSem;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kAmplitudeRelTol = 1e-9;  // as analysis/statistics: amplitudes read back from text

bool same_amplitude(double a, double b) {
  return std::abs(a - b) <= kAmplitudeRelTol * std::max(std::abs(a), std::abs(b));
}

std::string num(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

std::string canonical_dir(const std::string& dir) {
  std::error_code ec;
  const fs::path p = fs::weakly_canonical(fs::absolute(dir), ec);
  return ec ? fs::absolute(dir).lexically_normal().string() : p.string();
}

// ---------------------------------------------------------------- reading the run directories

struct Source {
  std::string dir, path;
  Scene scene;
  std::vector<TapSpec> schedule;
  std::vector<TapRecord> taps;
  std::vector<double> z_low, z_high;
};

Source load_source(const std::string& dir) {
  Source s;
  s.dir = canonical_dir(dir);
  std::error_code ec;
  if (!fs::exists(dir, ec)) throw InputError("RUNDIR '" + dir + "': no such directory");
  if (!fs::is_directory(dir, ec)) throw InputError("RUNDIR '" + dir + "': not a directory");
  s.path = ResultsFile::file_path(dir);
  if (!fs::exists(s.path, ec))
    throw InputError("RUNDIR '" + dir + "': holds no results.h5 (not a `tapdem run` directory)");
  std::string scene_text;
  {
    h5::File f = h5::open_file(s.path, false);
    if (!h5::has_attr(f.get(), "scene"))
      throw InputError("RUNDIR '" + dir + "': results.h5 has no root attribute 'scene'");
    scene_text = h5::read_attr_string(f.get(), "scene");
    h5::Group layers = h5::open_group(f.get(), "layers");
    s.z_low = h5::read_array<double>(layers.get(), "z_low");
    s.z_high = h5::read_array<double>(layers.get(), "z_high");
  }
  try {
    s.scene = parse_scene(scene_text, s.path + ":scene", {});
  } catch (const InputError& e) {
    throw InputError("RUNDIR '" + dir + "': the scene stored in results.h5 does not parse: " + e.what());
  }
  s.schedule = build_schedule(s.scene);
  s.taps = ResultsFile::read_taps(s.path);
  if (s.z_low.size() != s.z_high.size())
    throw IoError(s.path + ": /layers/z_low and /layers/z_high differ in length");
  return s;
}

using RealKey = std::pair<std::uint64_t, int>;  // (scene seed, realization): identifies a pile history

struct Entry {
  const TapRecord* rec;
  TapSpec spec;
};

struct Group {
  LegKind kind = LegKind::stepwise;
  std::string leg, direction;
  int leg_index = 0, discard = 0, source = 0;
  double d = 0, omega = 0, gravity = 0, rate = 0;
  std::map<RealKey, std::vector<Entry>> reals;
  std::map<int, double> label_amplitude;  // step label -> amplitude, checked across sources
  int unsettled = 0;
};

std::string direction_of(const Scene& s, const Leg& leg, const TapSpec& spec) {
  if (leg.kind == LegKind::fixed) return "fixed";
  if (leg.kind == LegKind::stepwise) return spec.reverse ? "increasing" : "decreasing";
  return leg.end.amplitude(s.omega, s.gravity) >= leg.start.amplitude(s.omega, s.gravity) ? "increasing"
                                                                                          : "decreasing";
}

// Per-layer values of one tap, NaN where the record has none.
std::vector<double> layer_values(const std::vector<double>& v, int L) {
  std::vector<double> out(static_cast<std::size_t>(L), kNaN);
  for (std::size_t l = 0; l < out.size() && l < v.size(); ++l) out[l] = v[l];
  return out;
}

double hump_indicator(double e, double fp) {
  if (!std::isfinite(e) || !std::isfinite(fp)) return kNaN;
  return e == fp ? 1.0 : 0.0;  // same peak of the same trace: bit-identical
}

// ---------------------------------------------------------------- statistics per group

// stepwise_statistics over one realization's taps, for a per-tap quantity with `width` columns.
analysis::StepStats step_stats(const std::vector<Entry>& taps, int width, int discard,
                               const std::function<double(const TapRecord&, int)>& value) {
  analysis::TapSeries ts;
  ts.n_layers = std::max(width, 1);  // the library needs a column; an empty layer set gets a NaN one
  for (const Entry& e : taps) {
    ts.amplitude.push_back(e.spec.amplitude);
    ts.gamma.push_back(e.rec->gamma);
    ts.step.push_back(e.spec.step);
    for (int l = 0; l < ts.n_layers; ++l) ts.phi.push_back(l < width ? value(*e.rec, l) : kNaN);
  }
  return analysis::stepwise_statistics(ts, discard);
}

StepBranch make_branch(const Group& g, int L, int bootstrap) {
  StepBranch b;
  b.leg = g.leg;
  b.direction = g.direction;
  b.kind = g.kind;
  b.leg_index = g.leg_index;
  b.discard = g.discard;
  b.mean_diameter = g.d;
  b.omega = g.omega;
  b.gravity = g.gravity;
  b.n_realizations = static_cast<int>(g.reals.size());
  for (const auto& [label, amp] : g.label_amplitude) {
    b.step.push_back(label);
    b.amplitude.push_back(amp);
  }
  const std::size_t S = b.step.size(), Lz = static_cast<std::size_t>(L);
  std::map<int, std::size_t> pos;
  for (std::size_t i = 0; i < S; ++i) pos[b.step[i]] = i;
  b.n_taps.assign(S, 0);
  b.n_kept.assign(S, 0);
  b.realizations.assign(S, 0);

  std::vector<std::vector<double>> gam, phi, dphi, eff, fp, hump, pile, dpile;
  for (const auto& [key, taps] : g.reals) {
    const auto st_phi = step_stats(taps, L, g.discard, [](const TapRecord& r, int l) {
      return l < static_cast<int>(r.phi.size()) ? r.phi[static_cast<std::size_t>(l)] : kNaN;
    });
    const auto st_e = step_stats(taps, L, g.discard, [](const TapRecord& r, int l) {
      return l < static_cast<int>(r.e_eff_mgd.size()) ? r.e_eff_mgd[static_cast<std::size_t>(l)] : kNaN;
    });
    const auto st_fp = step_stats(taps, L, g.discard, [](const TapRecord& r, int l) {
      return l < static_cast<int>(r.first_peak_mgd.size()) ? r.first_peak_mgd[static_cast<std::size_t>(l)]
                                                           : kNaN;
    });
    const auto st_h = step_stats(taps, L, g.discard, [](const TapRecord& r, int l) {
      const auto k = static_cast<std::size_t>(l);
      return hump_indicator(k < r.e_eff_mgd.size() ? r.e_eff_mgd[k] : kNaN,
                            k < r.first_peak_mgd.size() ? r.first_peak_mgd[k] : kNaN);
    });
    const auto st_p = step_stats(taps, 1, g.discard, [](const TapRecord& r, int) { return r.phi_pile; });
    const std::size_t W = static_cast<std::size_t>(std::max(L, 1));
    std::vector<double> rg(S, kNaN), rphi(S * Lz, kNaN), rd(S * Lz, kNaN), re(S * Lz, kNaN),
        rfp(S * Lz, kNaN), rh(S * Lz, kNaN), rp(S, kNaN), rdp(S, kNaN);
    for (std::size_t k = 0; k < st_phi.n_steps(); ++k) {
      const std::size_t i = pos.at(taps[st_phi.first_tap[k]].spec.step);
      rg[i] = st_phi.gamma[k];
      b.n_taps[i] = b.realizations[i] == 0 ? st_phi.n_taps[k] : std::min(b.n_taps[i], st_phi.n_taps[k]);
      b.n_kept[i] = b.realizations[i] == 0 ? st_phi.n_kept[k] : std::min(b.n_kept[i], st_phi.n_kept[k]);
      ++b.realizations[i];
      for (std::size_t l = 0; l < Lz; ++l) {
        rphi[i * Lz + l] = st_phi.phi_mean[k * W + l];
        rd[i * Lz + l] = st_phi.delta_phi[k * W + l];
        re[i * Lz + l] = st_e.phi_mean[k * W + l];
        rfp[i * Lz + l] = st_fp.phi_mean[k * W + l];
        rh[i * Lz + l] = st_h.phi_mean[k * W + l];
      }
      rp[i] = st_p.phi_mean[k];
      rdp[i] = st_p.delta_phi[k];
    }
    gam.push_back(rg);
    phi.push_back(rphi);
    dphi.push_back(rd);
    eff.push_back(re);
    fp.push_back(rfp);
    hump.push_back(rh);
    pile.push_back(rp);
    dpile.push_back(rdp);
  }
  b.gamma = analysis::mean_and_sem(gam).mean;
  b.phi = analysis::mean_and_sem(phi);
  b.delta_phi = analysis::mean_and_sem(dphi);
  b.e_eff = analysis::mean_and_sem(eff);
  b.first_peak = analysis::mean_and_sem(fp);
  b.single_hump = analysis::mean_and_sem(hump).mean;
  b.phi_pile = analysis::mean_and_sem(pile);
  b.delta_phi_pile = analysis::mean_and_sem(dpile);
  b.delta_phi_layer_mean.assign(S, kNaN);
  b.solid_body_mgd.assign(S, kNaN);
  for (std::size_t i = 0; i < S; ++i) {
    double sum = 0;
    int n = 0;
    for (std::size_t l = 0; l < Lz; ++l)
      if (std::isfinite(b.delta_phi.mean[i * Lz + l])) { sum += b.delta_phi.mean[i * Lz + l]; ++n; }
    if (n > 0) b.delta_phi_layer_mean[i] = sum / n;
    const double v = b.amplitude[i] * b.omega;
    b.solid_body_mgd[i] = v * v / (2 * b.gravity * b.mean_diameter);
  }

  // The collapse of this branch: one Δφ curve per layer, against Γ and against E_eff.
  std::vector<analysis::LayerCurve> curves(Lz);
  for (std::size_t l = 0; l < Lz; ++l) {
    analysis::LayerCurve& c = curves[l];
    for (std::size_t i = 0; i < S; ++i) {
      c.gamma.push_back(b.gamma[i]);
      c.e_eff_mgd.push_back(b.e_eff.mean[i * Lz + l]);
      c.delta_phi.push_back(b.delta_phi.mean[i * Lz + l]);
      c.delta_phi_err.push_back(b.delta_phi.sem[i * Lz + l]);
    }
    for (std::size_t r = 0; r < gam.size(); ++r) {
      std::vector<double> er(S), dr(S);
      for (std::size_t i = 0; i < S; ++i) {
        er[i] = eff[r][i * Lz + l];
        dr[i] = dphi[r][i * Lz + l];
      }
      c.gamma_by_real.push_back(gam[r]);
      c.e_eff_by_real.push_back(er);
      c.delta_phi_by_real.push_back(dr);
    }
  }
  analysis::CollapseOptions co;
  co.bootstrap = bootstrap > 0 && gam.size() >= 2;
  if (co.bootstrap) co.fit.n_bootstrap = bootstrap;
  b.collapse = analysis::data_collapse(curves, co);
  b.e_tilde.assign(S * Lz, kNaN);
  return b;
}

ContinuousLeg make_continuous(const Group& g, int L) {
  ContinuousLeg c;
  c.leg = g.leg;
  c.direction = g.direction;
  c.leg_index = g.leg_index;
  c.mean_diameter = g.d;
  c.omega = g.omega;
  c.gravity = g.gravity;
  c.rate_gamma_per_tap = g.rate;
  c.n_realizations = static_cast<int>(g.reals.size());
  for (const auto& [label, amp] : g.label_amplitude) {
    c.tap_in_leg.push_back(label);
    c.amplitude.push_back(amp);
  }
  const std::size_t T = c.tap_in_leg.size(), Lz = static_cast<std::size_t>(L);
  std::map<int, std::size_t> pos;
  for (std::size_t i = 0; i < T; ++i) pos[c.tap_in_leg[i]] = i;
  c.realizations.assign(T, 0);
  std::vector<std::vector<double>> gam, phi, eff, fp, hump, pile;
  for (const auto& [key, taps] : g.reals) {
    std::vector<double> rg(T, kNaN), rphi(T * Lz, kNaN), re(T * Lz, kNaN), rfp(T * Lz, kNaN),
        rh(T * Lz, kNaN), rp(T, kNaN);
    for (const Entry& e : taps) {
      const std::size_t i = pos.at(e.spec.step);
      ++c.realizations[i];
      rg[i] = e.rec->gamma;
      const auto ph = layer_values(e.rec->phi, L), ee = layer_values(e.rec->e_eff_mgd, L),
                 pk = layer_values(e.rec->first_peak_mgd, L);
      for (std::size_t l = 0; l < Lz; ++l) {
        rphi[i * Lz + l] = ph[l];
        re[i * Lz + l] = ee[l];
        rfp[i * Lz + l] = pk[l];
        rh[i * Lz + l] = hump_indicator(ee[l], pk[l]);
      }
      rp[i] = e.rec->phi_pile;
    }
    gam.push_back(rg);
    phi.push_back(rphi);
    eff.push_back(re);
    fp.push_back(rfp);
    hump.push_back(rh);
    pile.push_back(rp);
  }
  c.gamma = analysis::mean_and_sem(gam).mean;
  c.phi = analysis::mean_and_sem(phi);
  c.e_eff = analysis::mean_and_sem(eff);
  c.first_peak = analysis::mean_and_sem(fp);
  c.single_hump = analysis::mean_and_sem(hump).mean;
  c.phi_pile = analysis::mean_and_sem(pile);
  c.solid_body_mgd.resize(T);
  for (std::size_t i = 0; i < T; ++i) {
    const double v = c.amplitude[i] * c.omega;
    c.solid_body_mgd[i] = v * v / (2 * c.gravity * c.mean_diameter);
  }
  c.e_tilde.assign(T * Lz, kNaN);
  return c;
}

void fill_e_tilde(std::vector<double>& out, const std::vector<double>& e_eff, double e_c,
                  const std::vector<double>& z) {
  const std::size_t L = z.size();
  for (std::size_t i = 0; i < out.size() && L > 0; ++i) {
    const double zl = z[i % L];
    out[i] = std::isfinite(e_c) && zl > 0 ? analysis::rescaled_energy(e_eff[i], e_c, zl) : kNaN;
  }
}

// ---------------------------------------------------------------- traces and frames

TraceSummary summarize_trace(const Source& src, int source, const TapRecord& rec, int L,
                             std::vector<std::string>& warnings) {
  const TraceData td = ResultsFile::read_trace(src.path, rec.tap);
  TraceSummary s;
  s.source = source;
  s.leg = rec.leg >= 0 && rec.leg < static_cast<int>(src.scene.protocol.size())
              ? src.scene.protocol[static_cast<std::size_t>(rec.leg)].name
              : "";
  s.realization = rec.realization;
  s.tap = rec.tap;
  s.amplitude = td.amplitude;
  s.gamma = td.gamma;
  s.t = td.t;
  const std::size_t n = td.t.size(), Lz = static_cast<std::size_t>(L);
  const std::size_t Lt = n > 0 ? td.ke_trans_mgd.size() / n : 0;
  s.ke_mgd.assign(n * Lz, kNaN);
  s.ke_trans_mgd.assign(n * Lz, kNaN);
  s.pe_mgd.assign(n * Lz, kNaN);
  s.power.assign(n * Lz, kNaN);
  s.grains.assign(Lz, 0);
  s.e_eff_mgd.assign(Lz, kNaN);
  s.e_eff_time.assign(Lz, kNaN);
  s.first_peak_mgd.assign(Lz, kNaN);
  s.first_peak_time.assign(Lz, kNaN);
  s.n_peaks.assign(Lz, 0);
  if (Lt != Lz) {
    warnings.push_back(src.dir + ": trace of tap " + std::to_string(rec.tap) + " has " +
                       std::to_string(Lt) + " layers, the run " + std::to_string(L) + "; not used");
    return s;
  }
  for (std::size_t l = 0; l < Lz && l < td.grains.size(); ++l) s.grains[l] = td.grains[l];
  const bool has_rot = td.ke_rot_mgd.size() == n * Lz, has_pe = td.pe_mgd.size() == n * Lz;
  for (std::size_t l = 0; l < Lz; ++l) {
    std::vector<double> ke(n), mech(n);
    bool finite = true, pe_finite = has_pe;
    for (std::size_t k = 0; k < n; ++k) {
      // Total KE, rotation included: the energy a layer dissipates (analysis::KineticPart::total).
      ke[k] = td.ke_trans_mgd[k * Lz + l] + (has_rot ? td.ke_rot_mgd[k * Lz + l] : 0.0);
      s.ke_mgd[k * Lz + l] = ke[k];
      s.ke_trans_mgd[k * Lz + l] = td.ke_trans_mgd[k * Lz + l];
      finite = finite && std::isfinite(ke[k]);
      if (has_pe) {
        s.pe_mgd[k * Lz + l] = td.pe_mgd[k * Lz + l];
        mech[k] = ke[k] + td.pe_mgd[k * Lz + l];
        pe_finite = pe_finite && std::isfinite(mech[k]);
      }
    }
    if (!finite || n < 3) continue;  // an empty layer: nothing to find
    try {
      const analysis::EffectiveEnergy ee =
          analysis::effective_energy(td.t, ke, analysis::tap_peak_options());
      s.e_eff_mgd[l] = ee.value_mgd;
      s.e_eff_time[l] = ee.time;
      s.n_peaks[l] = ee.n_peaks;
      const auto peaks = analysis::find_peaks(td.t, ke, analysis::tap_peak_options());
      if (!peaks.empty()) {
        s.first_peak_mgd[l] = peaks.front().value;
        s.first_peak_time[l] = peaks.front().time;
      }
      if (pe_finite) {
        const auto p = analysis::derivative(td.t, mech);
        for (std::size_t k = 0; k < n; ++k) s.power[k * Lz + l] = p[k];
      }
    } catch (const std::invalid_argument& e) {
      warnings.push_back(src.dir + ": trace of tap " + std::to_string(rec.tap) + ", layer " +
                         std::to_string(l) + ": " + e.what());
    }
  }
  return s;
}

Snapshot read_snapshot(const Source& src, int source, std::int64_t tap, const std::string& relation) {
  const FrameData f = ResultsFile::read_frame(src.path, tap);
  Snapshot s;
  s.present = true;
  s.source = source;
  s.tap = tap;
  s.relation = relation;
  s.container_radius = f.container_radius;
  s.floor_z = f.floor_z;
  s.x = f.x;
  s.y = f.y;
  s.z = f.z;
  s.radius = f.radius;
  s.layer = f.layer.size() == f.x.size() ? f.layer : std::vector<std::int32_t>(f.x.size(), -1);
  s.speed.resize(f.x.size());
  const bool v = f.vx.size() == f.x.size();
  for (std::size_t i = 0; i < f.x.size(); ++i)
    s.speed[i] = v ? std::sqrt(f.vx[i] * f.vx[i] + f.vy[i] * f.vy[i] + f.vz[i] * f.vz[i]) : kNaN;
  return s;
}

}  // namespace

// ---------------------------------------------------------------- kink

KinkEstimate kink_estimate(const std::vector<double>& gamma, const std::vector<double>& e_eff_mgd) {
  KinkEstimate out;
  if (gamma.size() != e_eff_mgd.size()) throw std::invalid_argument("kink_estimate: sizes differ");
  std::vector<std::pair<double, double>> p;
  for (std::size_t i = 0; i < gamma.size(); ++i)
    if (std::isfinite(gamma[i]) && gamma[i] > 0 && std::isfinite(e_eff_mgd[i]) && e_eff_mgd[i] > 0)
      p.emplace_back(std::log(gamma[i]), std::log(e_eff_mgd[i]));
  std::sort(p.begin(), p.end());
  std::vector<double> xs;  // distinct ln Γ
  for (const auto& q : p)
    if (xs.empty() || q.first > xs.back()) xs.push_back(q.first);
  if (xs.size() < 5) return out;

  // Hinge model ln E = a + b1 min(u, 0) + b2 max(u, 0), u = ln Γ - ln Γ_k: linear in (a, b1, b2) for
  // a fixed Γ_k, so Γ_k is found by scanning, first over the data and then finely near the best.
  struct Fit {
    double sse = std::numeric_limits<double>::infinity(), b1 = kNaN, b2 = kNaN;
  };
  const auto fit = [&](double xk) {
    double m[3][3] = {}, r[3] = {};
    for (const auto& q : p) {
      const double u = q.first - xk, f[3] = {1.0, std::min(u, 0.0), std::max(u, 0.0)};
      for (int i = 0; i < 3; ++i) {
        r[i] += f[i] * q.second;
        for (int j = 0; j < 3; ++j) m[i][j] += f[i] * f[j];
      }
    }
    // Cramer's rule: the 3x3 normal matrix is non-singular with 2 distinct points on each side.
    const auto det3 = [](const double a[3][3]) {
      return a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
             a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
             a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    };
    Fit out_fit;
    const double d = det3(m);
    if (!(std::abs(d) > 0)) return out_fit;
    double coef[3];
    for (int c = 0; c < 3; ++c) {
      double mc[3][3];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) mc[i][j] = j == c ? r[i] : m[i][j];
      coef[c] = det3(mc) / d;
    }
    double sse = 0;
    for (const auto& q : p) {
      const double u = q.first - xk;
      const double e = q.second - (coef[0] + coef[1] * std::min(u, 0.0) + coef[2] * std::max(u, 0.0));
      sse += e * e;
    }
    out_fit.sse = sse;
    out_fit.b1 = coef[1];
    out_fit.b2 = coef[2];
    return out_fit;
  };
  // Candidates keep at least 2 distinct Γ strictly on each side.
  std::size_t best = 2;
  Fit best_fit;
  for (std::size_t k = 2; k + 2 < xs.size(); ++k) {
    const Fit f = fit(xs[k]);
    if (f.sse < best_fit.sse) { best_fit = f; best = k; }
  }
  if (!std::isfinite(best_fit.sse)) return out;
  double xk = xs[best];
  const double lo = xs[best - 1], hi = xs[best + 1];
  constexpr int kRefine = 64;  // sub-grid scan between the neighbouring data points
  for (int i = 1; i < 2 * kRefine; ++i) {
    const double x = lo + (hi - lo) * i / (2.0 * kRefine);
    const Fit f = fit(x);
    if (f.sse < best_fit.sse) { best_fit = f; xk = x; }
  }
  out.gamma = std::exp(xk);
  out.sigma = 0.25 * (std::exp(hi) - std::exp(lo));  // half the mean spacing of the neighbours
  out.slope_below = best_fit.b1;
  out.slope_above = best_fit.b2;
  out.rms_residual = std::sqrt(best_fit.sse / static_cast<double>(p.size()));
  for (const double x : xs) {
    out.n_below += x < xk;
    out.n_above += x > xk;
  }
  return out;
}

double solid_body_gamma(const std::vector<double>& gamma, const std::vector<double>& single_hump) {
  if (gamma.size() != single_hump.size()) throw std::invalid_argument("solid_body_gamma: sizes differ");
  std::vector<std::pair<double, double>> p;
  for (std::size_t i = 0; i < gamma.size(); ++i)
    if (std::isfinite(gamma[i]) && std::isfinite(single_hump[i])) p.emplace_back(gamma[i], single_hump[i]);
  std::sort(p.begin(), p.end());
  double top = kNaN;
  for (const auto& [g, h] : p) {
    if (h < 0.5) break;
    top = g;
  }
  return top;
}

// ---------------------------------------------------------------- aggregation

std::string default_analysis_path(const AnalyzeOptions& opts) {
  if (!opts.out.empty()) return opts.out;
  if (opts.run_dirs.empty()) throw InputError("analyze: no RUNDIR given");
  return (fs::path(opts.run_dirs.front()) / "analysis.h5").string();
}

Analysis analyze_runs(const AnalyzeOptions& opts) {
  if (opts.run_dirs.empty()) throw InputError("analyze: no RUNDIR given");
  if (opts.discard < -1) throw InputError("--discard " + std::to_string(opts.discard) + ": must be >= 0");
  if (opts.bootstrap < 0) throw InputError("--bootstrap " + std::to_string(opts.bootstrap) + ": must be >= 0");
  std::vector<Source> src;
  for (const std::string& d : opts.run_dirs) src.push_back(load_source(d));

  Analysis a;
  a.discard_option = opts.discard;
  a.bootstrap = opts.bootstrap;
  for (const Source& s : src) a.sources.push_back(s.dir);
  a.z_low = src.front().z_low;
  a.z_high = src.front().z_high;
  a.n_layers = static_cast<int>(a.z_low.size());
  for (std::size_t i = 1; i < src.size(); ++i) {
    bool same = src[i].z_low.size() == a.z_low.size();
    for (std::size_t l = 0; same && l < a.z_low.size(); ++l)
      same = std::abs(src[i].z_low[l] - a.z_low[l]) <= 1e-12 && std::abs(src[i].z_high[l] - a.z_high[l]) <= 1e-12;
    if (!same)
      throw InputError("RUNDIR '" + opts.run_dirs[i] + "': its layers differ from those of '" +
                       opts.run_dirs[0] + "'; only runs measured on the same layers can be combined");
  }
  const int L = a.n_layers;
  for (int l = 0; l < L; ++l) a.z_centre.push_back(0.5 * (a.z_low[l] + a.z_high[l]));
  a.mean_diameter = mean_diameter(src.front().scene);
  a.omega = src.front().scene.omega;
  a.gravity = src.front().scene.gravity;
  a.container_radius = 0.5 * src.front().scene.container_diameter;
  a.wall_band = src.front().scene.wall_band;

  // Group the taps by (kind, leg name, direction); within a group by realization.
  using GroupKey = std::tuple<int, std::string, std::string>;
  std::map<GroupKey, Group> groups;
  std::vector<GroupKey> order;
  std::map<std::tuple<std::uint64_t, int, std::string>, std::size_t> owner;  // duplicate check
  for (std::size_t si = 0; si < src.size(); ++si) {
    const Source& s = src[si];
    const auto N = static_cast<std::int64_t>(s.schedule.size());
    std::set<int> legs_seen;
    for (const TapRecord& rec : s.taps) {
      const std::int64_t idx = rec.tap - static_cast<std::int64_t>(rec.realization) * N;
      if (idx < 0 || idx >= N || s.schedule[static_cast<std::size_t>(idx)].leg != rec.leg ||
          s.schedule[static_cast<std::size_t>(idx)].step != rec.step)
        throw IoError(s.path + ": tap " + std::to_string(rec.tap) + " (realization " +
                      std::to_string(rec.realization) + ", leg " + std::to_string(rec.leg) + ", step " +
                      std::to_string(rec.step) + ") does not match the schedule of its scene");
      const TapSpec& spec = s.schedule[static_cast<std::size_t>(idx)];
      const Leg& leg = s.scene.protocol[static_cast<std::size_t>(spec.leg)];
      legs_seen.insert(spec.leg);
      const auto own = std::make_tuple(s.scene.seed, rec.realization, leg.name);
      if (const auto it = owner.find(own); it == owner.end()) owner[own] = si;
      else if (it->second != si)
        throw InputError("RUNDIR '" + opts.run_dirs[si] + "' and RUNDIR '" + opts.run_dirs[it->second] +
                         "' both hold realization " + std::to_string(rec.realization) + " of leg '" +
                         leg.name + "' with seed " + std::to_string(s.scene.seed) +
                         " (the same run given twice?)");
      const GroupKey key{static_cast<int>(leg.kind), leg.name, direction_of(s.scene, leg, spec)};
      auto [it, fresh] = groups.try_emplace(key);
      Group& g = it->second;
      if (fresh) {
        order.push_back(key);
        g.kind = leg.kind;
        g.leg = leg.name;
        g.direction = std::get<2>(key);
        g.leg_index = spec.leg;
        g.source = static_cast<int>(si);
        g.discard = leg.kind == LegKind::continuous ? 0 : (opts.discard >= 0 ? opts.discard : leg.discard);
        g.d = mean_diameter(s.scene);
        g.omega = s.scene.omega;
        g.gravity = s.scene.gravity;
        g.rate = std::abs(leg.delta.amplitude(s.scene.omega, s.scene.gravity)) * s.scene.omega *
                 s.scene.omega / s.scene.gravity;
      } else if (opts.discard < 0 && leg.kind != LegKind::continuous && leg.discard != g.discard &&
                 g.source != static_cast<int>(si)) {
        a.warnings.push_back("leg '" + leg.name + "': discard " + std::to_string(leg.discard) + " in '" +
                             opts.run_dirs[si] + "', " + std::to_string(g.discard) + " used (from '" +
                             opts.run_dirs[static_cast<std::size_t>(g.source)] + "')");
      }
      auto [lit, lfresh] = g.label_amplitude.try_emplace(spec.step, spec.amplitude);
      if (!lfresh && !same_amplitude(lit->second, spec.amplitude))
        throw InputError("RUNDIR '" + opts.run_dirs[si] + "': leg '" + leg.name + "' step " +
                         std::to_string(spec.step) + " has A = " + format_value(spec.amplitude) +
                         " m, another run of the same leg " + format_value(lit->second) +
                         " m; legs combined by name must have the same steps");
      g.reals[{s.scene.seed, rec.realization}].push_back({&rec, spec});
      if (!rec.settled) ++g.unsettled;
    }
    for (std::size_t li = 0; li < s.scene.protocol.size(); ++li)
      if (!legs_seen.count(static_cast<int>(li)))
        a.missing_legs.push_back(s.scene.protocol[li].name + " (" + to_string(s.scene.protocol[li].kind) +
                                 ") in " + s.dir);
  }
  for (auto& [key, g] : groups)
    for (auto& [rk, taps] : g.reals)
      std::stable_sort(taps.begin(), taps.end(),
                       [](const Entry& x, const Entry& y) { return x.rec->tap < y.rec->tap; });

  for (const GroupKey& key : order) {
    const Group& g = groups.at(key);
    if (g.unsettled > 0)
      a.warnings.push_back("leg '" + g.leg + "' (" + g.direction + "): " + std::to_string(g.unsettled) +
                           " taps reached settle.max_time before settling");
    if (g.kind == LegKind::continuous) a.continuous.push_back(make_continuous(g, L));
    else a.steps.push_back(make_branch(g, L, opts.bootstrap));
  }

  // E_c from the first stepwise decreasing branch that has a peak, else any stepwise branch.
  for (int pass = 0; pass < 2 && a.collapse_branch < 0; ++pass)
    for (std::size_t i = 0; i < a.steps.size(); ++i) {
      const StepBranch& b = a.steps[i];
      if (b.kind != LegKind::stepwise || b.collapse.n_layers_used == 0) continue;
      if (pass == 0 && b.direction != "decreasing") continue;
      a.collapse_branch = static_cast<int>(i);
      break;
    }
  if (a.collapse_branch >= 0) a.collapse = a.steps[static_cast<std::size_t>(a.collapse_branch)].collapse;
  const double e_c = a.collapse.e_c_mgd;
  for (StepBranch& b : a.steps) fill_e_tilde(b.e_tilde, b.e_eff.mean, e_c, a.z_centre);
  for (ContinuousLeg& c : a.continuous) fill_e_tilde(c.e_tilde, c.e_eff.mean, e_c, a.z_centre);

  // Kink and solid-body limit per layer, from every stepwise step and continuous tap.
  for (int l = 0; l < L; ++l) {
    std::vector<double> gs, es, hs;
    const auto add = [&](const std::vector<double>& gamma, const std::vector<double>& e,
                         const std::vector<double>& h) {
      for (std::size_t i = 0; i < gamma.size(); ++i) {
        gs.push_back(gamma[i]);
        es.push_back(e[i * static_cast<std::size_t>(L) + static_cast<std::size_t>(l)]);
        hs.push_back(h[i * static_cast<std::size_t>(L) + static_cast<std::size_t>(l)]);
      }
    };
    for (const StepBranch& b : a.steps) add(b.gamma, b.e_eff.mean, b.single_hump);
    for (const ContinuousLeg& c : a.continuous) add(c.gamma, c.e_eff.mean, c.single_hump);
    a.kinks.push_back(kink_estimate(gs, es));
    a.gamma_solid.push_back(solid_body_gamma(gs, hs));
  }

  // Traces: the one nearest the paper's Γ = 3.65 and others spread over Γ, at most max_traces.
  struct Cand {
    int source;
    const TapRecord* rec;
  };
  std::vector<Cand> cands;
  for (std::size_t si = 0; si < src.size(); ++si) {
    std::map<std::int64_t, const TapRecord*> by_tap;
    for (const TapRecord& r : src[si].taps) by_tap[r.tap] = &r;
    for (const std::int64_t t : ResultsFile::trace_taps(src[si].path))
      if (const auto it = by_tap.find(t); it != by_tap.end()) cands.push_back({static_cast<int>(si), it->second});
  }
  std::stable_sort(cands.begin(), cands.end(), [](const Cand& x, const Cand& y) { return x.rec->gamma < y.rec->gamma; });
  std::vector<std::size_t> pick;
  if (!cands.empty() && opts.max_traces > 0) {
    std::size_t primary = 0;
    for (std::size_t i = 1; i < cands.size(); ++i)
      if (std::abs(cands[i].rec->gamma - kPrimaryTraceGamma) < std::abs(cands[primary].rec->gamma - kPrimaryTraceGamma))
        primary = i;
    std::set<std::size_t> chosen{primary};
    const std::size_t m = static_cast<std::size_t>(opts.max_traces);
    if (cands.size() <= m) {
      for (std::size_t i = 0; i < cands.size(); ++i) chosen.insert(i);
    } else if (m > 1) {
      for (std::size_t k = 0; k < m - 1; ++k) chosen.insert(k * (cands.size() - 1) / (m - 2 > 0 ? m - 2 : 1));
    }
    pick.assign(chosen.begin(), chosen.end());
    for (std::size_t i = 0; i < pick.size(); ++i) {
      const Cand& c = cands[pick[i]];
      a.traces.push_back(summarize_trace(src[static_cast<std::size_t>(c.source)], c.source, *c.rec, L, a.warnings));
      if (pick[i] == primary) a.primary_trace = static_cast<int>(i);
    }
  }

  // Frames for the side view: the settled pile before the primary traced tap, and after it.
  if (a.primary_trace >= 0) {
    const TraceSummary& t = a.traces[static_cast<std::size_t>(a.primary_trace)];
    const Source& s = src[static_cast<std::size_t>(t.source)];
    const auto N = static_cast<std::int64_t>(s.schedule.size());
    const std::int64_t first = static_cast<std::int64_t>(t.realization) * N;
    std::int64_t before = -1;
    bool has_after = false;
    for (const std::int64_t f : ResultsFile::frame_taps(s.path)) {
      if (f >= first && f < t.tap) before = std::max(before, f);
      has_after = has_after || f == t.tap;
    }
    if (before >= 0) a.before = read_snapshot(s, t.source, before, before == t.tap - 1 ? "before" : "earlier");
    else if (has_after) a.before = read_snapshot(s, t.source, t.tap, "after");
    if (has_after) a.after = read_snapshot(s, t.source, t.tap, "after");
  } else {
    for (std::size_t si = 0; si < src.size() && !a.before.present; ++si) {
      const auto frames = ResultsFile::frame_taps(src[si].path);
      if (!frames.empty()) a.before = read_snapshot(src[si], static_cast<int>(si), frames.back(), "none");
    }
  }
  return a;
}

// ---------------------------------------------------------------- writing

namespace {

void put(hid_t g, const std::string& name, const std::vector<double>& v, std::size_t rows, std::size_t cols) {
  h5::write_array(g, name, v, {static_cast<hsize_t>(rows), static_cast<hsize_t>(cols)});
}
void put(hid_t g, const std::string& name, const MeanSem& m, std::size_t rows, std::size_t cols) {
  std::vector<double> mean = m.mean, sem = m.sem;
  mean.resize(rows * cols, kNaN);  // a group without realizations has empty MeanSems
  sem.resize(rows * cols, kNaN);
  put(g, name, mean, rows, cols);
  put(g, name + "_sem", sem, rows, cols);
}
void put1(hid_t g, const std::string& name, const MeanSem& m, std::size_t rows) {
  std::vector<double> mean = m.mean, sem = m.sem;
  mean.resize(rows, kNaN);
  sem.resize(rows, kNaN);
  h5::write_array(g, name, mean);
  h5::write_array(g, name + "_sem", sem);
}
std::vector<std::int32_t> i32(const std::vector<int>& v) { return {v.begin(), v.end()}; }

h5::Group ensure_group(hid_t loc, const std::string& name) {
  return h5::has_link(loc, name) ? h5::open_group(loc, name) : h5::create_group(loc, name);
}

void write_peaks(hid_t g, const std::string& prefix, const std::vector<analysis::PeakPosition>& p,
                 std::size_t L) {
  std::vector<double> x(L, kNaN), s(L, kNaN), y(L, kNaN);
  std::vector<std::int8_t> fitted(L, 0);
  for (std::size_t l = 0; l < L && l < p.size(); ++l) {
    x[l] = p[l].x;
    s[l] = p[l].sigma_x;
    y[l] = p[l].y;
    fitted[l] = p[l].fitted ? 1 : 0;
  }
  h5::write_array(g, prefix, x);
  h5::write_array(g, prefix + "_sigma", s);
  h5::write_array(g, prefix + "_height", y);
  h5::write_array(g, prefix + "_fitted", fitted);
}

void write_collapse(hid_t g, const analysis::CollapseResult& c, std::size_t L) {
  write_peaks(g, "gamma_peak", c.gamma_peaks, L);
  write_peaks(g, "e_peak_mgd", c.e_eff_peaks, L);
  h5::write_attr(g, "e_c_mgd", c.e_c_mgd);
  h5::write_attr(g, "e_c_sigma_mgd", c.e_c_sigma_mgd);
  h5::write_attr(g, "e_c_spread_mgd", c.e_c_spread_mgd);
  h5::write_attr(g, "alignment_gain", c.alignment_gain);
  h5::write_attr(g, "gamma_rel_spread", c.gamma_rel_spread);
  h5::write_attr(g, "e_eff_rel_spread", c.e_eff_rel_spread);
  h5::write_attr<std::int64_t>(g, "n_layers_used", c.n_layers_used);
}

void write_snapshot(hid_t loc, const std::string& name, const Snapshot& s) {
  if (!s.present) return;
  h5::Group g = h5::create_group(loc, name);
  h5::write_attr<std::int64_t>(g.get(), "source", s.source);
  h5::write_attr<std::int64_t>(g.get(), "tap", s.tap);
  h5::write_attr(g.get(), "relation", s.relation);
  h5::write_attr(g.get(), "container_radius", s.container_radius);
  h5::write_attr(g.get(), "floor_z", s.floor_z);
  h5::write_array(g.get(), "x", s.x);
  h5::write_array(g.get(), "y", s.y);
  h5::write_array(g.get(), "z", s.z);
  h5::write_array(g.get(), "radius", s.radius);
  h5::write_array(g.get(), "speed", s.speed);
  h5::write_array(g.get(), "layer", s.layer);
}

std::string join(const std::vector<std::string>& v, const char* sep) {
  std::string out;
  for (std::size_t i = 0; i < v.size(); ++i) out += (i ? sep : "") + v[i];
  return out;
}


// Where a branch lives in analysis.h5 (appended piecewise: GCC 12 warns falsely on "lit" + string&&).
std::string group_path(const StepBranch& b) {
  std::string p = b.kind == LegKind::fixed ? "/fixed/" : "/stepwise/";
  p += b.leg;
  if (b.kind != LegKind::fixed) p += "/" + b.direction;
  return p;
}

std::string protocol_name(const StepBranch& b) {
  return b.kind == LegKind::fixed ? b.leg + " (fixed)" : b.leg + " (stepwise, " + b.direction + ")";
}
std::string protocol_name(const ContinuousLeg& c) { return c.leg + " (continuous, " + c.direction + ")"; }

// Final φ of a protocol: its last step (stepwise) or last tap (continuous) that has any value.
template <class G>
std::size_t last_row(const G& g, std::size_t rows, std::size_t L) {
  for (std::size_t i = rows; i-- > 0;) {
    bool any = std::isfinite(g.phi_pile.mean[i]);
    for (std::size_t l = 0; l < L && !any; ++l) any = std::isfinite(g.phi.mean[i * L + l]);
    if (any) return i;
  }
  return rows;
}

}  // namespace

void write_analysis_h5(const Analysis& a, const std::string& path) {
  const std::string tmp = path + ".tmp";
  std::error_code ec;
  fs::remove(tmp, ec);
  const std::size_t L = static_cast<std::size_t>(a.n_layers);
  {
    h5::File f = h5::create_file(tmp, false);
    const hid_t root = f.get();
    h5::write_attr(root, "format", std::string(kAnalysisFormat));
    h5::write_attr<std::int64_t>(root, "format_version", kAnalysisFormatVersion);
    h5::write_attr(root, "tapdem_version", std::string(kTapdemVersion));
    h5::write_attr(root, "sources", join(a.sources, "\n"));
    h5::write_attr<std::int64_t>(root, "discard_option", a.discard_option);
    h5::write_attr<std::int64_t>(root, "bootstrap", a.bootstrap);
    h5::write_attr<std::int64_t>(root, "n_layers", a.n_layers);
    h5::write_attr(root, "mean_diameter", a.mean_diameter);
    h5::write_attr(root, "omega", a.omega);
    h5::write_attr(root, "gravity", a.gravity);
    h5::write_attr(root, "container_radius", a.container_radius);
    h5::write_attr(root, "wall_band", a.wall_band);
    h5::write_attr(root, "e_c_mgd", a.collapse.e_c_mgd);
    h5::write_attr(root, "e_c_sigma_mgd", a.collapse.e_c_sigma_mgd);
    h5::write_attr(root, "e_c_spread_mgd", a.collapse.e_c_spread_mgd);
    h5::write_attr(root, "alignment_gain", a.collapse.alignment_gain);
    h5::write_attr(root, "collapse_source",
                   a.collapse_branch >= 0 ? group_path(a.steps[static_cast<std::size_t>(a.collapse_branch)])
                                          : std::string());
    h5::write_attr<std::int64_t>(root, "primary_trace", a.primary_trace);
    h5::write_attr(root, "missing_legs", join(a.missing_legs, "\n"));
    h5::write_attr(root, "warnings", join(a.warnings, "\n"));

    {
      h5::Group g = h5::create_group(root, "layers");
      h5::write_array(g.get(), "z_low", a.z_low);
      h5::write_array(g.get(), "z_high", a.z_high);
      h5::write_array(g.get(), "z_centre", a.z_centre);
    }
    for (const StepBranch& b : a.steps) {
      const bool fixed = b.kind == LegKind::fixed;
      h5::Group kind = ensure_group(root, fixed ? "fixed" : "stepwise");
      h5::Group leg = ensure_group(kind.get(), b.leg);
      h5::Group gg = fixed ? h5::Group() : h5::create_group(leg.get(), b.direction);
      const hid_t g = fixed ? leg.get() : gg.get();
      const std::size_t S = b.n_steps();
      h5::write_attr<std::int64_t>(g, "leg_index", b.leg_index);
      h5::write_attr<std::int64_t>(g, "discard", b.discard);
      h5::write_attr<std::int64_t>(g, "n_realizations", b.n_realizations);
      h5::write_attr(g, "direction", b.direction);
      h5::write_attr(g, "mean_diameter", b.mean_diameter);
      h5::write_array(g, "step", i32(b.step));
      h5::write_array(g, "amplitude", b.amplitude);
      h5::write_array(g, "gamma", b.gamma);
      h5::write_array(g, "n_taps", i32(b.n_taps));
      h5::write_array(g, "n_kept", i32(b.n_kept));
      h5::write_array(g, "realizations", i32(b.realizations));
      put(g, "phi", b.phi, S, L);
      put(g, "delta_phi", b.delta_phi, S, L);
      put(g, "e_eff_mgd", b.e_eff, S, L);
      put(g, "first_peak_mgd", b.first_peak, S, L);
      put(g, "single_hump", b.single_hump, S, L);
      put(g, "e_tilde", b.e_tilde, S, L);
      put1(g, "phi_pile", b.phi_pile, S);
      put1(g, "delta_phi_pile", b.delta_phi_pile, S);
      h5::write_array(g, "delta_phi_layer_mean", b.delta_phi_layer_mean);
      h5::write_array(g, "solid_body_mgd", b.solid_body_mgd);
      h5::Group c = h5::create_group(g, "collapse");
      write_collapse(c.get(), b.collapse, L);
    }
    for (const ContinuousLeg& c : a.continuous) {
      h5::Group kind = ensure_group(root, "continuous");
      h5::Group g = h5::create_group(kind.get(), c.leg);
      const std::size_t T = c.n_taps();
      h5::write_attr<std::int64_t>(g.get(), "leg_index", c.leg_index);
      h5::write_attr<std::int64_t>(g.get(), "n_realizations", c.n_realizations);
      h5::write_attr(g.get(), "direction", c.direction);
      h5::write_attr(g.get(), "rate_gamma_per_tap", c.rate_gamma_per_tap);
      h5::write_attr(g.get(), "mean_diameter", c.mean_diameter);
      h5::write_array(g.get(), "tap_in_leg", i32(c.tap_in_leg));
      h5::write_array(g.get(), "amplitude", c.amplitude);
      h5::write_array(g.get(), "gamma", c.gamma);
      h5::write_array(g.get(), "realizations", i32(c.realizations));
      put(g.get(), "phi", c.phi, T, L);
      put(g.get(), "e_eff_mgd", c.e_eff, T, L);
      put(g.get(), "first_peak_mgd", c.first_peak, T, L);
      put(g.get(), "single_hump", c.single_hump, T, L);
      put(g.get(), "e_tilde", c.e_tilde, T, L);
      put1(g.get(), "phi_pile", c.phi_pile, T);
      h5::write_array(g.get(), "solid_body_mgd", c.solid_body_mgd);
    }
    {
      h5::Group g = h5::create_group(root, "collapse");
      write_collapse(g.get(), a.collapse, L);
      std::vector<double> kg(L, kNaN), ks(L, kNaN), sb(L, kNaN), sa(L, kNaN), rms(L, kNaN);
      for (std::size_t l = 0; l < L && l < a.kinks.size(); ++l) {
        kg[l] = a.kinks[l].gamma;
        ks[l] = a.kinks[l].sigma;
        sb[l] = a.kinks[l].slope_below;
        sa[l] = a.kinks[l].slope_above;
        rms[l] = a.kinks[l].rms_residual;
      }
      h5::Group k = h5::create_group(root, "kink");
      h5::write_array(k.get(), "gamma_kink", kg);
      h5::write_array(k.get(), "gamma_kink_sigma", ks);
      h5::write_array(k.get(), "slope_below", sb);
      h5::write_array(k.get(), "slope_above", sa);
      h5::write_array(k.get(), "rms_residual", rms);
      std::vector<double> solid = a.gamma_solid;
      solid.resize(L, kNaN);
      h5::write_array(k.get(), "gamma_solid", solid);
    }
    {
      h5::Group g = h5::create_group(root, "traces");
      for (std::size_t i = 0; i < a.traces.size(); ++i) {
        const TraceSummary& t = a.traces[i];
        std::string name = std::to_string(i);
        name.insert(0, name.size() < 3 ? 3 - name.size() : 0, '0');
        h5::Group tg = h5::create_group(g.get(), name);
        h5::write_attr<std::int64_t>(tg.get(), "source", t.source);
        h5::write_attr(tg.get(), "leg", t.leg);
        h5::write_attr<std::int64_t>(tg.get(), "realization", t.realization);
        h5::write_attr<std::int64_t>(tg.get(), "tap", t.tap);
        h5::write_attr(tg.get(), "amplitude", t.amplitude);
        h5::write_attr(tg.get(), "gamma", t.gamma);
        const std::size_t n = t.t.size();
        h5::write_array(tg.get(), "t", t.t);
        put(tg.get(), "ke_mgd", t.ke_mgd, n, L);
        put(tg.get(), "ke_trans_mgd", t.ke_trans_mgd, n, L);
        put(tg.get(), "pe_mgd", t.pe_mgd, n, L);
        put(tg.get(), "power", t.power, n, L);
        h5::write_array(tg.get(), "grains", i32(t.grains));
        h5::write_array(tg.get(), "e_eff_mgd", t.e_eff_mgd);
        h5::write_array(tg.get(), "e_eff_time", t.e_eff_time);
        h5::write_array(tg.get(), "first_peak_mgd", t.first_peak_mgd);
        h5::write_array(tg.get(), "first_peak_time", t.first_peak_time);
        h5::write_array(tg.get(), "n_peaks", i32(t.n_peaks));
      }
    }
    if (a.before.present || a.after.present) {
      h5::Group g = h5::create_group(root, "snapshot");
      write_snapshot(g.get(), "before", a.before);
      write_snapshot(g.get(), "after", a.after);
    }
    h5::flush(root);
    if (f.close() < 0) throw IoError(tmp + ": cannot close (disk full?)");
  }
  fs::rename(tmp, path, ec);
  if (ec) throw IoError(path + ": cannot replace with " + tmp + " (" + ec.message() + ")");
}

std::string summary_csv(const Analysis& a) {
  std::ostringstream o;
  o << "quantity,protocol,layer,value,uncertainty,unit\n";
  const std::size_t L = static_cast<std::size_t>(a.n_layers);
  const std::string src = a.collapse_branch >= 0 ? protocol_name(a.steps[static_cast<std::size_t>(a.collapse_branch)]) : "";
  const auto row = [&](const std::string& q, const std::string& p, const std::string& layer, double v, double u,
                       const std::string& unit) {
    const auto quote = [](const std::string& s) {
      return s.find_first_of(",\"") == std::string::npos ? s : "\"" + s + "\"";
    };
    o << q << "," << quote(p) << "," << layer << "," << num(v) << "," << num(u) << "," << unit << "\n";
  };
  const auto& c = a.collapse;
  row("e_c", src, "", c.e_c_mgd, c.e_c_sigma_mgd, "mgd");
  row("e_c_spread", src, "", c.e_c_spread_mgd, kNaN, "mgd");
  row("alignment_gain", src, "", c.alignment_gain, kNaN, "1");
  row("n_layers_used", src, "", c.n_layers_used, kNaN, "1");
  for (std::size_t l = 0; l < L; ++l) {
    const std::string n = std::to_string(l + 1);
    const auto gp = l < c.gamma_peaks.size() ? c.gamma_peaks[l] : analysis::PeakPosition{};
    const auto ep = l < c.e_eff_peaks.size() ? c.e_eff_peaks[l] : analysis::PeakPosition{};
    row("gamma_peak", src, n, gp.x, gp.sigma_x, "1");
    row("gamma_peak_fitted", src, n, gp.fitted ? 1 : 0, kNaN, "1");
    row("e_peak", src, n, ep.x, ep.sigma_x, "mgd");
    row("e_peak_fitted", src, n, ep.fitted ? 1 : 0, kNaN, "1");
    row("gamma_kink", "all", n, a.kinks[l].gamma, a.kinks[l].sigma, "1");
    row("gamma_solid", "all", n, a.gamma_solid[l], kNaN, "1");
  }
  for (const StepBranch& b : a.steps) {
    const std::size_t i = last_row(b, b.n_steps(), L);
    if (i >= b.n_steps()) continue;
    for (std::size_t l = 0; l < L; ++l)
      row("final_phi", protocol_name(b), std::to_string(l + 1), b.phi.mean[i * L + l], b.phi.sem[i * L + l], "1");
    row("final_phi", protocol_name(b), "pile", b.phi_pile.mean[i], b.phi_pile.sem[i], "1");
  }
  for (const ContinuousLeg& cl : a.continuous) {
    const std::size_t i = last_row(cl, cl.n_taps(), L);
    if (i >= cl.n_taps()) continue;
    for (std::size_t l = 0; l < L; ++l)
      row("final_phi", protocol_name(cl), std::to_string(l + 1), cl.phi.mean[i * L + l], cl.phi.sem[i * L + l], "1");
    row("final_phi", protocol_name(cl), "pile", cl.phi_pile.mean[i], cl.phi_pile.sem[i], "1");
  }
  return o.str();
}

std::string summary_md(const Analysis& a) {
  std::ostringstream o;
  const std::size_t L = static_cast<std::size_t>(a.n_layers);
  const auto pm = [](double v, double s) {
    if (!std::isfinite(v)) return std::string("–");
    return std::isfinite(s) ? num(v) + " ± " + num(s) : num(v);
  };
  o << "# Analysis summary\n\n";
  o << "Runs: " << join(a.sources, ", ") << ".\n\n";
  const auto& c = a.collapse;
  if (a.collapse_branch >= 0) {
    o << "Transition energy E_c = " << pm(c.e_c_mgd, c.e_c_sigma_mgd) << " m g d (spread across layers "
      << num(c.e_c_spread_mgd) << " m g d, " << c.n_layers_used << " layers), alignment gain "
      << num(c.alignment_gain) << ", from " << protocol_name(a.steps[static_cast<std::size_t>(a.collapse_branch)])
      << ".\n\n";
  } else {
    o << "No stepwise branch has a Δφ peak: E_c and Ẽ are not defined (NaN).\n\n";
  }
  o << "Layers are numbered from 1 at the bottom. Peaks are the Δφ maxima (± 1σ); * marks a discrete "
       "argmax (no acceptable parabola, e.g. a maximum at the end of the range), σ then half the step "
       "spacing. Γ kink: change point of ln E_eff vs ln Γ; Γ solid-body: highest Γ up to which E_eff is "
       "a single hump (docs/analysis.md).\n\n";
  o << "| layer | z centre (mm) | Γ at Δφ peak | E_eff at Δφ peak (m g d) | Γ kink | Γ solid-body |\n";
  o << "|---|---|---|---|---|---|\n";
  for (std::size_t l = 0; l < L; ++l) {
    const auto gp = l < c.gamma_peaks.size() ? c.gamma_peaks[l] : analysis::PeakPosition{};
    const auto ep = l < c.e_eff_peaks.size() ? c.e_eff_peaks[l] : analysis::PeakPosition{};
    const auto star = [](const analysis::PeakPosition& p) { return std::isfinite(p.x) && !p.fitted ? " *" : ""; };
    o << "| " << l + 1 << " | " << num(1e3 * a.z_centre[l]) << " | " << pm(gp.x, gp.sigma_x) << star(gp) << " | "
      << pm(ep.x, ep.sigma_x) << star(ep) << " | " << pm(a.kinks[l].gamma, a.kinks[l].sigma) << " | "
      << pm(a.gamma_solid[l], kNaN) << " |\n";
  }
  // Final φ: one column per protocol, one row per layer and the pile.
  std::vector<std::string> names;
  std::vector<std::vector<std::string>> cols;
  const auto add = [&](const std::string& name, const auto& g, std::size_t rows) {
    const std::size_t i = last_row(g, rows, L);
    std::vector<std::string> col;
    for (std::size_t l = 0; l < L; ++l)
      col.push_back(i < rows ? pm(g.phi.mean[i * L + l], g.phi.sem[i * L + l]) : "–");
    col.push_back(i < rows ? pm(g.phi_pile.mean[i], g.phi_pile.sem[i]) : "–");
    names.push_back(name);
    cols.push_back(col);
  };
  for (const StepBranch& b : a.steps) add(protocol_name(b), b, b.n_steps());
  for (const ContinuousLeg& cl : a.continuous) add(protocol_name(cl), cl, cl.n_taps());
  o << "\n## Final packing fraction per protocol\n\n";
  if (names.empty()) {
    o << "No protocol has recorded taps.\n";
  } else {
    o << "Last step (stepwise: mean over its kept taps) or last tap (continuous), mean ± SEM over "
         "realizations.\n\n| layer |";
    for (const auto& n : names) o << " " << n << " |";
    o << "\n|---|";
    for (std::size_t k = 0; k < names.size(); ++k) o << "---|";
    o << "\n";
    for (std::size_t l = 0; l <= L; ++l) {
      o << "| " << (l < L ? std::to_string(l + 1) : std::string("pile")) << " |";
      for (const auto& col : cols) o << " " << col[l] << " |";
      o << "\n";
    }
  }
  if (!a.missing_legs.empty()) o << "\nLegs without recorded taps: " << join(a.missing_legs, "; ") << ".\n";
  if (!a.warnings.empty()) {
    o << "\nWarnings:\n\n";
    for (const auto& w : a.warnings) o << "- " << w << "\n";
  }
  return o.str();
}

std::string run_analyze(const AnalyzeOptions& opts) {
  const Analysis a = analyze_runs(opts);
  const std::string path = default_analysis_path(opts);
  const fs::path dir = fs::path(path).parent_path();
  std::error_code ec;
  if (!dir.empty() && !fs::is_directory(dir, ec))
    throw IoError(path + ": directory " + dir.string() + " does not exist");
  write_analysis_h5(a, path);
  write_text_atomically((dir / "summary.csv").string(), summary_csv(a));
  write_text_atomically((dir / "summary.md").string(), summary_md(a));
  return path;
}

std::string analysis_staleness(const std::string& path, const AnalyzeOptions& opts) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return path + " does not exist";
  const fs::path dir = fs::path(path).parent_path();
  for (const char* f : {"summary.csv", "summary.md"})
    if (!fs::exists(dir / f, ec)) return (dir / f).string() + " does not exist";
  try {
    h5::File f = h5::open_file(path, false);
    if (!h5::has_attr(f.get(), "format") || h5::read_attr_string(f.get(), "format") != kAnalysisFormat)
      return path + " is not a tapdem analysis file";
    if (h5::read_attr<std::int64_t>(f.get(), "format_version") != kAnalysisFormatVersion)
      return path + " has another format version";
    std::vector<std::string> want;
    for (const auto& d : opts.run_dirs) want.push_back(canonical_dir(d));
    if (h5::read_attr_string(f.get(), "sources") != join(want, "\n")) return path + " analysed other run directories";
    if (h5::read_attr<std::int64_t>(f.get(), "discard_option") != opts.discard ||
        h5::read_attr<std::int64_t>(f.get(), "bootstrap") != opts.bootstrap)
      return path + " was made with other --discard / --bootstrap";
  } catch (const IoError& e) {
    return e.what();
  }
  const auto t = fs::last_write_time(path, ec);
  for (const auto& d : opts.run_dirs) {
    const std::string r = ResultsFile::file_path(d);
    if (!fs::exists(r, ec)) return r + " does not exist";
    if (fs::last_write_time(r, ec) > t) return r + " is newer than " + path;
  }
  return "";
}

}  // namespace tapdem
