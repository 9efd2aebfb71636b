// The vector force instances (AVX-512, AVX2) against the scalar one on a dense random pile: staged pair by pair and
// from rings of packed rows (PairView::pack) large and small (where many pairs fall outside and
// are staged from the arrays), every force, torque, pair result and history bit for bit.
#include <gtest/gtest.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <iostream>
#include <random>
#include <string>
#include <vector>

#include "kernels/forces.hpp"
#include "kernels/integrate.hpp"
#include "kernels/kernel_support.hpp"
#include "kernels/neighbor.hpp"

namespace tapdem {
namespace {

// A jittered cubic lattice whose spacing is a little under a diameter, so most neighbours overlap
// by up to a few per cent of a radius and some do not touch, moving and spinning at random, with
// random tangential histories: some contacts stick, some slide.
struct Pile {
  Cloud c;
  std::vector<real> vx, vy, vz, wx, wy, wz, im, ii;
  index_t n = 0, stride = 32, np = 0;
  Lists old{1, 32}, nl{1, 32};
  std::vector<index_t> lower, offset, pair, first, second, slot, scan;
  std::vector<real> hist[3];
  std::vector<real> rows;  // PairView::res of the last view

  Pile(bool mono, std::uint64_t seed) {
    std::mt19937_64 gen(seed);
    std::uniform_real_distribution<double> jit(-3e-5, 3e-5), vel(-0.05, 0.05), spin(-50, 50);
    std::uniform_real_distribution<double> rad(0.49e-3, 0.52e-3), h(-2e-6, 2e-6);
    index_t next = 0;
    for (int a = 0; a < 9; ++a)
      for (int b = 0; b < 9; ++b)
        for (int k = 0; k < 9; ++k) {
          const double r = mono ? 0.5e-3 : rad(gen);
          // Ids scrambled against memory order, as after a reorder.
          c.add(a * 0.98e-3 + jit(gen), b * 0.98e-3 + jit(gen), 1e-3 + k * 0.98e-3 + jit(gen), r,
                (next++ * 389) % 729);
        }
    n = static_cast<index_t>(c.x.size());
    for (index_t i = 0; i < n; ++i) {
      vx.push_back(vel(gen)); vy.push_back(vel(gen)); vz.push_back(vel(gen));
      wx.push_back(spin(gen)); wy.push_back(spin(gen)); wz.push_back(spin(gen));
      const double m = 2500 * 4.0 / 3.0 * M_PI * std::pow(c.r[i], 3);
      im.push_back(1 / m);
      ii.push_back(1 / (0.4 * m * c.r[i] * c.r[i]));
    }
    old = Lists(n, stride);
    nl = Lists(n, stride);
    build(c, 0.1e-3, old, nl);
    const std::size_t slots = static_cast<std::size_t>(n) * stride, cap = slots / 2 + 1;
    lower.resize(n); offset.resize(n + 1); pair.resize(slots); scan.resize(scan_partials(n));
    first.resize(cap); second.resize(cap); slot.resize(cap);
    for (auto& v : hist) v.resize(cap);
    link_pairs(c.view(), nl.view(), view(nullptr, nullptr), &np, false);
    for (index_t k = 0; k < np; ++k)
      for (auto& v : hist) v[k] = h(gen);
  }

  // The pair results of the last call into res[0..5] (force, torque), one array a component.
  void unpack(std::vector<real>* res, TangentialMode mode) const {
    const bool friction = mode != TangentialMode::none;
    const index_t w = pair_res_width(friction);
    for (index_t k = 0; k < np; ++k)
      for (index_t c = 0; c < (friction ? 6 : 3); ++c) res[c][k] = rows[w * k + c];
  }

