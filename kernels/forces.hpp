// Contact forces and torques on every grain from its neighbor list and the container walls,
// specialised at compile time for the features a scene uses.
#pragma once

#include "hertz.hpp"
#include "views.hpp"

namespace tapdem {

// The features a kernel instance is built for; the host picks the instance once per scene.
struct Features {
  TangentialMode tangential = TangentialMode::capped;  // none: frictionless, no rotation
  bool polydisperse = true;  // false: one radius and mass for all grains (constants, fewer loads)
  bool moving_walls = true;  // false: the container never moves (no wall velocity terms)
  bool tally = false;        // per-grain energy ledger (contact and wall work)
};

struct ForceParams {
  PairParams grain;        // grain-grain pair
  PairParams wall;         // grain-wall pair
  real dt = 0;
  real mono_radius = 0;    // used when !polydisperse
  real mono_mass = 0;
};

// With box.piles > 1 (a batched ensemble), p.pile says which container each grain is in.
// Each pair is evaluated once and every grain gathers its pairs in partner-id order (PairView, no
// atomics), so the result does not depend on the thread count or memory order. Writes f, t (and fwall_z when tally is on).
void contact_forces(const Features& feat, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, bool on_device);

}  // namespace tapdem
