// Whole-engine checks: friction on a floor, energy and momentum conservation, determinism across
// thread counts and memory reordering, stiff and extreme cases, the runtime guard and the ledger.
#include <gtest/gtest.h>
#include <omp.h>

#include <cmath>
#include <iostream>

#include "host/errors.hpp"
#include "host/pour.hpp"
#include "host/system.hpp"
#include "kernels/forces.hpp"
#include "kernels/kernel_support.hpp"

namespace tapdem {
namespace {

constexpr double kOmega = 2 * kPi / 0.047;

EngineConfig paper_config(double mu = 0.5, double e = 0.5) {
  EngineConfig c;
  c.grain.young = 1e8;
  c.grain.poisson = 0.3;
  c.grain.restitution = e;
  c.grain.friction = mu;
  c.grain.density = 2500;
  c.wall = c.grain;
  c.v_max = 1.0;
  return c;
}

std::vector<double> bidisperse(std::size_t n) {
  std::vector<double> d(n);
  for (std::size_t i = 0; i < n; ++i) d[i] = i % 2 ? 1.02e-3 : 1.00e-3;
  return d;
}

// Positions of every grain by id, for bitwise comparisons.
std::vector<double> state_by_id(System& s) {
  s.sync_to_host();
  std::vector<double> out(6 * s.size());
  for (index_t i = 0; i < s.size(); ++i) {
    const auto k = static_cast<std::size_t>(s.id()[i]) * 6;
    out[k] = s.x()[i]; out[k + 1] = s.y()[i]; out[k + 2] = s.z()[i];
    out[k + 3] = s.vx()[i]; out[k + 4] = s.wy()[i]; out[k + 5] = s.vz()[i];
  }
  return out;
}

TEST(Engine, SlidingSphereDeceleratesAtMuGAndRollsAtFiveSevenths) {
  EngineConfig c = paper_config(0.5, 0.5);
  c.side_wall = false;
  c.container_radius = 1;
  c.v_max = 0.5;
  const double r = 0.5e-3, m = sphere_mass(r, 2500), g = 9.81;
  // Start at the static overlap m g = 4/3 E* sqrt(R) d^1.5 so the normal force is steady.
  const double e_star = effective_young(c.grain, c.wall);
  const double d_eq = std::pow(m * g / (4.0 / 3.0 * e_star * std::sqrt(r)), 2.0 / 3.0);
  const double v0 = 0.1;
  GrainSet gs;
  gs.x = {0}; gs.y = {0}; gs.z = {r - d_eq}; gs.radius = {r};
  gs.vx = {v0}; gs.vy = {0}; gs.vz = {0};
  System s(c, gs);
  // Slope of v_x over the first 2 ms (well inside the sliding phase, which lasts 2/7 v0/(mu g)).
  std::vector<double> t, v;
  while (s.time() < 2e-3) {
    s.step();
    s.sync_to_host();
    if (s.time() > 2e-4) { t.push_back(s.time()); v.push_back(s.vx()[0]); }
  }
  double st = 0, sv = 0, stt = 0, stv = 0;
  for (std::size_t k = 0; k < t.size(); ++k) { st += t[k]; sv += v[k]; stt += t[k] * t[k]; stv += t[k] * v[k]; }
  const double nn = static_cast<double>(t.size());
  const double slope = (nn * stv - st * sv) / (nn * stt - st * st);
  std::cout << "[engine] sliding deceleration " << -slope << " m/s^2, expected mu g = " << 0.5 * g
            << " (tolerance 1 %)\n";
  EXPECT_NEAR(-slope / (0.5 * g), 1.0, 0.01);
  while (s.time() < 20e-3) s.step();
  s.sync_to_host();
  const double vx = s.vx()[0], wr = s.wy()[0] * r;
  std::cout << "[engine] rolling speed " << vx << " m/s, expected 5/7 v0 = " << 5.0 / 7 * v0
            << " (tolerance 1 %); slip v - w r = " << vx - wr << "\n";
  EXPECT_NEAR(vx / (5.0 / 7 * v0), 1.0, 0.01);
  EXPECT_LT(std::fabs(vx - wr), 1e-3 * v0);
}

// Elastic energy of every touching pair and wall contact: 8/15 E* sqrt(R*) delta^5/2.
double elastic_energy(System& s) {
  s.sync_to_host();
  const double e_gg = effective_young(s.config().grain, s.config().grain);
  const double e_gw = effective_young(s.config().grain, s.config().wall);
  const double R = s.config().container_radius;
  double u = 0;
  const index_t n = s.size();
  for (index_t i = 0; i < n; ++i) {
    const double ri = s.radius()[i];
    for (index_t j = i + 1; j < n; ++j) {
      const double dx = s.x()[i] - s.x()[j], dy = s.y()[i] - s.y()[j], dz = s.z()[i] - s.z()[j];
      const double d = ri + s.radius()[j] - std::sqrt(dx * dx + dy * dy + dz * dz);
      if (d > 0) u += 8.0 / 15 * e_gg * std::sqrt(ri * s.radius()[j] / (ri + s.radius()[j])) * std::pow(d, 2.5);
    }
    const double df = ri - s.z()[i];
    if (df > 0) u += 8.0 / 15 * e_gw * std::sqrt(ri) * std::pow(df, 2.5);
    const double ds = std::hypot(s.x()[i], s.y()[i]) + ri - R;
    if (ds > 0) u += 8.0 / 15 * e_gw * std::sqrt(ri) * std::pow(ds, 2.5);
  }
  return u;
}

// A grain drifting at 1 mm/s through empty space, 10 cm up, where a float position's quantum is
// 7.45e-9 m: each step of 7e-7 s moves it 7e-10 m, a tenth of that. In every build the exact
// position (a float build's float plus its remainder) must follow z0 + v t to 1e-12 m over 20,000
// steps (the rounding of 20,000 sums; 7.8e-14 in `mixed`, 4.8e-14 in double), and the stored
// position to half a quantum more: before the remainders were kept, a float build's grain never
// left its place (docs/accuracy.md, "Float positions at the paper's N").
TEST(Engine, StepsBelowThePositionQuantumAddUp) {
  EngineConfig c = paper_config();
  c.container_radius = 0.012;
  c.gravity = 0;
  c.dt = 7e-7;
  GrainSet g;
  g.x = {0.0021}; g.y = {-0.0013}; g.z = {0.1}; g.radius = {0.0005};
  g.vx = {0}; g.vy = {0}; g.vz = {1e-3}; g.wx = {0}; g.wy = {0}; g.wz = {0};
  System s(c, g);
  const double z0 = s.exact_position(2)[0];
  EXPECT_NEAR(z0, 0.1, 1e-15);  // the remainder holds what the float cannot
  const int steps = 20000;
  s.run(steps);
  s.sync_to_host();
  // The step as the kernel takes it: the stored speed times the stored step.
  const double want = 0.1 + steps * static_cast<double>(static_cast<real>(s.dt())) * static_cast<double>(s.vz()[0]);
  const double quantum = std::nextafter(static_cast<real>(0.1), real(1)) - static_cast<real>(0.1);
  std::cout << "[engine] " << steps << " steps of " << s.dt() * 1e-3 << " m (quantum " << quantum
            << " m): exact z - want = " << s.exact_position(2)[0] - want << " m, stored z - want = "
            << s.z()[0] - want << " m\n";
  EXPECT_NEAR(s.exact_position(2)[0], want, 1e-12);
  EXPECT_NEAR(s.z()[0], want, 0.5 * quantum + 1e-12);
  EXPECT_NEAR(s.exact_position(0)[0], 0.0021, 1e-15);  // at rest across: no drift from the remainders
}

TEST(Engine, ElasticFrictionlessEnergyConservedOver1e5Steps) {
  EngineConfig c = paper_config(0.0, 1.0);
  c.container_radius = 0.004;
  const std::size_t n = 120;
  GrainSet g = lattice_column(bidisperse(n), c.container_radius, 0.0, 1.3e-3, 11);
  Rng rng(5);
  for (std::size_t i = 0; i < n; ++i) { g.vx[i] = rng.uniform(-0.2, 0.2); g.vy[i] = rng.uniform(-0.2, 0.2); g.vz[i] = rng.uniform(-0.2, 0.2); }
  System s(c, g);
  EXPECT_EQ(s.features().tangential, TangentialMode::none);
  auto total = [&]() {
    double kt, kr;
    s.kinetic_energy(kt, kr);
    s.sync_to_host();
    double pe = 0;
    for (index_t i = 0; i < s.size(); ++i) pe += 9.81 * s.z()[i] / s.inv_mass()[i];
    return kt + kr + pe + elastic_energy(s);
  };
  const double e0 = total();
  double kt0, kr0;
  s.kinetic_energy(kt0, kr0);
  double worst = 0;
  for (int k = 0; k < 100; ++k) {
    s.run(1000);
    worst = std::max(worst, std::fabs(total() - e0));
  }
  std::cout << "[engine] e=1, mu=0, " << s.stats().steps << " steps: max |E - E0| = " << worst
            << " J = " << worst / kt0 << " of the initial KE (tolerance 1e-3)\n";
  EXPECT_EQ(s.stats().steps, 100000);
  EXPECT_LT(worst / kt0, 1e-3);
}

// A grain's mass must not depend on how its System was made: from a pour's double radii, or as a
// pile of a batch (or a restore) that only has the radii as stored. 0.51 mm is not a float, so in
// a float or mixed build the two paths gave masses a rounding apart.
TEST(Engine, MassesFollowTheStoredRadiusInEveryPath) {
  EngineConfig c = paper_config();
  GrainSet gs;
  gs.x = {-2e-3, 2e-3}; gs.y = {0, 0}; gs.z = {2e-3, 2e-3}; gs.radius = {0.5e-3, 0.51e-3};
  System a(c, gs), b(c, gs);
  const auto batch = System::batch({&a, &b});
  for (index_t i = 0; i < batch->size(); ++i) {
    const index_t id = batch->id()[static_cast<std::size_t>(i)], per = batch->pile_size();
    const System& solo = id < per ? a : b;
    const auto j = static_cast<std::size_t>(solo.index_of_id()[static_cast<std::size_t>(id % per)]);
    const double r = batch->radius()[static_cast<std::size_t>(i)], m = sphere_mass(r, c.grain.density);
    EXPECT_EQ(batch->inv_mass()[static_cast<std::size_t>(i)], solo.inv_mass()[j]) << "grain id " << id;
    EXPECT_EQ(batch->inv_inertia()[static_cast<std::size_t>(i)], solo.inv_inertia()[j]) << "grain id " << id;
    EXPECT_EQ(solo.inv_mass()[j], static_cast<real>(1.0 / m)) << "grain id " << id;
  }
}

TEST(Engine, MomentumOfIsolatedGroupConservedToRoundOff) {
  EngineConfig c = paper_config(0.5, 0.5);
  c.gravity = 0;
  c.container_radius = 1;
  GrainSet g = lattice_column(bidisperse(64), 0.003, 0.5, 1.15e-3, 3);
  Rng rng(9);
  for (std::size_t i = 0; i < g.size(); ++i) { g.vx[i] = rng.uniform(-0.3, 0.3); g.vy[i] = rng.uniform(-0.3, 0.3); g.vz[i] = rng.uniform(-0.3, 0.3); }
  System s(c, g);
  auto momentum = [&](double p[3], double& scale) {
    s.sync_to_host();
    p[0] = p[1] = p[2] = scale = 0;
    for (index_t i = 0; i < s.size(); ++i) {
      const double m = 1 / s.inv_mass()[i];
      p[0] += m * s.vx()[i]; p[1] += m * s.vy()[i]; p[2] += m * s.vz()[i];
      scale += m * std::sqrt(s.vx()[i] * s.vx()[i] + s.vy()[i] * s.vy()[i] + s.vz()[i] * s.vz()[i]);
    }
  };
  double p0[3], p1[3], sc;
  momentum(p0, sc);
  s.run(20000);
  const auto contacts = s.count_contacts();
  momentum(p1, sc);
  const double dp = std::sqrt((p1[0] - p0[0]) * (p1[0] - p0[0]) + (p1[1] - p0[1]) * (p1[1] - p0[1]) + (p1[2] - p0[2]) * (p1[2] - p0[2]));
  // Pair forces are exactly antisymmetric, so only the velocities' round-off moves the momentum:
  // about 4,500 ulps of double in 20,000 steps, and with float velocities 1e-5 (80 float ulps).
  const double tol = sizeof(real) == 8 ? 1e-12 : 1e-5;
  std::cout << "[engine] isolated group, 20000 steps, " << contacts << " contacts now: |dP| / sum|p| = "
            << dp / sc << " (tolerance " << tol << ")\n";
  EXPECT_LT(dp / sc, tol);
}

// A small frictional pile dropped from a lattice and tapped: the work-horse for determinism.
std::vector<double> run_pile(int threads, int reorder_every, std::int64_t steps, bool tap) {
  const int saved = omp_get_max_threads();
  omp_set_num_threads(threads);
  EngineConfig c = paper_config();
  c.container_radius = 0.005;
  c.reorder_every = reorder_every;
  System s(c, lattice_column(bidisperse(400), c.container_radius, 0.0, 1.1e-3, 21));
  s.run(steps / 2);
  if (tap) s.start_tap(0.001, kOmega);
  s.run(steps / 2);
  omp_set_num_threads(saved);
  return state_by_id(s);
}

TEST(Engine, OneAndTwoThreadsGiveIdenticalTrajectories) {
  const auto a = run_pile(1, 10, 6000, true), b = run_pile(2, 10, 6000, true);
  std::size_t differ = 0;
  for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
  std::cout << "[engine] 1 vs 2 threads after 6000 steps: " << differ << " of " << a.size()
            << " values differ (tolerance 0, bitwise)\n";
  EXPECT_EQ(differ, 0u);
}

// The pile the instruction-set tests drop: 400 grains of two radii on a lattice with gaps, in a
// 5 mm silo.
EngineConfig isa_config(double mu, bool liggghts) {
  EngineConfig c = paper_config(mu, 0.5);
  c.liggghts_tangential = liggghts;
  c.container_radius = 0.005;
  return c;
}
GrainSet isa_lattice(const EngineConfig& c) {
  return lattice_column(bidisperse(400), c.container_radius, 0.0, 1.1e-3, 21);
}

// The force loop's instruction-set instances (scalar with branches; AVX-512 and AVX2 with selects)
// over a dropped and tapped pile with each tangential law: a vector one must not change a single bit.
std::vector<double> run_pile_isa(ForceIsa isa, double mu, bool liggghts) {
  const ForceIsa before = force_isa();
  EXPECT_TRUE(set_force_isa(isa));
  const EngineConfig c = isa_config(mu, liggghts);
  System s(c, isa_lattice(c));
  s.run(3000);
  s.start_tap(0.001, kOmega);
  s.run(3000);
  set_force_isa(before);
  return state_by_id(s);
}

TEST(Engine, EveryForceInstructionSetGivesIdenticalTrajectories) {
  const auto isas = vector_isas();
  if (isas.empty()) GTEST_SKIP() << "no AVX-512 or AVX2 on this CPU or build";
  struct Law { const char* name; double mu; bool liggghts; };
  for (const Law law : {Law{"capped", 0.5, false}, Law{"liggghts", 0.5, true}, Law{"frictionless", 0.0, false}}) {
    const auto a = run_pile_isa(ForceIsa::base, law.mu, law.liggghts);
    for (const ForceIsa isa : isas) {
      const auto b = run_pile_isa(isa, law.mu, law.liggghts);
      ASSERT_EQ(a.size(), b.size());
      std::size_t differ = 0;
      for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
      std::cout << "[engine] " << law.name << " law, base vs " << force_isa_name(isa)
                << " force loop after a pour and a tap (6000 steps): " << differ << " of " << a.size()
                << " values differ (tolerance 0, bitwise)\n";
      EXPECT_EQ(differ, 0u) << law.name << ", " << force_isa_name(isa);
    }
  }
}

// System::run lets each step's kernel take the next step's first half (SecondHalf::next); n steps
// of a run must be bitwise n single steps, with the same rebuilds, for every instruction set, on
// one and two threads, through a pour's dense steps, a tap's sparse ones, the guard's steps (which
// do not run ahead) and runs of one step.
struct Stepped {
  std::vector<double> state;
  EngineStats stats;
};
Stepped run_ahead_pile(ForceIsa isa, int threads, bool one_at_a_time, int guard_every) {
  const ForceIsa before = force_isa();
  EXPECT_TRUE(set_force_isa(isa));
  const int before_threads = omp_get_max_threads();
  omp_set_num_threads(threads);
  EngineConfig c = isa_config(0.5, true);
  c.parallel_min_grains = 0;  // the 400 grains on every thread asked for
  c.guard_every = guard_every;
  System s(c, isa_lattice(c));
  auto advance = [&](int n) {
    if (one_at_a_time) {
      for (int k = 0; k < n; ++k) s.step();
    } else {
      s.run(n);
    }
  };
  advance(3000);
  advance(1);
  s.start_tap(0.001, kOmega);
  advance(3000);
  omp_set_num_threads(before_threads);
  set_force_isa(before);
  return {state_by_id(s), s.stats()};
}

TEST(Engine, RunningAheadGivesTheBitsOfOneStepAtATime) {
  std::vector<ForceIsa> isas = vector_isas();
  isas.insert(isas.begin(), ForceIsa::base);
  // Without the guard every step of a run but its last runs ahead, so a rebuild the grains' advance
  // calls for must come from it; with a guard every 7 steps, runs ahead alternate with steps that
  // do not.
  for (const int guard : {0, 7}) {
    const Stepped ref = run_ahead_pile(ForceIsa::base, 1, true, guard);
    EXPECT_GT(ref.stats.rebuilds, 10) << "few rebuilds inside the runs: the test no longer covers them";
    for (const ForceIsa isa : isas) {
      for (const int threads : {1, 2}) {
        const Stepped b = run_ahead_pile(isa, threads, false, guard);
        ASSERT_EQ(ref.state.size(), b.state.size());
        std::size_t differ = 0;
        for (std::size_t k = 0; k < ref.state.size(); ++k) differ += ref.state[k] != b.state[k];
        std::cout << "[engine] " << force_isa_name(isa) << ", " << threads << " threads, guard every "
                  << guard << ": runs whose steps take the next first half vs single base steps (7001 steps, "
                  << b.stats.rebuilds << " rebuilds): " << differ << " of " << ref.state.size()
                  << " values differ (tolerance 0, bitwise)\n";
        const std::string what = std::string(force_isa_name(isa)) + ", " + std::to_string(threads) +
                                 " threads, guard " + std::to_string(guard);
        EXPECT_EQ(differ, 0u) << what;
        EXPECT_EQ(b.stats.steps, ref.stats.steps) << what;
        EXPECT_EQ(b.stats.rebuilds, ref.stats.rebuilds) << what;
      }
    }
  }
}

// On steps where under a fifth of the listed pairs touch (PairView::hot), a vector instance
// evaluates only the touching pairs' law, clears only the pairs that may hold results
// (PairView::live) and skips the pair sums of the grains with no contact. A lattice dropped with
// gaps between its grains falls through such steps and lands into dense ones; every vector
// instance must give the scalar loop's bits on both, for each tangential law, and the pile must
// have gone through both kinds (the scalar loop is lent the marks too and leaves them alone).
constexpr int kDropSteps = 20000;
std::vector<double> run_drop_isa(ForceIsa isa, double mu, bool liggghts, int& sparse_steps, int& dense_steps) {
  const ForceIsa before = force_isa();
  EXPECT_TRUE(set_force_isa(isa));
  const EngineConfig c = isa_config(mu, liggghts);
  System s(c, isa_lattice(c));
  sparse_steps = dense_steps = 0;
  for (int k = 0; k < kDropSteps; ++k) {
    s.step();
    (s.sparse_forces() ? sparse_steps : dense_steps) += 1;  // what the next force call does
  }
  set_force_isa(before);
  return state_by_id(s);
}

TEST(Engine, SparseStepsGiveTheScalarLoopsBits) {
  const auto isas = vector_isas();
  if (isas.empty()) GTEST_SKIP() << "no AVX-512 or AVX2 on this CPU or build";
  struct Law { const char* name; double mu; bool liggghts; };
  for (const Law law : {Law{"liggghts", 0.5, true}, Law{"capped", 0.5, false}, Law{"frictionless", 0.0, false}}) {
    int sparse = 0, dense = 0;
    const auto a = run_drop_isa(ForceIsa::base, law.mu, law.liggghts, sparse, dense);
    for (const ForceIsa isa : isas) {
      int sv = 0, dv = 0;
      const auto b = run_drop_isa(isa, law.mu, law.liggghts, sv, dv);
      ASSERT_EQ(a.size(), b.size());
      std::size_t differ = 0;
      for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
      const std::string what = std::string(law.name) + ", " + force_isa_name(isa);
      std::cout << "[engine] dropped lattice, " << law.name << " law, base vs " << force_isa_name(isa) << ": " << sv
                << " sparse and " << dv << " dense steps of " << kDropSteps << "; " << differ << " of " << a.size()
                << " values differ (tolerance 0, bitwise)\n";
      EXPECT_EQ(differ, 0u) << what;
      EXPECT_EQ(sv, sparse) << what;
      EXPECT_GT(sv, 100) << what << ": the drop never ran a sparse step: the test no longer covers the marks";
      // Without friction the landed lattice spreads out: under a fifth of its pairs touch at any step.
      if (law.mu > 0) EXPECT_GT(dv, 100) << what << ": the pile never landed: the test no longer covers dense steps";
    }
  }
}

// The instances that pile does not reach, where the vector instance has its own wall loop: one
// radius, a lid the top grains start 5 um into (they touch it until gravity pulls them off, so its
// histories are also cleared), the energy ledger (wall force and work), and a batch of two piles
// tapped at different times. Returns the state and then the ledger (work_contact, work_wall) by id.
std::vector<double> run_batch_isa(ForceIsa isa, bool lid = true) {
  const ForceIsa before = force_isa();
  EXPECT_TRUE(set_force_isa(isa));
  EngineConfig c = paper_config(0.5, 0.5);
  c.container_radius = 0.004;
  c.tally = true;
  c.lid = lid;
  std::vector<GrainSet> piles;
  double top = 0;
  for (std::uint64_t q = 0; q < 2; ++q) {
    piles.push_back(lattice_column(std::vector<double>(150, 1.0e-3), c.container_radius, 0.0, 1.1e-3, 5 + q));
    for (std::size_t i = 0; i < piles.back().size(); ++i)
      top = std::max(top, piles.back().z[i] + piles.back().radius[i]);
  }
  c.lid_height = top - 5e-6;  // the top grains overlap it by 5 um (1 % of a radius)
  System s(c, piles);
  EXPECT_FALSE(s.features().polydisperse);
  s.run(2000);
  s.start_tap(0, 0.001, kOmega);
  s.run(2000);
  s.start_tap(1, 0.002, kOmega);
  s.run(2000);
  set_force_isa(before);
  std::vector<double> out = state_by_id(s);
  const auto n = static_cast<std::size_t>(s.size());
  out.resize(out.size() + 2 * n);
  for (index_t i = 0; i < s.size(); ++i) {
    const auto k = 6 * n + 2 * static_cast<std::size_t>(s.id()[i]);
    out[k] = s.work_contact()[static_cast<std::size_t>(i)];
    out[k + 1] = s.work_wall()[static_cast<std::size_t>(i)];
  }
  return out;
}

TEST(Engine, EveryForceInstructionSetAgreesWithLidLedgerBatchAndOneRadius) {
  const auto isas = vector_isas();
  if (isas.empty()) GTEST_SKIP() << "no AVX-512 or AVX2 on this CPU or build";
  const auto a = run_batch_isa(ForceIsa::base);
  const std::size_t n = a.size() / 8;
  std::size_t wall_work = 0;
  // The ledger's wall work is nonzero only for grains that touched a moving floor or lid.
  for (std::size_t i = 0; i < n; ++i) wall_work += a[6 * n + 2 * i + 1] != 0;
  // Without the lid the trajectories must differ, or the lid's code was never run.
  const auto open = run_batch_isa(ForceIsa::base, false);
  std::size_t lid_moved = 0;
  for (std::size_t k = 0; k < 6 * n; ++k) lid_moved += a[k] != open[k];
  for (const ForceIsa isa : isas) {
    const auto b = run_batch_isa(isa);
    ASSERT_EQ(a.size(), b.size());
    std::size_t differ = 0;
    for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
    std::cout << "[engine] lid, ledger, 2 piles, one radius: base vs " << force_isa_name(isa)
              << " after 6000 steps: " << differ << " of " << a.size() << " values differ (tolerance 0, bitwise)\n";
    EXPECT_EQ(differ, 0u) << force_isa_name(isa);
  }
  std::cout << "[engine] " << wall_work << " grains did wall work; the lid changed " << lid_moved << " of "
            << 6 * n << " state values\n";
  EXPECT_GT(wall_work, 0u);
  EXPECT_GT(lid_moved, 0u);
}

TEST(Engine, HistorySurvivesReorderingBitwise) {
  const auto a = run_pile(2, 1, 6000, true), b = run_pile(2, 0, 6000, true);
  std::size_t differ = 0;
  for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
  std::cout << "[engine] reorder every rebuild vs never, 6000 steps: " << differ << " of "
            << a.size() << " values differ (tolerance 0, bitwise)\n";
  EXPECT_EQ(differ, 0u);
}

TEST(Engine, StiffMaterialWithAutomaticStepStaysStable) {
  EngineConfig c = paper_config();
  c.grain.young = c.wall.young = 1e10;
  c.container_radius = 0.004;
  System s(c, lattice_column(bidisperse(150), c.container_radius, 0.0, 1.1e-3, 2));
  EXPECT_NO_THROW(s.run(40000));
  s.check_now();
  double kt, kr;
  s.kinetic_energy(kt, kr);
  const double mgd = sphere_mass(0.5e-3, 2500) * 9.81 * 1e-3;
  std::cout << "[engine] Y=1e10: dt = " << s.dt() << " s, after " << s.stats().steps
            << " steps KE per grain = " << (kt + kr) / 150 / mgd << " m g d (limit 1)\n";
  EXPECT_LT((kt + kr) / 150 / mgd, 1.0);
}

TEST(Engine, TapAtGamma20StaysBounded) {
  const double A = 20 * 9.81 / (kOmega * kOmega);
  EngineConfig c = paper_config();
  c.container_radius = 0.004;
  c.v_max = 2 * A * kOmega;
  System s(c, lattice_column(bidisperse(150), c.container_radius, 0.0, 1.05e-3, 4));
  s.run(20000);
  s.start_tap(A, kOmega);
  double top = 0;
  while (!s.tap_finished() || s.time() < s.motion().t_start + 0.06) {
    s.run(500);
    s.sync_to_host();
    for (index_t i = 0; i < s.size(); ++i) top = std::max(top, std::fabs(double(s.vz()[i])));
  }
  s.check_now();
  std::cout << "[engine] Gamma = 20 tap (A = " << A << " m, A w = " << A * kOmega
            << " m/s): largest |v_z| = " << top << " m/s (limit 3 A w)\n";
  EXPECT_LT(top, 3 * A * kOmega);
  EXPECT_GT(top, 0.8 * A * kOmega);
}

void expect_guard(GrainSet g, const std::string& quantity, bool exact_grain = true) {
  EngineConfig c = paper_config();
  c.container_radius = 0.004;
  c.guard_every = 1;
  try {
    System s(c, g);
    s.run(10);
    FAIL() << "the guard did not fire for " << quantity;
  } catch (const RuntimeFailure& e) {
    const std::string m = e.what();
    std::cout << "[engine] guard: " << m << "\n";
    EXPECT_NE(m.find("step 1 "), std::string::npos) << m;
    EXPECT_NE(m.find(exact_grain ? "grain id 7" : "grain id "), std::string::npos) << m;
    EXPECT_NE(m.find(quantity), std::string::npos) << m;
    EXPECT_NE(m.find("limit"), std::string::npos) << m;
  }
}

TEST(Engine, GuardStopsNonFiniteOverlappingAndRunawayGrains) {
  const GrainSet base = lattice_column(bidisperse(20), 0.004, 0.0, 1.5e-3, 4);
  GrainSet g = base;
  g.vx[7] = NAN;  // spreads to its neighbours within the step, so any of them may be named
  expect_guard(g, "position/velocity = nan", false);
  g = base;
  g.vz[7] = 50;  // 50 x v_max
  expect_guard(g, "speed (m/s)");
  g = base;
  g.radius[7] = 0.4e-3;      // the smaller grain of the pair has the larger overlap ratio
  g.x[7] = g.x[8] - 0.6e-3;  // 0.3 mm into its neighbour
  g.y[7] = g.y[8];
  g.z[7] = g.z[8];
  expect_guard(g, "overlap / radius");
}

TEST(Engine, PouredColumnComesToRest) {
  EngineConfig c = paper_config();
  c.container_radius = 0.003;
  c.v_max = 1.5;
  InsertionRegion reg;
  reg.container_radius = c.container_radius;
  reg.z_low = 0.002;
  reg.z_high = 0.03;
  System s(c, random_insertion(bidisperse(150), reg, 0.1, 7));
  const double mgd = sphere_mass(0.5e-3, 2500) * 9.81 * 1e-3;
  double ke = 1;
  while (s.time() < 0.6) {
    s.run(2000);
    double kt, kr;
    s.kinetic_energy(kt, kr);
    ke = (kt + kr) / 150 / mgd;
    if (ke < 1e-4) break;
  }
  s.sync_to_host();
  double zmax = 0;
  for (index_t i = 0; i < s.size(); ++i) zmax = std::max(zmax, double(s.z()[i]));
  std::cout << "[engine] pour of 150 grains: KE per grain " << ke << " m g d after " << s.time()
            << " s (limit 1e-4), top grain at " << zmax << " m\n";
  EXPECT_LT(ke, 1e-4);
  EXPECT_LT(zmax, 0.02);
}

TEST(Engine, LedgerWorkEqualsMechanicalEnergyChangePerGrain) {
  EngineConfig c = paper_config();
  c.container_radius = 0.004;
  c.tally = true;
  System s(c, lattice_column(bidisperse(150), c.container_radius, 0.0, 1.05e-3, 8));
  s.run(10000);
  auto mech = [&]() {
    s.sync_to_host();
    std::vector<double> e(s.size());
    for (index_t i = 0; i < s.size(); ++i) {
      const double m = 1 / s.inv_mass()[i], I = 1 / s.inv_inertia()[i];
      e[s.id()[i]] = 0.5 * m * (s.vx()[i] * s.vx()[i] + s.vy()[i] * s.vy()[i] + s.vz()[i] * s.vz()[i]) +
                     0.5 * I * (s.wx()[i] * s.wx()[i] + s.wy()[i] * s.wy()[i] + s.wz()[i] * s.wz()[i]) +
                     m * 9.81 * s.z()[i];
    }
    return e;
  };
  auto work = [&]() {
    std::vector<double> w(s.size());
    for (index_t i = 0; i < s.size(); ++i) w[s.id()[i]] = s.work_contact()[i];
    return w;
  };
  const auto e0 = mech(), w0 = work();
  s.start_tap(0.002, kOmega);
  s.run(40000);
  const auto e1 = mech(), w1 = work();
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < e0.size(); ++i) {
    err += std::fabs((e1[i] - e0[i]) - (w1[i] - w0[i]));
    scale += std::fabs(w1[i] - w0[i]);
  }
  double wall = 0;
  for (index_t i = 0; i < s.size(); ++i) wall += s.work_wall()[i];
  std::cout << "[engine] ledger over a tap: sum |dE_i - W_i| / sum |W_i| = " << err / scale
            << " (tolerance 1e-3); wall work " << wall << " J\n";
  EXPECT_LT(err / scale, 1e-3);
  EXPECT_GT(wall, 0);
}

// The ledger is bookkeeping: with it or without, a tap moves every grain to the same bits, and a
// checkpoint written with one (as runs of scenes with traces were) resumes in an engine without it.
TEST(Engine, LedgerChangesNoTrajectoryAndItsCheckpointResumesWithoutIt) {
  EngineConfig c = paper_config();
  c.container_radius = 0.004;
  const GrainSet g = lattice_column(bidisperse(150), c.container_radius, 0.0, 1.05e-3, 8);
  EngineConfig lc = c;
  lc.tally = true;
  System with(lc, g), without(c, g);
  ASSERT_TRUE(with.features().tally);
  ASSERT_FALSE(without.features().tally);
  for (System* s : {&with, &without}) {
    s->run(3000);
    s->start_tap(0.002, kOmega);
    s->run(6000);
  }
  EXPECT_EQ(state_by_id(with), state_by_id(without));
  const System::Snapshot snap = with.snapshot();
  EXPECT_EQ(snap.reals.at("work_contact").size(), static_cast<std::size_t>(with.size()));
  System resumed(c, g);
  resumed.restore(snap);
  with.run(3000);
  resumed.run(3000);
  EXPECT_EQ(state_by_id(with), state_by_id(resumed));
  EXPECT_TRUE(resumed.work_contact().empty());
}

}  // namespace
}  // namespace tapdem
