// Sorted-cell neighbor search kernels (see neighbor.hpp); every loop is the one offloadable spelling.
#include "neighbor.hpp"

#include "reduce.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace tapdem {

namespace {
inline index_t clamp_cell(real u, index_t n) {
  if (!(u >= 0)) return 0;  // also catches NaN, which the guard reports afterwards
  if (u >= real(n)) return n - 1;
  index_t c = static_cast<index_t>(u);
  return c < 0 ? 0 : (c >= n ? n - 1 : c);
}

// Whether candidate j lies within the cut-off of grain i (at xi, yi, zi, radius ri), never i itself.
inline bool within_cut(index_t i, real xi, real yi, real zi, real ri, index_t j, const real* x,
                       const real* y, const real* z, const real* rad, real skin) {
  const real ddx = xi - x[j], ddy = yi - y[j], ddz = zi - z[j];
  const real cut = ri + rad[j] + skin;
  return (ddx * ddx + ddy * ddy + ddz * ddz < cut * cut) & (j != i);
}

// Partner j (id jid) into the first m + 1 places of a row whose first m are in partner-id order;
// a tie goes after its equals.
inline void insert_by_id(index_t* idx, index_t* pid, index_t m, index_t j, index_t jid) {
  index_t q = m - 1;
  while (q >= 0 && pid[q] > jid) {
    pid[q + 1] = pid[q];
    idx[q + 1] = idx[q];
    --q;
  }
  pid[q + 1] = jid;
  idx[q + 1] = j;
}

#if !TAPDEM_OFFLOAD
// A row's m partners (memory indices in idx) put in partner-id order, ids into pid; ties keep
// their order, as the device loop's insertion does. Up to kRank partners each takes its place by
// counting the smaller ids (no branch); a longer row is sorted by insertion.
void order_by_id(index_t* idx, index_t* pid, index_t m, const index_t* id) {
  constexpr index_t kRank = 64;
  if (m <= kRank) {
    index_t hid[kRank], hj[kRank];
    for (index_t s = 0; s < m; ++s) {
      hj[s] = idx[s];
      hid[s] = id[hj[s]];
    }
    for (index_t s = 0; s < m; ++s) {
      index_t rank = 0;
      for (index_t t = 0; t < m; ++t) rank += ((hid[t] < hid[s]) | ((hid[t] == hid[s]) & (t < s))) ? 1 : 0;
      idx[rank] = hj[s];
      pid[rank] = hid[s];
    }
    return;
  }
  for (index_t s = 0; s < m; ++s) {
    const index_t j = idx[s];
    insert_by_id(idx, pid, s, j, id[j]);
  }
}
#endif
}  // namespace

void bounding_box(const ParticleView& p, real lo[3], real hi[3], bool on_device) {
  (void)on_device;
  const index_t n = p.n;
  const real *x = p.x, *y = p.y, *z = p.z;
  const real low = std::numeric_limits<real>::lowest();
  real mx = low, my = low, mz = low, Mx = low, My = low, Mz = low;
  // Minima as maxima of negated values so one reduction kind serves (exact either way). On the
  // device, minima and maxima are two loops: GCC 12's nvptx compiler fails on a six-way reduction
  // under `simd` (internal compiler error in make_decl_rtl) and takes three at a time.
#if TAPDEM_OFFLOAD
#pragma omp target teams distribute parallel for TAPDEM_DEVICE_SIMD_ TAPDEM_DEVICE_LOOP_IF_(on_device) \
    reduction(max: mx, my, mz) map(tofrom: mx, my, mz)
  for (index_t i = 0; i < n; ++i) {
    mx = std::max(mx, -x[i]);
    my = std::max(my, -y[i]);
    mz = std::max(mz, -z[i]);
  }
#pragma omp target teams distribute parallel for TAPDEM_DEVICE_SIMD_ TAPDEM_DEVICE_LOOP_IF_(on_device) \
    reduction(max: Mx, My, Mz) map(tofrom: Mx, My, Mz)
  for (index_t i = 0; i < n; ++i) {
    Mx = std::max(Mx, x[i]);
    My = std::max(My, y[i]);
    Mz = std::max(Mz, z[i]);
  }
#else
#pragma omp parallel for schedule(static) reduction(max: mx, my, mz, Mx, My, Mz) if(::tapdem::g_host_parallel)
  for (index_t i = 0; i < n; ++i) {
    mx = std::max(mx, -x[i]);
    my = std::max(my, -y[i]);
    mz = std::max(mz, -z[i]);
    Mx = std::max(Mx, x[i]);
    My = std::max(My, y[i]);
    Mz = std::max(Mz, z[i]);
  }
#endif
  lo[0] = -mx;
  lo[1] = -my;
  lo[2] = -mz;
  hi[0] = Mx;
  hi[1] = My;
  hi[2] = Mz;
}

