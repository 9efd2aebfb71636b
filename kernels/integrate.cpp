// Velocity Verlet half steps (see integrate.hpp).
#include "integrate.hpp"

namespace tapdem {

void integrate_first_half(const ParticleView& p, const IntegrateParams& prm, bool on_device) {
  (void)on_device;
  const index_t n = p.n;
  real *x = p.x, *y = p.y, *z = p.z, *vx = p.vx, *vy = p.vy, *vz = p.vz;
  real *wx = p.wx, *wy = p.wy, *wz = p.wz;
  const real *fx = p.fx, *fy = p.fy, *fz = p.fz, *tx = p.tx, *ty = p.ty, *tz = p.tz;
  const real *im = p.inv_mass, *ii = p.inv_inertia;
  const real dt = prm.dt, h = real(0.5) * prm.dt, gx = prm.gx, gy = prm.gy, gz = prm.gz;
  const bool rot = prm.rotation;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    const accum a = h * im[i];
    const accum ux = accum(vx[i]) + a * fx[i] + h * gx;
    const accum uy = accum(vy[i]) + a * fy[i] + h * gy;
    const accum uz = accum(vz[i]) + a * fz[i] + h * gz;
    vx[i] = static_cast<real>(ux);
    vy[i] = static_cast<real>(uy);
    vz[i] = static_cast<real>(uz);
    x[i] = static_cast<real>(accum(x[i]) + dt * ux);
    y[i] = static_cast<real>(accum(y[i]) + dt * uy);
    z[i] = static_cast<real>(accum(z[i]) + dt * uz);
    if (rot) {
      const real b = h * ii[i];
      wx[i] += b * tx[i];
      wy[i] += b * ty[i];
      wz[i] += b * tz[i];
    }
  }
}

void integrate_second_half(const ParticleView& p, const IntegrateParams& prm,
                           const TallyView* tally, const real* fwall_z,
                           const ContainerState& box, const index_t* pile, bool on_device) {
  (void)on_device;
  const index_t n = p.n;
  real *vx = p.vx, *vy = p.vy, *vz = p.vz, *wx = p.wx, *wy = p.wy, *wz = p.wz;
  const real *fx = p.fx, *fy = p.fy, *fz = p.fz, *tx = p.tx, *ty = p.ty, *tz = p.tz;
  const real *im = p.inv_mass, *ii = p.inv_inertia;
  const real h = real(0.5) * prm.dt, gx = prm.gx, gy = prm.gy, gz = prm.gz;
  const bool rot = prm.rotation;
  if (!tally) {
    TAPDEM_PARALLEL_FOR(on_device)
    for (index_t i = 0; i < n; ++i) {
      const real a = h * im[i];
      vx[i] += a * fx[i] + h * gx;
      vy[i] += a * fy[i] + h * gy;
      vz[i] += a * fz[i] + h * gz;
      if (rot) {
        const real b = h * ii[i];
        wx[i] += b * tx[i];
        wy[i] += b * ty[i];
        wz[i] += b * tz[i];
      }
    }
    return;
  }
  double *wc = tally->work_contact, *ww = tally->work_wall, *pc = tally->power_contact,
         *pw = tally->power_wall;
  const real* fwz = fwall_z;
  const double dt = prm.dt;
  const ContainerState bx = box;
  const bool batched = bx.piles > 1;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    const double vwall = bx.vz[batched ? pile[i] : 0];
    const real a = h * im[i];
    vx[i] += a * fx[i] + h * gx;
    vy[i] += a * fy[i] + h * gy;
    vz[i] += a * fz[i] + h * gz;
    double power = double(fx[i]) * vx[i] + double(fy[i]) * vy[i] + double(fz[i]) * vz[i];
    if (rot) {
      const real b = h * ii[i];
      wx[i] += b * tx[i];
      wy[i] += b * ty[i];
      wz[i] += b * tz[i];
      power += double(tx[i]) * wx[i] + double(ty[i]) * wy[i] + double(tz[i]) * wz[i];
    }
    const double pwall = double(fwz[i]) * vwall;
    wc[i] += 0.5 * dt * (pc[i] + power);
    ww[i] += 0.5 * dt * (pw[i] + pwall);
    pc[i] = power;
    pw[i] = pwall;
  }
}

}  // namespace tapdem
