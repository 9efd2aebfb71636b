// `tapdem study settle`: how the packing fraction after a tap depends on the settle threshold,
// measured on one trajectory by snapshotting phi as the kinetic energy falls through each threshold.
#include <cmath>
#include <iomanip>
#include <iostream>
#include <memory>

#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"
#include "host/pour.hpp"
#include "host/runner.hpp"
#include "host/scene.hpp"
#include "tools/tapdem/commands.hpp"

namespace {
using namespace tapdem;

int study_settle(const Scene& scene, int taps, double amplitude) {
  SettleResult pr;
  auto sys = pour_pile(scene, derive_seed(scene.seed, 0), &pr);
  const std::vector<double> thresholds = {1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7};
  const std::size_t nt = thresholds.size();
  const analysis::LayerSpec spec = layer_spec(scene);
  std::vector<std::vector<double>> phi(nt), when(nt);
  const double m_g_d = mgd(scene), n = static_cast<double>(scene.count);
  const std::int64_t check = std::max<std::int64_t>(1, std::llround(1e-4 / sys->dt()));
  for (int k = 0; k < taps; ++k) {
    sys->start_tap(amplitude, scene.omega);
    const double t0 = sys->time();
    std::size_t next = 0;
    while (next < nt && sys->time() - t0 < scene.settle.max_time) {
      sys->run(check);
      if (!sys->tap_finished()) continue;
      double kt, kr;
      sys->kinetic_energy(kt, kr);
      while (next < nt && kt / n / m_g_d <= thresholds[next]) {
        const analysis::Frame f = make_frame(*sys);
        phi[next].push_back(analysis::analyse_layers(f, spec, f.container_radius, f.floor_z).phi_region);
        when[next].push_back(sys->time() - t0);
        ++next;
      }
    }
    for (; next < nt; ++next) {  // never reached: record as missing
      phi[next].push_back(NAN);
      when[next].push_back(NAN);
    }
  }
  std::cout << "# settle-threshold study: " << scene.count << " grains, " << taps << " taps at A = " << amplitude
            << " m (Gamma = " << amplitude * scene.omega * scene.omega / scene.gravity << ")\n";
  std::cout << "| threshold (m g d per grain, translational KE) | mean settle time (s) | mean phi | mean |phi - phi(1e-7)| | max |phi - phi(1e-7)| | taps reaching it |\n";
  std::cout << "|---|---|---|---|---|---|\n";
  for (std::size_t j = 0; j < nt; ++j) {
    double st = 0, sp = 0, dev = 0, worst = 0;
    int c = 0;
    for (int k = 0; k < taps; ++k) {
      if (!std::isfinite(phi[j][k]) || !std::isfinite(phi[nt - 1][k])) continue;
      st += when[j][k];
      sp += phi[j][k];
      const double d = std::fabs(phi[j][k] - phi[nt - 1][k]);
      dev += d;
      worst = std::max(worst, d);
      ++c;
    }
    std::cout << std::setprecision(4) << "| " << thresholds[j] << " | " << (c ? st / c : NAN) << " | "
              << std::setprecision(6) << (c ? sp / c : NAN) << " | " << std::setprecision(3) << (c ? dev / c : NAN)
              << " | " << worst << " | " << c << " |\n";
  }
  return 0;
}

tapdem::cli::Registration reg("study", "Measurements that justify defaults (settle threshold)", 40,
                              [](CLI::App& sub) {
                                sub.require_subcommand(1);
                                struct Args {
                                  std::string scene;
                                  std::vector<std::string> set;
                                  int taps = 5;
                                  double amplitude = 0.002;
                                };
                                auto a = std::make_shared<Args>();
                                CLI::App* s = sub.add_subcommand(
                                    "settle", "phi after a tap against the settle threshold (one trajectory per tap)");
                                s->add_option("SCENE", a->scene, "scene file")->required();
                                s->add_option("--set", a->set, "override a scene key, KEY=VALUE");
                                s->add_option("--taps", a->taps, "taps to measure")->capture_default_str();
                                s->add_option("--amplitude", a->amplitude, "tap amplitude (m)")->capture_default_str();
                                return std::function<int()>([a] {
                                  const Scene sc = load_scene(a->scene, a->set);
                                  if (sc.layers <= 0)
                                    throw InputError("analysis.layers = 0: the study needs layers to measure phi");
                                  return study_settle(sc, a->taps, a->amplitude);
                                });
                              });
}  // namespace
