// Sorted-cell neighbor search: bin grains into a uniform grid (count, scan, fill), build a full
// Verlet list with a skin, carry contact history over by partner id, and reorder grains in cell order.
#pragma once

#include "views.hpp"

namespace tapdem {

// Uniform grid over the grains' bounding box; cells are at least the list cutoff wide, and grains
// outside the box are clamped into edge cells (still correct: clamping never separates neighbors).
struct CellGrid {
  real ox = 0, oy = 0, oz = 0;  // origin
  real inv_size = 0;            // 1 / cell edge
  index_t nx = 1, ny = 1, nz = 1;
  index_t piles = 1;  // a batched ensemble bins each pile into its own copy of the grid
  index_t ncell() const { return nx * ny * nz; }
  index_t total_cells() const { return piles * ncell(); }
};

// Entries past the n of CellView::sorted that the host's list build may read (and ignores): it
// copies each run of candidates in whole chunks of this many.
inline constexpr index_t kSortedPad = 16;

// Scratch of the cell sort, allocated once by the host for at most `max_cells` cells.
struct CellView {
  index_t n = 0, max_cells = 0;
  index_t *key = nullptr;     // [n] cell of each grain
  index_t *count = nullptr;   // [max_cells]
  index_t *start = nullptr;   // [max_cells + 1] exclusive scan of count
  index_t *sorted = nullptr;  // [n + kSortedPad] grain indices in cell order, by id within a cell
  index_t *scan = nullptr;    // [scan_partials(max_cells)] scratch of the scan (reduce.hpp)
};

// Exact min/max of the positions (order-independent, so deterministic): lo[3], hi[3].
void bounding_box(const ParticleView& p, real lo[3], real hi[3], bool on_device);

// Grid with cells no smaller than `cutoff` covering [lo, hi], using at most max_cells cells in all
// (`piles` copies, one per pile of a batched ensemble, so piles never see each other).
CellGrid make_grid(const real lo[3], const real hi[3], real cutoff, index_t max_cells,
                   index_t piles = 1);

// Count -> exclusive scan -> fill -> order each cell by grain id.
void bin_particles(const ParticleView& p, const CellGrid& g, const CellView& c, bool on_device);

// Full list of partners within r_i + r_j + skin, slots ordered by partner id. History of pairs
// already in `old` (rows indexed like `p`) is copied; new pairs start at zero. Returns the largest
// neighbor count seen; a value above fresh.stride means the list overflowed and must be rebuilt.
index_t build_neighbors(const ParticleView& p, const CellGrid& g, const CellView& c, real skin,
                        const NeighborView& old, const NeighborView& fresh, bool history,
                        bool on_device);

// Fills pv.lower, pv.offset, pv.pair and the compact pair list (first, second, slot) for the list
// `nl` (rows sorted by partner id, the list symmetric); *npairs gets the number of pairs, at most
// the number of slots. Returns the most slots of one grain whose partner does not list it back
// (0 unless corrupted).
index_t link_pairs(const ParticleView& p, const NeighborView& nl, const PairView& pv,
                   index_t* npairs, bool on_device);

// The pairs whose two grains fall in different ranges of split[0..threads] (the force kernel's
// host threads), ascending, into cross[], and into slot_of[] each one's slot in its second grain's
// row, which is pointed at entry pv.npairs + e of the result buffers (PairView::cross). Returns how
// many there are; *linked tells whether they were written and the slots pointed, which needs
// count <= max and pv.npairs + count <= pv.capacity (otherwise nothing changes). reach: the list's
// largest |first - second| (-1: not known; every pair is looked at). A host loop over host data.
index_t link_cross_pairs(const PairView& pv, index_t n, const index_t* split, int threads,
                         index_t reach, index_t* cross, index_t* slot_of, index_t max, bool* linked);
// Points the slots of a link_cross_pairs back at their pairs.
void unlink_cross_pairs(const PairView& pv, const index_t* cross, const index_t* slot_of, index_t count);

// Copies the tangential history of every pair between its slot in the neighbor list and the
// compact pair list: into the pairs after linking, back into the slots before anything reads them.
void pair_history_from_slots(const NeighborView& nl, const PairView& pv, bool on_device);
void pair_history_to_slots(const NeighborView& nl, const PairView& pv, bool on_device);

// Records the current positions as the reference for the skin test.
void mark_reference_positions(const ParticleView& p, bool on_device);

// The grains that may touch the side wall of radius R before the list is rebuilt, ascending, into
// `out` (n entries); returns their count. Judged at the reference positions (x0, y0): until the
// next build no grain moves more than half the skin from them, so a grain further than `skin`
// from the wall cannot reach it, and one with a side-wall history is kept whatever its place.
// A host loop over host data, for the vector force instances (WallHistoryView::side_near).
index_t near_side_wall(const ParticleView& p, const WallHistoryView& wh, real radius, real skin,
                       index_t* out);

// dst[k] = src[perm[k]] for k < n * width (width consecutive entries per grain).
void gather_real(const real* src, real* dst, const index_t* perm, index_t n, index_t width,
                 bool on_device);
void gather_index(const index_t* src, index_t* dst, const index_t* perm, index_t n,
                  index_t width, bool on_device);
void gather_double(const double* src, double* dst, const index_t* perm, index_t n,
                   bool on_device);

}  // namespace tapdem
