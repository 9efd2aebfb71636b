// `tapdem study`: measurements that justify defaults. `settle`: phi after a tap against the settle
// threshold, one trajectory per tap. `accuracy`: error against run time over time step and skin.
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <memory>
#include <sstream>
#include <stdexcept>

#include "analysis/energy_trace.hpp"
#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"
#include "host/checkpoint.hpp"
#include "host/errors.hpp"
#include "host/impact.hpp"
#include "host/pour.hpp"
#include "host/protocol.hpp"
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

// ---- study accuracy ----------------------------------------------------------------------------
// Each setting restores one poured pile, runs the scene's taps at its own step and skin, and prints
// one JSON line with its cost and raw observables; tools/accuracy-study turns the lines of several
// builds into errors against a reference (docs/accuracy.md).

#define TAPDEM_STUDY_XSTR_(x) #x
#define TAPDEM_STUDY_STR_(x) TAPDEM_STUDY_XSTR_(x)

const char* real_name() { return sizeof(real) == sizeof(double) ? "double" : "float"; }

// The type of per-grain force accumulation and position update, where the build names one
// (TAPDEM_ACCUM); otherwise the storage type does both.
const char* accum_name() {
#if defined(TAPDEM_ACCUM_TYPE)
  return TAPDEM_STUDY_STR_(TAPDEM_ACCUM_TYPE);
#else
  return real_name();
#endif
}

// A JSON line written by hand: the study prints flat numbers and arrays only.
class JsonLine {
 public:
  JsonLine() { o_.precision(12); }
  JsonLine& key(const std::string& k) {
    o_ << (first_ ? "" : ", ") << '"' << k << "\": ";
    first_ = false;
    return *this;
  }
  JsonLine& num(double v) {
    if (std::isfinite(v)) o_ << v;
    else o_ << "null";
    return *this;
  }
  JsonLine& integer(std::int64_t v) {
    o_ << v;
    return *this;
  }
  JsonLine& boolean(bool v) {
    o_ << (v ? "true" : "false");
    return *this;
  }
  JsonLine& str(const std::string& s) {
    o_ << '"';
    for (char c : s) {
      if (c == '"' || c == '\\') o_ << '\\' << c;
      else if (static_cast<unsigned char>(c) < 0x20) o_ << ' ';
      else o_ << c;
    }
    o_ << '"';
    return *this;
  }
  JsonLine& nums(const std::vector<double>& v) {
    o_ << '[';
    for (std::size_t k = 0; k < v.size(); ++k) {
      if (k) o_ << ", ";
      num(v[k]);
    }
    o_ << ']';
    return *this;
  }
  // A nested object or array of objects, already rendered.
  JsonLine& raw(const std::string& s) {
    o_ << s;
    return *this;
  }
  std::string object() const { return "{" + o_.str() + "}"; }

 private:
  std::ostringstream o_;
  bool first_ = true;
};

// DT[:SKIN]: DT is `auto` (the engine's rule), `auto/N` (that step / N) or a fraction of the
// Rayleigh time; SKIN is the neighbor skin as a fraction of the largest diameter.
struct Setting {
  std::string label;     // canonical "DT:SKIN"
  int auto_divisor = 0;  // > 0: the automatic step divided by it
  double fraction = 0;   // > 0: dt = fraction * T_R
  double skin_d = kDefaultSkinOfDiameter;
};

