// Test helpers for the kernel tests: a cloud of grains as SoA vectors, neighbor lists built with
// the kernels themselves, and the force instances to compare.
#pragma once

#include <algorithm>
#include <vector>

#include "kernels/forces.hpp"
#include "kernels/neighbor.hpp"
#include "kernels/reduce.hpp"

namespace tapdem {

// The vector force instances this build and CPU have (each is checked bit for bit against base).
inline std::vector<ForceIsa> vector_isas() {
  std::vector<ForceIsa> v;
  for (int k = 0; k < kNumForceIsas; ++k) {
    const auto isa = static_cast<ForceIsa>(k);
    if (force_isa_vector(isa) && force_isa_available(isa)) v.push_back(isa);
  }
  return v;
}

struct Cloud {
  std::vector<real> x, y, z, r, x0, y0, z0;
  std::vector<index_t> id;
  ParticleView view() {
    ParticleView p;
    p.n = static_cast<index_t>(x.size());
    p.x = x.data(); p.y = y.data(); p.z = z.data(); p.radius = r.data(); p.id = id.data();
    p.x0 = x0.data(); p.y0 = y0.data(); p.z0 = z0.data();
    return p;
  }
  void add(double a, double b, double c, double rad, index_t i) {
    x.push_back(a); y.push_back(b); z.push_back(c); r.push_back(rad); id.push_back(i);
    x0.push_back(0); y0.push_back(0); z0.push_back(0);
  }
};

struct Lists {
  index_t stride;
  std::vector<index_t> count, index, pid;
  std::vector<real> hx, hy, hz;
  Lists(index_t n, index_t s) : stride(s), count(n), index(n * s), pid(n * s), hx(n * s), hy(n * s), hz(n * s) {}
  NeighborView view() {
    NeighborView v;
    v.n = static_cast<index_t>(count.size());
    v.stride = stride;
    v.count = count.data(); v.index = index.data(); v.partner_id = pid.data();
    v.xi_x = hx.data(); v.xi_y = hy.data(); v.xi_z = hz.data();
    return v;
  }
};

// Builds the list with the kernels; returns the largest count seen.
inline index_t build(Cloud& c, real skin, Lists& old, Lists& fresh, index_t max_cells = 100000) {
  ParticleView p = c.view();
  real lo[3], hi[3];
  bounding_box(p, lo, hi, false);
  real rmax = *std::max_element(c.r.begin(), c.r.end());
  CellGrid g = make_grid(lo, hi, 2 * rmax + skin, max_cells);
  const index_t n = p.n;
  std::vector<index_t> key(n), count(max_cells), start(max_cells + 1), sorted(n + kSortedPad);
  std::vector<index_t> scan(scan_partials(max_cells));
  CellView cv{n, max_cells, key.data(), count.data(), start.data(), sorted.data(), scan.data()};
  bin_particles(p, g, cv, false);
  return build_neighbors(p, g, cv, skin, old.view(), fresh.view(), true, false);
}

}  // namespace tapdem
