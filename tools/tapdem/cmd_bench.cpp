// `tapdem bench`: particle-steps per second of a scene's settled pile (steady steps and one whole
// tap) with its bulk packing fraction, from a poured pile cached across calls; see docs/liggghts.md.
#include <omp.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "analysis/frame.hpp"
#include "analysis/frame_io.hpp"
#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"
#include "host/checkpoint.hpp"
#include "host/errors.hpp"
#include "host/pour.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"
#include "host/runner.hpp"
#include "host/scene.hpp"
#include "host/system.hpp"
#include "kernels/forces.hpp"
#include "tools/tapdem/commands.hpp"

namespace {

using namespace tapdem;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

// Bumped whenever the cache content or the pour it stands for changes meaning.
constexpr const char* kCacheFormat = "tapdem-bench-pile 1";

struct Options {
  std::string scene;
  std::vector<std::string> set;
  std::int64_t grains = 0, steps = 1000, warmup = 10;
  int threads = 0, piles = 1;
  bool tap = false, json = false, no_cache = false, zero_history = false, independent = false;
  double amplitude = 0;
  std::string cache, device = "auto", dump_prefix, pile;
  std::vector<std::string> phi_of;
  CLI::Option *grains_opt = nullptr, *amplitude_opt = nullptr, *pile_opt = nullptr;
};

std::string json_number(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[32];
  const auto res = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, res.ptr);
}

std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char b[8];
      std::snprintf(b, sizeof b, "\\u%04x", c);
      out += b;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

// ---- bulk packing fraction -------------------------------------------------------------------
// The one definition of "bulk phi" that tapdem and the LIGGGHTS comparison share, from positions
// only: the Voronoi phi of the grains whose centres lie at least 2 d above the floor, 1 d from the
// side wall and 3 d below the free surface (d: the scene's mean diameter). The free surface is the
// mean centre height of the M highest grains, M = round(pi R^2 / d^2) (about one monolayer), so a
// single grain resting on top cannot move the region by a diameter.
struct BulkPhi {
  double phi = NAN, z_low = 0, z_high = 0, wall_band = 0, z_surface = 0;
  int grains = 0;
};

BulkPhi bulk_phi(const analysis::Frame& f, double container_radius, double floor_z, double d) {
  BulkPhi b;
  if (f.size() == 0) return b;
  std::vector<double> z(f.z);
  const auto m = static_cast<std::size_t>(std::clamp<double>(
      std::round(kPi * container_radius * container_radius / (d * d)), 1.0, static_cast<double>(z.size())));
  std::nth_element(z.begin(), z.begin() + static_cast<std::ptrdiff_t>(m - 1), z.end(), std::greater<>());
  double top = 0;
  for (std::size_t k = 0; k < m; ++k) top += z[k];
  b.z_surface = top / static_cast<double>(m);
  b.z_low = floor_z + 2 * d;
  b.z_high = b.z_surface - 3 * d;
  b.wall_band = d;
  if (!(b.z_high > b.z_low)) return b;  // a pile too shallow to have a bulk
  const analysis::LayerSpec spec{.z_min = b.z_low, .z_max = b.z_high, .n = 1, .wall_band = b.wall_band};
  const auto r = analysis::analyse_layers(f, spec, container_radius, floor_z);
  b.phi = r.grains_region > 0 ? r.phi_region : NAN;
  b.grains = r.grains_region;
  return b;
}

std::string bulk_json(const BulkPhi& b) {
  return "{\"phi\": " + json_number(b.phi) + ", \"grains\": " + std::to_string(b.grains) +
         ", \"z_low\": " + json_number(b.z_low) + ", \"z_high\": " + json_number(b.z_high) +
         ", \"wall_band\": " + json_number(b.wall_band) + ", \"z_surface\": " + json_number(b.z_surface) + "}";
}

