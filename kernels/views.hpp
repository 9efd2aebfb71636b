// Plain structure-of-arrays views the kernels read and write; the host owns the storage.
#pragma once

#include <bit>
#include <cstdint>
#include <type_traits>

#include "config.hpp"

namespace tapdem {

// Everything per grain. Arrays have length n; all are device-resident under offload.
struct ParticleView {
  index_t n = 0;
  real *x = nullptr, *y = nullptr, *z = nullptr;
  real *vx = nullptr, *vy = nullptr, *vz = nullptr;
  real *wx = nullptr, *wy = nullptr, *wz = nullptr;  // angular velocity
  real *fx = nullptr, *fy = nullptr, *fz = nullptr;  // contact force (gravity is added by the integrator)
  real *tx = nullptr, *ty = nullptr, *tz = nullptr;  // contact torque
  real *radius = nullptr, *inv_mass = nullptr, *inv_inertia = nullptr;
  index_t *id = nullptr;                            // stable id, survives reordering
  real *x0 = nullptr, *y0 = nullptr, *z0 = nullptr;  // positions at the last neighbor build
  // Float builds (kKeepRemainders): what rounding a position to float left over, so that steps
  // smaller than its quantum add up (a 12 cm high pile's quantum is 7.5e-9 m, docs/accuracy.md).
  // Null: none kept (double builds, and views that tests build by hand).
  real *xr = nullptr, *yr = nullptr, *zr = nullptr;
  real *max_overlap = nullptr;                      // largest overlap / radius this grain feels now
  index_t *pile = nullptr;                          // batched ensembles: which pile (container) a grain is in
};

// Full Verlet list with contact history, `stride` slots per grain. The slot order is by partner id,
// so force sums do not depend on memory order or thread count. History travels with the slot:
// xi is the accumulated tangential displacement of the contact with partner `partner_id`.
struct NeighborView {
  index_t n = 0, stride = 0;
  index_t *count = nullptr;       // [n]
  index_t *index = nullptr;       // [n*stride] current array index of the partner
  index_t *partner_id = nullptr;  // [n*stride] stable id of the partner
  real *xi_x = nullptr, *xi_y = nullptr, *xi_z = nullptr;  // [n*stride]
};

// The reals of a pair's row of results (PairView::res): force and torque in 8, force alone in 4.
inline constexpr index_t pair_res_width(bool friction) { return friction ? 8 : 4; }

// Newton's third law without atomics: each pair's force is computed once, by the grain with the
// lower id (its "upper" slots, partner id above its own). Those pairs form one compact list, built
// at each neighbor rebuild, so the force loop runs over contiguous pairs (SIMD lanes, GPU threads)
// instead of padded rows. Every grain then sums its slots in partner-id order, reading each pair's
// result through `pair`; a pair out of contact contributes zeros, so the sum needs no test. The sums
// are bitwise those of evaluating every pair from both sides (the contact law is antisymmetric), up
// to the sign of a sum that is exactly zero.
struct PairView {
  index_t stride = 0;
  index_t npairs = 0;           // pairs in the compact list
  index_t capacity = 0;         // length of the [npairs] buffers (a symmetric list needs slots / 2)
  index_t *lower = nullptr;     // [n] slots of grain i with partner id below id_i (they come first)
  index_t *offset = nullptr;    // [n + 1] first compact pair of grain i (its upper slots, in order)
  index_t *pair = nullptr;      // [n*stride] compact pair of each slot (either side)
  index_t *first = nullptr, *second = nullptr;  // [npairs] the pair's lower-id and higher-id grain
  index_t *slot = nullptr;      // [npairs] the pair's slot in its first grain's row (its history)
  index_t *scan = nullptr;      // [scan_partials(n)] scratch of link_pairs' scan (reduce.hpp)
  // [capacity * pair_res_width] each pair's results as one row: the force on the first grain (0: no
  // contact), then with friction n x F_t (torque / -r_self), then zeros to the row's width. A
  // grain's pair sums then read one row a slot, where six arrays cost six loads, six products and
  // six conversions a slot (docs/performance.md).
  real* res = nullptr;
  // [npairs] tangential history of each pair while the list stands, contiguous for the force loop;
  // the neighbor list's slots (xi_x of NeighborView) get it back before a rebuild or a host read.
  real *xi_x = nullptr, *xi_y = nullptr, *xi_z = nullptr;
  // [12 pack_rows], 64-byte aligned, host only: rings of rows of grain state, one per thread,
  // that the vector force instances write and stage their pairs from (forces.cpp); nullptr: they
  // stage pair by pair.
  real *pack = nullptr;
  index_t pack_rows = 0;
  index_t pack_reach = -1;  // the largest |first - second| of the list (-1: not known)
  // [n] host only, all 0 between calls: given when few pairs touch (a pile in flight), the vector
  // instances mark the grains in contact and skip the pair sums of the others; nullptr: no marks.
  unsigned char* hot = nullptr;
  // [npairs] host only: a sparse call of a vector instance (hot given) sets each pair's entry to
  // whether it touches. With live_known (the call before was such a call, on the same list), the
  // pairs whose entry is 0 hold zero results and history, so it need not clear them again;
  // otherwise, or with nullptr, it clears every pair out of contact.
  unsigned char* live = nullptr;
  bool live_known = false;
  // [threads] host only: each host thread writes how many of its pairs were in contact in this
  // call (entries of threads that did not run are left alone); nullptr: not reported.
  index_t* contacts = nullptr;
  // [split_threads + 1] host only: host thread t takes the grains [split[t], split[t+1]) in every
  // pass (balance.hpp moves the cuts towards equal busy times); nullptr, or another thread count or
  // grain count than the call's: the even split of `schedule(static)`. Results never depend on it.
  const index_t* split = nullptr;
  index_t split_threads = 0;
  // [threads] host only: each host thread adds the seconds it spent working in this call, the
  // barriers' waits left out; nullptr: not timed.
  double* busy = nullptr;
  // [ncross] host only, ascending: the pairs whose grains lie in different threads' ranges
  // (link_cross_pairs). After pass 1 the thread that owns pair cross[e] copies its results to entry
  // npairs + e of the result buffers, and the slot of its other grain reads them there: the other
  // core then reads (and the owner next writes) a few packed lines instead of the lines of every
  // pair around them (docs/performance.md). Whatever the split, every entry is copied by the
  // thread that owns its pair, so the results never depend on it.
  const index_t* cross = nullptr;
  index_t ncross = 0;
};

// Whether a stored tangential displacement is anything but +0 in all three components: one integer
// test where three float compares cost six branches (NaN checks) on every idle slot and wall.
// A -0 counts as set and is cleared to +0, which no force can tell apart. Always inlined, as
// every force instance (each built for its own instruction set) calls it.
TAPDEM_ALWAYS_INLINE bool history_set(real a, real b, real c) {
  return (std::bit_cast<real_bits>(a) | std::bit_cast<real_bits>(b) | std::bit_cast<real_bits>(c)) != 0;
}

// Tangential history of grain-wall contacts: one slot per wall (floor, side, lid) per grain.
inline constexpr int kWallFloor = 0, kWallSide = 1, kWallLid = 2, kNumWalls = 3;
struct WallHistoryView {
  index_t n = 0;
  real *xi_x = nullptr, *xi_y = nullptr, *xi_z = nullptr;  // [kNumWalls*n], wall-major
  // The grains that may touch the side wall before the next list build, ascending
  // (near_side_wall); every other grain is apart from it with no history. nullptr: test them all.
  const index_t* side_near = nullptr;
  index_t side_near_count = 0;
};

// Per-grain energy ledger, filled only by kernels instantiated with energy tallies on.
struct TallyView {
  index_t n = 0;
  double *work_contact = nullptr;  // integral of (F_contact.v + tau.omega) dt: drives KE+PE changes
  double *work_wall = nullptr;     // integral of F_wall.v_wall dt: energy the container puts in
  double *power_contact = nullptr, *power_wall = nullptr;  // last step's powers (trapezoid rule)
};

// Rigid containers: flat floor and cylindrical side wall (axis x = y = 0) moving together in z.
// A batched ensemble holds up to kMaxPiles independent piles, each in its own container with its own
// tap phase; the per-pile state travels by value with each kernel launch (no device buffer to update).
inline constexpr int kMaxPiles = 32;
struct ContainerState {
  real radius = 0;      // inner radius of the side wall (the same for every pile)
  bool has_side = true;
  bool has_lid = false;
  int piles = 1;
  real z_floor[kMaxPiles] = {};  // current floor height of each pile's container
  real vz[kMaxPiles] = {};       // current container velocity
  real z_lid[kMaxPiles] = {};    // lid height (only when has_lid)
};

}  // namespace tapdem