CellGrid make_grid(const real lo[3], const real hi[3], real cutoff, index_t max_cells,
                   index_t piles) {
  CellGrid g;
  g.piles = piles < 1 ? 1 : piles;
  max_cells /= g.piles;
  real size = cutoff;
  for (;;) {
    const real ext[3] = {hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]};
    g.nx = std::max<index_t>(1, static_cast<index_t>(ext[0] / size) + 1);
    g.ny = std::max<index_t>(1, static_cast<index_t>(ext[1] / size) + 1);
    g.nz = std::max<index_t>(1, static_cast<index_t>(ext[2] / size) + 1);
    if (static_cast<double>(g.nx) * g.ny * g.nz <= max_cells) break;
    size *= real(1.25);  // a flying grain stretched the box: coarser cells stay correct
  }
  g.ox = lo[0];
  g.oy = lo[1];
  g.oz = lo[2];
  g.inv_size = real(1) / size;
  return g;
}

void bin_particles(const ParticleView& p, const CellGrid& g, const CellView& c, bool on_device) {
  (void)on_device;
  const index_t n = p.n, ncell = g.total_cells(), pile_cells = g.ncell();
  const real *x = p.x, *y = p.y, *z = p.z;
  const index_t* id = p.id;
  const index_t* pile = g.piles > 1 ? p.pile : nullptr;
  index_t *key = c.key, *count = c.count, *start = c.start, *sorted = c.sorted;
  const real ox = g.ox, oy = g.oy, oz = g.oz, inv = g.inv_size;
  const index_t nx = g.nx, ny = g.ny, nz = g.nz;

  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < ncell; ++k) count[k] = 0;

  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    const index_t cx = clamp_cell((x[i] - ox) * inv, nx);
    const index_t cy = clamp_cell((y[i] - oy) * inv, ny);
    const index_t cz = clamp_cell((z[i] - oz) * inv, nz);
    const index_t k = (pile ? pile[i] * pile_cells : 0) + (cz * ny + cy) * nx + cx;
    key[i] = k;
#pragma omp atomic update
    count[k] += 1;
  }

  exclusive_scan(count, start, ncell, c.scan, on_device);
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < ncell; ++k) count[k] = 0;  // reused as the fill cursor

  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    const index_t k = key[i];
    index_t slot;
#pragma omp atomic capture
    slot = count[k]++;
    sorted[start[k] + slot] = i;
  }

  // Atomics fill a cell in arbitrary order; ordering each cell by id makes the result unique.
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < ncell; ++k) {
    const index_t b = start[k], e = start[k + 1];
    for (index_t a = b + 1; a < e; ++a) {
      const index_t v = sorted[a];
      const index_t vid = id[v];
      index_t q = a - 1;
      while (q >= b && id[sorted[q]] > vid) {
        sorted[q + 1] = sorted[q];
        --q;
      }
      sorted[q + 1] = v;
    }
  }
}

