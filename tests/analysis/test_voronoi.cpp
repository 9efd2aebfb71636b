// Voronoi packing fraction: lattice values, volume closure, layer and wall-band rules, and the
// slab/threaded tessellation against the single Voro++ container.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <ctime>
#include <cstring>
#include <iomanip>
#include <iostream>
#include <numbers>
#include <random>
#include <vector>

#include "analysis/voronoi.hpp"

namespace tapdem::analysis {
namespace {

constexpr double kSiloRadius = 12e-3;  // the paper's silo, D = 2.4 cm
const double kPhiSC = std::numbers::pi / 6;
const double kPhiFCC = std::numbers::pi / (3 * std::numbers::sqrt2);

enum class Lattice { sc, fcc };

struct LatticeSpec {
  Lattice kind = Lattice::fcc;
  double d = 1e-3;            // nearest-neighbour distance
  double radius = 0.5e-3;     // grain radius (second species when bidisperse)
  double radius_b = 0;        // > 0: every other grain gets this radius
  double silo = kSiloRadius;  // centres stay within silo - max radius
  double floor = 0, height = 10e-3;
  double jitter = 0;  // uniform +- jitter on each coordinate
  unsigned seed = 1;
};

Frame lattice(const LatticeSpec& s) {
  std::vector<std::array<double, 3>> basis;
  double a;
  if (s.kind == Lattice::sc) {
    a = s.d;
    basis = {{0, 0, 0}};
  } else {
    a = s.d * std::numbers::sqrt2;
    basis = {{0, 0, 0}, {0.5, 0.5, 0}, {0.5, 0, 0.5}, {0, 0.5, 0.5}};
  }
  const double r_max = std::max(s.radius, s.radius_b);
  std::mt19937_64 rng(s.seed);
  std::uniform_real_distribution<double> u(-s.jitter, s.jitter);
  Frame f;
  f.container_radius = s.silo;
  f.floor_z = s.floor;
  const int m = static_cast<int>(std::ceil(s.silo / a)) + 1;
  const int layers = static_cast<int>(std::ceil(s.height / a)) + 1;
  for (int k = 0; k < layers; ++k)
    for (int j = -m; j <= m; ++j)
      for (int i = -m; i <= m; ++i)
        for (const auto& b : basis) {
          const double x = (i + b[0]) * a + u(rng), y = (j + b[1]) * a + u(rng);
          const double z = s.floor + r_max + s.jitter + (k + b[2]) * a + u(rng);
          if (std::hypot(x, y) > s.silo - r_max - s.jitter || z > s.floor + s.height) continue;
          const bool second = s.radius_b > 0 && f.size() % 2 == 1;
          f.x.push_back(x), f.y.push_back(y), f.z.push_back(z);
          f.radius.push_back(second ? s.radius_b : s.radius);
          f.id.push_back(static_cast<std::int32_t>(f.size()));
        }
  return f;
}

// The paper's grains in a looser FCC: 1.00/1.02 mm diameters, 1.05 mm spacing, 0.02 mm jitter.
LatticeSpec jittered(double silo, double height, unsigned seed) {
  LatticeSpec s;
  s.d = 1.05e-3, s.radius = 0.50e-3, s.radius_b = 0.51e-3, s.jitter = 0.02e-3;
  s.silo = silo, s.height = height, s.seed = seed;
  return s;
}

double max_relative_difference(const std::vector<double>& a, const std::vector<double>& b) {
  EXPECT_EQ(a.size(), b.size());
  double worst = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (std::isnan(a[i]) && std::isnan(b[i])) continue;
    worst = std::max(worst, std::abs(a[i] - b[i]) / std::abs(b[i]));
    if (!(std::abs(a[i] - b[i]) <= std::abs(b[i]))) return INFINITY;  // one side NaN
  }
  return worst;
}

TEST(Voronoi, CellVolumesFillTheSilo) {
  const Frame f = lattice(jittered(kSiloRadius, 15e-3, 7));
  for (bool single : {true, false}) {
    VoronoiStats st;
    const auto vol = cell_volumes(f, kSiloRadius, 0.0, {.single_container = single}, &st);
    double sum = 0;
    for (double v : vol) sum += v;
    const double bounded = std::numbers::pi * kSiloRadius * kSiloRadius * (st.box_top - st.box_bottom);
    const double ratio = sum / bounded;
    // wall_cylinder cuts each wall cell with the tangent plane at the point nearest the centre,
    // so the union of cells is a circumscribed polygon, slightly larger than the cylinder.
    std::cout << (single ? "single" : "slabs ") << " grains " << f.size() << " sum V / (pi R^2 H) = "
              << ratio << "  expected in [1, 1.003]\n";
    EXPECT_EQ(st.failed_cells, 0);
    EXPECT_GE(ratio, 1.0);
    EXPECT_LE(ratio, 1.003);
  }
}

void expect_lattice_phi(const LatticeSpec& s, const LayerSpec& layers, double expected) {
  const Frame f = lattice(s);
  for (bool radical : {false, true}) {
    const LayerResult r = analyse_layers(f, layers, s.silo, s.floor, {.radical = radical});
    ASSERT_EQ(static_cast<int>(r.phi.size()), layers.n);
    for (int k = 0; k < layers.n; ++k) {
      const double err = std::abs(r.phi[k] / expected - 1);
      std::cout << (radical ? "radical" : "plain  ") << " layer " << k << " grains " << r.grains[k]
                << " phi " << r.phi[k] << " expected " << expected << " rel err " << err
                << " tol 2e-3\n";
      EXPECT_GT(r.grains[k], 100);
      EXPECT_LE(err, 2e-3);
    }
    EXPECT_EQ(r.failed_cells, 0);
  }
}

TEST(Voronoi, SimpleCubicGivesPiOverSix) {
  LatticeSpec s;
  s.kind = Lattice::sc, s.d = 1e-3, s.radius = 0.5e-3, s.height = 12e-3;
  expect_lattice_phi(s, {.z_min = 3e-3, .z_max = 9e-3, .n = 3, .wall_band = 2e-3}, kPhiSC);
}

TEST(Voronoi, FccGivesPiOverThreeRootTwo) {
  LatticeSpec s;
  s.kind = Lattice::fcc, s.d = 1e-3, s.radius = 0.5e-3, s.height = 12e-3;
  expect_lattice_phi(s, {.z_min = 3e-3, .z_max = 9e-3, .n = 4, .wall_band = 2e-3}, kPhiFCC);
}

TEST(Voronoi, LabelsAreHalfOpenAtLayerBoundaries) {
  const LayerSpec spec{.z_min = 0.006875, .z_max = 0.11, .n = 15, .wall_band = 2e-3};
  Frame f;
  auto add = [&](double z) {
    f.x.push_back(1e-3), f.y.push_back(0), f.z.push_back(z), f.radius.push_back(0.5e-3);
    f.id.push_back(static_cast<std::int32_t>(f.size()));
  };
  for (int k = 0; k <= spec.n; ++k) {
    add(spec.lower(k));                                // on the boundary: the upper slab
    add(std::nextafter(spec.lower(k), -INFINITY));     // just below: the lower slab
  }
  const auto label = layer_labels(f, spec, kSiloRadius);
  for (int k = 0; k <= spec.n; ++k) {
    const int on = label[2 * k], below = label[2 * k + 1];
    EXPECT_EQ(on, k < spec.n ? k : -1) << "grain on boundary " << k;
    EXPECT_EQ(below, k > 0 ? k - 1 : -1) << "grain just below boundary " << k;
  }
  std::cout << "boundary z of layer 7 = " << spec.lower(7) << " -> label " << label[14]
            << " (expected 7, exact)\n";
}

TEST(Voronoi, GrainOnLayerBoundaryIsCountedOnce) {
  // Simple cubic planes placed exactly on the layer boundaries: each layer holds exactly one.
  const LayerSpec spec{.z_min = 3.5e-3, .z_max = 9.5e-3, .n = 6, .wall_band = 2e-3};
  Frame f;
  f.container_radius = kSiloRadius;
  int per_plane = 0;
  for (int k = -3; k <= spec.n + 2; ++k) {
    const double z = k < 0 ? spec.z_min + k * 1e-3 : spec.lower(k) + std::max(0, k - spec.n) * 1e-3;
    int in_plane = 0;
    for (int j = -12; j <= 12; ++j)
      for (int i = -12; i <= 12; ++i) {
        const double x = i * 1e-3, y = j * 1e-3;
        if (std::hypot(x, y) > kSiloRadius - 0.5e-3) continue;
        f.x.push_back(x), f.y.push_back(y), f.z.push_back(z), f.radius.push_back(0.5e-3);
        f.id.push_back(static_cast<std::int32_t>(f.size()));
        if (std::hypot(x, y) <= kSiloRadius - spec.wall_band) ++in_plane;
      }
    per_plane = in_plane;
  }
  const LayerResult r = analyse_layers(f, spec, kSiloRadius, 0.0);
  int total = 0;
  for (int k = 0; k < spec.n; ++k) {
    std::cout << "layer " << k << " [" << r.z_low[k] << ", " << r.z_high[k] << ") grains "
              << r.grains[k] << " expected " << per_plane << " (exact); phi " << r.phi[k]
              << " expected " << kPhiSC << " tol 2e-3 rel\n";
    EXPECT_EQ(r.grains[k], per_plane);
    EXPECT_NEAR(r.phi[k] / kPhiSC, 1.0, 2e-3);
    total += r.grains[k];
  }
  EXPECT_EQ(r.grains_region, total);
  EXPECT_EQ(r.grains_region, spec.n * per_plane);
}

TEST(Voronoi, WallBandExcludesGrainsNearTheSideWall) {
  const LayerSpec spec{.z_min = 0, .z_max = 1e-2, .n = 1, .wall_band = 2e-3};
  const double edge = kSiloRadius - spec.wall_band;
  Frame f;
  const double radial[] = {0.0, edge - 1e-9, edge, edge + 1e-9, kSiloRadius - 0.5e-3};
  for (double s : radial) {
    // Along a diagonal, so both x and y enter the radial distance.
    f.x.push_back(s / std::numbers::sqrt2), f.y.push_back(-s / std::numbers::sqrt2);
    f.z.push_back(5e-3), f.radius.push_back(0.5e-3);
    f.id.push_back(static_cast<std::int32_t>(f.size()));
  }
  const auto label = layer_labels(f, spec, kSiloRadius);
  const int expected[] = {0, 0, 0, -1, -1};
  for (std::size_t i = 0; i < label.size(); ++i) {
    std::cout << std::setprecision(12) << "radial " << radial[i] << " (band edge " << edge << ") label " << label[i]
              << " expected " << expected[i] << "\n";
    EXPECT_EQ(label[i], expected[i]);
  }
}

TEST(Voronoi, RadicalEqualsPlainForEqualGrains) {
  LatticeSpec s = jittered(8e-3, 12e-3, 3);
  s.radius_b = 0;
  const Frame f = lattice(s);
  const auto plain = cell_volumes(f, s.silo, 0.0, {.single_container = true});
  const auto radical = cell_volumes(f, s.silo, 0.0, {.radical = true, .single_container = true});
  const double diff = max_relative_difference(radical, plain);
  std::cout << "grains " << f.size() << " max |V_radical - V_plain| / V = " << diff
            << " tol 1e-10\n";
  EXPECT_LE(diff, 1e-10);
}

TEST(Voronoi, SlabsAndThreadsMatchTheSingleContainer) {
  const Frame f = lattice(jittered(6e-3, 45e-3, 11));
  for (bool radical : {false, true}) {
    const auto ref = cell_volumes(f, 6e-3, 0.0, {.radical = radical, .single_container = true});
    std::vector<double> first;
    for (int threads : {1, 2, 3}) {
      VoronoiStats st;
      const auto vol = cell_volumes(f, 6e-3, 0.0, {.radical = radical, .threads = threads}, &st);
      const double diff = max_relative_difference(vol, ref);
      std::cout << (radical ? "radical" : "plain  ") << " threads " << threads << " slabs "
                << st.slabs << " fallback " << st.fallback_cells << " grains " << f.size()
                << " max rel diff vs single " << diff << " tol 1e-10\n";
      EXPECT_GT(st.slabs, 3);
      EXPECT_LE(diff, 1e-10);
      if (first.empty())
        first = vol;
      else  // bit-identical for every thread count
        EXPECT_EQ(std::memcmp(first.data(), vol.data(), vol.size() * sizeof(double)), 0);
    }
  }
}

TEST(Voronoi, SparseCellsBeyondTheHaloAreRecomputedExactly) {
  Frame f = lattice(jittered(6e-3, 12e-3, 5));
  // Lone grains far above the pile: their cells reach well past any slab halo.
  for (double z : {40e-3, 41e-3, 70e-3}) {
    f.x.push_back(1e-3), f.y.push_back(-2e-3), f.z.push_back(z), f.radius.push_back(0.5e-3);
    f.id.push_back(static_cast<std::int32_t>(f.size()));
  }
  for (bool radical : {false, true}) {
    const auto ref = cell_volumes(f, 6e-3, 0.0, {.radical = radical, .single_container = true});
    VoronoiStats st;
    const auto vol = cell_volumes(f, 6e-3, 0.0, {.radical = radical, .threads = 2}, &st);
    const double diff = max_relative_difference(vol, ref);
    std::cout << (radical ? "radical" : "plain  ") << " slabs " << st.slabs << " fallback cells "
              << st.fallback_cells << " max rel diff vs single " << diff << " tol 1e-10\n";
    EXPECT_GE(st.fallback_cells, 3);
    EXPECT_LE(diff, 1e-10);
  }
}

TEST(Voronoi, GrainsOutsideTheSiloHaveNoCell) {
  Frame f = lattice(jittered(6e-3, 6e-3, 2));
  const std::size_t n = f.size();
  f.x.push_back(6.5e-3), f.y.push_back(0), f.z.push_back(3e-3);     // beyond the side wall
  f.x.push_back(0), f.y.push_back(0), f.z.push_back(-1e-3);         // below the floor
  for (int i = 0; i < 2; ++i) f.radius.push_back(0.5e-3), f.id.push_back(-1 - i);
  VoronoiStats st;
  const auto phi = local_packing(f, 6e-3, 0.0, {}, &st);
  std::cout << "failed cells " << st.failed_cells << " expected 2 (exact)\n";
  EXPECT_EQ(st.failed_cells, 2);
  EXPECT_TRUE(std::isnan(phi[n]));
  EXPECT_TRUE(std::isnan(phi[n + 1]));
  for (std::size_t i = 0; i < n; ++i) ASSERT_TRUE(std::isfinite(phi[i])) << "grain " << i;
}

TEST(Voronoi, RejectsBadArguments) {
  const Frame f = lattice(jittered(6e-3, 6e-3, 2));
  EXPECT_THROW(local_packing(f, 0.0, 0.0), std::invalid_argument);
  EXPECT_THROW(layer_labels(f, {.z_min = 1, .z_max = 1, .n = 1, .wall_band = 0}, 6e-3),
               std::invalid_argument);
  EXPECT_THROW(layer_labels(f, {.z_min = 0, .z_max = 1, .n = 0, .wall_band = 0}, 6e-3),
               std::invalid_argument);
  EXPECT_THROW(layer_labels(f, {.z_min = 0, .z_max = 1, .n = 1, .wall_band = -1}, 6e-3),
               std::invalid_argument);
}

// Timing of the paper-sized frame; run with --gtest_also_run_disabled_tests.
TEST(Voronoi, DISABLED_Timing60k) {
  Frame f = lattice(jittered(kSiloRadius, 125e-3, 42));
  for (auto* v : {&f.x, &f.y, &f.z, &f.radius}) v->resize(60000);  // lattice fills bottom-up
  f.id.resize(60000);
  const LayerSpec paper{.z_min = 0.006875, .z_max = 0.11, .n = 15, .wall_band = 2e-3};
  std::cout << "grains " << f.size() << "\n";
  struct Case {
    const char* name;
    VoronoiOptions opt;
  };
  for (const Case& c : {Case{"single container", {.single_container = true}},
                        Case{"slabs, 1 thread", {.threads = 1}},
                        Case{"slabs, 2 threads", {.threads = 2}},
                        Case{"radical slabs, 1 thread", {.radical = true, .threads = 1}},
                        Case{"radical slabs, 2 threads", {.radical = true, .threads = 2}}}) {
    std::vector<double> t, cpu;
    LayerResult r;
    for (int rep = 0; rep < 3; ++rep) {
      const auto t0 = std::chrono::steady_clock::now();
      const std::clock_t c0 = std::clock();  // process CPU time, all threads
      r = analyse_layers(f, paper, kSiloRadius, 0.0, c.opt);
      cpu.push_back(static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC);
      t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(t.begin(), t.end());
    std::sort(cpu.begin(), cpu.end());
    VoronoiStats st;
    cell_volumes(f, kSiloRadius, 0.0, c.opt, &st);
    std::cout << c.name << ": wall median " << t[1] << " s (min " << t[0] << ", max " << t[2]
              << "), cpu median " << cpu[1] << " s; slabs " << st.slabs << " fallback "
              << st.fallback_cells << "; phi_region " << r.phi_region << ", grains_region "
              << r.grains_region << "\n";
  }
}

}  // namespace
}  // namespace tapdem::analysis
