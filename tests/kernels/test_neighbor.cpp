// Sorted-cell neighbor lists against an O(N^2) brute force on random, dense and degenerate
// configurations, and the carry-over of contact history by partner id.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <iostream>
#include <random>
#include <set>
#include <vector>

#include "kernels/neighbor.hpp"

namespace tapdem {
namespace {

struct Cloud {
  std::vector<real> x, y, z, r, x0, y0, z0;
  std::vector<index_t> id;
  ParticleView view() {
    ParticleView p;
    p.n = static_cast<index_t>(x.size());
    p.x = x.data(); p.y = y.data(); p.z = z.data(); p.radius = r.data(); p.id = id.data();
    p.x0 = x0.data(); p.y0 = y0.data(); p.z0 = z0.data();
    return p;
  }
  void add(double a, double b, double c, double rad, index_t i) {
    x.push_back(a); y.push_back(b); z.push_back(c); r.push_back(rad); id.push_back(i);
    x0.push_back(0); y0.push_back(0); z0.push_back(0);
  }
};

struct Lists {
  index_t stride;
  std::vector<index_t> count, index, pid;
  std::vector<real> hx, hy, hz;
  Lists(index_t n, index_t s) : stride(s), count(n), index(n * s), pid(n * s), hx(n * s), hy(n * s), hz(n * s) {}
  NeighborView view() {
    NeighborView v;
    v.n = static_cast<index_t>(count.size());
    v.stride = stride;
    v.count = count.data(); v.index = index.data(); v.partner_id = pid.data();
    v.xi_x = hx.data(); v.xi_y = hy.data(); v.xi_z = hz.data();
    return v;
  }
};

// Builds the list with the kernels; returns the largest count seen.
index_t build(Cloud& c, real skin, Lists& old, Lists& fresh, index_t max_cells = 100000) {
  ParticleView p = c.view();
  real lo[3], hi[3];
  bounding_box(p, lo, hi, false);
  real rmax = *std::max_element(c.r.begin(), c.r.end());
  CellGrid g = make_grid(lo, hi, 2 * rmax + skin, max_cells);
  const index_t n = p.n;
  std::vector<index_t> key(n), count(max_cells), start(max_cells + 1), sorted(n);
  CellView cv{n, max_cells, key.data(), count.data(), start.data(), sorted.data()};
  bin_particles(p, g, cv, false);
  return build_neighbors(p, g, cv, skin, old.view(), fresh.view(), true, false);
}

void expect_matches_brute_force(Cloud& c, real skin, const char* what, index_t max_cells = 100000) {
  const index_t n = static_cast<index_t>(c.x.size());
  Lists old(n, 64), fresh(n, 64);
  const index_t most = build(c, skin, old, fresh, max_cells);
  ASSERT_LE(most, 64) << what;
  long pairs = 0, mismatches = 0;
  for (index_t i = 0; i < n; ++i) {
    std::set<index_t> brute;
    for (index_t j = 0; j < n; ++j) {
      if (j == i) continue;
      const double dx = c.x[i] - c.x[j], dy = c.y[i] - c.y[j], dz = c.z[i] - c.z[j];
      const double cut = c.r[i] + c.r[j] + skin;
      if (dx * dx + dy * dy + dz * dz < cut * cut) brute.insert(c.id[j]);
    }
    std::set<index_t> listed(fresh.pid.begin() + i * 64, fresh.pid.begin() + i * 64 + fresh.count[i]);
    pairs += static_cast<long>(brute.size());
    if (brute != listed) ++mismatches;
    // Rows are sorted by partner id (the force sum order relies on it).
    EXPECT_TRUE(std::is_sorted(fresh.pid.begin() + i * 64, fresh.pid.begin() + i * 64 + fresh.count[i]));
    for (index_t s = 0; s < fresh.count[i]; ++s)
      EXPECT_EQ(c.id[fresh.index[i * 64 + s]], fresh.pid[i * 64 + s]);
  }
  std::cout << "[neighbor] " << what << ": n = " << n << ", listed pairs = " << pairs
            << ", rows differing from brute force = " << mismatches << " (tolerance 0)\n";
  EXPECT_EQ(mismatches, 0) << what;
}

TEST(NeighborList, RandomMatchesBruteForce) {
  Cloud c;
  std::mt19937_64 gen(1);
  std::uniform_real_distribution<double> u(-0.01, 0.01), uz(0, 0.03), ur(0.0004, 0.0006);
  for (int i = 0; i < 1500; ++i) c.add(u(gen), u(gen), uz(gen), ur(gen), (i * 7919) % 1500);
  expect_matches_brute_force(c, 0.0003, "random polydisperse");
}

TEST(NeighborList, DenseMatchesBruteForce) {
  Cloud c;
  std::mt19937_64 gen(2);
  std::uniform_real_distribution<double> j(-1e-5, 1e-5);
  int k = 0;
  for (int a = 0; a < 12; ++a)
    for (int b = 0; b < 12; ++b)
      for (int d = 0; d < 12; ++d) c.add(a * 1e-3 + j(gen), b * 1e-3 + j(gen), d * 1e-3 + j(gen), 0.5e-3, k++);
  expect_matches_brute_force(c, 0.25e-3, "dense lattice, touching grains");
}

TEST(NeighborList, AllInOneCellMatchesBruteForce) {
  Cloud c;
  std::mt19937_64 gen(3);
  std::uniform_real_distribution<double> u(0, 2e-4);
  for (int i = 0; i < 40; ++i) c.add(u(gen), u(gen), u(gen), 0.5e-3, 39 - i);
  expect_matches_brute_force(c, 0.1e-3, "all grains in one cell");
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

}  // namespace
}  // namespace tapdem
