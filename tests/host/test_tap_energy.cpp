// What physics guarantees for the energy analysis of a tap: per-layer energy bookkeeping (the
// analyzer's KE+PE change equals the contact work done on the layer) and E_eff rising with height.
#include <gtest/gtest.h>

#include <cmath>
#include <iostream>

#include "analysis/energy_trace.hpp"
#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"
#include "host/runner.hpp"
#include "host/scene.hpp"

namespace tapdem {
namespace {

// 500 of the paper's grains in an 8 mm silo, four layers; `ledger` turns the engine's per-grain
// energy ledger on (engine.energy_ledger; energy traces do not need it).
Scene small_pile(bool ledger = false) {
  std::vector<std::string> o = {"grains.count=500", "container.diameter=0.008", "analysis.layers=4",
                                "analysis.z_min=0.0015", "analysis.z_max=0.0095",
                                "analysis.wall_band=0.001"};
  if (ledger) o.push_back("engine.energy_ledger=true");
  return load_scene(std::string(TAPDEM_SOURCE_DIR) + "/scenes/demo.toml", o);
}

std::vector<int> labels_by_id(System& sys, const Scene& s) {
  const analysis::Frame f = make_frame(sys);
  const auto lab = analysis::layer_labels(f, layer_spec(s), f.container_radius);
  std::vector<int> by_id(f.size(), -1);
  for (std::size_t i = 0; i < f.size(); ++i) by_id[f.id[i]] = lab[i];
  return by_id;
}

TEST(TapEnergy, LayerKineticPlusPotentialChangeEqualsContactWork) {
  const Scene s = small_pile(true);
  ASSERT_TRUE(engine_config(s).tally);
  SettleResult pr;
  auto pile = pour_pile(s, 11, &pr);
  System& sys = *pile;
  const auto by_id = labels_by_id(sys, s);
  std::vector<std::int32_t> lab(by_id.begin(), by_id.end());
  sys.set_labels(lab, s.layers);
  auto work_by_layer = [&]() {
    sys.sync_to_host();
    std::vector<double> w(s.layers, 0.0);
    for (index_t i = 0; i < sys.size(); ++i) {
      const int l = by_id[sys.id()[i]];
      if (l >= 0) w[l] += sys.work_contact()[i];
    }
    return w;
  };
  const auto e0 = sys.label_energies(0.0);
  const auto w0 = work_by_layer();
  sys.start_tap(0.002, s.omega);
  const SettleResult r = settle_pile(sys, s, s.settle, true, 0, {});
  const auto e1 = sys.label_energies(0.0);
  const auto w1 = work_by_layer();
  for (int l = 0; l < s.layers; ++l) {
    auto mech = [&](const std::vector<double>& e) {
      return e[l * kNumEnergyFields + kKeTrans] + e[l * kNumEnergyFields + kKeRot] +
             e[l * kNumEnergyFields + kPotential];
    };
    const double de = mech(e1) - mech(e0), dw = w1[l] - w0[l];
    // Over a whole tap the layer rises and falls back: its net change is small against the work
    // that flowed through it, so compare with the work the layer exchanged during flight.
    // With float velocities and heights (mixed and float builds) a layer's mechanical energy is
    // known to about 1e-10 J (1-2.3e-10 J measured over this tap), so 5e-10 J more there; a
    // missing work term would be of the order of the work itself (1e-8 to 4e-7 J).
    const bool single = sizeof(real) == 4;
    const double rel = single ? 2e-3 : 1e-6, abs_j = single ? 5e-10 : 1e-15;
    std::cout << "[tap-energy] layer " << l << ": d(KE+PE) = " << de << " J, contact work = " << dw
              << " J, difference " << std::fabs(de - dw) << " J (tolerance " << rel << " x |work| + "
              << abs_j << " J)\n";
    EXPECT_NEAR(de, dw, rel * std::fabs(dw) + abs_j);
  }
  std::cout << "[tap-energy] tap ran " << r.steps << " steps, settled: " << r.settled << "\n";
}

TEST(TapEnergy, EffectiveEnergyGrowsWithHeightWhenLayersSeparate) {
  const Scene s = small_pile();
  SettleResult pr;
  auto sys = pour_pile(s, 5, &pr);
  const double m_g_d = mgd(s);
  std::vector<double> mean(s.layers, 0.0);
  const int taps = 2;
  for (int k = 0; k < taps; ++k) {
    // Labels from the static frame before each tap, as the paper does.
    const auto b = labels_by_id(*sys, s);
    sys->set_labels(std::vector<std::int32_t>(b.begin(), b.end()), s.layers);
    analysis::EnergyTrace tr;
    tr.n_layers = s.layers;
    sys->start_tap(0.002, s.omega);  // Gamma = 3.64: every layer leaves the one below
    settle_pile(*sys, s, s.settle, true, 1e-4, [&](double t) {
      const auto e = sys->label_energies(0.0);
      tr.t.push_back(t);
      for (int l = 0; l < s.layers; ++l) {
        const double c = e[l * kNumEnergyFields + kCount];
        tr.ke_trans.push_back(e[l * kNumEnergyFields + kKeTrans] / (c * m_g_d));
        tr.ke_rot.push_back(e[l * kNumEnergyFields + kKeRot] / (c * m_g_d));
        tr.pe.push_back(e[l * kNumEnergyFields + kPotential] / (c * m_g_d));
      }
    });
    const auto ee = analysis::effective_energies(tr, analysis::tap_peak_options());
    for (int l = 0; l < s.layers; ++l) mean[l] += ee[l] / taps;
  }
  std::cout << "[tap-energy] E_eff per layer (bottom to top, m g d, mean of " << taps << " taps at Gamma 3.64):";
  for (double v : mean) std::cout << " " << v;
  std::cout << " (expected strictly increasing)\n";
  for (int l = 0; l + 1 < s.layers; ++l) EXPECT_LT(mean[l], mean[l + 1]) << "layer " << l;
}

}  // namespace
}  // namespace tapdem