Setting parse_setting(const std::string& text) {
  const std::string rule =
      ": must be DT[:SKIN], DT = auto, auto/N (N an integer in [1, 64]) or a fraction of the Rayleigh "
      "time in (0, 2]; SKIN = the neighbor skin as a fraction of the largest diameter, in (0, 1]";
  Setting s;
  const auto colon = text.find(':');
  const std::string dt = text.substr(0, colon);
  auto number = [&](const std::string& t, double lo, double hi) {
    std::size_t used = 0;
    double v = NAN;
    try {
      v = std::stod(t, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != t.size() || !std::isfinite(v) || !(v > lo) || v > hi)
      throw InputError("--setting = " + text + rule);
    return v;
  };
  if (dt == "auto") {
    s.auto_divisor = 1;
  } else if (dt.rfind("auto/", 0) == 0) {
    const double n = number(dt.substr(5), 0, 64);
    if (n != std::floor(n)) throw InputError("--setting = " + text + rule);
    s.auto_divisor = static_cast<int>(n);
  } else {
    s.fraction = number(dt, 0, 2);
  }
  if (colon != std::string::npos) s.skin_d = number(text.substr(colon + 1), 0, 1);
  std::ostringstream l;
  l << (s.auto_divisor == 1 ? "auto" : s.auto_divisor > 1 ? "auto/" + std::to_string(s.auto_divisor) : "");
  if (s.auto_divisor == 0) l << s.fraction;
  l << ":" << s.skin_d;
  s.label = l.str();
  return s;
}

// The validation suite's binary impacts at 1 m/s (docs/validation.md), in the scene's grain.
struct ImpactCase {
  const char* name;
  const char* target;
  double restitution, friction, angle_deg;
};
constexpr ImpactCase kImpactCases[] = {
    {"wall_e0.1", "wall", 0.1, 0, 0},          {"wall_e0.5", "wall", 0.5, 0, 0},
    {"wall_e0.9", "wall", 0.9, 0, 0},          {"sphere_e0.1", "sphere", 0.1, 0, 0},
    {"sphere_e0.5", "sphere", 0.5, 0, 0},      {"sphere_e0.9", "sphere", 0.9, 0, 0},
    {"wall_oblique80", "wall", 0.5, 0.5, 80},  {"sphere_oblique45", "sphere", 0.5, 0.5, 45},
};
constexpr double kImpactSpeed = 1.0;  // m/s

std::string run_impacts(const Scene& scene, const Setting& st, double* wall_s) {
  const auto t0 = std::chrono::steady_clock::now();
  std::string out = "[";
  bool first = true;
  for (const ImpactCase& c : kImpactCases) {
    ImpactSpec s;
    s.target = c.target;
    s.diameter = min_diameter(scene);
    s.material = scene.grain;
    s.material.restitution = c.restitution;
    s.material.friction = c.friction;
    s.speed = kImpactSpeed;
    s.angle_deg = c.angle_deg;
    s.dt_override = true;  // the study measures unsafe steps too
    const double r = 0.5 * s.diameter;
    const double t_r = rayleigh_time(r, s.material);
    const double auto_dt = derive_time_step(r, r, s.material, s.material, s.speed).dt;
    s.dt = st.auto_divisor > 0 ? auto_dt / st.auto_divisor : st.fraction * t_r;
    const double th = c.angle_deg * kPi / 180;
    // Rigid-body impulse theory while sliding throughout (tan th > 7/2 mu (1+e)); NaN otherwise.
    const bool sliding = c.friction > 0 && std::tan(th) > 3.5 * c.friction * (1 + c.restitution);
    const double expected_t =
        c.angle_deg == 0 ? NAN
        : c.friction == 0 ? 1.0
        : sliding && std::string(c.target) == "wall" ? 1 - c.friction * (1 + c.restitution) / std::tan(th)
                                                     : NAN;
    JsonLine j;
    j.key("case").str(c.name).key("target").str(c.target).key("speed").num(s.speed);
    j.key("angle_deg").num(c.angle_deg).key("friction").num(c.friction);
    // Between two spheres the line of centres turns during an oblique contact, so the normal
    // restitution measured along its initial direction has no simple expected value.
    const bool expect_normal = c.angle_deg == 0 || std::string(c.target) == "wall";
    j.key("expected_normal").num(expect_normal ? c.restitution : NAN).key("expected_tangential").num(expected_t);
    j.key("dt").num(s.dt).key("dt_fraction").num(s.dt / t_r);
    try {
      const ImpactResult res = run_impact(s);
      j.key("restitution_normal").num(res.restitution_normal);
      j.key("restitution_tangential").num(res.restitution_tangential);
      j.key("rebound_spin").num(res.rebound_spin).key("steps").integer(res.steps);
      j.key("failure").raw("null");
    } catch (const RuntimeFailure& e) {
      j.key("restitution_normal").raw("null").key("restitution_tangential").raw("null");
      j.key("rebound_spin").raw("null").key("steps").integer(0).key("failure").str(e.what());
    }
    out += (first ? "" : ", ") + j.object();
    first = false;
  }
  *wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return out + "]";
}

// Everything the pour depends on, so that a stored pile is never used for another scene.
std::string pile_fingerprint(const Scene& s) {
  std::ostringstream o;
  o.precision(17);
  auto mat = [&](const Material& m) {
    o << m.young << ' ' << m.poisson << ' ' << m.restitution << ' ' << m.friction << ' ' << m.density << ';';
  };
  o << "count " << s.count << "; seed " << s.seed << "; gravity " << s.gravity << "; container "
    << s.container_diameter << ' ' << s.container_height << ' ' << s.lid << "; diameters";
  for (double d : s.diameters) o << ' ' << d;
  o << "; fractions";
  for (double f : s.fractions) o << ' ' << f;
  o << "; grain ";
  mat(s.grain);
  o << " wall ";
  mat(s.wall);
  o << " pour " << s.pour_z_min << ' ' << s.pour_packing << ' ' << static_cast<int>(s.pour_settle.kind) << ' '
    << s.pour_settle.threshold << ' ' << static_cast<int>(s.pour_settle.unit) << ' ' << s.pour_settle.max_time
    << ' ' << s.pour_settle.check_interval << ' ' << s.pour_settle.consecutive << "; v_max "
    << impact_speed_bound(s) << "; engine " << s.dt << ' ' << s.skin << ' ' << s.liggghts_tangential;
  return o.str();
}

// The settled pour every setting starts from: read from `dir` when it holds one, else poured (and
// stored there). The checkpoint keeps the state in double, so a float build restores a pile that a
// double build poured, rounded to float once.
System::Snapshot pile_snapshot(const Scene& scene, const std::string& dir, std::string* origin) {
  const std::string fp = pile_fingerprint(scene);
  std::error_code ec;
  if (!dir.empty() && std::filesystem::is_directory(dir, ec) && !list_checkpoints(dir).empty()) {
    std::string warning;
    const Checkpoint c = read_latest_checkpoint(dir, &warning);
    if (!warning.empty()) std::cerr << "tapdem: warning: " << warning << "\n";
    const auto it = c.strings.find("pile_fingerprint");
    if (it == c.strings.end() || it->second != fp)
      throw InputError("--pile = " + dir + ": holds the pour of another scene (" +
                       (it == c.strings.end() ? std::string("no fingerprint") : it->second) +
                       "), this scene pours " + fp + "; name another directory or remove it");
    const auto pr = c.strings.find("poured_by");
    *origin = "read from " + dir + " (poured by a " + (pr == c.strings.end() ? "?" : pr->second) + " build)";
    return c.engine;
  }
  SettleResult r;
  const auto t0 = std::chrono::steady_clock::now();
  auto sys = pour_pile(scene, derive_seed(scene.seed, 0), &r);
  std::cerr << "study accuracy: poured " << scene.count << " grains in "
            << std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() << " s ("
            << r.time << " s simulated, " << (r.settled ? "settled" : "NOT settled") << ")\n";
  if (!r.settled)
    std::cerr << "tapdem: warning: the pour did not settle within pour.settle.max_time = "
              << scene.pour_settle.max_time << " s\n";
  Checkpoint c;
  c.engine = sys->snapshot();
  c.strings["pile_fingerprint"] = fp;
  c.strings["poured_by"] = std::string(real_name()) + "/" + accum_name();
  *origin = std::string("poured by this ") + real_name() + " build";
  if (!dir.empty()) {
    std::filesystem::create_directories(dir, ec);
    if (ec) throw IoError("--pile = " + dir + ": cannot create the directory: " + ec.message());
    write_checkpoint(dir, c);
    *origin += ", stored in " + dir;
  }
  return c.engine;
}

struct TapOutcome {
  double amplitude = 0, settle_time = NAN, phi = NAN;
  bool settled = false;
  std::int64_t steps = 0;
  std::vector<double> phi_layers, e_eff_mgd;
};

struct PileOutcome {
  double dt = 0, sim_wall_s = 0, analysis_wall_s = 0;
  std::int64_t particle_steps = 0, rebuilds = 0;
  std::string failure;  // empty: every tap ran
  std::vector<double> trace_t, trace_ke_mgd;  // first tap: pile KE (translational + rotational) per grain
  std::vector<TapOutcome> taps;
};

PileOutcome run_pile(const Scene& base, const System::Snapshot& pile, const std::vector<TapSpec>& schedule,
                     const Setting& st, double dt, double trace_window, int index, int n_settings) {
  Scene scene = base;
  scene.skin = st.skin_d * max_diameter(base);
  PileOutcome out;
  out.dt = dt;
  const GrainSet placeholder = lattice_column(draw_diameters(scene, derive_seed(scene.seed, 0)),
                                              0.5 * scene.container_diameter, 0.0, max_diameter(scene) * 1.01, 1);
  System sys(engine_config(scene), placeholder);
  sys.restore(pile);
  sys.set_time_step(dt);
  // The stored list was built for the pour's skin; a larger one needs a list of its own now.
  sys.force_rebuild();
  const std::int64_t rebuilds0 = sys.stats().rebuilds;
  const analysis::LayerSpec spec = layer_spec(scene);
  const double radius = 0.5 * scene.container_diameter, m_g_d = mgd(scene);
  const double n = static_cast<double>(sys.size());
  const int L = spec.n;
  try {
    for (std::size_t k = 0; k < schedule.size(); ++k) {
      auto ta = std::chrono::steady_clock::now();
      {
        const analysis::Frame f = make_frame(sys);
        const std::vector<int> lab = analysis::layer_labels(f, spec, radius);
        std::vector<std::int32_t> by_id(f.size(), -1);
        for (std::size_t i = 0; i < f.size(); ++i) by_id[static_cast<std::size_t>(f.id[i])] = lab[i];
        sys.set_labels(by_id, L);
      }
      analysis::EnergyTrace trace;
      trace.n_layers = L;
      const bool first = k == 0;
      auto sample = [&](double t) {
        const std::vector<double> e = sys.label_energies(0.0);
        if (trace.grains.empty())
          for (int l = 0; l < L; ++l) trace.grains.push_back(static_cast<int>(e[l * kNumEnergyFields + kCount]));
        trace.t.push_back(t);
        for (int l = 0; l < L; ++l) {
          const double c = e[l * kNumEnergyFields + kCount];
          const double norm = c > 0 ? 1.0 / (c * m_g_d) : NAN;
          trace.ke_trans.push_back(e[l * kNumEnergyFields + kKeTrans] * norm);
          trace.ke_rot.push_back(e[l * kNumEnergyFields + kKeRot] * norm);
        }
        if (first && t <= trace_window * (1 + 1e-9)) {
          double kt, kr;
          sys.kinetic_energy(kt, kr);
          out.trace_t.push_back(t);
          out.trace_ke_mgd.push_back((kt + kr) / n / m_g_d);
        }
      };
      sys.start_tap(schedule[k].amplitude, scene.omega);
      const auto ts = std::chrono::steady_clock::now();
      out.analysis_wall_s += std::chrono::duration<double>(ts - ta).count();
      TapOutcome tap;
      tap.amplitude = schedule[k].amplitude;
      // Counted before the call so that a tap the guard stops still adds its wall time.
      const std::int64_t steps0 = sys.stats().steps;
      try {
        const SettleResult r = settle_pile(sys, scene, scene.settle, true, scene.trace_interval, sample);
        tap.settled = r.settled;
        tap.settle_time = r.time;
      } catch (...) {
        out.sim_wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - ts).count();
        out.particle_steps += (sys.stats().steps - steps0) * sys.size();
        throw;
      }
      out.sim_wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - ts).count();
      tap.steps = sys.stats().steps - steps0;
      out.particle_steps += tap.steps * sys.size();
      ta = std::chrono::steady_clock::now();
      const analysis::Frame f = make_frame(sys);
      const analysis::LayerResult lr = analysis::analyse_layers(f, spec, radius, f.floor_z);
      tap.phi = lr.phi_region;
      tap.phi_layers = lr.phi;
      tap.e_eff_mgd.assign(static_cast<std::size_t>(L), NAN);
      try {
        if (trace.t.size() >= 3) tap.e_eff_mgd = analysis::effective_energies(trace, analysis::tap_peak_options());
      } catch (const std::invalid_argument&) {
        // A layer without grains has no energy per grain (NaN samples): no E_eff for this tap.
      }
      out.analysis_wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - ta).count();
      std::cerr << "study accuracy: setting " << index + 1 << "/" << n_settings << " " << st.label << ": tap "
                << k + 1 << "/" << schedule.size() << " phi " << std::setprecision(5) << tap.phi << ", "
                << (tap.settled ? "settled" : "NOT settled") << " after " << tap.settle_time << " s, "
                << std::setprecision(3) << out.sim_wall_s << " s wall so far\n"
                << std::setprecision(6);
      out.taps.push_back(std::move(tap));
    }
  } catch (const RuntimeFailure& e) {
    out.failure = e.what();
    std::cerr << "study accuracy: setting " << st.label << " stopped by the guard: " << e.what() << "\n";
  }
  out.rebuilds = sys.stats().rebuilds - rebuilds0;
  return out;
}

