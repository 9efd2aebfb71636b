// Sorted-cell neighbor lists against an O(N^2) brute force on random, dense and degenerate
// configurations, the carry-over of contact history by partner id, and the chunked scan that
// numbers cells and pairs.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <iostream>
#include <random>
#include <set>
#include <vector>

#include "kernels/kernel_support.hpp"
#include "kernels/neighbor.hpp"
#include "kernels/reduce.hpp"

namespace tapdem {
namespace {

void expect_matches_brute_force(Cloud& c, real skin, const char* what, index_t max_cells = 100000,
                                index_t stride = 64) {
  const index_t n = static_cast<index_t>(c.x.size());
  Lists old(n, stride), fresh(n, stride);
  const index_t most = build(c, skin, old, fresh, max_cells);
  ASSERT_LE(most, stride) << what;
  long pairs = 0, mismatches = 0;
  for (index_t i = 0; i < n; ++i) {
    std::set<index_t> brute;
    for (index_t j = 0; j < n; ++j) {
      if (j == i) continue;
      const double dx = c.x[i] - c.x[j], dy = c.y[i] - c.y[j], dz = c.z[i] - c.z[j];
      const double cut = c.r[i] + c.r[j] + skin;
      if (dx * dx + dy * dy + dz * dz < cut * cut) brute.insert(c.id[j]);
    }
    std::set<index_t> listed(fresh.pid.begin() + i * stride, fresh.pid.begin() + i * stride + fresh.count[i]);
    pairs += static_cast<long>(brute.size());
    if (brute != listed) ++mismatches;
    // Rows are sorted by partner id (the force sum order relies on it).
    EXPECT_TRUE(std::is_sorted(fresh.pid.begin() + i * stride, fresh.pid.begin() + i * stride + fresh.count[i]));
    for (index_t s = 0; s < fresh.count[i]; ++s)
      EXPECT_EQ(c.id[fresh.index[i * stride + s]], fresh.pid[i * stride + s]);
  }
  std::cout << "[neighbor] " << what << ": n = " << n << ", listed pairs = " << pairs
            << ", rows differing from brute force = " << mismatches << " (tolerance 0)\n";
  EXPECT_EQ(mismatches, 0) << what;
}

// `count` grains of radius 0.5 mm within a 0.2 mm cube, all mutual neighbours; grain i gets id
// (i * id_step) % count, so ids do not follow memory order.
Cloud clump(int count, unsigned seed, int id_step) {
  Cloud c;
  std::mt19937_64 gen(seed);
  std::uniform_real_distribution<double> u(0, 2e-4);
  for (int i = 0; i < count; ++i) c.add(u(gen), u(gen), u(gen), 0.5e-3, (i * id_step) % count);
  return c;
}

// Touching 1 mm grains on a 12 x 12 x 12 lattice, each jittered by up to 10 um.
Cloud jittered_lattice(unsigned seed) {
  Cloud c;
  std::mt19937_64 gen(seed);
  std::uniform_real_distribution<double> j(-1e-5, 1e-5);
  int k = 0;
  for (int a = 0; a < 12; ++a)
    for (int b = 0; b < 12; ++b)
      for (int d = 0; d < 12; ++d) c.add(a * 1e-3 + j(gen), b * 1e-3 + j(gen), d * 1e-3 + j(gen), 0.5e-3, k++);
  return c;
}

TEST(NeighborList, RandomMatchesBruteForce) {
  Cloud c;
  std::mt19937_64 gen(1);
  std::uniform_real_distribution<double> u(-0.01, 0.01), uz(0, 0.03), ur(0.0004, 0.0006);
  for (int i = 0; i < 1500; ++i) c.add(u(gen), u(gen), uz(gen), ur(gen), (i * 7919) % 1500);
  expect_matches_brute_force(c, 0.0003, "random polydisperse");
}

TEST(NeighborList, DenseMatchesBruteForce) {
  Cloud c = jittered_lattice(2);
  expect_matches_brute_force(c, 0.25e-3, "dense lattice, touching grains");
}

TEST(NeighborList, AllInOneCellMatchesBruteForce) {
  Cloud c;
  std::mt19937_64 gen(3);
  std::uniform_real_distribution<double> u(0, 2e-4);
  for (int i = 0; i < 40; ++i) c.add(u(gen), u(gen), u(gen), 0.5e-3, 39 - i);
  expect_matches_brute_force(c, 0.1e-3, "all grains in one cell");
  expect_matches_brute_force(c, 0.1e-3, "all grains in one cell, rows exactly full", 100000, 39);
}

TEST(NeighborList, RowsLongerThanTheRankBufferAndOverflowingRows) {
  // 100 mutual neighbours: rows of 99 partners, more than the host's rank ordering takes (64), so
  // they are ordered by its insertion instead.
  Cloud c = clump(100, 5, 37);
  expect_matches_brute_force(c, 0.1e-3, "99 partners a row", 100000, 128);
  // Rows exactly full: no candidate tested after the last hit may take its slot.
  expect_matches_brute_force(c, 0.1e-3, "99 partners in rows of 99", 100000, 99);
  // Rows too short for them: the count says by how much, so the caller can grow the rows.
  const index_t n = static_cast<index_t>(c.x.size());
  for (const index_t stride : {16, 1}) {
    Lists old(n, stride), fresh(n, stride);
    EXPECT_EQ(build(c, 0.1e-3, old, fresh), 99) << "stride " << stride;
  }
}

TEST(NeighborList, StencilsWithMoreCandidatesThanTheHostGathers) {
  // The host build gathers up to 512 candidates a grain into one list; beyond that it tests the
  // rest run by run. 700 mutual neighbours in one cell: every candidate past the list.
  Cloud c = clump(700, 6, 311);
  expect_matches_brute_force(c, 0.1e-3, "699 partners a row, one cell", 100000, 704);
  // A lattice on an 8-cell grid: each stencil holds the whole pile, 1,728 candidates, so its first
  // run (432) goes into the list and the later ones are tested run by run.
  Cloud d = jittered_lattice(7);
  expect_matches_brute_force(d, 0.25e-3, "lattice on an 8-cell grid", 8);
}

TEST(NeighborList, GrainsExactlyOnCellFaces) {
  // Pitch equal to the cell edge puts every grain on a face of the grid.
  Cloud c;
  const double cut = 2 * 0.5e-3 + 0.25e-3;
  int k = 0;
  for (int a = 0; a < 8; ++a)
    for (int b = 0; b < 8; ++b)
      for (int d = 0; d < 8; ++d) c.add(a * cut, b * cut, d * cut, 0.5e-3, k++);
  expect_matches_brute_force(c, 0.25e-3, "grains on cell faces");
}

TEST(NeighborList, TallMostlyEmptyDomain) {
  // A pile at the bottom of a 0.6 m silo plus a few grains flying near the top.
  Cloud c;
  std::mt19937_64 gen(4);
  std::uniform_real_distribution<double> u(-0.011, 0.011), uz(0, 0.01);
  for (int i = 0; i < 800; ++i) c.add(u(gen), u(gen), uz(gen), 0.5e-3, i);
  c.add(0, 0, 0.6, 0.5e-3, 800);
  c.add(0.0005, 0, 0.6008, 0.5e-3, 801);
  c.add(0, 0, 0.3, 0.5e-3, 802);
  expect_matches_brute_force(c, 0.25e-3, "tall mostly empty domain");
  // With too few cells for the box, the grid coarsens and stays correct.
  expect_matches_brute_force(c, 0.25e-3, "tall domain, 500-cell limit", 500);
}

TEST(NeighborList, HistoryCarriedOverByPartnerId) {
  Cloud c;
  for (int i = 0; i < 5; ++i) c.add(i * 0.9e-3, 0, 0, 0.5e-3, 10 * i);
  const index_t n = 5;
  Lists a(n, 8), b(n, 8);
  build(c, 0.2e-3, b, a, 1000);
  // Tag every slot's history with a code of (owner id, partner id).
  for (index_t i = 0; i < n; ++i)
    for (index_t s = 0; s < a.count[i]; ++s) a.hx[i * 8 + s] = real(c.id[i] * 1000 + a.pid[i * 8 + s]);
  // Grain 4 moves away from 3 and a new grain arrives next to 0.
  c.x[4] = 10e-3;
  c.add(-0.9e-3, 0, 0, 0.5e-3, 5);
  Lists a2(n + 1, 8), b2(n + 1, 8);
  for (index_t i = 0; i < n; ++i) {
    a2.count[i] = a.count[i];
    for (index_t s = 0; s < 8; ++s) {
      a2.pid[i * 8 + s] = a.pid[i * 8 + s];
      a2.hx[i * 8 + s] = a.hx[i * 8 + s];
    }
  }
  build(c, 0.2e-3, a2, b2, 1000);
  int carried = 0, fresh = 0;
  for (index_t i = 0; i < n + 1; ++i)
    for (index_t s = 0; s < b2.count[i]; ++s) {
      const bool old_pair = i < n && c.id[i] != 5 && b2.pid[i * 8 + s] != 5;
      if (old_pair) {
        EXPECT_EQ(b2.hx[i * 8 + s], real(c.id[i] * 1000 + b2.pid[i * 8 + s]));
        ++carried;
      } else {
        EXPECT_EQ(b2.hx[i * 8 + s], 0);
        ++fresh;
      }
    }
  std::cout << "[neighbor] history: carried " << carried << " slots, new " << fresh << "\n";
  EXPECT_EQ(carried, 6);  // pairs (0,10),(10,20),(20,30) in both directions
  EXPECT_EQ(fresh, 2);    // the new pair (5,0) both ways
}

// The compact pair list that the force loop runs over: every listed pair exactly once, owned by its
// lower-id grain, and every slot of both grains pointing at it; histories survive the round trip
// between slots and pairs.
TEST(NeighborList, CompactPairsCoverEverySlotOnce) {
  Cloud c;
  std::mt19937_64 gen(5);
  std::uniform_real_distribution<double> u(-0.004, 0.004), uz(0, 0.01), ur(0.0004, 0.0006);
  for (int i = 0; i < 800; ++i) c.add(u(gen), u(gen), uz(gen), ur(gen), (i * 389) % 800);
  const index_t n = static_cast<index_t>(c.x.size()), stride = 64;
  Lists old(n, stride), fresh(n, stride);
  ASSERT_LE(build(c, 0.0002, old, fresh), stride);
  const std::size_t slots = static_cast<std::size_t>(n) * stride, cap = slots / 2 + 1;
  std::vector<index_t> lower(n), offset(n + 1), pair(slots), first(cap), second(cap), slot(cap);
  std::vector<index_t> scan(scan_partials(n));
  std::vector<real> px(cap), py(cap), pz(cap);
  PairView pv;
  pv.stride = stride;
  pv.capacity = static_cast<index_t>(cap);
  pv.lower = lower.data(); pv.offset = offset.data(); pv.pair = pair.data();
  pv.first = first.data(); pv.second = second.data(); pv.slot = slot.data();
  pv.scan = scan.data();
  pv.xi_x = px.data(); pv.xi_y = py.data(); pv.xi_z = pz.data();
  index_t np = -1;
  ParticleView p = c.view();
  EXPECT_EQ(link_pairs(p, fresh.view(), pv, &np, false), 0);
  pv.npairs = np;
  long listed = 0;
  for (index_t i = 0; i < n; ++i) listed += fresh.count[i];
  EXPECT_EQ(2L * np, listed);
  std::vector<int> refs(static_cast<std::size_t>(np), 0);
  long wrong = 0;
  for (index_t i = 0; i < n; ++i)
    for (index_t s = 0; s < fresh.count[i]; ++s) {
      const index_t k = pair[i * stride + s], j = fresh.index[i * stride + s];
      if (k < 0 || k >= np) { ++wrong; continue; }
      ++refs[static_cast<std::size_t>(k)];
      const bool owner = c.id[i] < c.id[j];
      if (owner ? !(first[k] == i && second[k] == j && slot[k] == i * stride + s)
                : !(first[k] == j && second[k] == i))
        ++wrong;
      if ((s < lower[i]) == owner) ++wrong;  // a row's lower-id partners come first
    }
  const long not_twice = std::count_if(refs.begin(), refs.end(), [](int r) { return r != 2; });
  std::cout << "[neighbor] compact pairs: " << np << " pairs for " << listed << " slots; slots pointing "
            << "wrong " << wrong << ", pairs not referenced from both sides " << not_twice << " (tolerance 0)\n";
  EXPECT_EQ(wrong, 0);
  EXPECT_EQ(not_twice, 0);
  // Each grain's run of owned pairs starts where the previous grain's ends; the last ends at np.
  long bad_offsets = offset[0] != 0 || offset[n] != np;
  for (index_t i = 0; i < n; ++i) bad_offsets += offset[i + 1] - offset[i] != fresh.count[i] - lower[i];
  EXPECT_EQ(bad_offsets, 0);
  // Tag each owner slot, copy into the pairs, clear the slots, copy back.
  for (index_t k = 0; k < np; ++k) fresh.hx[slot[k]] = real(k + 1);
  pair_history_from_slots(fresh.view(), pv, false);
  std::fill(fresh.hx.begin(), fresh.hx.end(), real(0));
  pair_history_to_slots(fresh.view(), pv, false);
  long lost = 0;
  for (index_t k = 0; k < np; ++k) lost += px[k] != real(k + 1) || fresh.hx[slot[k]] != real(k + 1);
  EXPECT_EQ(lost, 0);
}

// The side wall's near list (WallHistoryView::side_near) lets the force kernel test only its
// grains, so it must hold every grain that can touch the wall before the next list build: any
// grain moved by up to half the skin from where the list was judged (here straight at the wall,
// the worst case, and in random directions), and every grain holding a side-wall history
// wherever it is. With no skin it is the kernel's own test on the same values. Tolerance 0: a
// grain missed is a lost contact.
TEST(NeighborList, NearSideWallHoldsEveryGrainThatCanTouchIt) {
  std::mt19937_64 gen(29);
  std::uniform_real_distribution<double> u(0, 1);
  const double R = 0.012, skin = 5.1e-5;
  const index_t n = 20000;
  Cloud c;
  std::vector<real> hx(3 * n, 0), hy(3 * n, 0), hz(3 * n, 0);
  for (index_t i = 0; i < n; ++i) {
    const double r = u(gen) < 0.5 ? 5e-4 : 6e-4;
    // Half the grains within a few skins of the wall, where the list's edge lies.
    const double rho = u(gen) < 0.5 ? (R - r) * std::sqrt(u(gen)) : R - r - 4 * skin * u(gen) + skin * u(gen);
    const double phi = 2 * M_PI * u(gen);
    c.add(rho * std::cos(phi), rho * std::sin(phi), 0.01 * u(gen), r, i);
    c.x0.back() = c.x.back();
    c.y0.back() = c.y.back();
  }
  // A few grains far from the wall still hold a history (one component each; a -0 counts too).
  for (index_t i = 0; i < n; i += 997) (i % 3 == 0 ? hx : i % 3 == 1 ? hy : hz)[kWallSide * n + i] = i % 2 ? -0.0 : 1e-9;
  WallHistoryView wh;
  wh.n = n;
  wh.xi_x = hx.data(); wh.xi_y = hy.data(); wh.xi_z = hz.data();
  long missed = 0, touching = 0, hist_missed = 0;
  index_t listed_count = 0;
  for (const double sk : {skin, 0.0}) {
    std::vector<index_t> list(n, -1);
    const index_t m = near_side_wall(c.view(), wh, static_cast<real>(R), static_cast<real>(sk), list.data());
    const std::set<index_t> listed(list.begin(), list.begin() + m);
    EXPECT_TRUE(std::is_sorted(list.begin(), list.begin() + m));
    EXPECT_EQ(listed.size(), static_cast<std::size_t>(m));
    if (sk > 0) listed_count = m;
    for (index_t i = 0; i < n; i += 997) hist_missed += !listed.count(i);
    for (const int how : {0, 1, 2}) {
      for (index_t i = 0; i < n; ++i) {
        // 0: where the list was judged; 1: half the skin straight out; 2: half the skin at random.
        const double rho0 = std::hypot(c.x0[i], c.y0[i]);
        double ex = c.x0[i] / rho0, ey = c.y0[i] / rho0;
        if (how == 2) {
          const double a = 2 * M_PI * u(gen);
          ex = std::cos(a);
          ey = std::sin(a);
        }
        const double step = how == 0 ? 0.0 : 0.5 * sk;
        const real x = static_cast<real>(c.x0[i] + step * ex), y = static_cast<real>(c.y0[i] + step * ey);
        const real lim = static_cast<real>(R) - c.r[i];
        if (x * x + y * y > lim * lim) {  // the force kernel's side-wall test
          ++touching;
          missed += !listed.count(i);
        }
      }
    }
  }
  std::cout << "[neighbor] side wall's near list: " << listed_count << " of " << n
            << " grains at a skin of 51 um; grains touching after moving up to half the skin: " << touching
            << ", of them not listed: " << missed << "; grains with a history not listed: " << hist_missed
            << " (tolerance 0)\n";
  EXPECT_GT(touching, 1000);
  EXPECT_EQ(missed, 0);
  EXPECT_EQ(hist_missed, 0);
  // A filter, not everything: the grains far from the wall are left out.
  EXPECT_LT(listed_count, n * 3 / 4);
}

// The three-loop scan against a serial one: sizes at and around the chunk edges, in place and not,
// on one thread and on all of them (integer sums: equal, not close).
TEST(Scan, ChunkedScanEqualsTheSerialScan) {
  std::mt19937_64 gen(11);
  std::uniform_int_distribution<index_t> val(0, 40);
  long wrong = 0, cases = 0;
  for (const index_t n : {0, 1, 7, kScanChunk - 1, kScanChunk, kScanChunk + 1, 3 * kScanChunk + 7, 200003}) {
    std::vector<index_t> in(static_cast<std::size_t>(n));
    for (auto& v : in) v = val(gen);
    std::vector<index_t> want(static_cast<std::size_t>(n) + 1, 0);
    for (index_t k = 0; k < n; ++k) want[k + 1] = want[k] + in[k];
    for (const bool one_thread : {true, false}) {
      const bool was = g_host_parallel;
      g_host_parallel = !one_thread;
      std::vector<index_t> partial(static_cast<std::size_t>(scan_partials(n)), -1);
      std::vector<index_t> out(static_cast<std::size_t>(n) + 1, -1);
      const index_t total = exclusive_scan(in.data(), out.data(), n, partial.data(), false);
      std::vector<index_t> same(in);
      same.push_back(-1);
      const index_t total2 = exclusive_scan(same.data(), same.data(), n, partial.data(), false);
      g_host_parallel = was;
      wrong += total != want[n] || total2 != want[n] || out != want || same != want;
      cases += 2;
    }
  }
  std::cout << "[scan] " << cases << " scans at 8 sizes up to 200,003, separate and in place, 1 and "
            << "all threads; differing from the serial scan: " << wrong << " (tolerance 0)\n";
  EXPECT_EQ(wrong, 0);
}

}  // namespace
}  // namespace tapdem
