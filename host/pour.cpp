// Overlap-free placement of grains (see pour.hpp), using a hash grid for the overlap test.
#include "pour.hpp"

#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "host/errors.hpp"

namespace tapdem {

GrainSet random_insertion(const std::vector<double>& diameters, const InsertionRegion& reg,
                          double z_limit, std::uint64_t seed) {
  const std::size_t n = diameters.size();
  const double dmax = *std::max_element(diameters.begin(), diameters.end());
  const double cell = dmax;
  Rng rng(seed);
  GrainSet g;
  std::unordered_map<std::int64_t, std::vector<std::int32_t>> grid;
  auto key = [&](long ix, long iy, long iz) {
    return (static_cast<std::int64_t>(iz) * 4096 + (iy + 2048)) * 4096 + (ix + 2048);
  };
  double z_high = std::max(reg.z_high, reg.z_low + dmax);
  const long attempts_per_grow = 2000;
  for (std::size_t k = 0; k < n; ++k) {
    const double r = 0.5 * diameters[k];
    const double rmax = reg.container_radius - r - reg.wall_gap;
    if (rmax <= 0)
      throw InputError("grains.diameters: a grain of diameter " + format_value(diameters[k]) +
                       " m does not fit in the container");
    long tries = 0;
    for (;;) {
      // Uniform in the disc: sqrt of a uniform radius fraction.
      const double rho = rmax * std::sqrt(rng.uniform()), phi = 2 * kPi * rng.uniform();
      const double x = rho * std::cos(phi), y = rho * std::sin(phi);
      const double z = rng.uniform(reg.z_low + r, z_high - r);
      const long ix = static_cast<long>(std::floor(x / cell)), iy = static_cast<long>(std::floor(y / cell)),
                 iz = static_cast<long>(std::floor(z / cell));
      bool free = true;
      for (long dz = -1; dz <= 1 && free; ++dz)
        for (long dy = -1; dy <= 1 && free; ++dy)
          for (long dx = -1; dx <= 1 && free; ++dx) {
            auto it = grid.find(key(ix + dx, iy + dy, iz + dz));
            if (it == grid.end()) continue;
            for (std::int32_t j : it->second) {
              const double ex = x - g.x[j], ey = y - g.y[j], ez = z - g.z[j];
              const double s = r + g.radius[j];
              if (ex * ex + ey * ey + ez * ez < s * s) {
                free = false;
                break;
              }
            }
          }
      if (free) {
        grid[key(ix, iy, iz)].push_back(static_cast<std::int32_t>(k));
        g.x.push_back(x);
        g.y.push_back(y);
        g.z.push_back(z);
        g.radius.push_back(r);
        g.id.push_back(static_cast<std::int32_t>(k));
        const double s = reg.max_speed * rng.uniform();
        g.vx.push_back(0);
        g.vy.push_back(0);
        g.vz.push_back(-s);
        break;
      }
      if (++tries % attempts_per_grow == 0) {
        // The region is full: let it grow upwards by one diameter.
        z_high += dmax;
        if (z_high > z_limit)
          throw InputError("pour: " + std::to_string(n) + " grains do not fit below z = " +
                           format_value(z_limit) + " m (placed " + std::to_string(k) + ")");
      }
    }
  }
  g.wx.assign(n, 0);
  g.wy.assign(n, 0);
  g.wz.assign(n, 0);
  return g;
}

GrainSet lattice_column(const std::vector<double>& diameters, double container_radius, double z0,
                        double pitch, std::uint64_t seed) {
  const std::size_t n = diameters.size();
  const double dmax = *std::max_element(diameters.begin(), diameters.end());
  if (pitch < dmax) pitch = dmax;
  Rng rng(seed);
  // Lattice sites inside the disc of radius R - pitch/2, layer by layer.
  std::vector<std::pair<double, double>> sites;
  const double lim = container_radius - 0.5 * pitch;
  const long m = static_cast<long>(std::floor(lim / pitch));
  for (long j = -m; j <= m; ++j)
    for (long i = -m; i <= m; ++i) {
      const double x = i * pitch, y = j * pitch;
      if (x * x + y * y <= lim * lim) sites.emplace_back(x, y);
    }
  if (sites.empty())
    throw InputError("container: too narrow for a grain lattice of pitch " + format_value(pitch));
  GrainSet g;
  const double jitter = 0.45 * (pitch - dmax);
  for (std::size_t k = 0; k < n; ++k) {
    const std::size_t layer = k / sites.size(), s = k % sites.size();
    g.x.push_back(sites[s].first + rng.uniform(-jitter, jitter));
    g.y.push_back(sites[s].second + rng.uniform(-jitter, jitter));
    g.z.push_back(z0 + 0.5 * pitch + static_cast<double>(layer) * pitch + rng.uniform(-jitter, jitter));
    g.radius.push_back(0.5 * diameters[k]);
    g.id.push_back(static_cast<std::int32_t>(k));
  }
  g.vx.assign(n, 0);
  g.vy.assign(n, 0);
  g.vz.assign(n, 0);
  g.wx.assign(n, 0);
  g.wy.assign(n, 0);
  g.wz.assign(n, 0);
  return g;
}

}  // namespace tapdem
