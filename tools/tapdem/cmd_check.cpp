// `tapdem check SCENE [--set KEY=VALUE]...`: validates a scene without running it and prints the
// effective scene followed by its derived quantities as TOML comments, so the output re-parses.
#include <cmath>
#include <iostream>
#include <memory>
#include <sstream>

#include "host/errors.hpp"
#include "host/material.hpp"
#include "host/protocol.hpp"
#include "host/scene.hpp"
#include "tools/tapdem/commands.hpp"

namespace {

std::string g(double v, int digits = 6) {
  std::ostringstream s;
  s.precision(digits);
  s << v;
  return s.str();
}

void print_derived(const tapdem::Scene& s, std::ostream& o) {
  using namespace tapdem;
  const double r_min = min_diameter(s) / 2, r_max = max_diameter(s) / 2;
  o << "\n# ---- derived quantities (tapdem check) ----\n";
  o << "# grains: " << s.count << " in a silo of D = " << g(s.container_diameter)
    << " m, height " << g(s.container_height) << " m" << (s.lid ? " (lid)" : "") << "\n";
  const std::vector<double> d = draw_diameters(s, s.seed);
  for (double di : s.diameters) {
    std::int64_t n = 0;
    for (double x : d) n += x == di;
    const double m = sphere_mass(di / 2, s.grain.density);
    o << "#   d = " << g(di) << " m: " << n << " grains, m = " << g(m) << " kg, m g d = "
      << g(m * s.gravity * di) << " J\n";
  }
  o << "# mean grain (by number): d = " << g(mean_diameter(s)) << " m, m = " << g(mean_grain_mass(s))
    << " kg, m g d = " << g(mgd(s)) << " J; pile N m g d = " << g(static_cast<double>(s.count) * mgd(s))
    << " J\n";
  o << "# Rayleigh time (smallest grain): " << g(rayleigh_time(r_min, s.grain)) << " s\n";
  const double v_max = impact_speed_bound(s);
  const TimeStep ts = derive_time_step(r_min, r_max, s.grain, s.wall, v_max);
  const double dt = s.dt > 0 ? s.dt : ts.dt;
  o << "# time step: dt = " << g(dt) << " s (" << (s.dt > 0 ? "engine.dt" : "automatic")
    << "), bound " << g(ts.bound) << " s; v_max = " << g(v_max) << " m/s, shortest Hertz contact "
    << g(ts.contact_time) << " s, damping-accuracy limit " << g(ts.damping_limit) << " s\n";
  const TimeStep tap_ts = derive_time_step(r_min, r_max, s.grain, s.wall, tap_speed_bound(s));
  if (s.dt == 0 && tap_ts.dt > dt)
    o << "# after the pour the taps step at dt = " << g(tap_ts.dt) << " s (v_max = " << g(tap_speed_bound(s))
      << " m/s); the cost below uses the pour's smaller step\n";
  o << "# expected pile height at phi = 0.6: " << g(expected_pile_height(s)) << " m\n";
  o << "# pour: centres inserted within r = " << g(pour_radius(s)) << " m, z in [" << g(s.pour_z_min)
    << ", " << g(pour_z_top(s)) << "] m; impact speed up to " << g(std::sqrt(2 * s.gravity * pour_z_top(s)))
    << " m/s\n";
  o << "# settled when: kinetic energy of the pile < " << g(settle_threshold_total(s, s.settle))
    << " J (" << g(settle_threshold_total(s, s.settle) / static_cast<double>(s.count) / mgd(s))
    << " m g d per grain) for " << s.settle.consecutive << " checks " << g(s.settle.check_interval)
    << " s apart; at most " << g(s.settle.max_time) << " s per tap\n";
  o << "# tap: omega = " << g(s.omega, 9) << " rad/s, half period pi/omega = " << g(kPi / s.omega)
    << " s, Gamma per metre = omega^2/g = " << g(s.omega * s.omega / s.gravity, 9) << " 1/m\n";
  o << "# protocol (Gamma = A omega^2 / g):\n";
  const double to_gamma = s.omega * s.omega / s.gravity;
  for (std::size_t i = 0; i < s.protocol.size(); ++i) {
    const Leg& leg = s.protocol[i];
    const LegSummary m = summarize_leg(s, static_cast<int>(i));
    o << "#   leg " << i << " \"" << leg.name << "\" " << to_string(leg.kind) << " ("
      << (leg.fresh ? "fresh pile" : "continues") << "): " << m.taps << " taps, " << m.steps
      << " steps, Gamma " << g(m.gamma_first) << " -> ";
    if (leg.kind == LegKind::stepwise && leg.reverse)
      o << g(m.a_min * to_gamma) << " -> " << g(m.gamma_last);
    else
      o << g(m.gamma_last);
    if (leg.kind == LegKind::continuous)
      o << ", dGamma " << g(leg.delta.amplitude(s.omega, s.gravity) * to_gamma) << " per tap";
    if (leg.kind == LegKind::stepwise) {
      o << "; " << leg.taps_per_step << " taps per step (first " << leg.discard
        << " discarded), dGamma " << g(leg.delta.amplitude(s.omega, s.gravity) * to_gamma);
      if (leg.delta_steps >= 0)
        o << " for " << leg.delta_steps << " steps then "
          << g(leg.delta_2.amplitude(s.omega, s.gravity) * to_gamma);
      if (leg.reverse) o << "; then the same steps increasing";
    }
    o << "\n";
  }
  const double taps = total_taps(s);
  o << "# total taps: " << g(taps, 12) << " per realization x " << s.realizations
    << " realizations = " << g(taps * s.realizations, 12) << "\n";
  const CostEstimate c = estimate_cost(s, dt);
  o << "# estimated cost: " << g(c.pour_time + c.tap_time) << " s simulated per realization (pours "
    << g(c.pour_time) << " s, taps " << g(c.tap_time) << " s), " << g(c.steps) << " steps; "
    << g(c.particle_steps, 4) << " particle-steps in all (N x steps x realizations)\n";
  for (const std::string& w : scene_warnings(s)) o << "# warning: " << w << "\n";
}

tapdem::cli::Registration reg(
    "check", "Validate a scene without running it; print the effective scene and its cost", 20,
    [](CLI::App& sub) {
      auto path = std::make_shared<std::string>();
      auto sets = std::make_shared<std::vector<std::string>>();
      sub.add_option("scene", *path, "scene file (TOML)")->required();
      sub.add_option("--set", *sets, "override a key as if in the file: KEY=VALUE (TOML value syntax)")
          ->expected(1)
          ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
      return std::function<int()>([path, sets] {
        const tapdem::Scene s = tapdem::load_scene(*path, *sets);
        std::cout << tapdem::effective_scene_toml(s);
        print_derived(s, std::cout);
        return tapdem::kExitOk;
      });
    });

}  // namespace