// ---- the pour cache ----------------------------------------------------------------------------
std::uint64_t fnv1a(const std::string& s) {
  std::uint64_t h = 14695981039346656037ull;
  for (const unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

std::string hex16(std::uint64_t v) {
  char b[17];
  std::snprintf(b, sizeof b, "%016llx", static_cast<unsigned long long>(v));
  return b;
}

bool engine_uses_device(const Scene& s) {
#if TAPDEM_OFFLOAD
  return s.use_device && omp_get_num_devices() > 0;
#else
  (void)s;
  return false;
#endif
}

GrainSet grains_of(System& sys) {
  sys.sync_to_host();
  GrainSet g;
  auto cp = [](const std::vector<real>& v) { return std::vector<double>(v.begin(), v.end()); };
  g.x = sys.exact_position(0), g.y = sys.exact_position(1), g.z = sys.exact_position(2);
  g.radius = cp(sys.radius());
  g.vx = cp(sys.vx()), g.vy = cp(sys.vy()), g.vz = cp(sys.vz());
  g.wx = cp(sys.wx()), g.wy = cp(sys.wy()), g.wz = cp(sys.wz());
  g.id.assign(sys.id().begin(), sys.id().begin() + sys.size());
  return g;
}

// What this build's arithmetic makes of a few grains colliding under the scene's engine settings
// (law, tangential mode, time step, walls): a hash of their state after 2,000 steps. It is part of
// the cache key, so a build whose bits differ in what these grains exercise (pair and wall law,
// integrator, lists; not the pour's insertion or settling test) pours afresh instead of reusing a
// pile it would not have poured: the version string does not change with the kernels' bits.
// Always on the host threads: the key's `device` line already tells GPU piles apart, and
// tools/gpu-check hands a GPU run piles poured here under a rewritten key of that line alone.
std::uint64_t numerics_fingerprint(const Scene& scene_in, std::uint64_t seed) {
  Scene scene = scene_in;
  scene.use_device = false;
  auto d = draw_diameters(scene, seed);
  d.resize(std::min<std::size_t>(d.size(), 24));
  // A narrow column on the axis, a few grains a layer, so that layers meet.
  const double column = std::min(0.5 * scene.container_diameter, 1.6 * max_diameter(scene));
  GrainSet g = lattice_column(d, column, 0.0, max_diameter(scene) * 1.01, seed);
  for (std::size_t i = 0; i < g.size(); ++i) {
    // Each grain falls faster than the one below it, sideways and spinning, so within the run they
    // meet each other and the floor, sticking and sliding.
    g.vz[i] = -0.3 - 0.05 * static_cast<double>(i);
    g.vx[i] = i % 2 != 0 ? 0.05 : -0.05;
    g.wy[i] = 20.0 * static_cast<double>(i % 3) - 20.0;
  }
  System sys(engine_config(scene), g);
  for (int step = 0; step < 2000; ++step) sys.step();
  sys.sync_to_host();
  // In id order: memory order follows the cell reordering at rebuilds, which the skin moves while
  // every grain's state stays the same (cache_key leaves the skin out for that reason).
  const auto& at = sys.index_of_id();
  std::string bytes;
  for (const auto* v :
       {&sys.x(), &sys.y(), &sys.z(), &sys.vx(), &sys.vy(), &sys.vz(), &sys.wx(), &sys.wy(), &sys.wz()})
    for (std::size_t k = 0; k < static_cast<std::size_t>(sys.size()); ++k) {
      const double value = (*v)[static_cast<std::size_t>(at[k])];
      bytes.append(reinterpret_cast<const char*>(&value), sizeof value);
    }
  return fnv1a(bytes);
}

// Everything the poured pile depends on. Provenance (where the file was read from, which --set
// spelled a value) is left out: two spellings of one scene pour the same pile. The device is in
// because GPU arithmetic need not match the host's bit for bit.
std::string cache_key(const Scene& scene, std::uint64_t seed, std::uint64_t numerics) {
  Scene s = scene;
  s.source.clear();
  s.overrides.clear();
  // The skin and the reorder interval change when lists are rebuilt, never the trajectory
  // (tests/host/test_engine.cpp), so piles poured with any of them are the same pile.
  s.skin = 0;
  s.reorder_every = Scene{}.reorder_every;
  s.balance_threads = Scene{}.balance_threads;  // which thread takes which grains: no bit changes
  s.settle = Scene{}.settle;  // the taps' criterion; the pour has its own ([pour.settle])
  std::ostringstream k;
  k << kCacheFormat << "\ntapdem " << TAPDEM_VERSION << "\nsizeof(real) " << sizeof(real) << "\nseed " << seed
    << "\ndevice " << (engine_uses_device(scene) ? "gpu" : "host")
    << "\nnumerics " << numerics << "\n"
    << effective_scene_toml(s);
  return k.str();
}

std::string default_cache_dir() {
  if (const char* x = std::getenv("XDG_CACHE_HOME"); x && *x) return std::string(x) + "/tapdem";
  if (const char* h = std::getenv("HOME"); h && *h) return std::string(h) + "/.cache/tapdem";
  return (fs::temp_directory_path() / "tapdem-cache").string();
}

struct Pile {
  std::unique_ptr<System> sys;
  SettleResult pour;
  double pour_wall_s = 0;
  bool cached = false;
  std::string cache_file;
  std::uint64_t numerics = 0;  // numerics_fingerprint of this build and scene
  // --pile: the file the state came from, what its key says of the build that poured it, and its
  // own pour; `pour` is then this build's re-settling of it.
  std::string from_file, from_real;
  SettleResult from_pour;
};

// An engine of the pile's shape (same grains, same kernel instance), to restore the cached state into.
std::unique_ptr<System> placeholder(const Scene& scene, std::uint64_t seed) {
  const auto d = draw_diameters(scene, seed);
  return std::make_unique<System>(engine_config(scene),
                                  lattice_column(d, 0.5 * scene.container_diameter, 0.0, max_diameter(scene) * 1.01, 1));
}

// A cached pile's pour record (what store_cached writes): false when it is missing or misshapen.
bool read_pour_record(const Checkpoint& c, SettleResult& pour, double& wall_s) {
  const auto r = c.reals.find("pour");
  const auto i = c.ints.find("pour");
  if (r == c.reals.end() || i == c.ints.end() || r->second.size() != 4 || i->second.size() != 2) return false;
  pour.time = r->second[0];
  pour.ke_trans = r->second[1];
  pour.ke_rot = r->second[2];
  wall_s = r->second[3];
  pour.settled = i->second[0] != 0;
  pour.steps = i->second[1];
  return true;
}

bool load_cached(const Scene& scene, std::uint64_t seed, const std::string& key, Pile& p) {
  std::error_code ec;
  if (!fs::exists(p.cache_file, ec)) return false;
  try {
    Checkpoint c = read_checkpoint(p.cache_file);
    if (c.strings["key"] != key)
      throw IoError(p.cache_file + ": holds a different scene (hash collision or foreign file)");
    if (!read_pour_record(c, p.pour, p.pour_wall_s))
      throw IoError(p.cache_file + ": 'pour' entries are missing or have the wrong size");
    auto sys = placeholder(scene, seed);
    sys->restore(c.engine);
    p.sys = std::move(sys);
    p.cached = true;
    return true;
  } catch (const std::exception& e) {
    std::cerr << "tapdem bench: warning: ignoring the damaged cache file (" << e.what() << "); pouring again\n";
    fs::remove(p.cache_file, ec);
    return false;
  }
}

// Written to a private directory first and renamed into place, so a reader never sees half a file
// and two benches of one scene cannot collide. The cache only saves time: failures are warnings.
void store_cached(const std::string& key, Pile& p) {
  const fs::path dir = fs::path(p.cache_file).parent_path();
  const fs::path tmp = dir / (".tmp-" + fs::path(p.cache_file).stem().string() + "-" + std::to_string(getpid()));
  std::error_code ec;
  try {
    fs::create_directories(tmp, ec);
    if (ec) throw IoError(tmp.string() + ": cannot create (" + ec.message() + ")");
    Checkpoint c;
    c.engine = p.sys->snapshot();
    c.strings["key"] = key;
    c.reals["pour"] = {p.pour.time, p.pour.ke_trans, p.pour.ke_rot, p.pour_wall_s};
    c.ints["pour"] = {p.pour.settled ? 1 : 0, p.pour.steps};
    write_checkpoint(tmp.string(), c);
    fs::rename(checkpoint_path(tmp.string(), 0), p.cache_file, ec);
    if (ec) throw IoError(p.cache_file + ": cannot rename into place (" + ec.message() + ")");
  } catch (const std::exception& e) {
    std::cerr << "tapdem bench: warning: the pile was not cached (" << e.what() << ")\n";
  }
  fs::remove_all(tmp, ec);
}

// What --pile must name; the same words in tools/liggghts-compare.
constexpr const char* kPileRule = "must be a pile-*.h5 of a tapdem bench pour cache";

// The key's lines that name the build rather than the scene and seed: what --pile may differ in.
bool build_line(const std::string& line) {
  // use_device: the scene's [engine] line that --device host sets (load), as "device" says where it ran.
  for (const char* p : {"tapdem ", "sizeof(real) ", "numerics ", "device ", "use_device = "})
    if (line.rfind(p, 0) == 0) return true;
  return false;
}

std::vector<std::string> scene_lines(const std::string& key) {
  std::vector<std::string> out;
  std::istringstream in(key);
  for (std::string line; std::getline(in, line);)
    if (!build_line(line)) out.push_back(line);
  return out;
}

// --pile FILE: a pile another build poured (another precision, kernel or version) of this very
// scene and seed, re-settled here under this build's arithmetic with the pour's criterion, so that
// builds whose pours take hours can be timed on one pile. Nothing is cached: the re-settling is
// short next to the pour it stands in for.
Pile pile_from_file(const Scene& scene, const Options& o, std::uint64_t seed, const std::string& key) {
  const std::string what = "--pile = " + o.pile + ": ";
  std::error_code ec;
  if (!fs::is_regular_file(o.pile, ec)) throw InputError(what + "no such regular file (" + kPileRule + ")");
  Checkpoint c;
  try {
    c = read_checkpoint(o.pile);
  } catch (const std::exception& e) {
    throw InputError(what + "not a readable tapdem checkpoint (" + e.what() + ")");
  }
  Pile p;
  double source_wall_s = 0;
  const auto k = c.strings.find("key");
  if (k == c.strings.end() || !read_pour_record(c, p.from_pour, source_wall_s))
    throw InputError(what + "holds no key and pour record (" + kPileRule + ")");
  const auto want = scene_lines(key), have = scene_lines(k->second);
  for (std::size_t l = 0; l < std::max(want.size(), have.size()); ++l) {
    const std::string a = l < want.size() ? want[l] : "(none)", b = l < have.size() ? have[l] : "(none)";
    if (a != b)
      throw InputError(what + "was poured for another scene or seed: its key has '" + b + "' where this one has '" +
                       a + "' (only the build may differ: precision, kernels, version, device)");
  }
  p.from_file = o.pile;
  {
    std::istringstream in(k->second);
    for (std::string line; std::getline(in, line);)
      if (line.rfind("sizeof(real) ", 0) == 0) p.from_real = line.substr(13) == "4" ? "float" : "double";
  }
  p.sys = placeholder(scene, seed);
  try {
    p.sys->restore(c.engine);
  } catch (const std::exception& e) {
    throw InputError(what + "does not fit this scene's engine (" + e.what() + ")");
  }
  const auto t0 = Clock::now();
  p.pour = settle_pile(*p.sys, scene, scene.pour_settle, false, 0, {});
  p.pour_wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  if (!p.pour.settled)
    std::cerr << "tapdem bench: warning: the pile of --pile did not settle again within pour.settle.max_time = "
              << format_value(scene.pour_settle.max_time) << " s (translational KE " << format_value(p.pour.ke_trans)
              << " J)\n";
  return p;
}

Pile prepare_pile(const Scene& scene, const Options& o) {
  const std::uint64_t seed = derive_seed(scene.seed, 0);
  Pile p;
  p.numerics = numerics_fingerprint(scene, seed);
  const std::string key = cache_key(scene, seed, p.numerics);
  if (o.pile_opt->count() > 0) {
    Pile from = pile_from_file(scene, o, seed, key);
    from.numerics = p.numerics;
    return from;
  }
  if (!o.no_cache) {
    const std::string dir = o.cache.empty() ? default_cache_dir() : o.cache;
    p.cache_file = (fs::path(dir) / ("pile-" + hex16(fnv1a(key)) + ".h5")).string();
    std::error_code ec;
    fs::create_directories(dir, ec);
    if (load_cached(scene, seed, key, p)) return p;
  }
  const auto t0 = Clock::now();
  p.sys = pour_pile(scene, seed, &p.pour);
  p.pour_wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  if (!p.pour.settled)
    std::cerr << "tapdem bench: warning: the pour did not settle within pour.settle.max_time = "
              << format_value(scene.pour_settle.max_time) << " s (translational KE " << format_value(p.pour.ke_trans)
              << " J)\n";
  if (!o.no_cache) store_cached(key, p);
  return p;
}

// ---- LAMMPS files for the peer ----------------------------------------------------------------
// The box the peer needs: the silo with a diameter's margin, room for the tap's lift above the rim.
struct Box {
  double lo[3], hi[3];
};

Box peer_box(const Scene& s, double amplitude) {
  const double m = 2 * max_diameter(s), r = 0.5 * s.container_diameter + m;
  return {{-r, -r, -m}, {r, r, s.container_height + amplitude + m}};
}

// Ids are 1-based in LAMMPS; 17 significant digits read back to the same doubles.
void write_dump(const std::string& path, const analysis::Frame& f, std::int64_t step, const Box& b) {
  std::string out;
  char line[512];
  std::snprintf(line, sizeof line,
                "ITEM: TIMESTEP\n%lld\nITEM: NUMBER OF ATOMS\n%zu\nITEM: BOX BOUNDS ff ff ff\n"
                "%.17g %.17g\n%.17g %.17g\n%.17g %.17g\nITEM: ATOMS id type x y z vx vy vz radius\n",
                static_cast<long long>(step), f.size(), b.lo[0], b.hi[0], b.lo[1], b.hi[1], b.lo[2], b.hi[2]);
  out += line;
  for (std::size_t i = 0; i < f.size(); ++i) {
    std::snprintf(line, sizeof line, "%d 1 %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", f.id[i] + 1, f.x[i], f.y[i],
                  f.z[i], f.vx.empty() ? 0.0 : f.vx[i], f.vy.empty() ? 0.0 : f.vy[i], f.vz.empty() ? 0.0 : f.vz[i],
                  f.radius[i]);
    out += line;
  }
  write_text_atomically(path, out);
}

// atom_style sphere: "id type diameter density x y z", Velocities "id vx vy vz wx wy wz". Type 2
// is the walls' material (the mesh), so the data file declares two atom types.
void write_data(const std::string& path, const GrainSet& g, double density, const Box& b, const std::string& what) {
  std::string out = "LAMMPS data file: " + what + "\n\n";
  char line[512];
  std::snprintf(line, sizeof line, "%zu atoms\n2 atom types\n\n%.17g %.17g xlo xhi\n%.17g %.17g ylo yhi\n%.17g %.17g zlo zhi\n\nAtoms\n\n",
                g.size(), b.lo[0], b.hi[0], b.lo[1], b.hi[1], b.lo[2], b.hi[2]);
  out += line;
  for (std::size_t i = 0; i < g.size(); ++i) {
    std::snprintf(line, sizeof line, "%d 1 %.17g %.17g %.17g %.17g %.17g\n", (g.id.empty() ? int(i) : g.id[i]) + 1,
                  2 * g.radius[i], density, g.x[i], g.y[i], g.z[i]);
    out += line;
  }
  out += "\nVelocities\n\n";
  auto at = [](const std::vector<double>& v, std::size_t i) { return v.empty() ? 0.0 : v[i]; };
  for (std::size_t i = 0; i < g.size(); ++i) {
    std::snprintf(line, sizeof line, "%d %.17g %.17g %.17g %.17g %.17g %.17g\n", (g.id.empty() ? int(i) : g.id[i]) + 1,
                  at(g.vx, i), at(g.vy, i), at(g.vz, i), at(g.wx, i), at(g.wy, i), at(g.wz, i));
    out += line;
  }
  write_text_atomically(path, out);
}

// The grains pour_pile inserts for `seed`, for a peer to pour from the same start. This repeats
// pour_pile's three set-up lines (host/runner.cpp); a host function returning the insertion
// would remove the copy.
GrainSet pour_insertion(const Scene& scene, std::uint64_t seed) {
  InsertionRegion reg;
  reg.container_radius = pour_radius(scene) + 0.5 * max_diameter(scene);
  reg.z_low = scene.pour_z_min;
  reg.z_high = pour_z_top(scene);
  return random_insertion(draw_diameters(scene, seed), reg, scene.container_height, seed ^ 0x5EEDull);
}

// ---- measurement ------------------------------------------------------------------------------
double rss_bytes() {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("VmRSS:", 0) == 0) return 1024.0 * std::atof(line.c_str() + 6);
  return NAN;
}

struct Segment {
  std::int64_t steps = 0, rebuilds = 0;
  double wall_s = 0;
  double rate(std::int64_t n) const { return wall_s > 0 ? static_cast<double>(n) * steps / wall_s : NAN; }
  double rebuild_fraction() const { return steps > 0 ? static_cast<double>(rebuilds) / steps : NAN; }
};

void check_options(const Options& o) {
  if (o.grains_opt->count() > 0 && !(o.grains >= 1 && o.grains <= 10000000))
    throw InputError("--grains = " + std::to_string(o.grains) + ": must be an integer in [1, 10^7] (grain count)");
  if (o.steps < 1) throw InputError("--steps = " + std::to_string(o.steps) + ": must be >= 1 (timed steps)");
  if (o.piles < 1 || o.piles > kMaxPiles)
    throw InputError("--piles = " + std::to_string(o.piles) + ": must be in [1, " + std::to_string(kMaxPiles) +
                     "] (copies of the pile in one batched engine)");
  if (o.independent && o.piles < 2)
    throw InputError("--independent with --piles = " + std::to_string(o.piles) +
                     ": needs --piles >= 2 (the engines to step side by side)");
  if (o.independent && o.tap)
    throw InputError("--independent with --tap: only the settled steps are timed that way; drop one of the two");
  if (o.pile_opt->count() > 0 && o.pile.empty())
    throw InputError("--pile = '': " + std::string(kPileRule));
  if (o.warmup < 0) throw InputError("--warmup = " + std::to_string(o.warmup) + ": must be >= 0 (untimed steps)");
  if (o.threads < 0) throw InputError("--threads = " + std::to_string(o.threads) + ": must be >= 0 (0: all cores)");
  if (o.device != "auto" && o.device != "host")
    throw InputError("--device = " + o.device + ": must be 'auto' (GPU when present) or 'host'");
  if (o.amplitude_opt->count() > 0 && !(std::isfinite(o.amplitude) && o.amplitude > 0))
    throw InputError("--amplitude = " + format_value(o.amplitude) + ": must be > 0 (m)");
}

Scene load(const Options& o) {
  std::vector<std::string> ov = o.set;
  if (o.grains_opt->count() > 0) ov.push_back("grains.count=" + std::to_string(o.grains));
  Scene s;
  try {
    s = load_scene(o.scene, ov);
  } catch (const InputError& e) {
    if (o.grains_opt->count() == 0) throw;
    load_scene(o.scene, o.set);  // the scene itself is bad: report that, without --grains
    throw InputError("--grains = " + std::to_string(o.grains) + ": the scene does not hold that many grains: " +
                     e.what());
  }
  if (o.device == "host") s.use_device = false;
  if (o.amplitude_opt->count() > 0 && !(o.amplitude <= s.container_height))
    throw InputError("--amplitude = " + format_value(o.amplitude) + ": must be <= container.height = " +
                     format_value(s.container_height) + " m");
  return s;
}

int phi_only(const Scene& s, const Options& o) {
  const double d = mean_diameter(s), r = 0.5 * s.container_diameter;
  std::string out = "{\"frames\": [";
  for (std::size_t k = 0; k < o.phi_of.size(); ++k) {
    analysis::Frame f;
    try {
      f = analysis::read_frame(o.phi_of[k]);
    } catch (const analysis::FrameInputError& e) {
      throw InputError("--phi-of = " + o.phi_of[k] + ": " + e.what());
    } catch (const std::runtime_error& e) {
      throw IoError("--phi-of = " + o.phi_of[k] + ": " + e.what());
    }
    // Dumps know no silo: the scene's radius, and the floor at rest at z = 0.
    const BulkPhi b = bulk_phi(f, r, f.container_radius > 0 ? f.floor_z : 0.0, d);
    if (o.json) {
      out += (k ? ", " : "") + std::string("{\"frame\": ") + json_string(o.phi_of[k]) + ", \"bulk\": " + bulk_json(b) + "}";
    } else {
      std::printf("%s: bulk phi %.6f over %d grains (z %.6g..%.6g m, wall band %.6g m)\n", o.phi_of[k].c_str(), b.phi,
                  b.grains, b.z_low, b.z_high, b.wall_band);
    }
  }
  if (o.json) std::cout << out << "]}" << std::endl;
  return kExitOk;
}

int bench(const Options& o) {
  check_options(o);
  Scene scene = load(o);
  if (!o.phi_of.empty()) return phi_only(scene, o);
  if (o.threads > 0) omp_set_num_threads(o.threads);
  const auto schedule = build_schedule(scene);
  const double amplitude =
      o.amplitude_opt->count() > 0 ? o.amplitude : (schedule.empty() ? 0.002 : schedule.front().amplitude);
  if (o.tap && schedule.empty())
    throw InputError("--tap: the scene has no taps ([[protocol.leg]] is empty), so its engine was built with "
                     "static walls; add a leg to tap it");
  const double d = mean_diameter(scene), radius = 0.5 * scene.container_diameter;
  std::int64_t n = scene.count;
  const Box box = peer_box(scene, amplitude);
  const std::uint64_t seed = derive_seed(scene.seed, 0);

  const double rss0 = rss_bytes();
  Pile pile = prepare_pile(scene, o);
  std::unique_ptr<System> sys = std::move(pile.sys);
  const double pour_dt = scene.dt > 0 ? scene.dt
                                      : derive_time_step(min_diameter(scene) / 2, max_diameter(scene) / 2, scene.grain,
                                                         scene.wall, impact_speed_bound(scene)).dt;
  // A tap stronger than the scene's own needs the step its launch speed allows.
  bool dt_lowered = false;
  if (o.tap && scene.dt == 0) {
    const TimeStep ts = derive_time_step(min_diameter(scene) / 2, max_diameter(scene) / 2, scene.grain, scene.wall,
                                         std::max(2 * amplitude * scene.omega, 0.1));
    if (ts.dt < sys->dt()) {
      sys->set_time_step(ts.dt);
      dt_lowered = true;
    }
  }
  const analysis::Frame poured = make_frame(*sys);
  const BulkPhi phi_pour = bulk_phi(poured, radius, poured.floor_z, d);
  if (!o.dump_prefix.empty()) {
    fs::path parent = fs::path(o.dump_prefix).parent_path();
    std::error_code ec;
    if (!parent.empty()) fs::create_directories(parent, ec);
    write_dump(o.dump_prefix + "-pour.dump", poured, 0, box);
    write_data(o.dump_prefix + "-pile.data", grains_of(*sys), scene.grain.density, box,
               "tapdem settled pile of scene " + scene.name + ", the start of the timed steps");
    write_data(o.dump_prefix + "-insert.data", pour_insertion(scene, seed), scene.grain.density, box,
               "tapdem pour insertion of scene " + scene.name);
  }
  if (o.zero_history) {
    // What a peer reading the pile from a data file starts from: same grains, no contact history.
    const double dt = sys->dt();
    const GrainSet g = grains_of(*sys);
    sys.reset();
    sys = std::make_unique<System>(engine_config(scene), g);
    sys->set_time_step(dt);
  }
  // --independent: the copies as engines of their own, each stepped on one host thread of its own
  // with nothing shared, instead of one batched engine (docs/performance.md, batched ensembles).
  std::vector<std::unique_ptr<System>> engines;
  const int engine_threads = std::max(1, std::min(o.piles, omp_get_max_threads()));  // --independent
  if (o.independent) {
    if (TAPDEM_OFFLOAD)
      throw InputError("--independent: not in an offload build (its engines share one host-parallel switch, "
                       "kernels/config.hpp); use a host build");
    // Each made as the batched engine is (System::batch), so each builds its lists when it does.
    for (int q = 0; q < o.piles; ++q) {
      engines.push_back(System::batch({sys.get()}));
      engines.back()->set_parallel_min_grains(std::numeric_limits<int>::max());
    }
    n = static_cast<std::int64_t>(o.piles) * sys->size();
  } else if (o.piles > 1) {
    // A batched ensemble of copies of this pile: one engine, one launch per step for all of them.
    const std::vector<System*> same(static_cast<std::size_t>(o.piles), sys.get());
    sys = System::batch(same);
    n = sys->size();
  }
  double engine_bytes = static_cast<double>(sys->buffer_bytes());
  Segment steady;
  std::vector<index_t> split;
  double pairs_per_grain = 0;
  std::int64_t contacts = -1;
  bool engines_agree = true;
  if (o.independent) {
    engine_bytes = 0;
    for (const auto& e : engines) engine_bytes += static_cast<double>(e->buffer_bytes());
    const int count = o.piles;
    auto step_all = [&](std::int64_t steps) {
      side_by_side(count, engine_threads, [&](int q) { engines[static_cast<std::size_t>(q)]->run(steps); });
    };
    step_all(o.warmup);
    // The copies step alike (checked below), so the first one's steps and rebuilds are each one's.
    const System& first = *engines[0];
    const std::int64_t r0 = first.stats().rebuilds, s0 = first.stats().steps;
    const auto t0 = Clock::now();
    step_all(o.steps);
    steady.wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
    steady.steps = first.stats().steps - s0;
    steady.rebuilds = first.stats().rebuilds - r0;
    std::int64_t pairs = 0;
    contacts = 0;
    for (const auto& e : engines) {
      pairs += e->pair_count();
      contacts = contacts >= 0 && e->contact_count() >= 0 ? contacts + e->contact_count() : -1;
    }
    pairs_per_grain = static_cast<double>(pairs) / static_cast<double>(n);
    // Copies of one pile, stepped alike: they must end bit for bit alike, whichever thread ran them.
    const analysis::Frame f0 = make_frame(*engines[0]);
    for (std::size_t q = 1; q < engines.size(); ++q) {
      const analysis::Frame fq = make_frame(*engines[q]);
      engines_agree = engines_agree && fq.x == f0.x && fq.y == f0.y && fq.z == f0.z;
    }
    sys = std::move(engines[0]);
  } else {
    sys->run(o.warmup);
    const std::int64_t r0 = sys->stats().rebuilds, s0 = sys->stats().steps;
    const auto t0 = Clock::now();
    sys->run(o.steps);
    steady.wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
    steady.steps = sys->stats().steps - s0;
    steady.rebuilds = sys->stats().rebuilds - r0;
    split = sys->thread_split();  // after the steady steps
    pairs_per_grain = static_cast<double>(sys->pair_count()) / static_cast<double>(n);
    // Pairs in contact at the last timed step, per grain (half the mean coordination number).
    contacts = sys->contact_count();
  }
  const double rss1 = rss_bytes();

  Segment tap;
  SettleResult settled;
  std::vector<std::array<double, 3>> trace;
  BulkPhi phi_tap;
  if (o.tap) {
    System& s = *sys;
    const std::int64_t r0 = s.stats().rebuilds;
    const auto t0 = Clock::now();
    s.start_tap(amplitude, scene.omega);
    settled = settle_pile(s, scene, scene.settle, true, 1e-4, [&](double t) {
      double kt, kr;
      s.kinetic_energy(kt, kr);
      trace.push_back({t, kt, kr});
    });
    tap.wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
    tap.steps = settled.steps;
    tap.rebuilds = s.stats().rebuilds - r0;
    const analysis::Frame f = make_frame(s);
    phi_tap = bulk_phi(f, radius, f.floor_z, d);
    if (!o.dump_prefix.empty()) write_dump(o.dump_prefix + "-tap.dump", f, s.stats().steps, box);
    if (!settled.settled)
      std::cerr << "tapdem bench: warning: the tap reached settle.max_time = " << format_value(scene.settle.max_time)
                << " s before the pile was static\n";
  }

  const double skin = sys->skin();
  const int threads = omp_get_max_threads();
  const bool device = sys->on_device();
  const int threads_used = device                  ? 0
                           : o.independent         ? engine_threads
                           : n >= EngineConfig{}.parallel_min_grains ? threads
                                                                     : 1;
  const char* real_name = sizeof(real) == sizeof(double) ? "double" : "float";
  const double mem = engine_bytes / static_cast<double>(n);
  const double rss = (rss1 - rss0) / static_cast<double>(n);
  const double threshold = settle_threshold_total(scene, scene.settle);
  const double pour_threshold = settle_threshold_total(scene, scene.pour_settle);

  if (o.json) {
    auto settle_json = [](const Settle& c, double thr) {
      return "{\"threshold_J\": " + json_number(thr) + ", \"check_interval\": " + json_number(c.check_interval) +
             ", \"consecutive\": " + std::to_string(c.consecutive) + ", \"max_time\": " + json_number(c.max_time) + "}";
    };
    std::string j = "{";
    j += "\"scene\": " + json_string(scene.name);
    j += ", \"n_particles\": " + std::to_string(n);
    j += ", \"piles\": " + std::to_string(o.piles);
    if (o.independent)
      j += ", \"independent\": true, \"independent_engines_agree\": " + std::string(engines_agree ? "true" : "false");
    j += ", \"steps\": " + std::to_string(steady.steps);
    j += ", \"warmup_steps\": " + std::to_string(o.warmup);
    j += ", \"wall_s\": " + json_number(steady.wall_s);
    j += ", \"particle_steps_per_s\": " + json_number(steady.rate(n));
    j += ", \"rebuild_fraction\": " + json_number(steady.rebuild_fraction());
    j += ", \"pairs_per_grain\": " + json_number(pairs_per_grain);
    if (contacts >= 0)
      j += ", \"contacts_per_grain\": " + json_number(static_cast<double>(contacts) / static_cast<double>(n));
    j += ", \"dt\": " + json_number(sys->dt());
    j += ", \"dt_lowered_for_amplitude\": " + std::string(dt_lowered ? "true" : "false");
    j += ", \"pour_dt\": " + json_number(pour_dt);
    j += ", \"skin\": " + json_number(skin);
    j += ", \"threads\": " + std::to_string(threads);
    j += ", \"threads_used\": " + std::to_string(threads_used);
    if (!split.empty()) {
      j += ", \"thread_split\": [";
      for (std::size_t t = 0; t < split.size(); ++t) j += (t ? ", " : "") + std::to_string(split[t]);
      j += "]";
    }
    j += ", \"device\": " + json_string(device ? "gpu" : "host");
    j += ", \"real\": " + json_string(real_name);
    j += ", \"force_isa\": " + json_string(device ? "device" : force_isa_name(force_isa()));
    j += ", \"liggghts_tangential\": " + std::string(scene.liggghts_tangential ? "true" : "false");
    j += ", \"zero_history\": " + std::string(o.zero_history ? "true" : "false");
    j += ", \"memory_bytes_per_grain\": " + json_number(mem);
    j += ", \"memory_method\": " +
         json_string("System::buffer_bytes: every engine buffer (both neighbor lists, pair and cell scratch)");
    j += ", \"rss_delta_bytes_per_grain\": " + json_number(rss);
    j += ", \"cached\": " + std::string(pile.cached ? "true" : "false");
    j += ", \"cache_file\": " + (pile.cache_file.empty() ? std::string("null") : json_string(pile.cache_file));
    j += ", \"numerics_fingerprint\": " + json_string(hex16(pile.numerics));
    if (!pile.from_file.empty())
      j += ", \"pile_from\": {\"file\": " + json_string(pile.from_file) + ", \"real\": " +
           json_string(pile.from_real) + ", \"pour\": {\"settled\": " +
           std::string(pile.from_pour.settled ? "true" : "false") + ", \"time_s\": " +
           json_number(pile.from_pour.time) + ", \"steps\": " + std::to_string(pile.from_pour.steps) + "}}";
    j += ", \"pour\": {\"settled\": " + std::string(pile.pour.settled ? "true" : "false") +
         ", \"time_s\": " + json_number(pile.pour.time) + ", \"steps\": " + std::to_string(pile.pour.steps) +
         ", \"wall_s\": " + json_number(pile.pour_wall_s) + ", \"ke_trans_J\": " + json_number(pile.pour.ke_trans) +
         ", \"settle\": " + settle_json(scene.pour_settle, pour_threshold) + "}";
    j += ", \"phi_after_pour\": " + json_number(phi_pour.phi);
    j += ", \"bulk_after_pour\": " + bulk_json(phi_pour);
    j += ", \"container\": {\"radius\": " + json_number(radius) + ", \"height\": " +
         json_number(scene.container_height) + "}";
    j += ", \"amplitude\": " + json_number(amplitude);
    j += ", \"omega\": " + json_number(scene.omega);
    j += ", \"settle\": " + settle_json(scene.settle, threshold);
    if (o.tap) {
      j += ", \"tap\": {\"amplitude\": " + json_number(amplitude) + ", \"steps\": " + std::to_string(tap.steps) +
           ", \"wall_s\": " + json_number(tap.wall_s) + ", \"particle_steps_per_s\": " + json_number(tap.rate(n)) +
           ", \"settle_time_s\": " + json_number(settled.time) +
           ", \"settled\": " + std::string(settled.settled ? "true" : "false") +
           ", \"rebuild_fraction\": " + json_number(tap.rebuild_fraction()) +
           ", \"phi_after_tap\": " + json_number(phi_tap.phi) + ", \"bulk_after_tap\": " + bulk_json(phi_tap) +
           ", \"ke_trace\": [";
      for (std::size_t k = 0; k < trace.size(); ++k)
        j += (k ? ", [" : "[") + json_number(trace[k][0]) + ", " + json_number(trace[k][1]) + ", " +
             json_number(trace[k][2]) + "]";
      j += "]}";
    }
    j += "}";
    std::cout << j << std::endl;
    return kExitOk;
  }
  std::printf("tapdem bench: scene %s, %lld grains, %s, %s (force loop: %s), %d thread(s) (%d used by the engine)\n",
              scene.name.c_str(), static_cast<long long>(n), real_name, device ? "GPU" : "host",
              device ? "device" : force_isa_name(force_isa()), threads, threads_used);
  if (!pile.from_file.empty())
    std::printf("pile: %s (a %s build's pour, %lld steps), settled again in %.4g s (%lld steps, %.3g s wall), "
                "bulk phi %.5f over %d grains\n",
                pile.from_file.c_str(), pile.from_real.c_str(), static_cast<long long>(pile.from_pour.steps),
                pile.pour.time, static_cast<long long>(pile.pour.steps), pile.pour_wall_s, phi_pour.phi,
                phi_pour.grains);
  else
    std::printf("pile: %s, poured in %.4g s simulated (%lld steps, %.3g s wall), bulk phi %.5f over %d grains\n",
                pile.cached ? "cached" : "fresh pour", pile.pour.time, static_cast<long long>(pile.pour.steps),
                pile.pour_wall_s, phi_pour.phi, phi_pour.grains);
  std::printf("dt %.6g s%s, skin %.6g m, memory %.0f B/grain (engine buffers), RSS growth %.0f B/grain\n", sys->dt(),
              dt_lowered ? " (lowered for --amplitude)" : "", skin, mem, rss);
  std::printf("%-28s %10s %10s %16s %10s\n", "segment", "steps", "wall/s", "particle-steps/s", "rebuilds");
  std::printf("%-28s %10lld %10.4g %16.4g %10.4f\n", "settled pile", static_cast<long long>(steady.steps), steady.wall_s,
              steady.rate(n), steady.rebuild_fraction());
  if (o.tap) {
    char label[64];
    std::snprintf(label, sizeof label, "tap A = %.4g m", amplitude);
    std::printf("%-28s %10lld %10.4g %16.4g %10.4f\n", label, static_cast<long long>(tap.steps), tap.wall_s,
                tap.rate(n), tap.rebuild_fraction());
    std::printf("tap: %s after %.4g s, bulk phi %.5f over %d grains\n", settled.settled ? "settled" : "NOT settled",
                settled.time, phi_tap.phi, phi_tap.grains);
  }
  std::fflush(stdout);
  return kExitOk;
}

tapdem::cli::Registration reg(
    "bench", "Particle-steps per second of a scene's settled pile and one whole tap (pour cached)", 70,
    [](CLI::App& sub) {
      auto o = std::make_shared<Options>();
      sub.add_option("SCENE", o->scene, "scene file (TOML)")->required();
      sub.add_option("--set", o->set, "override a scene key, KEY=VALUE (repeatable)");
      o->grains_opt = sub.add_option("--grains", o->grains, "grain count (overrides grains.count; same silo)");
      sub.add_option("--steps", o->steps, "timed steps of the settled pile")->capture_default_str();
      sub.add_option("--warmup", o->warmup, "untimed steps before them")->capture_default_str();
      sub.add_option("--threads", o->threads, "OpenMP threads (0: OpenMP default)")->capture_default_str();
      sub.add_flag("--tap", o->tap, "then time one whole tap, from launch until settled");
      sub.add_option("--piles", o->piles, "time R copies of the pile batched in one engine (n_particles counts all)")
          ->capture_default_str();
      sub.add_flag("--independent", o->independent,
                   "with --piles R: step the R copies as engines of their own, one per host thread, instead of "
                   "one batched engine (settled steps only)");
      o->amplitude_opt = sub.add_option("--amplitude", o->amplitude,
                                        "tap amplitude (m); default: the scene's first tap, or 0.002 m");
      sub.add_flag("--json", o->json, "print one JSON object instead of the table");
      sub.add_option("--cache", o->cache, "pour cache directory (default $XDG_CACHE_HOME/tapdem or ~/.cache/tapdem)");
      sub.add_flag("--no-cache", o->no_cache, "pour afresh and store nothing");
      o->pile_opt = sub.add_option("--pile", o->pile,
                     "start from this pile of the same scene and seed, poured by another build (a pile-*.h5 of its "
                     "pour cache), re-settled here under this build's arithmetic; nothing is cached, so --cache "
                     "and --no-cache have no effect");
      sub.add_option("--device", o->device, "auto: the GPU when the build and machine have one; host: never")
          ->capture_default_str();
      sub.add_option("--dump-prefix", o->dump_prefix,
                     "write P-pour.dump, P-tap.dump (LAMMPS dumps), P-pile.data and P-insert.data (LAMMPS data)");
      sub.add_flag("--zero-history", o->zero_history,
                   "time the pile restarted from its positions and velocities with no contact history, as a "
                   "LAMMPS/LIGGGHTS run reading P-pile.data starts");
      sub.add_option("--phi-of", o->phi_of,
                     "only print the bulk phi of these frames (dump or HDF5; repeatable), with the scene's silo");
      return std::function<int()>([o] { return bench(*o); });
    });

}  // namespace
