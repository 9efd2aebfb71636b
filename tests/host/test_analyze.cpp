// `tapdem analyze` and `tapdem report`: exact per-step means, Δφ and SEMs from synthetic results files,
// the collapse and kink on a synthetic study with known E_c, and both commands end to end on a real run.
#include <gtest/gtest.h>

#include "test_support.hpp"
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "analysis/voronoi.hpp"
#include "host/analyze.hpp"
#include "host/h5util.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"
#include "host/scene.hpp"

namespace tapdem {
namespace {

namespace fs = std::filesystem;

using Result = testing::CommandResult;
inline Result tapdem_cli(const std::string& args) { return testing::run_tapdem(args); }

// A scratch directory, kept when TAPDEM_KEEP_TEST_OUTPUT is set (to look at the figures).
class Scratch : public testing::TempDir {
 public:
  explicit Scratch(const std::string& tag) : TempDir("tapdem_analyze_" + tag) {}
  const fs::path& path() const { return TempDir::path; }
};

std::string scene_text(const std::string& legs, int realizations, int layers, double z_min, double z_max) {
  std::ostringstream o;
  o << "[scene]\nname = \"synthetic\"\n[run]\nrealizations = " << realizations << "\nseed = 11\n"
    << "[container]\ndiameter = 0.01\nheight = 0.1\n[grains]\ncount = 2000\n"
    << "diameters = [0.00100, 0.00102]\n[tap]\nperiod = 0.047\n" << legs
    << "[analysis]\nlayers = " << layers << "\nz_min = " << z_min << "\nz_max = " << z_max
    << "\nwall_band = 0.001\n";
  return o.str();
}

// Layer edges as the runner writes them (LayerSpec::lower).
void layer_edges(const Scene& s, std::vector<double>& lo, std::vector<double>& hi) {
  analysis::LayerSpec spec{s.layer_z_min, s.layer_z_max, s.layers, s.wall_band};
  for (int k = 0; k < s.layers; ++k) {
    lo.push_back(spec.lower(k));
    hi.push_back(spec.lower(k + 1));
  }
}

// Writes RUNDIR/results.h5 for `scene`, one row per scheduled tap of the given realizations (all
// of them when `taps_per_real` < 0), each filled by `fill`.
template <class Fill>
void write_run(const fs::path& dir, const std::string& text, const std::vector<int>& reals, Fill fill,
               std::int64_t taps_per_real = -1) {
  fs::create_directories(dir);
  const Scene s = parse_scene(text, "synthetic.toml", {});
  std::vector<double> lo, hi;
  layer_edges(s, lo, hi);
  ResultsFile rf = ResultsFile::create(dir.string(), text, lo, hi, {});
  const auto sched = build_schedule(s);
  const auto N = static_cast<std::int64_t>(sched.size());
  for (const int r : reals)
    for (std::int64_t i = 0; i < (taps_per_real < 0 ? N : taps_per_real); ++i) {
      const TapSpec& sp = sched[static_cast<std::size_t>(i)];
      TapRecord rec;
      rec.realization = r;
      rec.leg = sp.leg;
      rec.step = sp.step;
      rec.tap = r * N + i;
      rec.amplitude = sp.amplitude;
      rec.gamma = sp.gamma;
      rec.settled = true;
      fill(rf, rec, sp, s);
      rf.append_tap(rec);
    }
  rf.close();
}

std::vector<double> read_d(hid_t f, const std::string& name) { return h5::read_array<double>(f, name); }

constexpr double kTight = 1e-12;

// ------------------------------------------------------------------ exact statistics

// Two steps of four taps (first discarded), two layers, two realizations. In realization r, step s,
// layer l the kept taps are base -a, base, base + a with base = 0.60 + 0.01 s + 0.001 l + 0.002 r
// and a = 0.001 (l + 1)(1 + r): per-realization mean = base and sample std = a exactly.
const char* kTwoStepLegs =
    "[[protocol.leg]]\nkind = \"stepwise\"\nname = \"steps\"\namplitude_start = 0.002\n"
    "amplitude_end = 0.001\ndelta_amplitude = 0.001\ntaps_per_step = 4\ndiscard = 1\n";

double base_phi(int s, int l, int r) { return 0.60 + 0.01 * s + 0.001 * l + 0.002 * r; }
double spread(int l, int r) { return 0.001 * (l + 1) * (1 + r); }

void fill_exact(ResultsFile&, TapRecord& rec, const TapSpec& sp, const Scene&) {
  const int r = rec.realization, s = sp.step, t = sp.tap_in_step;
  const double offs[4] = {0.0, -1.0, 0.0, 1.0};
  for (int l = 0; l < 2; ++l) {
    rec.phi.push_back(t == 0 ? 0.9 : base_phi(s, l, r) + offs[t] * spread(l, r));  // tap 0 is discarded
    rec.e_eff_mgd.push_back(1.0 + s + l + r);
    rec.first_peak_mgd.push_back(5.0 + s);
    rec.grains_per_layer.push_back(100);
  }
  rec.phi_pile = t == 0 ? 0.95 : 0.61 + 0.01 * s + 0.004 * r + offs[t] * 0.0005;
}

TEST(Analyze, ExactStepMeansDeltaPhiAndSem) {
  Scratch tmp("exact");
  const std::string text = scene_text(kTwoStepLegs, 2, 2, 0.002, 0.006);
  write_run(tmp.path() / "run", text, {0, 1}, fill_exact);
  AnalyzeOptions o;
  o.run_dirs = {(tmp.path() / "run").string()};
  const std::string path = run_analyze(o);
  ASSERT_TRUE(fs::exists(path));
  h5::File f = h5::open_file(path, false);
  h5::Group g = h5::open_group(f.get(), "stepwise/steps/decreasing");
  const auto phi = read_d(g.get(), "phi"), phi_sem = read_d(g.get(), "phi_sem");
  const auto dphi = read_d(g.get(), "delta_phi"), dphi_sem = read_d(g.get(), "delta_phi_sem");
  const auto e = read_d(g.get(), "e_eff_mgd"), e_sem = read_d(g.get(), "e_eff_mgd_sem");
  const auto dpile = read_d(g.get(), "delta_phi_pile"), pile = read_d(g.get(), "phi_pile");
  ASSERT_EQ(phi.size(), 4u);
  EXPECT_EQ(h5::read_attr<std::int64_t>(g.get(), "n_realizations"), 2);
  EXPECT_EQ(h5::read_array<std::int32_t>(g.get(), "n_kept"), (std::vector<std::int32_t>{3, 3}));
  for (int s = 0; s < 2; ++s)
    for (int l = 0; l < 2; ++l) {
      const std::size_t i = static_cast<std::size_t>(s * 2 + l);
      // Mean over realizations of base (r = 0, 1); SEM of two values b, b + 0.002 = 0.001.
      const double want_phi = 0.5 * (base_phi(s, l, 0) + base_phi(s, l, 1));
      const double want_dphi = 0.5 * (spread(l, 0) + spread(l, 1));
      const double want_dphi_sem = std::abs(spread(l, 1) - spread(l, 0)) / 2;  // std/√2 of two values
      std::printf("step %d layer %d: phi %.15g (want %.15g) sem %.3g (want 0.001); dphi %.15g (want %.15g) "
                  "sem %.3g (want %.3g); tol %.0e\n",
                  s, l, phi[i], want_phi, phi_sem[i], dphi[i], want_dphi, dphi_sem[i], want_dphi_sem, kTight);
      EXPECT_NEAR(phi[i], want_phi, kTight);
      EXPECT_NEAR(phi_sem[i], 0.001, kTight);
      EXPECT_NEAR(dphi[i], want_dphi, kTight);
      EXPECT_NEAR(dphi_sem[i], want_dphi_sem, kTight);
      EXPECT_NEAR(e[i], 1.5 + s + l, kTight);
      EXPECT_NEAR(e_sem[i], 0.5, kTight);
    }
  for (int s = 0; s < 2; ++s) {
    EXPECT_NEAR(dpile[static_cast<std::size_t>(s)], 0.0005, kTight);
    EXPECT_NEAR(pile[static_cast<std::size_t>(s)], 0.61 + 0.01 * s + 0.002, kTight);
  }
  // Ẽ uses the stored E_c and the layer-centre heights 3 mm and 5 mm.
  const double e_c = h5::read_attr<double>(f.get(), "e_c_mgd");
  const auto et = read_d(g.get(), "e_tilde");
  if (std::isfinite(e_c)) {
    EXPECT_NEAR(et[1], (e[1] - e_c) / 0.005, 1e-9);
  }
  // summary.csv and summary.md sit beside analysis.h5.
  const fs::path dir = fs::path(path).parent_path();
  EXPECT_GT(fs::file_size(dir / "summary.csv"), 0u);
  EXPECT_GT(fs::file_size(dir / "summary.md"), 0u);
}

TEST(Analyze, DiscardOverrideKeepsEveryTap) {
  Scratch tmp("discard");
  const std::string text = scene_text(kTwoStepLegs, 2, 2, 0.002, 0.006);
  write_run(tmp.path() / "run", text, {0, 1}, fill_exact);
  AnalyzeOptions o;
  o.run_dirs = {(tmp.path() / "run").string()};
  o.discard = 0;
  const Analysis a = analyze_runs(o);
  ASSERT_EQ(a.steps.size(), 1u);
  // With the 0.9 tap kept each realization's mean is (0.9 + 3 base) / 4.
  const double want = 0.5 * ((0.9 + 3 * base_phi(0, 0, 0)) / 4 + (0.9 + 3 * base_phi(0, 0, 1)) / 4);
  std::printf("discard 0: phi %.15g, want %.15g\n", a.steps[0].phi.mean[0], want);
  EXPECT_NEAR(a.steps[0].phi.mean[0], want, kTight);
  EXPECT_EQ(a.steps[0].n_kept[0], 4);
}

// One realization, an empty upper layer, no E_eff, and a second leg that never ran.
TEST(Analyze, OneRealizationEmptyLayerAndMissingLeg) {
  Scratch tmp("sparse");
  const std::string legs = std::string(kTwoStepLegs) +
                           "[[protocol.leg]]\nkind = \"continuous\"\nname = \"never\"\n"
                           "amplitude_start = 0.002\namplitude_end = 0.001\ndelta_amplitude = 0.0005\n";
  const std::string text = scene_text(legs, 1, 2, 0.002, 0.006);
  write_run(tmp.path() / "run", text, {0},
            [](ResultsFile&, TapRecord& rec, const TapSpec& sp, const Scene&) {
              rec.phi = {0.6 + 0.001 * sp.tap_in_step, std::nan("")};
              rec.grains_per_layer = {50, 0};
              rec.phi_pile = 0.6;
            },
            8);  // the stepwise leg only
  AnalyzeOptions o;
  o.run_dirs = {(tmp.path() / "run").string()};
  const std::string path = run_analyze(o);
  const Analysis a = analyze_runs(o);
  ASSERT_EQ(a.steps.size(), 1u);
  EXPECT_TRUE(a.continuous.empty());
  ASSERT_EQ(a.missing_legs.size(), 1u);
  EXPECT_NE(a.missing_legs[0].find("never"), std::string::npos);
  const StepBranch& b = a.steps[0];
  EXPECT_NEAR(b.phi.mean[0], 0.602, kTight);       // mean of 0.601, 0.602, 0.603
  EXPECT_NEAR(b.delta_phi.mean[0], 0.001, kTight);
  EXPECT_TRUE(std::isnan(b.phi.sem[0])) << "one realization must give a NaN SEM, not 0";
  EXPECT_TRUE(std::isnan(b.phi.mean[1])) << "a layer without grains has no φ";
  EXPECT_TRUE(std::isnan(b.e_eff.mean[0])) << "E_eff was never computed";
  EXPECT_TRUE(std::isnan(a.collapse.e_c_mgd));
  h5::File f = h5::open_file(path, false);
  EXPECT_TRUE(h5::has_link(f.get(), "stepwise"));
  EXPECT_FALSE(h5::has_link(f.get(), "continuous"));
  EXPECT_NE(h5::read_attr_string(f.get(), "missing_legs").find("never"), std::string::npos);
}

TEST(Analyze, CombinesRunDirectoriesAndRefusesDuplicates) {
  Scratch tmp("combine");
  const std::string text = scene_text(kTwoStepLegs, 2, 2, 0.002, 0.006);
  write_run(tmp.path() / "r0", text, {0}, fill_exact);
  write_run(tmp.path() / "r1", text, {1}, fill_exact);
  AnalyzeOptions o;
  o.run_dirs = {(tmp.path() / "r0").string(), (tmp.path() / "r1").string()};
  const Analysis a = analyze_runs(o);
  ASSERT_EQ(a.steps.size(), 1u);
  EXPECT_EQ(a.steps[0].n_realizations, 2);
  EXPECT_NEAR(a.steps[0].phi_pile.sem[0], 0.002, kTight);  // two values 0.004 apart
  o.run_dirs = {(tmp.path() / "r0").string(), (tmp.path() / "r0").string()};
  EXPECT_THROW(analyze_runs(o), InputError);
}

// ------------------------------------------------------------------ kink

TEST(Analyze, KinkOfABrokenPowerLaw) {
  std::vector<double> g, e;
  const double kappa = 0.27, gk = 1.3;
  for (int i = 0; i <= 40; ++i) {
    const double x = 0.3 * std::pow(7.0 / 0.3, i / 40.0);
    g.push_back(x);
    e.push_back(x < gk ? kappa * x * x : kappa * gk * gk * std::pow(x / gk, 0.8));
  }
  const KinkEstimate k = kink_estimate(g, e);
  std::printf("kink %.5g (want %.5g, tol 1%%), slopes %.4g / %.4g (want 2 / 0.8, tol 0.01)\n", k.gamma, gk,
              k.slope_below, k.slope_above);
  EXPECT_NEAR(k.gamma, gk, 0.01 * gk);
  EXPECT_NEAR(k.slope_below, 2.0, 0.01);
  EXPECT_NEAR(k.slope_above, 0.8, 0.01);
  // Four points cannot hold two lines with two points each beside a kink.
  const KinkEstimate few = kink_estimate({0.5, 1, 2, 3}, {0.1, 0.3, 0.5, 0.6});
  EXPECT_TRUE(std::isnan(few.gamma));
  EXPECT_DOUBLE_EQ(solid_body_gamma({0.5, 0.8, 1.1, 2.0}, {1.0, 0.75, 0.25, 1.0}), 0.8);
  EXPECT_TRUE(std::isnan(solid_body_gamma({0.5, 0.8}, {0.0, 1.0})));
}

// ------------------------------------------------------------------ a synthetic study

// 15 layers; E_eff = κ Γ² below Γ = 1 (the layer moves with the container) and κ Γ^q(l) above, with
// q rising with height; Δφ is a Gaussian in ln(E_eff / E_c) with E_c = 0.6, so every layer peaks at
// E_c but at its own Γ. Continuous legs freeze φ below E_c at a rate-dependent level.
constexpr double kSynthEc = 0.6;
const char* kStudyLegs =
    "[[protocol.leg]]\nkind = \"continuous\"\nname = \"rate_1\"\n"
    "amplitude_start = 0.004\namplitude_end = 0.0002\ndelta_amplitude = 0.0001\n"
    "[[protocol.leg]]\nkind = \"continuous\"\nname = \"rate_2\"\npile = \"fresh\"\n"
    "amplitude_start = 0.004\namplitude_end = 0.0002\ndelta_amplitude = 0.00005\n"
    "[[protocol.leg]]\nkind = \"stepwise\"\nname = \"stepwise\"\npile = \"fresh\"\n"
    "amplitude_start = 0.004\namplitude_end = 0.0002\ndelta_amplitude = 0.0002\n"
    "taps_per_step = 24\ndiscard = 8\nreverse = true\n"
    "[output]\ntrace_taps = [0]\n";

struct SynthModel {
  double kappa;  // (A ω)² / (2 g d) per Γ²
  double e_eff(double gamma, int l) const {
    const double q = 0.5 + 0.08 * l;
    return gamma < 1 ? kappa * gamma * gamma : kappa * std::pow(gamma, q);
  }
  double dphi(double e) const {
    const double u = std::log(e / kSynthEc) / 0.35;
    return 0.0015 + 0.006 * std::exp(-0.5 * u * u);
  }
  double phi(double e, int l) const {
    return 0.585 + 0.03 / (1 + std::exp(std::log(e / kSynthEc) / 0.3)) - 0.0005 * l;
  }
};

void write_synthetic_trace_and_frames(ResultsFile& rf, const TapRecord& rec, const Scene& s, int L) {
  TraceData td;
  for (double t = 0; t <= 0.08; t += 2e-4) td.t.push_back(t);
  const double d = mean_diameter(s);
  for (std::size_t k = 0; k < td.t.size(); ++k) {
    const double t = td.t[k];
    for (int l = 0; l < L; ++l) {
      const double kick = rec.first_peak_mgd[static_cast<std::size_t>(l)], crash = rec.e_eff_mgd[static_cast<std::size_t>(l)];
      const double t1 = 0.008 + 0.0003 * l, t2 = 0.03 + 0.0015 * l;
      const double ke = kick * std::exp(-0.5 * std::pow((t - t1) / 0.003, 2)) +
                        crash * std::exp(-0.5 * std::pow((t - t2) / 0.0012, 2));
      td.ke_trans_mgd.push_back(0.9 * ke);
      td.ke_rot_mgd.push_back(0.1 * ke);
      const double lift = t > t1 && t < t2 ? kick * std::sin(M_PI * (t - t1) / (t2 - t1)) : 0.0;
      td.pe_mgd.push_back((0.0025 + 0.001 * l) / d + lift);
    }
  }
  td.grains.assign(static_cast<std::size_t>(L), 100);
  td.amplitude = rec.amplitude;
  td.gamma = rec.gamma;
  rf.write_trace(rec.tap, td);
  // A loose lattice filling the silo to 20 mm, labelled by the scene's layers.
  FrameData f;
  analysis::LayerSpec spec{s.layer_z_min, s.layer_z_max, s.layers, s.wall_band};
  const double R = 0.5 * s.container_diameter;
  std::int32_t id = 0;
  for (double zz = 0.0006; zz < 0.020; zz += 0.00105)
    for (double xx = -R + 0.0005; xx < R; xx += 0.00105)
      for (double yy = -R + 0.0005; yy < R; yy += 0.00105) {
        if (std::hypot(xx, yy) > R - 0.0005) continue;
        f.x.push_back(xx);
        f.y.push_back(yy);
        f.z.push_back(zz);
        f.radius.push_back(0.0005);
        f.id.push_back(id++);
        f.vx.push_back(0);
        f.vy.push_back(0);
        f.vz.push_back(1e-4 * (1 + std::sin(id)));
        int lab = -1;
        for (int k = 0; k < spec.n; ++k)
          if (zz >= spec.lower(k) && zz < spec.lower(k + 1) && std::hypot(xx, yy) <= R - s.wall_band) lab = k;
        f.layer.push_back(lab);
      }
  f.container_radius = R;
  rf.write_frame(rec.tap - 1, f);
  rf.write_frame(rec.tap, f);
}

void write_study(const fs::path& dir, int realizations) {
  const std::string text = scene_text(kStudyLegs, realizations, 15, 0.002, 0.017);
  const Scene scene = parse_scene(text, "synthetic.toml", {});
  const SynthModel m{scene.gravity / (2 * scene.omega * scene.omega * mean_diameter(scene))};
  std::vector<int> reals;
  for (int r = 0; r < realizations; ++r) reals.push_back(r);
  std::mt19937_64 gen(42);
  std::normal_distribution<double> n01(0.0, 1.0);
  const auto sched = build_schedule(scene);
  std::int64_t traced = -1;
  for (std::size_t i = 0; i < sched.size(); ++i)
    if (scene.protocol[static_cast<std::size_t>(sched[i].leg)].kind == LegKind::stepwise &&
        std::abs(sched[i].gamma - kPrimaryTraceGamma) < 0.2 && sched[i].tap_in_step == 3 && !sched[i].reverse)
      traced = static_cast<std::int64_t>(i);
  write_run(dir, text, reals, [&](ResultsFile& rf, TapRecord& rec, const TapSpec& sp, const Scene& s) {
    const Leg& leg = s.protocol[static_cast<std::size_t>(sp.leg)];
    const double freeze = leg.name == "rate_1" ? 2.0 : leg.name == "rate_2" ? 1.4 : 0.0;
    double pile = 0;
    for (int l = 0; l < 15; ++l) {
      const double e = m.e_eff(sp.gamma, l);
      const double e_phi = leg.kind == LegKind::continuous ? std::max(e, freeze * kSynthEc) : e;
      rec.phi.push_back(m.phi(e_phi, l) + m.dphi(e) * n01(gen));
      pile += rec.phi.back() / 15;
      const double fp = m.kappa * sp.gamma * sp.gamma * (1 + 0.02 * n01(gen));
      rec.e_eff_mgd.push_back(sp.gamma < 1 ? fp : e * (1 + 0.05 * n01(gen)));
      rec.first_peak_mgd.push_back(fp);
      rec.grains_per_layer.push_back(100);
    }
    rec.phi_pile = pile;
    if (rec.tap == traced && rec.realization == 0) write_synthetic_trace_and_frames(rf, rec, s, 15);
  });
}

TEST(Analyze, SyntheticStudyRecoversECAndKinks) {
  Scratch tmp("study");
  write_study(tmp.path() / "study", 4);
  AnalyzeOptions o;
  o.run_dirs = {(tmp.path() / "study").string()};
  const auto t0 = std::chrono::steady_clock::now();
  const Analysis a = analyze_runs(o);
  std::printf("analysed in %.2f s\n", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  ASSERT_EQ(a.steps.size(), 2u);       // stepwise decreasing and increasing
  ASSERT_EQ(a.continuous.size(), 2u);
  ASSERT_GE(a.collapse_branch, 0);
  EXPECT_EQ(a.steps[static_cast<std::size_t>(a.collapse_branch)].direction, "decreasing");
  const auto& c = a.collapse;
  std::printf("E_c = %.4g ± %.2g (spread %.2g, want %.3g within 15%%), alignment gain %.3g (want > 3), %d layers\n",
              c.e_c_mgd, c.e_c_sigma_mgd, c.e_c_spread_mgd, kSynthEc, c.alignment_gain, c.n_layers_used);
  EXPECT_NEAR(c.e_c_mgd, kSynthEc, 0.15 * kSynthEc);
  EXPECT_GT(c.alignment_gain, 3.0);
  EXPECT_EQ(c.n_layers_used, 15);
  // Γ peaks fall with height (q rises), E peaks do not.
  EXPECT_GT(c.gamma_peaks[1].x, c.gamma_peaks[13].x * 1.3);
  for (int l : {1, 7, 13}) {
    const auto& k = a.kinks[static_cast<std::size_t>(l)];
    std::printf("layer %d: Γ_peak %.3g ± %.2g, E_peak %.3g ± %.2g, kink %.3g ± %.2g (want 1 ± 0.15), "
                "slopes %.3g / %.3g, solid-body Γ %.3g\n",
                l + 1, c.gamma_peaks[static_cast<std::size_t>(l)].x, c.gamma_peaks[static_cast<std::size_t>(l)].sigma_x,
                c.e_eff_peaks[static_cast<std::size_t>(l)].x, c.e_eff_peaks[static_cast<std::size_t>(l)].sigma_x,
                k.gamma, k.sigma, k.slope_below, k.slope_above, a.gamma_solid[static_cast<std::size_t>(l)]);
    EXPECT_NEAR(k.gamma, 1.0, 0.15);
    EXPECT_NEAR(k.slope_below, 2.0, 0.2);
    EXPECT_LT(a.gamma_solid[static_cast<std::size_t>(l)], 1.0);
    EXPECT_GT(a.gamma_solid[static_cast<std::size_t>(l)], 0.8);
  }
  // Ẽ of the stepwise data: (E_eff - E_c) / z_centre.
  const StepBranch& b = a.steps[0];
  const std::size_t i = 5 * 15 + 7;
  EXPECT_NEAR(b.e_tilde[i], (b.e_eff.mean[i] - c.e_c_mgd) / a.z_centre[7], 1e-9);
  ASSERT_GE(a.primary_trace, 0);
  const TraceSummary& tr = a.traces[static_cast<std::size_t>(a.primary_trace)];
  EXPECT_EQ(tr.n_peaks[0], 2);
  EXPECT_TRUE(a.before.present);
  EXPECT_EQ(a.before.relation, "before");
}

TEST(AnalyzeCli, ReportOnSyntheticStudyDrawsEveryFigure) {
  Scratch tmp("report");
  const fs::path run = tmp.path() / "study";
  write_study(run, 3);
  const Result r = tapdem_cli("report '" + run.string() + "' --quiet");
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.rc, 0) << r.out;
  for (const char* name : {"fig1_setup", "fig2_layers_gamma", "fig3_energy", "fig4_collapse_stepwise",
                           "fig5_glass_transition"})
    for (const char* ext : {".png", ".pdf"}) {
      const fs::path p = run / "report" / (std::string(name) + ext);
      ASSERT_TRUE(fs::exists(p)) << p;
      EXPECT_GT(fs::file_size(p), 1000u) << p;
    }
  std::ifstream in(run / "report" / "index.md");
  std::stringstream ss;
  ss << in.rdbuf();
  EXPECT_NE(ss.str().find("fig3_energy.png"), std::string::npos);
  EXPECT_NE(ss.str().find("E_c"), std::string::npos);
  // A second report reuses the fresh analysis.h5 instead of analysing again.
  const auto before = fs::last_write_time(run / "analysis.h5");
  ASSERT_EQ(tapdem_cli("report '" + run.string() + "' --quiet").rc, 0);
  EXPECT_EQ(fs::last_write_time(run / "analysis.h5"), before);
}

// ------------------------------------------------------------------ a real run, end to end

TEST(AnalyzeCli, AnalyzeAndReportARealCiRun) {
  Scratch tmp("ci");
  const fs::path run = tmp.path() / "ci";
  const Result made = tapdem_cli("run '" + std::string(TAPDEM_SOURCE_DIR) + "/scenes/ci.toml' --out '" +
                                 run.string() + "' --quiet");
  ASSERT_EQ(made.rc, 0) << made.out;
  const Result an = tapdem_cli("analyze '" + run.string() + "'");
  ASSERT_EQ(an.rc, 0) << an.out;
  for (const char* f : {"analysis.h5", "summary.csv", "summary.md"}) {
    ASSERT_TRUE(fs::exists(run / f)) << f;
    EXPECT_GT(fs::file_size(run / f), 0u) << f;
  }
  AnalyzeOptions o;
  o.run_dirs = {run.string()};
  EXPECT_EQ(analysis_staleness((run / "analysis.h5").string(), o), "");
  // A results file newer than the analysis makes it stale.
  fs::last_write_time(run / "results.h5", fs::last_write_time(run / "analysis.h5") + std::chrono::seconds(5));
  EXPECT_NE(analysis_staleness((run / "analysis.h5").string(), o), "");
  const Result rep = tapdem_cli("report '" + run.string() + "' --out '" + (tmp.path() / "rep").string() + "'");
  std::printf("%s", rep.out.c_str());
  ASSERT_EQ(rep.rc, 0) << rep.out;
  EXPECT_NE(rep.out.find("analysing"), std::string::npos) << "the stale analysis must be redone";
  std::vector<std::string> want = {"index.md"};
  for (const char* name : {"fig1_setup", "fig2_layers_gamma", "fig3_energy", "fig4_collapse_stepwise",
                           "fig5_glass_transition"})
    for (const char* ext : {".png", ".pdf"}) want.push_back(std::string(name) + ext);
  for (const auto& w : want) {
    const fs::path p = tmp.path() / "rep" / w;
    ASSERT_TRUE(fs::exists(p)) << p;
    EXPECT_GT(fs::file_size(p), 0u) << p;
  }
}

TEST(AnalyzeCli, BadRunDirectoriesExitTwoNamingThem) {
  Scratch tmp("bad");
  const std::string missing = (tmp.path() / "no_such_run").string();
  for (const char* cmd : {"analyze", "report"}) {
    const Result r = tapdem_cli(std::string(cmd) + " '" + missing + "'");
    std::printf("%s missing: rc %d: %s", cmd, r.rc, r.out.c_str());
    EXPECT_EQ(r.rc, 2);
    EXPECT_NE(r.out.find(missing), std::string::npos);
  }
  const fs::path empty = tmp.path() / "empty_dir";
  fs::create_directories(empty);
  for (const char* cmd : {"analyze", "report"}) {
    const Result r = tapdem_cli(std::string(cmd) + " '" + empty.string() + "'");
    std::printf("%s empty: rc %d: %s", cmd, r.rc, r.out.c_str());
    EXPECT_EQ(r.rc, 2);
    EXPECT_NE(r.out.find(empty.string()), std::string::npos);
    EXPECT_NE(r.out.find("results.h5"), std::string::npos);
  }
  EXPECT_EQ(tapdem_cli("analyze").rc, 2);  // RUNDIR is required
  EXPECT_FALSE(fs::exists(empty / "analysis.h5"));
}

}  // namespace
}  // namespace tapdem
