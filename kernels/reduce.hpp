// Deterministic reductions: fixed-size chunks summed in a fixed order, so totals are bitwise the
// same for any thread count (settling decisions depend on them).
#pragma once

#include "views.hpp"

namespace tapdem {

inline constexpr index_t kReduceChunk = 512;
inline index_t reduce_chunks(index_t n) { return (n + kReduceChunk - 1) / kReduceChunk; }

// Reductions run over grains in id order (order[id] = memory index), in chunks that restart at each
// pile's first id: the sums are then independent of memory order (reordering, batching) as well.
// A batched ensemble of `piles` piles holds n / piles grains each, pile q with ids [q n/piles, ...).
inline index_t reduce_partials(index_t n, index_t piles) { return piles * reduce_chunks(n / piles); }

// Exclusive prefix sums out[k] = in[0] + ... + in[k-1] for k <= n (out[n] is the total, which is
// also returned), as three device loops: each chunk's sum, a serial scan of the chunk sums, each
// chunk's prefixes. On a GPU one thread walking a million cells takes longer than hundreds of
// steps. Integer sums are exact, so the result is the serial scan's for any thread count. `out`
// may be `in`; partial: [scan_partials(n)] scratch, one chunk sum per kScanChunk entries (at least
// one, so that the buffer is never empty and has a device address to map).
inline constexpr index_t kScanChunk = 1024;
inline index_t scan_partials(index_t n) { return n > 0 ? (n + kScanChunk - 1) / kScanChunk : 1; }
index_t exclusive_scan(const index_t* in, index_t* out, index_t n, index_t* partial, bool on_device);

// Energies per grain label. Label -1 (or >= n_labels) is not counted.
enum EnergyField : int { kKeTrans = 0, kKeRot = 1, kPotential = 2, kCount = 3, kNumEnergyFields = 4 };
// partial: [reduce_partials(n, piles) * n_labels * kNumEnergyFields] scratch;
// out: [piles * n_labels * 4], per pile and label the sums of translational KE, rotational KE,
// m g z (z above z_ref) and the number of grains.
// Only piles [pile_lo, pile_hi) are summed; out then holds (pile_hi - pile_lo) * n_labels * 4.
void label_energies(const ParticleView& p, const index_t* order, index_t piles, index_t pile_lo,
                    index_t pile_hi, const index_t* label, index_t n_labels, real g, real z_ref,
                    double* partial, double* out, bool on_device);
// Translational and rotational kinetic energy of piles [pile_lo, pile_hi) (partial:
// [2 * reduce_partials(n, piles)] scratch; trans, rot: [pile_hi - pile_lo]). A settle test of one
// pile of a batch sums only that pile.
void kinetic_energy(const ParticleView& p, const index_t* order, index_t piles, index_t pile_lo,
                    index_t pile_hi, double* partial, double* trans, double* rot, bool on_device);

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

// order[id[i]] = i for every grain (ids are 0..n-1).
void invert_ids(const index_t* id, index_t n, index_t* order, bool on_device);

}  // namespace tapdem
