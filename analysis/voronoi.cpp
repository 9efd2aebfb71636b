// Voro++ tessellation of a frame in its silo: one container, or z slabs with halos computed on
// several threads and proven exact cell by cell; then the paper's per-layer packing fraction.
#include "analysis/voronoi.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>
#include <type_traits>

#include <voro++/voro++.hh>

namespace tapdem::analysis {

double LayerSpec::lower(int k) const {
  if (k >= n) return z_max;
  return z_min + k * ((z_max - z_min) / n);
}

void LayerSpec::validate() const {
  if (!(n >= 1)) throw std::invalid_argument("layers: n = " + std::to_string(n) + " must be >= 1");
  if (!std::isfinite(z_min) || !std::isfinite(z_max) || !(z_max > z_min))
    throw std::invalid_argument("layers: z_max = " + std::to_string(z_max) +
                                " must be finite and above z_min = " + std::to_string(z_min));
  if (!std::isfinite(wall_band) || !(wall_band >= 0))
    throw std::invalid_argument("layers: wall_band = " + std::to_string(wall_band) +
                                " must be finite and >= 0");
}

std::vector<int> layer_labels(const Frame& frame, const LayerSpec& spec, double container_radius) {
  frame.validate();
  spec.validate();
  if (!std::isfinite(container_radius) || !(container_radius > 0))
    throw std::invalid_argument("layers: container radius " + std::to_string(container_radius) +
                                " must be finite and > 0");
  const double h = (spec.z_max - spec.z_min) / spec.n;
  const double keep = container_radius - spec.wall_band;
  std::vector<int> label(frame.size(), -1);
  for (std::size_t i = 0; i < frame.size(); ++i) {
    const double z = frame.z[i];
    if (z < spec.z_min || z >= spec.z_max) continue;
    if (keep <= 0 || std::hypot(frame.x[i], frame.y[i]) > keep) continue;
    int k = std::clamp(static_cast<int>(std::floor((z - spec.z_min) / h)), 0, spec.n - 1);
    // The division can land one slab off near a boundary; the boundaries themselves decide.
    while (k > 0 && z < spec.lower(k)) --k;
    while (k < spec.n - 1 && z >= spec.lower(k + 1)) ++k;
    label[i] = k;
  }
  return label;
}

namespace {

// Lengths are handed to Voro++ in units of the largest diameter: its tolerances are absolute
// (1e-11 on vertex tests, and wall_cylinder skips grains within sqrt(1e-5) of the axis), tuned
// for order-one coordinates, so SI metres (grains ~1e-3) would put them at the wrong scale.
constexpr double kTopClearance = 3;  // open top: largest diameters above the highest centre
constexpr double kHalo = 3;          // halo thickness around a slab core, largest diameters
constexpr double kSlabCore = 8;      // slab core height, largest diameters
constexpr double kGrainsPerBlock = 5;
constexpr int kMaxSlabs = 1024;

struct Scaled {
  std::vector<double> x, y, z, r;
  std::vector<int> inside;  // indices of grains with a centre inside the silo, sorted by (z, i)
  double radius = 0, floor = 0, top = 0, unit = 0;
};

Scaled scale(const Frame& f, double container_radius, double floor_z) {
  Scaled s;
  const std::size_t n = f.size();
  double r_max = 0, z_top = -INFINITY;
  for (std::size_t i = 0; i < n; ++i) {
    r_max = std::max(r_max, f.radius[i]);
    z_top = std::max(z_top, f.z[i]);
  }
  s.unit = 2 * r_max;
  const double inv = 1 / s.unit;
  s.x.resize(n), s.y.resize(n), s.z.resize(n), s.r.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    s.x[i] = f.x[i] * inv, s.y[i] = f.y[i] * inv, s.z[i] = f.z[i] * inv;
    s.r[i] = f.radius[i] * inv;
  }
  s.radius = container_radius * inv;
  s.floor = floor_z * inv;
  s.top = std::max(z_top * inv, s.floor) + kTopClearance;
  // A centre outside the silo has no cell; Voro++ would still let it cut its neighbours, so it
  // is kept out of the container altogether.
  for (std::size_t i = 0; i < n; ++i)
    if (s.z[i] >= s.floor && s.x[i] * s.x[i] + s.y[i] * s.y[i] < s.radius * s.radius)
      s.inside.push_back(static_cast<int>(i));
  std::sort(s.inside.begin(), s.inside.end(),
            [&](int a, int b) { return s.z[a] < s.z[b] || (s.z[a] == s.z[b] && a < b); });
  return s;
}

struct Grid {
  int nx, ny, nz;
};

// Blocks of about kGrainsPerBlock grains: Voro++ searches outward block by block, so this keeps
// both the empty-block overhead and the per-block particle scan small.
Grid grid_for(double radius, double height, std::size_t grains) {
  const double per_block = std::numbers::pi * radius * radius * height * kGrainsPerBlock /
                           static_cast<double>(std::max<std::size_t>(grains, 1));
  const double b = std::cbrt(per_block);
  auto count = [&](double len) { return std::clamp(static_cast<int>(std::ceil(len / b)), 1, 2048); };
  return {count(2 * radius), count(2 * radius), count(height)};
}

template <class Con>
constexpr bool kPoly = std::is_same_v<Con, voro::container_poly>;

template <class Con>
void put(Con& con, const Scaled& s, int i) {
  if constexpr (kPoly<Con>)
    con.put(i, s.x[i], s.y[i], s.z[i], s.r[i]);
  else
    con.put(i, s.x[i], s.y[i], s.z[i]);
}

template <class Con>
void put(Con& con, voro::particle_order& order, const Scaled& s, int i) {
  if constexpr (kPoly<Con>)
    con.put(order, i, s.x[i], s.y[i], s.z[i], s.r[i]);
  else
    con.put(order, i, s.x[i], s.y[i], s.z[i]);
}

// Cells of `wanted` (all inside grains when null) in one container spanning the whole silo.
template <class Con>
void compute_global(const Scaled& s, const std::vector<char>* wanted, std::vector<double>& vol) {
  const Grid g = grid_for(s.radius, s.top - s.floor, s.inside.size());
  voro::wall_cylinder side(0, 0, 0, 0, 0, 1, s.radius);
  Con con(-s.radius, s.radius, -s.radius, s.radius, s.floor, s.top, g.nx, g.ny, g.nz, false, false,
          false, 8);
  con.add_wall(side);
  voro::particle_order order;
  for (int i : s.inside) {
    if (wanted && (*wanted)[i])
      put(con, order, s, i);
    else
      put(con, s, i);
  }
  voro::voronoicell cell;
  auto run = [&](auto& loop) {
    if (!loop.start()) return;
    do {
      if (con.compute_cell(cell, loop)) vol[loop.pid()] = cell.volume();
    } while (loop.inc());
  };
  if (wanted) {
    voro::c_loop_order loop(con, order);
    run(loop);
  } else {
    voro::c_loop_all loop(con);
    run(loop);
  }
}

// Cells of the grains whose centres lie in [core_lo, core_hi), in a container that also holds a
// halo of kHalo diameters on each side (cut at the floor and the open top). A cell is accepted
// only when no grain beyond the halo could cut it; the others go to `unproven`.
template <class Con>
void compute_slab(const Scaled& s, double core_lo, double core_hi, std::vector<double>& vol,
                  std::vector<int>& unproven) {
  const double lo = std::max(s.floor, core_lo - kHalo), hi = std::min(s.top, core_hi + kHalo);
  const bool cut_lo = lo > s.floor, cut_hi = hi < s.top;
  auto by_z = [&](int i, double z) { return s.z[i] < z; };
  const auto first = std::lower_bound(s.inside.begin(), s.inside.end(), lo, by_z);
  const auto last = std::lower_bound(first, s.inside.end(), hi, by_z);
  const Grid g = grid_for(s.radius, hi - lo, static_cast<std::size_t>(last - first));
  voro::wall_cylinder side(0, 0, 0, 0, 0, 1, s.radius);
  Con con(-s.radius, s.radius, -s.radius, s.radius, lo, hi, g.nx, g.ny, g.nz, false, false, false,
          8);
  con.add_wall(side);
  voro::particle_order order;
  for (auto it = first; it != last; ++it) {
    const double z = s.z[*it];
    if (z >= core_lo && z < core_hi)
      put(con, order, s, *it);
    else
      put(con, s, *it);
  }
  // A grain j beyond a cut face at z_f sees a vertex v (above the face) with power
  // |v - p_j|^2 - r_j^2 >= (v_z - z_f)^2 - r_max^2; if that exceeds the owner's power at every
  // vertex, no such j removes any vertex, so (the cell being convex) none cuts the cell.
  const double r_max2 = kPoly<Con> ? 0.25 : 0.0;  // largest radius is half the unit
  constexpr double margin = 1e-9;
  voro::voronoicell cell;
  std::vector<double> vert;
  voro::c_loop_order loop(con, order);
  if (!loop.start()) return;
  do {
    const int i = loop.pid();
    if (!con.compute_cell(cell, loop)) continue;
    bool proven = true;
    if (cut_lo || cut_hi) {
      cell.vertices(vert);
      const double own_r2 = kPoly<Con> ? s.r[i] * s.r[i] : 0.0;
      for (std::size_t v = 0; proven && v < vert.size(); v += 3) {
        const double own = vert[v] * vert[v] + vert[v + 1] * vert[v + 1] +
                           vert[v + 2] * vert[v + 2] - own_r2;
        const double vz = s.z[i] + vert[v + 2];
        if (cut_lo) {
          const double d = vz - lo;
          proven = d > 0 && d * d - r_max2 > own + margin;
        }
        if (proven && cut_hi) {
          const double d = hi - vz;
          proven = d > 0 && d * d - r_max2 > own + margin;
        }
      }
    }
    if (proven)
      vol[i] = cell.volume();
    else
      unproven.push_back(i);
  } while (loop.inc());
}

template <class Con>
void tessellate(const Scaled& s, const VoronoiOptions& opt, std::vector<double>& vol,
                VoronoiStats& st) {
  if (opt.single_container) {
    st.slabs = 1;
    compute_global<Con>(s, nullptr, vol);
    return;
  }
  // The slab layout depends on the geometry only, never on the thread count, so every count
  // computes the same cells in the same containers and gives bit-identical volumes.
  const double height = s.top - s.floor;
  const int slabs = std::clamp(static_cast<int>(height / kSlabCore), 1, kMaxSlabs);
  auto edge = [&](int k) { return k >= slabs ? s.top : s.floor + k * (height / slabs); };
  st.slabs = slabs;
  std::vector<std::vector<int>> unproven(slabs);
  std::vector<std::exception_ptr> error(slabs);
  const int threads = std::min(opt.threads > 0 ? opt.threads : omp_get_max_threads(), slabs);
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
  for (int k = 0; k < slabs; ++k) {
    try {
      compute_slab<Con>(s, edge(k), edge(k + 1), vol, unproven[k]);
    } catch (...) {
      error[k] = std::current_exception();
    }
  }
  for (auto& e : error)
    if (e) std::rethrow_exception(e);
  std::vector<char> wanted(s.x.size(), 0);
  for (auto& list : unproven)
    for (int i : list) wanted[i] = 1, ++st.fallback_cells;
  if (st.fallback_cells > 0) compute_global<Con>(s, &wanted, vol);
}

}  // namespace

