// Velocity Verlet for translation and rotation (as LIGGGHTS nve/sphere), with gravity added here
// so the force kernel holds contact forces only (which the energy ledger needs).
#pragma once

#include "views.hpp"

namespace tapdem {

struct IntegrateParams {
  real dt = 0;
  real gx = 0, gy = 0, gz = 0;  // gravity (m/s^2)
  bool rotation = true;         // false for frictionless scenes: torques are identically zero
};

// v += dt/2 (f/m + g); x += dt v; w += dt/2 t/I. Returns the largest squared displacement of a
// grain since the neighbor list was built (from x0), which says whether the skin still holds: the
// same sweep, so the test costs no pass over the grains of its own.
real integrate_first_half(const ParticleView& p, const IntegrateParams& prm, bool on_device);

// Whether a view carries positions' remainders (float builds; views built by hand may not).
inline bool keeps_remainders(const ParticleView& p) { return kKeepRemainders && p.xr != nullptr; }

// One grain's first half step, returning its squared displacement since the list was built. Both
// integrate_first_half and the force kernel's fused step (FirstHalf, forces.hpp) run this one body,
// so they give the same bits.
// With Rem (kKeepRemainders and ParticleView::xr set) each coordinate's remainder rides along:
// the step plus the old remainder is added, and what the float position cannot hold of the sum is
// the new remainder, exactly by Knuth's two-sum whatever the two terms' magnitudes (a grain near
// the axis has |x| below its step).
template <bool Rot, bool Rem = false>
[[gnu::always_inline]] inline real first_half_grain(
    index_t i, real* x, real* y, real* z, real* vx, real* vy, real* vz, real* wx, real* wy,
    real* wz, const real* fx, const real* fy, const real* fz, const real* tx, const real* ty,
    const real* tz, const real* im, const real* ii, const real* x0, const real* y0,
    const real* z0, real dt, real h, real gx, real gy, real gz, real* xr = nullptr,
    real* yr = nullptr, real* zr = nullptr) {
  const accum a = h * im[i];
  const accum ux = accum(vx[i]) + a * fx[i] + h * gx;
  const accum uy = accum(vy[i]) + a * fy[i] + h * gy;
  const accum uz = accum(vz[i]) + a * fz[i] + h * gz;
  vx[i] = static_cast<real>(ux);
  vy[i] = static_cast<real>(uy);
  vz[i] = static_cast<real>(uz);
  real xn, yn, zn;
  if constexpr (Rem) {
    // In real arithmetic, with double sums too (mixed): the conversions to double and back cost
    // the mixed tap 1.02x (docs/performance.md). Rounding s loses 2^-24 of step plus remainder,
    // as rounding the double remainder to float did of the remainder. No product in the two-sum,
    // so a contracting device compiler can only change how s rounds.
    auto advance = [dt](real pos, real rem, real u, real& rem_out) {
      const real s = dt * u + rem;
      const real moved = pos + s;
      const real back = moved - pos;
      rem_out = (pos - (moved - back)) + (s - back);
      return moved;
    };
    real rx, ry, rz;
    xn = advance(x[i], xr[i], vx[i], rx);
    yn = advance(y[i], yr[i], vy[i], ry);
    zn = advance(z[i], zr[i], vz[i], rz);
    xr[i] = rx;
    yr[i] = ry;
    zr[i] = rz;
  } else {
    xn = static_cast<real>(accum(x[i]) + dt * ux);
    yn = static_cast<real>(accum(y[i]) + dt * uy);
    zn = static_cast<real>(accum(z[i]) + dt * uz);
  }
  x[i] = xn;
  y[i] = yn;
  z[i] = zn;
  const real dx = xn - x0[i], dy = yn - y0[i], dz = zn - z0[i];
  if constexpr (Rot) {
    const real b = h * ii[i];
    wx[i] += b * tx[i];
    wy[i] += b * ty[i];
    wz[i] += b * tz[i];
  }
  return dx * dx + dy * dy + dz * dz;
}

// The first half over grains [i0, i1) as one vector loop: the fused step's per-thread sweep.
// Always inlined, as first_half_grain is: each force instance (forces.cpp, compiled once per
// instruction set) must run its own copy, where an out-of-line one would be a single weak symbol
// that the linker takes from any of them.
template <bool Rot, bool Rem = false>
[[gnu::always_inline]] inline real first_half_range(const ParticleView& p, const IntegrateParams& prm, index_t i0, index_t i1) {
  real *x = p.x, *y = p.y, *z = p.z, *vx = p.vx, *vy = p.vy, *vz = p.vz;
  real *wx = p.wx, *wy = p.wy, *wz = p.wz;
  const real *fx = p.fx, *fy = p.fy, *fz = p.fz, *tx = p.tx, *ty = p.ty, *tz = p.tz;
  const real *im = p.inv_mass, *ii = p.inv_inertia, *x0 = p.x0, *y0 = p.y0, *z0 = p.z0;
  // Passed as p.xr, p.yr, p.zr, two of the three remainders were loaded and stored through gathers
  // and scatters in GCC 12's vector loop: 12.6 % of a mixed tap's samples, 4.8 % in double.
  real *xr = p.xr, *yr = p.yr, *zr = p.zr;
  const real dt = prm.dt, h = real(0.5) * prm.dt, gx = prm.gx, gy = prm.gy, gz = prm.gz;
  real most = 0;
#pragma omp simd reduction(max : most)
  for (index_t i = i0; i < i1; ++i) {
    const real d2 = first_half_grain<Rot, Rem>(i, x, y, z, vx, vy, vz, wx, wy, wz, fx, fy, fz, tx, ty,
                                               tz, im, ii, x0, y0, z0, dt, h, gx, gy, gz, xr, yr, zr);
    most = most < d2 ? d2 : most;
  }
  return most;
}

// first_half_range with the remainders when the view keeps them.
template <bool Rot>
[[gnu::always_inline]] inline real first_half_range_of(const ParticleView& p, const IntegrateParams& prm, index_t i0,
                                                       index_t i1) {
  if (keeps_remainders(p)) return first_half_range<Rot, true>(p, prm, i0, i1);
  return first_half_range<Rot, false>(p, prm, i0, i1);
}

// The second half step, v += dt/2 (f/m + g); w += dt/2 t/I, with a tally also the contact and
// wall work by the trapezoid rule, runs inside the force kernel (contact_forces with a
// SecondHalf), where each grain's new force is at hand.

}  // namespace tapdem
