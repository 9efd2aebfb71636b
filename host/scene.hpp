// A scene: everything a tapping run needs (container, grains, tap, settling, pour, protocol, output,
// analysis, engine knobs), read from TOML with located error messages and written back exactly.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "host/material.hpp"
#include "host/system.hpp"

namespace tapdem {

// A tap intensity as the scene gives it: an amplitude in metres or a reduced acceleration Γ.
// Kept in the given form so that the effective scene reads back exactly as written.
struct Intensity {
  double value = 0;
  bool is_gamma = false;
  double amplitude(double omega, double gravity) const {  // m
    return is_gamma ? value * gravity / (omega * omega) : value;
  }
  bool operator==(const Intensity&) const = default;
};

enum class LegKind { fixed, continuous, stepwise };
enum class SettleKind { per_grain, total };  // mean kinetic energy per grain, or of the whole pile
enum class EnergyUnit { mgd, joule };        // threshold in m g d of the mean grain, or in J

struct Settle {
  SettleKind kind = SettleKind::per_grain;
  double threshold = 1e-4;
  EnergyUnit unit = EnergyUnit::mgd;
  double max_time = 0.5;         // s, counted from the start of the tap (or of the pour)
  double check_interval = 1e-3;  // s between kinetic-energy checks
  int consecutive = 2;           // checks in a row below the threshold that count as settled
  bool operator==(const Settle&) const = default;
};

struct Leg {
  LegKind kind = LegKind::fixed;
  std::string name;
  bool fresh = false;  // start from a new pour instead of the previous leg's final pile
  int discard = 0;     // fixed: first taps discarded; stepwise: first taps of every step
  // fixed
  int taps = 0;
  Intensity amplitude;
  // continuous and stepwise
  Intensity start, end, delta;
  // stepwise: `delta` for the first `delta_steps` decrements, `delta_2` after (-1: delta throughout)
  int taps_per_step = 1;
  int delta_steps = -1;
  Intensity delta_2;
  bool reverse = false;  // stepwise: then the same steps again, in increasing order
  bool operator==(const Leg&) const = default;
};

struct Scene {
  // [scene]
  std::string name, description;
  double gravity = 9.81;  // m/s^2, along -z
  // [provenance]: where the scene came from, carried into results
  std::string source;                  // the scene file first read
  std::vector<std::string> overrides;  // every --set applied, in order
  // [run]
  int realizations = 1;
  std::uint64_t seed = 1;
  // [container]
  double container_diameter = 0, container_height = 0;
  bool lid = false;  // a closed top at container_height
  Material wall;
  // [grains]
  std::int64_t count = 0;
  std::vector<double> diameters, fractions;  // m; number fractions
  Material grain;
  // [tap]: z_c = A sin(omega t), 0 <= t <= pi/omega
  double omega = 0;   // rad/s
  double period = 0;  // s; > 0 when the scene gave the period (omega = 2 pi / period)
  // [settle]
  Settle settle;
  // [pour]
  double pour_z_min = 0;  // m above the floor (default: one largest diameter)
  double pour_packing = 0.3;
  Settle pour_settle{SettleKind::per_grain, 1e-4, EnergyUnit::mgd, 2.0, 1e-3, 2};
  // [protocol]
  std::vector<Leg> protocol;
  // [output]
  int frames_every = 0;  // keep the settled frame every N taps (0: none)
  bool frames_last = true;
  int trace_every = 0;  // energy traces for every N-th tap (0: none) ...
  std::vector<std::int64_t> trace_taps;  // ... and for these schedule indices
  double trace_interval = 1e-4;          // s between trace samples
  int checkpoint_every = 1;              // taps (0: none)
  // [analysis]
  int layers = 0;  // 0: no layer analysis
  double layer_z_min = 0, layer_z_max = 0, wall_band = 0;
  // [engine]
  double dt = 0;  // 0: automatic
  bool dt_override = false;
  double skin = 0;  // 0: a twentieth of the largest diameter (kDefaultSkinOfDiameter)
  bool liggghts_tangential = false;
  bool energy_ledger = false;  // the engine's per-grain contact and wall work (EngineConfig::tally)
  bool balance_threads = true;  // move the host threads' cuts by their busy times (EngineConfig)
  int reorder_every = 10;
  int guard_every = 200;
  double guard_max_overlap = 0.25;
  double guard_speed_factor = 10;
  bool use_device = true;

  bool operator==(const Scene&) const = default;
};

// Reads a scene file; `overrides` are "dotted.key=VALUE" (TOML value syntax) applied as if they
// were in the file. Throws InputError ("FILE:LINE: KEY = VALUE: RULE") on any bad input.
Scene load_scene(const std::string& path, const std::vector<std::string>& overrides);
Scene parse_scene(std::string_view text, const std::string& source_name,
                  const std::vector<std::string>& overrides);

// A complete TOML of the scene (every key explicit) that parses back to an identical Scene.
std::string effective_scene_toml(const Scene& s);

EngineConfig engine_config(const Scene& s);

// Grain diameters in exactly the number fractions (largest-remainder rounding), in an order
// shuffled by `seed` with a generator of our own, so every platform draws the same pile.
std::vector<double> draw_diameters(const Scene& s, std::uint64_t seed);

// Derived quantities.
double mean_diameter(const Scene& s);      // number-weighted (m)
double mean_grain_mass(const Scene& s);    // number-weighted (kg)
double mean_grain_volume(const Scene& s);  // number-weighted (m^3)
double mgd(const Scene& s);                // m g d of the mean grain (J)
double max_diameter(const Scene& s);
double min_diameter(const Scene& s);
double expected_pile_height(const Scene& s, double phi = 0.6);  // m
double pour_z_top(const Scene& s);    // top of the insertion region (m above the floor)
double pour_radius(const Scene& s);   // grain centres are inserted within this radius (m)
double max_amplitude(const Scene& s);  // largest tap amplitude of the protocol (m), 0 if none
double impact_speed_bound(const Scene& s);  // v_max of the time step (m/s)
double tap_speed_bound(const Scene& s);     // v_max once the pour has settled: 2 A_max omega (m/s)
// The settle threshold on the pile's total kinetic energy (J), whatever the criterion's form.
double settle_threshold_total(const Scene& s, const Settle& c);
// Advisories that are not errors (e.g. layers reaching above the expected pile).
std::vector<std::string> scene_warnings(const Scene& s);

const char* to_string(LegKind k);

// Refuses, with "WHERE:LINE:COL: malformed TOML: ...", the non-ASCII text on which toml++ 3.3 has
// undefined behaviour; every TOML text a user can hand to tapdem goes through it before toml::parse.
void check_toml_text(std::string_view text, const std::string& where);

}  // namespace tapdem