index_t build_neighbors(const ParticleView& p, const CellGrid& g, const CellView& c, real skin,
                        const NeighborView& old, const NeighborView& fresh, bool history,
                        bool on_device) {
  (void)on_device;
  const index_t n = p.n, stride = fresh.stride, old_stride = old.stride;
  const real *x = p.x, *y = p.y, *z = p.z, *rad = p.radius;
  const index_t* id = p.id;
  const index_t *key = c.key, *start = c.start, *sorted = c.sorted;
  index_t *cnt = fresh.count, *idx = fresh.index, *pid = fresh.partner_id;
  real *nxx = fresh.xi_x, *nxy = fresh.xi_y, *nxz = fresh.xi_z;
  const index_t *ocnt = old.count, *opid = old.partner_id;
  const real *oxx = old.xi_x, *oxy = old.xi_y, *oxz = old.xi_z;
  const index_t nx = g.nx, ny = g.ny, nz = g.nz, pile_cells = g.ncell(), piles = g.piles;
  index_t most = 0;

  TAPDEM_PARALLEL_FOR_MAX(on_device, most)
  for (index_t i = 0; i < n; ++i) {
    const real xi = x[i], yi = y[i], zi = z[i], ri = rad[i];
    // The grain's pile's first cell and the cell's coordinates, in two integer divisions where
    // there were four: they are among the slowest instructions, and a rebuild visits every grain.
    const index_t ki = key[i];
    const index_t base = piles > 1 ? ki / pile_cells * pile_cells : 0;
    const index_t k = ki - base, layer = nx * ny;
    const index_t cz = k / layer, kr = k - cz * layer, cy = kr / nx, cx = kr - cy * nx;
    index_t m = 0;
    const index_t row = i * stride;
#if !TAPDEM_OFFLOAD
    // On the host the test has no branch: about one candidate in four is listed, so a branch on it
    // mispredicted at every few candidates. Every candidate is written at the row's next free slot
    // and kept by counting it; the hits are then put in partner-id order by rank. A row that
    // overflows is not ordered: the caller grows the rows and builds again.
    index_t spill = 0;  // where candidates go once the row is full
    auto take = [&](index_t j) {
      *(m < stride ? idx + row + m : &spill) = j;
      m += within_cut(i, xi, yi, zi, ri, j, x, y, z, rad, skin) ? 1 : 0;
    };
    // The candidates of the nine runs copied into one list in chunks of kSortedPad (the copy
    // past a run's end is overwritten by the next run or never read), then tested in one loop:
    // a loop per run exited unpredictably after its few grains, nine times a grain.
    constexpr index_t kMaxCandidates = 512;
    index_t cand[kMaxCandidates + kSortedPad];
    index_t nc = 0;
    bool fits = true;
#endif
    for (index_t dz = -1; dz <= 1; ++dz) {
      const index_t zz = cz + dz;
      if (zz < 0 || zz >= nz) continue;
      for (index_t dy = -1; dy <= 1; ++dy) {
        const index_t yy = cy + dy;
        if (yy < 0 || yy >= ny) continue;
        // The row's three cells lie next to each other in the sorted grains (x is the fastest
        // cell index): one run of candidates, where a loop per cell exited unpredictably after
        // its one or two grains.
        const index_t row0 = base + (zz * ny + yy) * nx;
        const index_t a0 = start[row0 + std::max<index_t>(cx - 1, 0)];
        const index_t a1 = start[row0 + std::min<index_t>(cx + 1, nx - 1) + 1];
#if !TAPDEM_OFFLOAD
        if (fits && nc + (a1 - a0) <= kMaxCandidates) {
          for (index_t o = 0; o < a1 - a0; o += kSortedPad)
            for (index_t q = 0; q < kSortedPad; ++q) cand[nc + o + q] = sorted[a0 + o + q];
          nc += a1 - a0;
          continue;
        }
        fits = false;  // a crowded stencil (a pile squeezed into few cells): run by run
        for (index_t a = a0; a < a1; ++a) take(sorted[a]);
#else
        for (index_t a = a0; a < a1; ++a) {
          const index_t j = sorted[a];
          if (!within_cut(i, xi, yi, zi, ri, j, x, y, z, rad, skin)) continue;
          // Insertion by partner id keeps the row sorted as it grows.
          if (m < stride) insert_by_id(idx + row, pid + row, m, j, id[j]);
          ++m;
        }
#endif
      }
    }
#if !TAPDEM_OFFLOAD
    for (index_t c = 0; c < nc; ++c) take(cand[c]);
    if (m <= stride) order_by_id(idx + row, pid + row, m, id);
#endif
    most = std::max(most, m);
    const index_t mm = m < stride ? m : stride;
    cnt[i] = mm;
    if (history) {
      // Both rows are sorted by partner id: one merge pass carries every surviving contact over.
      const index_t orow = i * old_stride, on = ocnt[i];
      index_t o = 0;
      for (index_t s = 0; s < mm; ++s) {
        const index_t want = pid[row + s];
        while (o < on && opid[orow + o] < want) ++o;
        if (o < on && opid[orow + o] == want) {
          nxx[row + s] = oxx[orow + o];
          nxy[row + s] = oxy[orow + o];
          nxz[row + s] = oxz[orow + o];
        } else {
          nxx[row + s] = nxy[row + s] = nxz[row + s] = real(0);
        }
      }
    }
  }
  return most;
}

