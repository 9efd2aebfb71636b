// The one contact-force loop, instantiated for each feature combination (see forces.hpp). This file
// is compiled once per instruction set (TAPDEM_FORCE_NS); forces_dispatch.cpp picks one at run time.
#include "forces.hpp"

#include <bit>
#include <cmath>
#include <cstdint>
#include <type_traits>

#ifndef TAPDEM_FORCE_NS
#define TAPDEM_FORCE_NS force_base
#endif
#ifndef TAPDEM_FORCE_VECTOR
#define TAPDEM_FORCE_VECTOR 0
#endif

namespace tapdem::TAPDEM_FORCE_NS {

namespace {

constexpr bool kVector = TAPDEM_FORCE_VECTOR != 0;

// Whether a stored tangential displacement is anything but +0 in all three components: one integer
// test where three float compares cost six branches (NaN checks) on every idle slot and wall.
// A -0 counts as set and is cleared to +0, which no force can tell apart.
inline bool history_set(real a, real b, real c) {
  using bits = std::conditional_t<sizeof(real) == 8, std::uint64_t, std::uint32_t>;
  return (std::bit_cast<bits>(a) | std::bit_cast<bits>(b) | std::bit_cast<bits>(c)) != 0;
}

template <TangentialMode Mode, bool Poly, bool Moving, bool Batched, bool Tally>
void contact_forces_impl(const ParticleView& p, const NeighborView& nl, const PairView& pv,
                         const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                         real* fwall_z, bool on_device) {
  (void)on_device;
  constexpr bool kFriction = Mode != TangentialMode::none;
  const index_t n = p.n, stride = nl.stride;
  const real *x = p.x, *y = p.y, *z = p.z, *vx = p.vx, *vy = p.vy, *vz = p.vz;
  const real *wx = p.wx, *wy = p.wy, *wz = p.wz, *rad = p.radius, *inv_mass = p.inv_mass;
  real *fx = p.fx, *fy = p.fy, *fz = p.fz, *tx = p.tx, *ty = p.ty, *tz = p.tz;
  const index_t* cnt = nl.count;
  real *hx = pv.xi_x, *hy = pv.xi_y, *hz = pv.xi_z;
  const index_t *lower = pv.lower, *pair = pv.pair;
  const index_t *first = pv.first, *second = pv.second;
  const index_t np = pv.npairs;
  real *pfx = pv.fx, *pfy = pv.fy, *pfz = pv.fz, *pcx = pv.cx, *pcy = pv.cy, *pcz = pv.cz;
  real *whx = wh.xi_x, *why = wh.xi_y, *whz = wh.xi_z;
  real* fwz = fwall_z;
  const PairParams gg = prm.grain, gw = prm.wall;
  const real dt = prm.dt;
  const real mono_r = prm.mono_radius, mono_m = prm.mono_mass;
  const real mono_rstar = mono_r * real(0.5), mono_mstar = mono_m * real(0.5);
  const real R = box.radius;
  const bool side = box.has_side, lid = box.has_lid;
  const ContainerState bx = box;  // by value: each pile's floor, lid and velocity
  const index_t* pile = p.pile;

  // Pass 1: every pair once, over the compact list. A pair out of contact gets zero results (and a
  // broken contact forgets its tangential spring): the scalar build skips its law, the vector build
  // evaluates it like the others and selects the zeros, so its loop has no branches and vectorises
  // with gathers.
#if TAPDEM_FORCE_VECTOR
  TAPDEM_PARALLEL_FOR_SIMD(on_device)
#else
  TAPDEM_PARALLEL_FOR(on_device)
#endif
  for (index_t k = 0; k < np; ++k) {
    const index_t i = first[k], j = second[k];
    const real dx = x[i] - x[j], dy = y[i] - y[j], dz = z[i] - z[j];
    const real ri = Poly ? rad[i] : mono_r, rj = Poly ? rad[j] : mono_r;
    const real rsum = ri + rj;
    const real r2 = dx * dx + dy * dy + dz * dz;
    const bool on = r2 < rsum * rsum;
    if constexpr (!kVector) {
      if (!on) {
        pfx[k] = pfy[k] = pfz[k] = real(0);
        if constexpr (kFriction) {
          pcx[k] = pcy[k] = pcz[k] = real(0);
          if (history_set(hx[k], hy[k], hz[k])) hx[k] = hy[k] = hz[k] = real(0);
        }
        continue;
      }
    }
    const real r = std::sqrt(r2);
    real inv_r, r_star, m_star;
    if constexpr (Poly) {
      // One division serves 1/r, R* = r_i r_j / (r_i + r_j) and m* = 1 / (1/m_i + 1/m_j).
      const real b = inv_mass[i] + inv_mass[j];
      const real inv = real(1) / (r * rsum * b);
      inv_r = rsum * b * inv;
      r_star = ri * rj * r * b * inv;
      m_star = r * rsum * inv;
    } else {
      inv_r = real(1) / r;
      r_star = mono_rstar;
      m_star = mono_mstar;
    }
    const real nx = dx * inv_r, ny = dy * inv_r, nz = dz * inv_r;
    const real delta = rsum - r;
    real ux = vx[i] - vx[j], uy = vy[i] - vy[j], uz = vz[i] - vz[j];
    real xix = 0, xiy = 0, xiz = 0;
    if constexpr (kFriction) {
      // Contact-point velocity: (r_i w_i + r_j w_j) x n, summed in an order-free way so the
      // law is antisymmetric: the partner's side would see exactly the opposite values.
      const real ax = ri * wx[i] + rj * wx[j], ay = ri * wy[i] + rj * wy[j],
                 az = ri * wz[i] + rj * wz[j];
      ux -= ay * nz - az * ny;
      uy -= az * nx - ax * nz;
      uz -= ax * ny - ay * nx;
      xix = hx[k];
      xiy = hy[k];
      xiz = hz[k];
    }
    const ContactResult c = hertz_mindlin<Mode, kVector>(gg, delta, r_star, m_star, nx, ny, nz, ux,
                                                         uy, uz, xix, xiy, xiz, dt);
    pfx[k] = on ? c.fn * nx + c.ftx : real(0);
    pfy[k] = on ? c.fn * ny + c.fty : real(0);
    pfz[k] = on ? c.fn * nz + c.ftz : real(0);
    if constexpr (kFriction) {
      hx[k] = on ? xix : real(0);
      hy[k] = on ? xiy : real(0);
      hz[k] = on ? xiz : real(0);
      pcx[k] = on ? ny * c.ftz - nz * c.fty : real(0);
      pcy[k] = on ? nz * c.ftx - nx * c.ftz : real(0);
      pcz[k] = on ? nx * c.fty - ny * c.ftx : real(0);
    }
  }

  // Pass 2: each grain sums its pairs in partner-id order (a lower partner's result negated),
  // reading every result through its slot's compact pair, then its walls. Pairs out of contact add
  // zeros: a test per slot cost more than the additions (docs/performance.md).
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    const real xi = x[i], yi = y[i], zi = z[i];
    const real vxi = vx[i], vyi = vy[i], vzi = vz[i];
    const real ri = Poly ? rad[i] : mono_r;
    real wxi = 0, wyi = 0, wzi = 0;
    if constexpr (kFriction) {
      wxi = wx[i];
      wyi = wy[i];
      wzi = wz[i];
    }
    const real mi = Poly ? real(1) / inv_mass[i] : mono_m;
    const index_t q = Batched ? pile[i] : 0;
    const real zf = bx.z_floor[q], zl = bx.z_lid[q];
    const real vwall = Moving ? bx.vz[q] : real(0);
    accum sfx = 0, sfy = 0, sfz = 0, stx = 0, sty = 0, stz = 0;
    const index_t row = i * stride, m = cnt[i], lo = lower[i];
    for (index_t s = 0; s < lo; ++s) {
      const index_t k = pair[row + s];
      sfx -= pfx[k];
      sfy -= pfy[k];
      sfz -= pfz[k];
      if constexpr (kFriction) {
        stx -= ri * pcx[k];
        sty -= ri * pcy[k];
        stz -= ri * pcz[k];
      }
    }
    for (index_t s = lo; s < m; ++s) {
      const index_t k = pair[row + s];
      sfx += pfx[k];
      sfy += pfy[k];
      sfz += pfz[k];
      if constexpr (kFriction) {
        stx -= ri * pcx[k];
        sty -= ri * pcy[k];
        stz -= ri * pcz[k];
      }
    }
    // Walls: a grain of infinite radius and mass, so R* = r_i and m* = m_i.
    accum fwall = 0;
    for (int w = 0; w < kNumWalls; ++w) {
      real delta, nx, ny, nz;
      if (w == kWallFloor) {
        delta = ri - (zi - zf);
        nx = 0;
        ny = 0;
        nz = 1;
      } else if (w == kWallSide) {
        if (!side) continue;
        const real rho2 = xi * xi + yi * yi;
        const real lim = R - ri;
        if (rho2 <= lim * lim) {
          delta = -1;
          nx = ny = nz = 0;
        } else {
          const real rho = std::sqrt(rho2);
          delta = rho + ri - R;
          nx = -xi / rho;
          ny = -yi / rho;
          nz = 0;
        }
      } else {
        if (!lid) continue;
        delta = ri - (zl - zi);
        nx = 0;
        ny = 0;
        nz = -1;
      }
      const index_t h = w * n + i;
      if (delta <= real(0)) {
        if constexpr (kFriction) {
          if (history_set(whx[h], why[h], whz[h]))
            whx[h] = why[h] = whz[h] = real(0);
        }
        continue;
      }
      real ux = vxi, uy = vyi, uz = vzi - vwall;
      real xix = 0, xiy = 0, xiz = 0;
      if constexpr (kFriction) {
        ux -= ri * (wyi * nz - wzi * ny);
        uy -= ri * (wzi * nx - wxi * nz);
        uz -= ri * (wxi * ny - wyi * nx);
        xix = whx[h];
        xiy = why[h];
        xiz = whz[h];
      }
      const ContactResult c =
          hertz_mindlin<Mode>(gw, delta, ri, mi, nx, ny, nz, ux, uy, uz, xix, xiy, xiz, dt);
      sfx += c.fn * nx + c.ftx;
      sfy += c.fn * ny + c.fty;
      sfz += c.fn * nz + c.ftz;
      if constexpr (Tally) fwall += c.fn * nz + c.ftz;
      if constexpr (kFriction) {
        whx[h] = xix;
        why[h] = xiy;
        whz[h] = xiz;
        stx -= ri * (ny * c.ftz - nz * c.fty);
        sty -= ri * (nz * c.ftx - nx * c.ftz);
        stz -= ri * (nx * c.fty - ny * c.ftx);
      }
    }
    fx[i] = static_cast<real>(sfx);
    fy[i] = static_cast<real>(sfy);
    fz[i] = static_cast<real>(sfz);
    if constexpr (kFriction) {
      tx[i] = static_cast<real>(stx);
      ty[i] = static_cast<real>(sty);
      tz[i] = static_cast<real>(stz);
    }
    if constexpr (Tally) fwz[i] = static_cast<real>(fwall);
  }
}

template <TangentialMode Mode, bool Poly, bool Moving, bool Batched>
void pick_tally(const Features& f, const ParticleView& p, const NeighborView& nl,
                const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                real* fwall_z, bool dev) {
  if (f.tally)
    contact_forces_impl<Mode, Poly, Moving, Batched, true>(p, nl, pv, wh, box, prm, fwall_z, dev);
  else
    contact_forces_impl<Mode, Poly, Moving, Batched, false>(p, nl, pv, wh, box, prm, fwall_z, dev);
}

template <TangentialMode Mode, bool Poly>
void pick_moving(const Features& f, const ParticleView& p, const NeighborView& nl,
                 const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                 real* fwall_z, bool dev) {
  // Static containers are the same for every pile, so only moving ones need the per-pile lookup.
  if (f.moving_walls && box.piles > 1)
    pick_tally<Mode, Poly, true, true>(f, p, nl, pv, wh, box, prm, fwall_z, dev);
  else if (f.moving_walls)
    pick_tally<Mode, Poly, true, false>(f, p, nl, pv, wh, box, prm, fwall_z, dev);
  else
    pick_tally<Mode, Poly, false, false>(f, p, nl, pv, wh, box, prm, fwall_z, dev);
}

template <TangentialMode Mode>
void pick_poly(const Features& f, const ParticleView& p, const NeighborView& nl,
               const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
               real* fwall_z, bool dev) {
  if (f.polydisperse)
    pick_moving<Mode, true>(f, p, nl, pv, wh, box, prm, fwall_z, dev);
  else
    pick_moving<Mode, false>(f, p, nl, pv, wh, box, prm, fwall_z, dev);
}

}  // namespace

void contact_forces(const Features& f, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, bool on_device) {
  switch (f.tangential) {
    case TangentialMode::none:
      return pick_poly<TangentialMode::none>(f, p, nl, pv, wh, box, prm, fwall_z, on_device);
    case TangentialMode::capped:
      return pick_poly<TangentialMode::capped>(f, p, nl, pv, wh, box, prm, fwall_z, on_device);
    case TangentialMode::liggghts:
      return pick_poly<TangentialMode::liggghts>(f, p, nl, pv, wh, box, prm, fwall_z, on_device);
  }
}

}  // namespace tapdem::TAPDEM_FORCE_NS