std::vector<double> cell_volumes(const Frame& frame, double container_radius, double floor_z,
                                 const VoronoiOptions& options, VoronoiStats* stats) {
  frame.validate();
  if (!std::isfinite(container_radius) || !(container_radius > 0))
    throw std::invalid_argument("voronoi: container radius " + std::to_string(container_radius) +
                                " must be finite and > 0");
  if (!std::isfinite(floor_z))
    throw std::invalid_argument("voronoi: floor_z must be finite");
  VoronoiStats st;
  std::vector<double> vol(frame.size(), std::numeric_limits<double>::quiet_NaN());
  if (frame.size() > 0) {
    const Scaled s = scale(frame, container_radius, floor_z);
    st.box_bottom = s.floor * s.unit;
    st.box_top = s.top * s.unit;
    if (options.radical)
      tessellate<voro::container_poly>(s, options, vol, st);
    else
      tessellate<voro::container>(s, options, vol, st);
    const double unit3 = s.unit * s.unit * s.unit;
    for (double& v : vol) {
      v *= unit3;
      if (!std::isfinite(v)) ++st.failed_cells;
    }
  } else {
    st.box_bottom = st.box_top = floor_z;
  }
  if (stats) *stats = st;
  return vol;
}

std::vector<double> local_packing(const Frame& frame, double container_radius, double floor_z,
                                  const VoronoiOptions& options, VoronoiStats* stats) {
  std::vector<double> phi = cell_volumes(frame, container_radius, floor_z, options, stats);
  for (std::size_t i = 0; i < phi.size(); ++i) {
    const double r = frame.radius[i];
    phi[i] = (4.0 / 3.0) * std::numbers::pi * r * r * r / phi[i];
  }
  return phi;
}

