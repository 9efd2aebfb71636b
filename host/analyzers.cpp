// The analyzers a scene can enable: Voronoi packing fraction per layer, and the per-layer energy
// traces of a tap with E_eff (last kinetic-energy peak) and the first peak.
#include <cmath>
#include <limits>

#include "analysis/energy_trace.hpp"
#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"

namespace tapdem {

analysis::Frame make_frame(System& sys, int pile) {
  sys.sync_to_host();
  // Grains in id order with ids local to the pile: the frame of a pile does not depend on memory
  // order or on the batch it runs in.
  const int q = pile < 0 ? 0 : pile;
  const std::size_t per = static_cast<std::size_t>(sys.pile_size());
  const std::size_t first = static_cast<std::size_t>(q) * per;
  const auto& at = sys.index_of_id();
  analysis::Frame f;
  auto take = [&](std::vector<double>& dst, const std::vector<real>& src) {
    dst.resize(per);
    for (std::size_t k = 0; k < per; ++k) dst[k] = src[static_cast<std::size_t>(at[first + k])];
  };
  take(f.x, sys.x());
  take(f.y, sys.y());
  take(f.z, sys.z());
  take(f.radius, sys.radius());
  take(f.vx, sys.vx());
  take(f.vy, sys.vy());
  take(f.vz, sys.vz());
  f.id.resize(per);
  for (std::size_t k = 0; k < per; ++k) f.id[k] = static_cast<int>(k);
  f.container_radius = sys.config().container_radius;
  f.floor_z = sys.container_z(q);
  return f;
}

analysis::LayerSpec layer_spec(const Scene& s) {
  analysis::LayerSpec l;
  l.z_min = s.layer_z_min;
  l.z_max = s.layer_z_max;
  l.n = s.layers;
  l.wall_band = s.wall_band;
  return l;
}

namespace {

class PackingAnalyzer final : public Analyzer {
 public:
  explicit PackingAnalyzer(const Scene& s) : spec_(layer_spec(s)), radius_(0.5 * s.container_diameter) {}
  void after_tap(const TapContext&, const analysis::Frame& f, TapRecord& rec, ResultsFile&) override {
    const analysis::LayerResult r = analysis::analyse_layers(f, spec_, radius_, f.floor_z);
    rec.phi = r.phi;
    rec.phi_pile = r.phi_region;
    rec.grains_per_layer.assign(r.grains.begin(), r.grains.end());
  }

 private:
  analysis::LayerSpec spec_;
  double radius_;
};

// Labels grains by the layer they occupy before the tap, samples per-layer mean energies per grain
// (m g d of the mean grain) during the tap, and finds the peaks once the pile has settled.
class EnergyAnalyzer final : public Analyzer {
 public:
  explicit EnergyAnalyzer(const Scene& s)
      : spec_(layer_spec(s)), radius_(0.5 * s.container_diameter), mgd_(mgd(s)),
        interval_(s.trace_interval), every_(s.trace_every), list_(s.trace_taps) {}

  void before_tap(const TapContext& ctx, const analysis::Frame& f, System& sys) override {
    const std::vector<int> lab = analysis::layer_labels(f, spec_, radius_);
    std::vector<std::int32_t> by_id(f.size(), -1);
    for (std::size_t i = 0; i < f.size(); ++i) by_id[static_cast<std::size_t>(f.id[i])] = lab[i];
    pile_ = ctx.pile;
    sys.set_labels(pile_, by_id, spec_.n);
    trace_ = analysis::EnergyTrace{};
    trace_.n_layers = spec_.n;
  }

  double sample_interval() const override { return interval_; }

  void sample(double t, System& sys) override {
    const std::vector<double> e = sys.label_energies(pile_, 0.0);
    const int L = spec_.n;
    if (trace_.grains.empty())
      for (int l = 0; l < L; ++l) trace_.grains.push_back(static_cast<int>(e[l * kNumEnergyFields + kCount]));
    trace_.t.push_back(t);
    for (int l = 0; l < L; ++l) {
      const double c = e[l * kNumEnergyFields + kCount];
      const double norm = c > 0 ? 1.0 / (c * mgd_) : std::numeric_limits<double>::quiet_NaN();
      trace_.ke_trans.push_back(e[l * kNumEnergyFields + kKeTrans] * norm);
      trace_.ke_rot.push_back(e[l * kNumEnergyFields + kKeRot] * norm);
      trace_.pe.push_back(e[l * kNumEnergyFields + kPotential] * norm);
    }
  }

  void after_tap(const TapContext& ctx, const analysis::Frame&, TapRecord& rec,
                 ResultsFile& out) override {
    if (trace_.t.size() < 3) return;
    // After its landing a layer rebounds several times with a few per cent of the energy scale;
    // those bounces are not the crash the paper's E_eff means (docs/analysis.md).
    const analysis::PeakOptions opts = analysis::tap_peak_options();
    rec.e_eff_mgd = analysis::effective_energies(trace_, opts);
    rec.first_peak_mgd = analysis::first_peaks(trace_, opts);
    const std::int64_t k = ctx.index;
    bool keep = every_ > 0 && k % every_ == 0;
    for (std::int64_t t : list_) keep = keep || t == k;
    if (!keep) return;
    TraceData td;
    td.t = trace_.t;
    td.ke_trans_mgd = trace_.ke_trans;
    td.ke_rot_mgd = trace_.ke_rot;
    td.pe_mgd = trace_.pe;
    td.grains.assign(trace_.grains.begin(), trace_.grains.end());
    td.amplitude = ctx.spec.amplitude;
    td.gamma = ctx.spec.gamma;
    out.write_trace(ctx.tap, td);
  }

 private:
  analysis::LayerSpec spec_;
  double radius_, mgd_, interval_;
  int every_;
  std::vector<std::int64_t> list_;
  analysis::EnergyTrace trace_;
  int pile_ = 0;
};

}  // namespace

std::vector<std::unique_ptr<Analyzer>> make_analyzers(const Scene& s) {
  std::vector<std::unique_ptr<Analyzer>> a;
  if (s.layers > 0) {
    a.push_back(std::make_unique<PackingAnalyzer>(s));
    if (s.trace_interval > 0) a.push_back(std::make_unique<EnergyAnalyzer>(s));
  }
  return a;
}

}  // namespace tapdem