index_t link_pairs(const ParticleView& p, const NeighborView& nl, const PairView& pv,
                   index_t* npairs, bool on_device) {
  (void)on_device;
  const index_t n = p.n, stride = nl.stride;
  const index_t* id = p.id;
  const index_t *cnt = nl.count, *idx = nl.index, *pid = nl.partner_id;
  index_t *lower = pv.lower, *offset = pv.offset, *pair = pv.pair;
  index_t *first = pv.first, *second = pv.second, *slot = pv.slot;
  const index_t cap = pv.capacity;

  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    const index_t row = i * stride, m = cnt[i], me = id[i];
    index_t lo = 0;
    while (lo < m && pid[row + lo] < me) ++lo;
    lower[i] = lo;
    offset[i] = m - lo;  // its upper slots, the pairs it owns
  }

  // Compact pairs are numbered grain by grain: an exclusive scan of the upper-slot counts.
  const index_t total = exclusive_scan(offset, offset, n, pv.scan, on_device);
  *npairs = total;

  index_t missing = 0;
  TAPDEM_PARALLEL_FOR_MAX(on_device, missing)
  for (index_t i = 0; i < n; ++i) {
    const index_t row = i * stride, m = cnt[i], me = id[i], lo = lower[i];
    index_t bad = 0;
    for (index_t s = 0; s < m; ++s) {
      // Every partner must list me back, or it misses the force: my place in its row (sorted by
      // partner id). A lower partner owns the pair: the slot points at its copy.
      const index_t j = idx[row + s], jrow = j * stride;
      index_t a = 0;
#if TAPDEM_OFFLOAD
      index_t b = cnt[j];
      while (a < b) {
        const index_t c = (a + b) / 2;
        if (pid[jrow + c] < me) a = c + 1;
        else b = c;
      }
#else
      // On the host, the same place (the lower bound of me in a sorted row) as the number of the
      // row's partners below me, counted over the whole row as vectors: a binary search's loads
      // depend on each other and its exit mispredicts.
      {
        const index_t cj = cnt[j];
        for (index_t c = 0; c < stride; ++c) a += ((c < cj) & (pid[jrow + c] < me)) ? 1 : 0;
      }
#endif
      const bool found = a < cnt[j] && pid[jrow + a] == me;
      bad += found ? 0 : 1;
      if (s < lo) {
        pair[row + s] = found && a >= lower[j] ? offset[j] + (a - lower[j]) : 0;
        continue;
      }
      const index_t k = offset[i] + (s - lo);
      pair[row + s] = k;
      if (k >= cap) continue;  // only a corrupted (asymmetric) list gets here; the caller reports it
      first[k] = i;
      second[k] = j;
      slot[k] = row + s;
    }
    missing = std::max(missing, bad);
  }
  return missing;
}

index_t link_cross_pairs(const PairView& pv, index_t n, const index_t* split, int threads,
                         index_t reach, index_t* cross, index_t* slot_of, index_t max, bool* linked) {
  *linked = false;
  const index_t np = pv.npairs, stride = pv.stride;
  const index_t *second = pv.second, *offset = pv.offset, *lower = pv.lower;
  index_t* pair = pv.pair;
  if (threads < 2 || np == 0) return 0;
  auto thread_of = [&](index_t i) {
    return static_cast<index_t>(std::upper_bound(split, split + threads + 1, i) - split) - 1;
  };
  // A crossing pair's grains lie within `reach` of each other, and so of a cut between them: only
  // the pairs of owners near a cut need a look (windows in cut order, overlaps looked at once).
  index_t count = 0;
  auto visit = [&](bool write) {
    index_t done = 0;  // the owners below it have been looked at
    for (int t = 1; t < threads; ++t) {
      const index_t lo = reach < 0 ? 0 : split[t] - reach;
      const index_t hi = reach < 0 ? n : std::min<index_t>(n, split[t] + reach);
      for (index_t i = std::max(lo, done); i < hi; ++i) {
        const index_t ti = thread_of(i), end = i + 1 < n ? offset[i + 1] : np;
        for (index_t k = offset[i]; k < end; ++k) {
          const index_t j = second[k];
          if (thread_of(j) == ti) continue;
          if (write) {
            // The partner's slot of this pair: one of its lower slots (the owner has the lower id).
            const index_t row = j * stride;
            index_t s = 0;
            while (s < lower[j] && pair[row + s] != k) ++s;
            cross[count] = k;
            slot_of[count] = s < lower[j] ? row + s : -1;  // -1 only for an asymmetric list
            if (s < lower[j]) pair[row + s] = np + count;
          }
          ++count;
        }
      }
      done = std::max(done, hi);
    }
  };
  visit(false);
  const index_t need = count;
  if (need == 0 || need > max || np + need > pv.capacity) return need;
  count = 0;
  visit(true);
  *linked = true;
  return need;
}