LayerResult analyse_layers(const Frame& frame, const LayerSpec& spec, double container_radius,
                           double floor_z, const VoronoiOptions& options) {
  const std::vector<int> label = layer_labels(frame, spec, container_radius);
  VoronoiStats st;
  const std::vector<double> phi = local_packing(frame, container_radius, floor_z, options, &st);
  LayerResult out;
  out.failed_cells = st.failed_cells;
  std::vector<double> sum(spec.n, 0.0);
  out.grains.assign(spec.n, 0);
  double total = 0;
  for (std::size_t i = 0; i < phi.size(); ++i) {
    if (label[i] < 0 || !std::isfinite(phi[i])) continue;
    sum[label[i]] += phi[i];
    ++out.grains[label[i]];
    total += phi[i];
    ++out.grains_region;
  }
  for (int k = 0; k < spec.n; ++k) {
    out.z_low.push_back(spec.lower(k));
    out.z_high.push_back(spec.lower(k + 1));
    out.phi.push_back(out.grains[k] > 0 ? sum[k] / out.grains[k]
                                        : std::numeric_limits<double>::quiet_NaN());
  }
  out.phi_region = out.grains_region > 0 ? total / out.grains_region
                                         : std::numeric_limits<double>::quiet_NaN();
  return out;
}

}  // namespace tapdem::analysis