struct AccuracyArgs {
  std::string scene, pile;
  std::vector<std::string> set, settings;
  int taps = 0;
  double trace_window = 0.1;
  bool quick = false, no_impacts = false;
};

// The quick mode: a narrow silo of 400 grains, one tap, three settings (for tests and development).
const std::vector<std::string> kQuickOverrides = {
    "grains.count=400",     "container.diameter=0.010", "container.height=0.04",
    "analysis.layers=3",    "analysis.z_min=0.0005",    "analysis.z_max=0.0035",
    "analysis.wall_band=0.001"};
// Skins are the engine's default (kDefaultSkinOfDiameter) unless a setting names one.
const std::vector<std::string> kQuickSettings = {"auto/8", "0.1", "0.05"};
const std::vector<std::string> kDefaultSettings = {"auto/8", "0.02", "0.04",     "auto",     "0.1",
                                                   "0.2",    "0.4",  "auto:0.05", "auto:0.25", "auto:0.5"};

int study_accuracy(const AccuracyArgs& a) {
  std::vector<std::string> overrides;
  if (a.quick) overrides = kQuickOverrides;
  overrides.insert(overrides.end(), a.set.begin(), a.set.end());
  const Scene scene = load_scene(a.scene, overrides);
  if (scene.layers <= 0) throw InputError("analysis.layers = 0: the study needs layers for E_eff and phi");
  if (!(scene.trace_interval > 0))
    throw InputError("output.trace_interval = " + format_value(scene.trace_interval) +
                     ": must be > 0 (s): the study samples the KE trace of every tap");
  if (a.taps < 0) throw InputError("--taps = " + std::to_string(a.taps) + ": must be >= 0 (0: the scene's taps)");
  if (!(std::isfinite(a.trace_window) && a.trace_window > 0))
    throw InputError("--trace-window = " + format_value(a.trace_window) + ": must be > 0 (s)");
  std::vector<TapSpec> schedule = build_schedule(scene);
  if (a.quick && a.taps == 0) schedule.resize(std::min<std::size_t>(schedule.size(), 1));
  if (a.taps > 0) {
    if (static_cast<std::size_t>(a.taps) > schedule.size())
      throw InputError("--taps = " + std::to_string(a.taps) + ": must be <= the scene's " +
                       std::to_string(schedule.size()) + " taps");
    schedule.resize(static_cast<std::size_t>(a.taps));
  }
  if (schedule.empty()) throw InputError("protocol: the scene schedules no taps");
  std::vector<Setting> settings;
  for (const auto& t : a.settings.empty() ? (a.quick ? kQuickSettings : kDefaultSettings) : a.settings)
    settings.push_back(parse_setting(t));

  // The step rules of the taps (the pour's own faster falls do not limit them, as in the runner).
  const double r_min = 0.5 * min_diameter(scene), r_max = 0.5 * max_diameter(scene);
  const TimeStep pour_ts = derive_time_step(r_min, r_max, scene.grain, scene.wall, impact_speed_bound(scene));
  const TimeStep tap_ts = derive_time_step(r_min, r_max, scene.grain, scene.wall, tap_speed_bound(scene));
  const double auto_dt = scene.dt > 0 ? scene.dt : std::max(tap_ts.dt, pour_ts.dt);
  const double t_r = tap_ts.rayleigh;

  std::string origin;
  const System::Snapshot pile = pile_snapshot(scene, a.pile, &origin);
  std::cerr << "study accuracy: " << settings.size() << " settings, " << schedule.size() << " taps of "
            << scene.count << " grains; pile " << origin << "; T_R = " << t_r << " s, automatic dt = " << auto_dt
            << " s (" << auto_dt / t_r << " T_R), bound " << tap_ts.bound << " s\n";
  for (std::size_t s = 0; s < settings.size(); ++s) {
    const Setting& st = settings[s];
    const double dt = st.auto_divisor > 0 ? auto_dt / st.auto_divisor : st.fraction * t_r;
    double impact_wall = 0;
    const std::string impacts = a.no_impacts ? "[]" : run_impacts(scene, st, &impact_wall);
    const auto t0 = std::chrono::steady_clock::now();
    const PileOutcome p = run_pile(scene, pile, schedule, st, dt, a.trace_window, static_cast<int>(s),
                                   static_cast<int>(settings.size()));
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    JsonLine j;
    j.key("study").str("accuracy").key("setting").str(st.label).key("precision").str(real_name());
    j.key("accum").str(accum_name()).key("scene").str(scene.name).key("grains").integer(scene.count);
    j.key("container_diameter").num(scene.container_diameter).key("layers").integer(scene.layers);
    j.key("tap_amplitude").num(schedule.front().amplitude).key("tap_gamma").num(schedule.front().gamma);
    j.key("settle_threshold").num(scene.settle.threshold);
    j.key("dt_rule").str(st.auto_divisor > 0 ? "auto" : "rayleigh_fraction");
    j.key("auto_divisor").integer(st.auto_divisor).key("dt").num(dt).key("dt_fraction").num(dt / t_r);
    j.key("rayleigh_time").num(t_r).key("auto_dt").num(auto_dt).key("bound").num(tap_ts.bound);
    j.key("above_bound").boolean(dt > tap_ts.bound);
    j.key("skin_d").num(st.skin_d).key("skin").num(st.skin_d * max_diameter(scene));
    j.key("pile").str(origin);
    j.key("wall_s").num(wall).key("sim_wall_s").num(p.sim_wall_s).key("analysis_wall_s").num(p.analysis_wall_s);
    j.key("impact_wall_s").num(impact_wall);
    j.key("particle_steps").integer(p.particle_steps);
    j.key("particle_steps_per_s").num(p.sim_wall_s > 0 ? static_cast<double>(p.particle_steps) / p.sim_wall_s : NAN);
    j.key("rebuilds").integer(p.rebuilds);
    j.key("failed").boolean(!p.failure.empty());
    if (p.failure.empty()) j.key("failure").raw("null");
    else j.key("failure").str(p.failure);
    j.key("impacts").raw(impacts);
    j.key("ke_trace_t").nums(p.trace_t).key("ke_trace_mgd").nums(p.trace_ke_mgd);
    std::string taps = "[";
    for (std::size_t k = 0; k < p.taps.size(); ++k) {
      const TapOutcome& t = p.taps[k];
      JsonLine tj;
      tj.key("amplitude").num(t.amplitude).key("settled").boolean(t.settled).key("settle_time").num(t.settle_time);
      tj.key("steps").integer(t.steps).key("phi").num(t.phi).key("phi_layers").nums(t.phi_layers);
      tj.key("e_eff_mgd").nums(t.e_eff_mgd);
      taps += (k ? ", " : "") + tj.object();
    }
    j.key("taps").raw(taps + "]");
    std::cout << j.object() << std::endl;
  }
  return 0;
}

