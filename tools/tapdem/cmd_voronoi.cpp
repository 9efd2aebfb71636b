// `tapdem voronoi`: the paper's per-layer Voronoi packing fraction of one settled frame, as an
// aligned table or one JSON object.
#include <charconv>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>
#include <string_view>

#include "analysis/frame_io.hpp"
#include "analysis/voronoi.hpp"
#include "host/errors.hpp"
#include "tools/tapdem/commands.hpp"

namespace {

using tapdem::InputError;
using tapdem::format_value;

struct Options {
  std::string frame, layers;
  double radius = 0, wall_band = 0, floor = 0;
  int threads = 0;
  bool radical = false, json = false;
  CLI::Option *radius_opt = nullptr, *floor_opt = nullptr;
};

// Shortest text that reads back to the same double; JSON has no NaN, so an empty layer is null.
std::string json_number(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[32];
  const auto res = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, res.ptr);
}

template <class T>
bool parse_all(std::string_view s, T& v) {
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  return !s.empty() && ec == std::errc() && end == s.data() + s.size();
}

tapdem::analysis::LayerSpec parse_layers(const std::string& text, double wall_band) {
  const std::string rule = "expected Z0:H:N (lowest layer bottom Z0 in m, layer height H in m, "
                           "integer layer count N), e.g. 0.006875:0.006875:15";
  const auto a = text.find(':');
  const auto b = a == std::string::npos ? a : text.find(':', a + 1);
  if (b == std::string::npos || text.find(':', b + 1) != std::string::npos)
    throw InputError("--layers '" + text + "': " + rule);
  const std::string_view s(text);
  double z0 = 0, h = 0;
  int n = 0;
  if (!parse_all(s.substr(0, a), z0) || !std::isfinite(z0))
    throw InputError("--layers '" + text + "': Z0 is not a finite number; " + rule);
  if (!parse_all(s.substr(a + 1, b - a - 1), h) || !std::isfinite(h))
    throw InputError("--layers '" + text + "': H is not a finite number; " + rule);
  if (!parse_all(s.substr(b + 1), n))
    throw InputError("--layers '" + text + "': N is not an integer; " + rule);
  if (!(h > 0)) throw InputError("--layers '" + text + "': layer height H = " + format_value(h) +
                                 " must be > 0");
  if (n < 1)
    throw InputError("--layers '" + text + "': layer count N = " + std::to_string(n) +
                     " must be >= 1");
  return {.z_min = z0, .z_max = z0 + n * h, .n = n, .wall_band = wall_band};
}

tapdem::analysis::Frame load(const std::string& spec) {
  try {
    return tapdem::analysis::read_frame(spec);
  } catch (const tapdem::analysis::FrameInputError& e) {
    throw InputError(std::string("FRAME: ") + e.what());
  } catch (const std::runtime_error& e) {
    throw tapdem::IoError(std::string("FRAME: ") + e.what());
  }
}

int run(const Options& o) {
  if (o.radius_opt->count() > 0 && !(std::isfinite(o.radius) && o.radius > 0))
    throw InputError("--radius = " + format_value(o.radius) + ": must be > 0 (silo radius in m)");
  if (!(std::isfinite(o.wall_band) && o.wall_band >= 0))
    throw InputError("--wall-band = " + format_value(o.wall_band) + ": must be >= 0 (m)");
  if (o.floor_opt->count() > 0 && !std::isfinite(o.floor))
    throw InputError("--floor = " + format_value(o.floor) + ": must be finite (m)");
  if (o.threads < 0)
    throw InputError("--threads = " + std::to_string(o.threads) + ": must be >= 0 (0 = all)");
  const auto spec = parse_layers(o.layers, o.wall_band);
  const auto frame = load(o.frame);
  double radius = o.radius;
  if (o.radius_opt->count() == 0) {
    if (!(frame.container_radius > 0))
      throw InputError("--radius: not given, and frame '" + o.frame +
                       "' has no container_radius; pass the silo radius in m");
    radius = frame.container_radius;
  }
  if (!(o.wall_band < radius))
    throw InputError("--wall-band = " + format_value(o.wall_band) +
                     ": must be below the silo radius " + format_value(radius) +
                     " m, or no grain is left");
  const double floor = o.floor_opt->count() > 0 ? o.floor : frame.floor_z;
  const auto r = tapdem::analysis::analyse_layers(
      frame, spec, radius, floor, {.radical = o.radical, .threads = o.threads});
  if (r.failed_cells > 0)
    std::cerr << "tapdem voronoi: warning: " << r.failed_cells
              << " grain(s) have no cell (centre outside the silo of radius " << format_value(radius)
              << " m above the floor at " << format_value(floor) << " m); they are left out\n";
  if (o.json) {
    std::string out = "{\"layers\": [";
    for (int k = 0; k < spec.n; ++k) {
      out += k ? ", " : "";
      out += "{\"z_low\": " + json_number(r.z_low[k]) + ", \"z_high\": " + json_number(r.z_high[k]) +
             ", \"grains\": " + std::to_string(r.grains[k]) + ", \"phi\": " + json_number(r.phi[k]) +
             "}";
    }
    out += "], \"phi_region\": " + json_number(r.phi_region) +
           ", \"grains_region\": " + std::to_string(r.grains_region) + "}";
    std::cout << out << std::endl;
    return 0;
  }
  std::printf("%5s  %12s  %12s  %8s  %10s\n", "layer", "z_low/m", "z_high/m", "grains", "phi");
  for (int k = 0; k < spec.n; ++k)
    std::printf("%5d  %12.6f  %12.6f  %8d  %10.6f\n", k, r.z_low[k], r.z_high[k], r.grains[k],
                r.phi[k]);
  std::printf("%5s  %12.6f  %12.6f  %8d  %10.6f\n", "all", spec.z_min, spec.z_max,
              r.grains_region, r.phi_region);
  std::fflush(stdout);
  return 0;
}

tapdem::cli::Registration reg(
    "voronoi", "Voronoi packing fraction per layer of a settled frame (HDF5 or LAMMPS dump)", 60,
    [](CLI::App& sub) {
      auto o = std::make_shared<Options>();
      sub.add_option("FRAME", o->frame,
                     "frame file: file.h5, file.h5:/frames/NNNNNN, or a LAMMPS dump[:snapshot]")
          ->required();
      o->radius_opt =
          sub.add_option("--radius", o->radius, "silo radius (m); default: the frame's attribute");
      sub.add_option("--layers", o->layers, "Z0:H:N, N layers of height H (m) from Z0 (m)")
          ->required();
      sub.add_option("--wall-band", o->wall_band,
                     "leave out grains whose centre is closer than this to the side wall (m)")
          ->required();
      o->floor_opt = sub.add_option("--floor", o->floor, "floor height (m); default: the frame's");
      sub.add_flag("--radical", o->radical, "radical (Laguerre) cells weighted by grain radius");
      sub.add_option("--threads", o->threads, "threads; 0 = OpenMP default")->capture_default_str();
      sub.add_flag("--json", o->json, "print one JSON object instead of the table");
      return std::function<int()>([o] { return run(*o); });
    });

}  // namespace
