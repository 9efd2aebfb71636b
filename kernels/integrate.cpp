// Velocity Verlet half steps (see integrate.hpp).
#include "integrate.hpp"

#include <algorithm>

namespace tapdem {

namespace {

// One loop per rotation setting, with no branch inside, so that the host loop vectorises (its
// largest-displacement reduction as well); every grain's arithmetic is the same as before, so the
// results are bit for bit those of the scalar loop.
template <bool Rot, bool Rem>
real first_half(const ParticleView& p, const IntegrateParams& prm, bool on_device) {
  (void)on_device;
  const index_t n = p.n;
  real *x = p.x, *y = p.y, *z = p.z, *vx = p.vx, *vy = p.vy, *vz = p.vz;
  real *wx = p.wx, *wy = p.wy, *wz = p.wz;
  const real *fx = p.fx, *fy = p.fy, *fz = p.fz, *tx = p.tx, *ty = p.ty, *tz = p.tz;
  const real *im = p.inv_mass, *ii = p.inv_inertia;
  const real dt = prm.dt, h = real(0.5) * prm.dt, gx = prm.gx, gy = prm.gy, gz = prm.gz;
  const real *x0 = p.x0, *y0 = p.y0, *z0 = p.z0;
  real *xr = p.xr, *yr = p.yr, *zr = p.zr;
  real most = 0;
  TAPDEM_PARALLEL_FOR_SIMD_MAX(on_device, most)
  for (index_t i = 0; i < n; ++i) {
    const real d2 = first_half_grain<Rot, Rem>(i, x, y, z, vx, vy, vz, wx, wy, wz, fx, fy, fz, tx, ty,
                                               tz, im, ii, x0, y0, z0, dt, h, gx, gy, gz, xr, yr, zr);
    most = most < d2 ? d2 : most;
  }
  return most;
}

}  // namespace

real integrate_first_half(const ParticleView& p, const IntegrateParams& prm, bool on_device) {
  if (keeps_remainders(p))
    return prm.rotation ? first_half<true, true>(p, prm, on_device) : first_half<false, true>(p, prm, on_device);
  return prm.rotation ? first_half<true, false>(p, prm, on_device) : first_half<false, false>(p, prm, on_device);
}

}  // namespace tapdem
