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

// The second half step, v += dt/2 (f/m + g); w += dt/2 t/I, with a tally also the contact and
// wall work by the trapezoid rule, runs inside the force kernel (contact_forces with a
// SecondHalf), where each grain's new force is at hand.

}  // namespace tapdem
