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

// v += dt/2 (f/m + g); x += dt v; w += dt/2 t/I
void integrate_first_half(const ParticleView& p, const IntegrateParams& prm, bool on_device);

// v += dt/2 (f/m + g); w += dt/2 t/I. With a tally, also accumulates the contact and wall work
// by the trapezoid rule from the powers at the previous and current step.
void integrate_second_half(const ParticleView& p, const IntegrateParams& prm,
                           const TallyView* tally, const real* fwall_z,
                           const ContainerState& box, const index_t* pile, bool on_device);

}  // namespace tapdem
