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
    const real a = h * im[i];
    const real ux = vx[i] + a * fx[i] + h * gx;
    const real uy = vy[i] + a * fy[i] + h * gy;
    const real uz = vz[i] + a * fz[i] + h * gz;
    vx[i] = ux;
    vy[i] = uy;
    vz[i] = uz;
    x[i] += dt * ux;
    y[i] += dt * uy;
    z[i] += dt * uz;
    if (rot) {
      const real b = h * ii[i];
      wx[i] += b * tx[i];
      wy[i] += b * ty[i];
      wz[i] += b * tz[i];
    }
  }
}

void integrate_second_half(const ParticleView& p, const IntegrateParams& prm,
                           const TallyView* tally, const real* fwall_z, real wall_vz,
                           bool on_device) {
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
  const double dt = prm.dt, vwall = wall_vz;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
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