void unlink_cross_pairs(const PairView& pv, const index_t* cross, const index_t* slot_of, index_t count) {
  for (index_t e = 0; e < count; ++e)
    if (slot_of[e] >= 0) pv.pair[slot_of[e]] = cross[e];
}

void pair_history_from_slots(const NeighborView& nl, const PairView& pv, bool on_device) {
  (void)on_device;
  const index_t np = pv.npairs;
  const index_t* slot = pv.slot;
  const real *sx = nl.xi_x, *sy = nl.xi_y, *sz = nl.xi_z;
  real *px = pv.xi_x, *py = pv.xi_y, *pz = pv.xi_z;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < np; ++k) {
    px[k] = sx[slot[k]];
    py[k] = sy[slot[k]];
    pz[k] = sz[slot[k]];
  }
}

void pair_history_to_slots(const NeighborView& nl, const PairView& pv, bool on_device) {
  (void)on_device;
  const index_t np = pv.npairs;
  const index_t* slot = pv.slot;
  real *sx = nl.xi_x, *sy = nl.xi_y, *sz = nl.xi_z;
  const real *px = pv.xi_x, *py = pv.xi_y, *pz = pv.xi_z;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < np; ++k) {
    sx[slot[k]] = px[k];
    sy[slot[k]] = py[k];
    sz[slot[k]] = pz[k];
  }
}

void mark_reference_positions(const ParticleView& p, bool on_device) {
  (void)on_device;
  const index_t n = p.n;
  const real *x = p.x, *y = p.y, *z = p.z;
  real *x0 = p.x0, *y0 = p.y0, *z0 = p.z0;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t i = 0; i < n; ++i) {
    x0[i] = x[i];
    y0[i] = y[i];
    z0[i] = z[i];
  }
}

index_t near_side_wall(const ParticleView& p, const WallHistoryView& wh, real radius, real skin,
                       index_t* out) {
  const index_t n = p.n;
  const real *x0 = p.x0, *y0 = p.y0, *rad = p.radius;
  index_t m = 0;
  for (index_t i = 0; i < n; ++i) {
    // The force kernel's test is x^2 + y^2 > (R - r)^2; with skin = 0 this is the same test on
    // the same values (the list is then rebuilt whenever a grain moves).
    const real lim = radius - rad[i] - skin;
    bool near = !(lim > real(0)) || x0[i] * x0[i] + y0[i] * y0[i] > lim * lim;
    // The kernel's own history test, so a grain it would clear (a -0 too) is listed.
    const std::size_t h = static_cast<std::size_t>(kWallSide) * n + i;
    if (wh.xi_x != nullptr && history_set(wh.xi_x[h], wh.xi_y[h], wh.xi_z[h])) near = true;
    out[m] = i;
    m += near ? 1 : 0;
  }
  return m;
}

void gather_real(const real* src, real* dst, const index_t* perm, index_t n, index_t width,
                 bool on_device) {
  (void)on_device;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < n; ++k)
    for (index_t w = 0; w < width; ++w) dst[k * width + w] = src[perm[k] * width + w];
}

void gather_index(const index_t* src, index_t* dst, const index_t* perm, index_t n,
                  index_t width, bool on_device) {
  (void)on_device;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < n; ++k)
    for (index_t w = 0; w < width; ++w) dst[k * width + w] = src[perm[k] * width + w];
}

void gather_double(const double* src, double* dst, const index_t* perm, index_t n,
                   bool on_device) {
  (void)on_device;
  TAPDEM_PARALLEL_FOR(on_device)
  for (index_t k = 0; k < n; ++k) dst[k] = src[perm[k]];
}

}  // namespace tapdem