tapdem::cli::Registration reg(
    "study", "Measurements that justify defaults (settle threshold, time step / precision / skin accuracy)", 40,
    [](CLI::App& sub) {
      sub.require_subcommand(1);
      struct Args {
        std::string scene;
        std::vector<std::string> set;
        int taps = 5;
        double amplitude = 0.002;
      };
      auto a = std::make_shared<Args>();
      CLI::App* s = sub.add_subcommand("settle", "phi after a tap against the settle threshold (one trajectory per tap)");
      s->add_option("SCENE", a->scene, "scene file")->required();
      s->add_option("--set", a->set, "override a scene key, KEY=VALUE");
      s->add_option("--taps", a->taps, "taps to measure")->capture_default_str();
      s->add_option("--amplitude", a->amplitude, "tap amplitude (m)")->capture_default_str();

      auto acc = std::make_shared<AccuracyArgs>();
      CLI::App* c = sub.add_subcommand(
          "accuracy",
          "error against run time: impacts and a tapped pile per time step and skin, one JSON line per setting");
      c->add_option("SCENE", acc->scene, "scene file (scenes/accuracy.toml)")->required();
      c->add_option("--set", acc->set, "override a scene key, KEY=VALUE (after --quick's own)");
      c->add_option("--setting", acc->settings,
                    "DT[:SKIN], repeatable: DT = auto, auto/N or a fraction of the Rayleigh time; SKIN = "
                    "fraction of the largest diameter (default 0.25). Default: a sweep of 10");
      c->add_option("--pile", acc->pile,
                    "directory of the settled pour every setting starts from: read if it holds one, else "
                    "poured and stored there (default: poured in memory)");
      c->add_option("--taps", acc->taps, "taps of the scene's schedule to run (0: all)")->capture_default_str();
      c->add_option("--trace-window", acc->trace_window, "seconds of the first tap's KE trace printed")
          ->capture_default_str();
      c->add_flag("--quick", acc->quick,
                  "400 grains in a 10 mm silo, 1 tap, settings auto/8, 0.1, 0.05 (development and tests)");
      c->add_flag("--no-impacts", acc->no_impacts, "skip the binary impact cases");

      return std::function<int()>([a, acc, s, c] {
        if (c->parsed()) return study_accuracy(*acc);
        (void)s;
        const Scene sc = load_scene(a->scene, a->set);
        if (sc.layers <= 0) throw InputError("analysis.layers = 0: the study needs layers to measure phi");
        return study_settle(sc, a->taps, a->amplitude);
      });
    });
}  // namespace
