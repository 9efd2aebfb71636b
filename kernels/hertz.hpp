// Stateless Hertz-Mindlin contact with tangential history (LIGGGHTS `hertz tangential history`),
// shared by grain-grain and grain-wall contacts, on host and device alike.
//
//   S_n = 2 E* sqrt(R* d), k_n = 4/3 E* sqrt(R* d), gamma_n = -2 sqrt(5/6) beta sqrt(S_n m*)
//   S_t = 8 G* sqrt(R* d), k_t = S_t,              gamma_t = -2 sqrt(5/6) beta sqrt(S_t m*)
//   F_n = k_n d - gamma_n v_n ;  F_t = -k_t xi - gamma_t v_t, Coulomb-limited (see TangentialMode)
// with beta = ln e / sqrt(ln^2 e + pi^2) (Tsuji et al. 1992; LIGGGHTS pair gran documentation).
#pragma once

#include <cmath>

#include "config.hpp"

namespace tapdem {

// How the Coulomb limit meets the tangential damping.
enum class TangentialMode : int {
  none = 0,     // mu = 0: no tangential force, no rotation, no history
  capped = 1,   // |spring + damping| <= mu |F_n| (default; LAMMPS gran/hertz/history)
  liggghts = 2  // LIGGGHTS 3.8: sliding carries the capped spring alone, sticking adds damping
};

// Material constants of one contact pair, derived once on the host.
struct PairParams {
  real e_star = 0;   // effective Young's modulus, 1/E* = (1-nu_i^2)/Y_i + (1-nu_j^2)/Y_j
  real g_star = 0;   // effective shear modulus, 1/G* = 2(2-nu_i)(1+nu_i)/Y_i + ...
  real damp = 0;     // -2 sqrt(5/6) beta >= 0, so gamma = damp * sqrt(S m*)
  real mu = 0;       // Coulomb friction coefficient
  real t_ratio = 0;  // sqrt(S_t / S_n) = sqrt(4 G* / E*): gamma_t from gamma_n without a sqrt
};

struct ContactResult {
  real fn;              // normal force along n (positive: repulsive)
  real ftx, fty, ftz;   // tangential force on grain i
};

// The Coulomb cap of a tangential force whose squared length is f2: returns whether the contact
// slides and sets the factor that puts the force on the cone (1 when sticking) and 1/k_t for
// the spring's new length (only read when sliding).
template <bool Branchless>
inline bool coulomb_cap(real f2, real f_lim, real k_t, real& ratio, real& inv_kt) {
  const bool slide = f2 > f_lim * f_lim;
  ratio = real(1);
  inv_kt = real(0);
  if (Branchless || slide) {
    const real cap = f_lim / std::sqrt(f2);
    ratio = slide ? cap : real(1);
    inv_kt = real(1) / k_t;
  }
  return slide;
}

// Every choice is a select between values. Scalar code skips the work of a side that is not
// taken; with Branchless both sides are computed (an unselected one may be inf or NaN, and no value
// of it survives), so a vectorised loop over contacts needs no masks and agrees bitwise with the
// scalar one.
//
// n: unit normal pointing from the partner to grain i; v*: velocity of i's contact point relative
// to the partner's (already including the rotational part); xi: history, updated in place.
template <TangentialMode Mode, bool Branchless = false>
inline ContactResult hertz_mindlin(const PairParams& p, real delta, real r_star, real m_star,
                                   real nx, real ny, real nz, real vx, real vy, real vz,
                                   real& xix, real& xiy, real& xiz, real dt) {
  const real sq = std::sqrt(r_star * delta);
  const real s_n = real(2) * p.e_star * sq;
  const real k_n = real(2.0 / 3.0) * s_n;
  const real v_n = vx * nx + vy * ny + vz * nz;
  const real root = std::sqrt(s_n * m_star);  // gamma_t = t_ratio * gamma_n, so one sqrt serves both
  const real gamma_n = p.damp * root;
  ContactResult r;
  r.fn = k_n * delta - gamma_n * v_n;
  r.ftx = r.fty = r.ftz = real(0);
  if constexpr (Mode != TangentialMode::none) {
    const real vtx = vx - v_n * nx, vty = vy - v_n * ny, vtz = vz - v_n * nz;
    // Carry the stored displacement into the current tangent plane, keeping its length so that
    // a rolling contact neither gains nor loses spring energy by the projection.
    real sx = xix + vtx * dt, sy = xiy + vty * dt, sz = xiz + vtz * dt;
    const real old2 = sx * sx + sy * sy + sz * sz;
    const real sn = sx * nx + sy * ny + sz * nz;
    sx -= sn * nx;
    sy -= sn * ny;
    sz -= sn * nz;
    if constexpr (Mode == TangentialMode::capped) {
      const real new2 = sx * sx + sy * sy + sz * sz;
      real scale = real(1);
      if (Branchless || new2 > real(0)) {
        const real rescale = std::sqrt(old2 / new2);  // inf or NaN for new2 = 0: not selected
        scale = new2 > real(0) ? rescale : real(1);
      }
      sx *= scale;
      sy *= scale;
      sz *= scale;
    }
    const real k_t = real(8) * p.g_star * sq;
    const real gamma_t = gamma_n * p.t_ratio;
    const real f_lim = p.mu * std::fabs(r.fn);
    if constexpr (Mode == TangentialMode::capped) {
      real ftx = -k_t * sx - gamma_t * vtx, fty = -k_t * sy - gamma_t * vty,
           ftz = -k_t * sz - gamma_t * vtz;
      const real f2 = ftx * ftx + fty * fty + ftz * ftz;
      // Sliding: the whole tangential force sits on the Coulomb cone; the spring keeps what the
      // damping does not take, so the contact resumes sticking without a jump.
      real ratio, inv_kt;
      const bool slide = coulomb_cap<Branchless>(f2, f_lim, k_t, ratio, inv_kt);
      ftx *= ratio;
      fty *= ratio;
      ftz *= ratio;
      sx = slide ? -(ftx + gamma_t * vtx) * inv_kt : sx;
      sy = slide ? -(fty + gamma_t * vty) * inv_kt : sy;
      sz = slide ? -(ftz + gamma_t * vtz) * inv_kt : sz;
      r.ftx = ftx;
      r.fty = fty;
      r.ftz = ftz;
    } else {
      // LIGGGHTS 3.8 (tangential_model_history.h): a sliding contact carries the capped spring
      // force alone; only a sticking one adds the tangential damping, uncapped.
      real fsx = -k_t * sx, fsy = -k_t * sy, fsz = -k_t * sz;
      const real f2 = fsx * fsx + fsy * fsy + fsz * fsz;
      real ratio, inv_kt;
      const bool slide = coulomb_cap<Branchless>(f2, f_lim, k_t, ratio, inv_kt);
      fsx *= ratio;
      fsy *= ratio;
      fsz *= ratio;
      sx = slide ? -fsx * inv_kt : sx;
      sy = slide ? -fsy * inv_kt : sy;
      sz = slide ? -fsz * inv_kt : sz;
      r.ftx = slide ? fsx : fsx - gamma_t * vtx;
      r.fty = slide ? fsy : fsy - gamma_t * vty;
      r.ftz = slide ? fsz : fsz - gamma_t * vtz;
    }
    xix = sx;
    xiy = sy;
    xiz = sz;
  }
  return r;
}

}  // namespace tapdem