  // The pair view over this pile's list with the given result buffers (res[0..5] filled by unpack,
  // res[6..8] the history) and pack rows.
  PairView view(std::vector<real>* res, real* pack, index_t pack_rows = 0, index_t reach = -1) {
    PairView v;
    v.stride = stride;
    v.npairs = np;
    v.capacity = static_cast<index_t>(first.size());
    v.lower = lower.data(); v.offset = offset.data(); v.pair = pair.data();
    v.first = first.data(); v.second = second.data(); v.slot = slot.data();
    v.scan = scan.data();
    if (res != nullptr) {
      rows.assign(first.size() * pair_res_width(true), real(0));
      v.res = rows.data();
      v.xi_x = res[6].data(); v.xi_y = res[7].data(); v.xi_z = res[8].data();
    }
    v.pack = pack;
    v.pack_rows = pack_rows;
    v.pack_reach = reach;
    return v;
  }
};

// The pile's grains as a particle view, with f (6 arrays: force, then torque) as theirs.
ParticleView particles(Pile& s, std::vector<real>* f) {
  ParticleView p = s.c.view();
  p.vx = s.vx.data(); p.vy = s.vy.data(); p.vz = s.vz.data();
  p.wx = s.wx.data(); p.wy = s.wy.data(); p.wz = s.wz.data();
  p.fx = f[0].data(); p.fy = f[1].data(); p.fz = f[2].data();
  p.tx = f[3].data(); p.ty = f[4].data(); p.tz = f[5].data();
  p.inv_mass = s.im.data(); p.inv_inertia = s.ii.data();
  return p;
}

// The contact law of these tests, grain on grain and grain on wall.
ForceParams test_law(TangentialMode mode) {
  ForceParams prm;
  prm.grain.e_star = 3.5e10;
  prm.grain.g_star = 1.3e10;
  prm.grain.damp = 0.5;
  prm.grain.mu = mode == TangentialMode::none ? 0 : 0.5;
  prm.grain.t_ratio = std::sqrt(4 * prm.grain.g_star / prm.grain.e_star);
  prm.wall = prm.grain;
  prm.dt = 1e-7;
  return prm;
}

// One force call; returns f and t per grain, then each pair's results and new history.
// ring_rows: rows of pack per thread (0: none); with_reach: tell the kernel the list's reach.
// contacts: where to put the pairs the kernel counted in contact (summed over its threads).
std::vector<real> forces(Pile& s, ForceIsa isa, index_t ring_rows, TangentialMode mode, bool mono,
                         bool with_reach = false, index_t* contacts = nullptr) {
  index_t reach = 0;
  for (index_t k = 0; k < s.np; ++k) reach = std::max(reach, std::abs(s.first[k] - s.second[k]));
  EXPECT_TRUE(set_force_isa(isa));
  const index_t n = s.n;
  std::vector<real> f[6];
  for (auto& v : f) v.assign(n, 0);
  std::vector<real> res[9];
  for (auto& v : res) v.assign(s.first.size(), 0);
  for (int a = 0; a < 3; ++a) res[6 + a] = s.hist[a];
  const index_t rows = ring_rows * omp_get_max_threads();
  std::vector<real> pack(kPackWidth * static_cast<std::size_t>(rows) + 64 / sizeof(real), real(-1));
  real* ring = pack_aligned(pack.data());
  ParticleView p = particles(s, f);
  std::vector<real> wh[3];
  for (auto& v : wh) v.assign(kNumWalls * static_cast<std::size_t>(n), 0);
  WallHistoryView w{n, wh[0].data(), wh[1].data(), wh[2].data()};
  ContainerState box;
  box.radius = 0.05;  // far: the walls do not read the pack, the ISA test of the engine has them
  box.z_floor[0] = 0;
  Features feat;
  feat.tangential = mode;
  feat.polydisperse = !mono;
  feat.moving_walls = false;
  ForceParams prm = test_law(mode);
  prm.mono_radius = 0.5e-3;
  prm.mono_mass = 1 / s.im[0];
  PairView pv = s.view(res, rows > 0 ? ring : nullptr, rows, with_reach ? reach : -1);
  std::vector<index_t> counted(static_cast<std::size_t>(omp_get_max_threads()), 0);
  pv.contacts = counted.data();
  contact_forces(feat, p, s.nl.view(), pv, w, box, prm, nullptr, nullptr, false);
  s.unpack(res, mode);
  if (contacts != nullptr) {
    *contacts = 0;
    for (const index_t c : counted) *contacts += c;
  }
  std::vector<real> out;
  for (auto& v : f) out.insert(out.end(), v.begin(), v.end());
  for (auto& v : res) out.insert(out.end(), v.begin(), v.begin() + s.np);
  return out;
}

TEST(Forces, PackedRowsStageThePairsBitForBit) {
  const auto isas = vector_isas();
  if (isas.empty()) GTEST_SKIP() << "no AVX-512 or AVX2 on this CPU or build";
  const ForceIsa before = force_isa();
  struct Case { const char* name; TangentialMode mode; bool mono; };
  for (const Case cs : {Case{"capped", TangentialMode::capped, false},
                        Case{"liggghts", TangentialMode::liggghts, false},
                        Case{"frictionless", TangentialMode::none, false},
                        Case{"capped, one radius", TangentialMode::capped, true}}) {
    Pile s(cs.mono, 17);
    index_t counted_base = -1;
    const auto a = forces(s, ForceIsa::base, 0, cs.mode, cs.mono, false, &counted_base);
    for (const ForceIsa isa : isas) {
      index_t counted = -1;
      const auto b = forces(s, isa, 0, cs.mode, cs.mono, false, &counted);
      // The whole pile fits the large ring; the small one (the least the kernel uses) holds a few
      // of the lattice's layers, so the pairs reaching further down are staged from the arrays.
      const auto c = forces(s, isa, s.n, cs.mode, cs.mono);
      const auto d = forces(s, isa, 64, cs.mode, cs.mono);
      // The same with the list's reach known: a block is then tested once, not every four pairs.
      const auto e = forces(s, isa, s.n, cs.mode, cs.mono, true);
      const auto f = forces(s, isa, 64, cs.mode, cs.mono, true);
      ASSERT_EQ(a.size(), c.size());
      std::size_t differ_b = 0, differ_c = 0, differ_d = 0, differ_e = 0, touching = 0;
      for (std::size_t k = 0; k < a.size(); ++k) {
        differ_b += a[k] != b[k];
        differ_c += a[k] != c[k];
        differ_d += a[k] != d[k];
        differ_e += (a[k] != e[k]) + (a[k] != f[k]);
      }
      // The pair results follow the 6 n grain sums, pair fx first.
      const std::size_t np = static_cast<std::size_t>(s.np), off = 6 * static_cast<std::size_t>(s.n);
      for (std::size_t k = 0; k < np; ++k) touching += a[off + k] != 0;
      std::cout << "[forces] " << cs.name << ": " << np << " pairs, " << touching << " touching; base vs "
                << force_isa_name(isa) << " staged pair by pair: " << differ_b
                << ", from a large ring of packed rows: " << differ_c << ", a small one: " << differ_d
                << ", both with the reach known: " << differ_e << " of " << a.size()
                << " values differ (tolerance 0, bitwise)\n";
      const std::string what = std::string(cs.name) + ", " + force_isa_name(isa);
      EXPECT_GT(touching, np / 4) << what;
      EXPECT_LT(touching, np) << what;
      EXPECT_EQ(differ_b, 0u) << what;
      EXPECT_EQ(differ_c, 0u) << what;
      EXPECT_EQ(differ_d, 0u) << what;
      EXPECT_EQ(differ_e, 0u) << what;
      // Every touching pair has a nonzero force here, so the kernel's count is the touching one.
      std::cout << "[forces] pairs counted in contact: base " << counted_base << ", " << force_isa_name(isa)
                << " " << counted << ", with a nonzero force " << touching << "\n";
      EXPECT_EQ(static_cast<std::size_t>(counted_base), touching) << what;
      EXPECT_EQ(counted, counted_base) << what;
    }
  }
  set_force_isa(before);
}

// One step of the pile on `threads` threads from the last step's forces and torques `last` (6 n
// values): the first half either by integrate_first_half and then
// the force call (fused = false), or inside the force call (FirstHalf) with the given limit on the
// squared displacement. Returns every grain's x, v, w, f, t, then each pair's results and history;
// *moved2: the largest squared displacement either way.
// split: the threads' ranges (PairView::split; nullptr: the even split); busy, contacts: where the
// threads' busy times and contact counts go (PairView::busy, PairView::contacts).
// crossing: where to put how many pairs cross the ranges of cross_split (the split's if nullptr),
// linked to packed copies (PairView::cross; crossing nullptr: none linked).
std::vector<real> one_step(Pile s, const std::vector<real>& last, ForceIsa isa, int threads,
                           bool fused, real limit, real* moved2, const index_t* split = nullptr,
                           double* busy = nullptr, index_t* contacts = nullptr,
                           index_t* crossing = nullptr,
                           const std::vector<index_t>* cross_split = nullptr) {
  EXPECT_TRUE(set_force_isa(isa));
  const int before = omp_get_max_threads();
  omp_set_num_threads(threads);
  const index_t n = s.n;
  std::vector<real> f[6];  // the last step's forces and torques, which the kick reads
  for (int a = 0; a < 6; ++a) f[a].assign(last.begin() + a * n, last.begin() + (a + 1) * n);
  std::vector<real> res[9];
  for (auto& v : res) v.assign(s.first.size(), 0);
  for (int a = 0; a < 3; ++a) res[6 + a] = s.hist[a];
  const index_t rows = 256 * threads;
  std::vector<real> pack(kPackWidth * static_cast<std::size_t>(rows) + 64 / sizeof(real), real(-1));
  ParticleView p = particles(s, f);
  // The list was built where the grains are; x0 a little off, so each grain has moved.
  for (index_t i = 0; i < n; ++i) {
    s.c.x0[i] = s.c.x[i] - real(1e-6) * static_cast<real>(i % 7);
    s.c.y0[i] = s.c.y[i];
    s.c.z0[i] = s.c.z[i] + real(1e-6);
  }
  std::vector<real> wh[3];
  for (auto& v : wh) v.assign(kNumWalls * static_cast<std::size_t>(n), 0);
  WallHistoryView w{n, wh[0].data(), wh[1].data(), wh[2].data()};
  ContainerState box;
  box.radius = 0.05;
  box.z_floor[0] = real(1.2e-3);  // the floor touches the lowest layer
  Features feat;
  feat.tangential = TangentialMode::liggghts;
  feat.polydisperse = true;
  feat.moving_walls = false;
  const ForceParams prm = test_law(TangentialMode::liggghts);
  IntegrateParams ip;
  ip.dt = prm.dt;
  ip.gz = -9.81;
  PairView pv = s.view(res, force_isa_vector(isa) ? pack_aligned(pack.data()) : nullptr,
                       force_isa_vector(isa) ? 256 : 0);
  pv.split = split;
  pv.split_threads = threads;
  pv.busy = busy;
  pv.contacts = contacts;
  std::vector<index_t> cross(s.first.size()), cross_slot(s.first.size());
  if (crossing != nullptr) {
    const std::vector<index_t> before_link = s.pair;
    bool linked = false;
    const index_t* at = cross_split != nullptr ? cross_split->data() : split;
    const int parts = cross_split != nullptr ? static_cast<int>(cross_split->size()) - 1 : threads;
    *crossing = link_cross_pairs(pv, n, at, parts, -1, cross.data(), cross_slot.data(),
                                 static_cast<index_t>(cross.size()), &linked);
    EXPECT_TRUE(linked || *crossing == 0);
    std::size_t moved = 0;
    for (std::size_t k = 0; k < s.pair.size(); ++k) moved += s.pair[k] != before_link[k];
    EXPECT_EQ(moved, static_cast<std::size_t>(*crossing)) << "one slot redirected per crossing pair";
    pv.cross = cross.data();
    pv.ncross = *crossing;
  }
  FirstHalf first{ip, limit};
  SecondHalf kick{ip, TallyView{}, fused ? &first : nullptr};
  if (!fused) *moved2 = integrate_first_half(p, ip, false);
  contact_forces(feat, p, s.nl.view(), pv, w, box, prm, nullptr, &kick, false);
  s.unpack(res, feat.tangential);
  if (fused) *moved2 = first.moved2;
  omp_set_num_threads(before);
  if (crossing != nullptr) {
    // Unlinked, every slot points at its pair again: the list as link_pairs left it.
    std::vector<index_t> linked_pair = s.pair;
    unlink_cross_pairs(pv, cross.data(), cross_slot.data(), *crossing);
    std::size_t moved = 0;
    for (std::size_t k = 0; k < s.pair.size(); ++k) moved += s.pair[k] != linked_pair[k];
    EXPECT_EQ(moved, static_cast<std::size_t>(*crossing));
  }
  std::vector<real> out;
  for (const auto* v : {&s.c.x, &s.c.y, &s.c.z, &s.vx, &s.vy, &s.vz, &s.wx, &s.wy, &s.wz})
    out.insert(out.end(), v->begin(), v->end());
  for (auto& v : f) out.insert(out.end(), v.begin(), v.end());
  for (auto& v : res) out.insert(out.end(), v.begin(), v.begin() + s.np);
  return out;
}

// Every force instance this build and CPU have, the scalar one first.
std::vector<ForceIsa> all_isas() {
  std::vector<ForceIsa> isas = vector_isas();
  isas.insert(isas.begin(), ForceIsa::base);
  return isas;
}

// A last step's forces and torques of n grains at random (6 n values, the forces first), which the
// kick of one_step reads.
std::vector<real> random_last(index_t n, std::uint64_t seed) {
  std::mt19937_64 gen(seed);
  std::uniform_real_distribution<double> force(-1e-3, 1e-3), torque(-1e-7, 1e-7);
  const std::size_t forces = 3 * static_cast<std::size_t>(n);
  std::vector<real> last(2 * forces);
  for (std::size_t k = 0; k < last.size(); ++k) last[k] = static_cast<real>(k < forces ? force(gen) : torque(gen));
  return last;
}

// The step's first half taken inside the force kernel's region (FirstHalf: one parallel region a
// step) against the separate sweep and force call, bit for bit, on one thread and on two, for every
// instance; and with the displacement over the limit, the kernel stops after the first half.
TEST(Forces, FusedFirstHalfGivesTheSeparateStepsBits) {
  const ForceIsa before = force_isa();
  const std::vector<ForceIsa> isas = all_isas();
  const Pile s(false, 23);
  const std::size_t n = static_cast<std::size_t>(s.n);
  const std::vector<real> last = random_last(s.n, 5);
  for (const ForceIsa isa : isas) {
    for (const int threads : {1, 2}) {
      const std::string what = std::string(force_isa_name(isa)) + ", " + std::to_string(threads) + " threads";
      real m_sep = -1, m_fused = -1, m_over = -1;
      const auto a = one_step(s, last, isa, threads, false, 0, &m_sep);
      const auto b = one_step(s, last, isa, threads, true, real(1), &m_fused);
      const auto c = one_step(s, last, isa, threads, true, m_sep * real(0.5), &m_over);
      ASSERT_EQ(a.size(), b.size()) << what;
      std::size_t differ = 0, moved_differ = 0, forces_kept = 0;
      for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
      // Over the limit: positions as after the separate first half (v and w then also carry the
      // second half there, so only x is compared), and the forces still the last step's.
      for (std::size_t k = 0; k < 3 * n; ++k) moved_differ += a[k] != c[k];
      const auto d = one_step(s, last, isa, threads, true, real(1), &m_fused);  // and again: the same
      for (std::size_t k = 0; k < a.size(); ++k) differ += b[k] != d[k];
      for (std::size_t k = 0; k < 6 * n; ++k) forces_kept += c[9 * n + k] == last[k];
      std::cout << "[forces] fused first half, " << what << ": " << differ << " of " << 2 * a.size()
                << " values differ from the separate step (tolerance 0); over the limit " << moved_differ
                << " positions differ and " << forces_kept << " of " << 6 * n << " forces are the last step's\n";
      EXPECT_EQ(differ, 0u) << what;
      EXPECT_EQ(m_fused, m_sep) << what;
      EXPECT_GT(m_sep, 0) << what;
      EXPECT_EQ(m_over, m_sep) << what;
      EXPECT_EQ(moved_differ, 0u) << what;
      EXPECT_EQ(forces_kept, 6 * n) << what;
    }
  }
  set_force_isa(before);
}

// Which host thread takes which grains (PairView::split) changes no bit of a step: uneven ranges,
// empty ones and the even split, on three threads, for every instance; each thread with grains
// reports a busy time (PairView::busy), and a split that does not fit the call is not used.
TEST(Forces, AnySplitOfTheThreadsGivesTheSameBits) {
#if TAPDEM_OFFLOAD
  GTEST_SKIP() << "the offload build runs each pass as one device loop: it has no host threads to split";
#endif
  const ForceIsa before = force_isa();
  const std::vector<ForceIsa> isas = all_isas();
  const Pile s(false, 29);
  const index_t n = s.n;
  const std::vector<real> last = random_last(n, 7);
  const std::vector<std::vector<index_t>> splits = {
      {0, 64, 300, n}, {0, 0, n, n}, {0, n - 29, n - 28, n}, {0, 500, 100, n} /* not ascending */};
  for (const ForceIsa isa : isas) {
    real m = 0;
    const auto even = one_step(s, last, isa, 3, true, real(1), &m);
    for (const auto& split : splits) {
      std::vector<double> busy(3, 0.0);
      std::vector<index_t> touching(3, 0);
      const auto b = one_step(s, last, isa, 3, true, real(1), &m, split.data(), busy.data(), touching.data());
      std::size_t differ = 0;
      for (std::size_t k = 0; k < even.size(); ++k) differ += even[k] != b[k];
      const std::string what = std::string(force_isa_name(isa)) + ", split " + std::to_string(split[1]) +
                               "/" + std::to_string(split[2]);
      std::cout << "[forces] " << what << ": " << differ << " of " << even.size()
                << " values differ from the even split (tolerance 0); busy " << busy[0] << ", " << busy[1]
                << ", " << busy[2] << " s\n";
      EXPECT_EQ(differ, 0u) << what;
      // Only a thread with grains does work worth a clock; the bad split falls back to the even one.
      const bool used = split[1] <= split[2];
      for (int t = 0; t < 3; ++t) {
        if (!used || split[t + 1] > split[t]) EXPECT_GT(busy[t], 0.0) << what << ", thread " << t;
        // A thread without grains owns no pairs, so it counts no contacts: the split was used.
        if (used && split[t + 1] == split[t]) EXPECT_EQ(touching[t], 0) << what << ", thread " << t;
        if (used && split[t + 1] > split[t] + 100) EXPECT_GT(touching[t], 0) << what << ", thread " << t;
      }
    }
  }
  set_force_isa(before);
}

// The pairs whose grains two threads hold, read by the second grain from packed copies
// (PairView::cross), give the bits of the plain list: for every instance, on two and three
// threads, with the split the copies were linked for and with another one (each copy is still
// made by the thread that owns its pair), and on one thread.
TEST(Forces, CrossingPairsReadFromPackedCopiesGiveTheSameBits) {
#if TAPDEM_OFFLOAD
  GTEST_SKIP() << "the offload build runs each pass as one device loop: it has no host threads to split";
#endif
  const ForceIsa before = force_isa();
  const std::vector<ForceIsa> isas = all_isas();
  const Pile s(false, 31);
  const index_t n = s.n;
  const std::vector<real> last = random_last(n, 11);
  struct Case {
    int threads;
    std::vector<index_t> linked_for, run_with;
  };
  const std::vector<Case> cases = {{2, {0, 320, n}, {0, 320, n}},
                                   {3, {0, 192, 448, n}, {0, 192, 448, n}},
                                   {3, {0, 192, 448, n}, {0, 384, 512, n}},
                                   {1, {0, 320, n}, {0, n}}};
  for (const ForceIsa isa : isas) {
    real m = 0;
    const auto plain = one_step(s, last, isa, 1, true, real(1), &m);
    for (const auto& c : cases) {
      index_t crossing = -1;
      const auto b = one_step(s, last, isa, c.threads, true, real(1), &m, c.run_with.data(), nullptr,
                              nullptr, &crossing, &c.linked_for);
      std::size_t differ = 0;
      for (std::size_t k = 0; k < plain.size(); ++k) differ += plain[k] != b[k];
      const std::string what = std::string(force_isa_name(isa)) + ", " + std::to_string(c.threads) +
                               " threads, split at " + std::to_string(c.run_with[1]);
      std::cout << "[forces] crossing pairs, " << what << ": " << crossing << " of " << s.np
                << " pairs cross, " << differ << " of " << plain.size()
                << " values differ from one thread without copies (tolerance 0)\n";
      EXPECT_EQ(differ, 0u) << what;
      EXPECT_GT(crossing, 20) << what;
    }
  }
  set_force_isa(before);
}

}  // namespace
}  // namespace tapdem
