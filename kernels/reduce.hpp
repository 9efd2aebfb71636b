// Deterministic reductions: fixed-size chunks summed in a fixed order, so totals are bitwise the
// same for any thread count (settling decisions depend on them).
#pragma once

#include "views.hpp"

namespace tapdem {

inline constexpr index_t kReduceChunk = 512;
inline index_t reduce_chunks(index_t n) { return (n + kReduceChunk - 1) / kReduceChunk; }

// Energies per grain label. Label -1 (or >= n_labels) is not counted.
enum EnergyField : int { kKeTrans = 0, kKeRot = 1, kPotential = 2, kCount = 3, kNumEnergyFields = 4 };

// partial: [reduce_chunks(n) * n_labels * kNumEnergyFields] scratch; out: [n_labels * 4], sums
// of translational KE, rotational KE, m g z (z above z_ref) and the number of grains per label.
void label_energies(const ParticleView& p, const index_t* label, index_t n_labels, real g,
                    real z_ref, double* partial, double* out, bool on_device);

// Total translational and rotational kinetic energy (partial: [2 * reduce_chunks(n)] scratch).
void kinetic_energy(const ParticleView& p, double* partial, double& ke_trans, double& ke_rot,
                    bool on_device);

// Health of the state: any non-finite position/velocity, the largest |v|^2, and the grain holding
// it (ties to the lowest index, so the answer is unique).
struct Health {
  bool finite = true;
  real max_speed2 = 0;
  index_t worst = -1;
};
Health check_health(const ParticleView& p, bool on_device);

// Largest overlap / radius over all grain-grain and grain-wall contacts, and that grain's index.
real max_overlap_ratio(const ParticleView& p, const NeighborView& nl, const ContainerState& box,
                       index_t& worst, bool on_device);

}  // namespace tapdem
