// Batched ensembles: piles sharing one engine (one set of buffers, one launch per step) each follow
// exactly the trajectory they follow alone, whatever the other piles do.
#include <gtest/gtest.h>

#include <iostream>
#include <memory>

#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"
#include "host/runner.hpp"
#include "host/scene.hpp"
#include "host/system.hpp"

namespace tapdem {
namespace {

Scene small_scene(std::int64_t grains) {
  return load_scene(std::string(TAPDEM_SOURCE_DIR) + "/scenes/ci.toml",
                    {"grains.count=" + std::to_string(grains), "output.trace_taps=[0]"});
}

// Bitwise comparison of one pile's frame with its solo twin; returns the number of differing values.
std::size_t differences(const analysis::Frame& a, const analysis::Frame& b) {
  std::size_t d = a.size() == b.size() ? 0 : 1;
  for (std::size_t i = 0; i < a.size() && i < b.size(); ++i)
    d += (a.x[i] != b.x[i]) + (a.y[i] != b.y[i]) + (a.z[i] != b.z[i]) + (a.vx[i] != b.vx[i]) +
         (a.vy[i] != b.vy[i]) + (a.vz[i] != b.vz[i]) + (a.radius[i] != b.radius[i]);
  return d + (a.floor_z != b.floor_z);
}

TEST(Batch, EachPileFollowsItsSoloTrajectoryBitwise) {
  const Scene sc = small_scene(250);
  constexpr int kPiles = 3;
  std::vector<std::unique_ptr<System>> solo;
  std::vector<System*> raw;
  for (int q = 0; q < kPiles; ++q) {
    solo.push_back(pour_pile(sc, derive_seed(sc.seed, static_cast<std::uint64_t>(q)), nullptr));
    raw.push_back(solo.back().get());
  }
  // Labels as the energy analyzer sets them, different in each pile.
  for (int q = 0; q < kPiles; ++q) {
    const analysis::Frame f = make_frame(*solo[q]);
    const auto lab = analysis::layer_labels(f, layer_spec(sc), f.container_radius);
    std::vector<std::int32_t> by_id(lab.begin(), lab.end());
    solo[q]->set_labels(0, by_id, sc.layers);
  }
  auto batch = System::batch(raw);
  ASSERT_EQ(batch->piles(), kPiles);
  ASSERT_EQ(batch->size(), kPiles * solo[0]->size());
  for (int q = 0; q < kPiles; ++q) {
    const analysis::Frame f = make_frame(*solo[q]);
    const auto lab = analysis::layer_labels(f, layer_spec(sc), f.container_radius);
    batch->set_labels(q, std::vector<std::int32_t>(lab.begin(), lab.end()), sc.layers);
  }

  // Each pile has its own taps: different amplitudes, launched at different steps, one pile twice.
  const double amp[kPiles] = {0.0010, 0.0015, 0.0006};
  const std::int64_t launch[kPiles][2] = {{0, 20000}, {3000, -1}, {9000, -1}};
  const std::int64_t total = 36000;
  std::size_t worst = 0;
  for (std::int64_t k = 0; k < total; ++k) {
    for (int q = 0; q < kPiles; ++q)
      for (std::int64_t at : launch[q])
        if (at == k) {
          batch->start_tap(q, amp[q], sc.omega);
          solo[q]->start_tap(amp[q], sc.omega);
        }
    batch->step();
    for (auto& s : solo) s->step();
    if (k % 6000 == 5999 || k + 1 == total) {
      for (int q = 0; q < kPiles; ++q) {
        const std::size_t d = differences(make_frame(*batch, q), make_frame(*solo[q]));
        worst = std::max(worst, d);
        double bt, br, st, sr;
        batch->kinetic_energy(q, bt, br);
        solo[q]->kinetic_energy(st, sr);
        EXPECT_EQ(bt, st) << "pile " << q << " step " << k;
        EXPECT_EQ(br, sr) << "pile " << q << " step " << k;
        EXPECT_EQ(batch->label_energies(q, 0.0), solo[q]->label_energies(0.0)) << "pile " << q;
        EXPECT_EQ(batch->tap_finished(q), solo[q]->tap_finished()) << "pile " << q;
        EXPECT_EQ(batch->tap_time(q), solo[q]->tap_time()) << "pile " << q;
      }
    }
  }
  double kt, kr;
  batch->kinetic_energy(kt, kr);
  std::cout << "[measured] " << kPiles << " piles x " << solo[0]->size() << " grains, " << total
            << " steps with staggered taps: largest number of differing values per pile = " << worst
            << " (tolerance 0: bitwise); batch rebuilds " << batch->stats().rebuilds
            << ", solo rebuilds " << solo[0]->stats().rebuilds << "; batch KE " << kt << " J\n";
  EXPECT_EQ(worst, 0u);
  EXPECT_GT(batch->stats().rebuilds, 1);
}

TEST(Batch, CheckpointOfABatchRestoresBitwise) {
  const Scene sc = small_scene(150);
  std::vector<std::unique_ptr<System>> solo;
  std::vector<System*> raw;
  for (int q = 0; q < 2; ++q) {
    solo.push_back(pour_pile(sc, derive_seed(sc.seed, static_cast<std::uint64_t>(q)), nullptr));
    raw.push_back(solo.back().get());
  }
  auto a = System::batch(raw);
  a->start_tap(1, 0.001, sc.omega);
  a->run(4000);
  const System::Snapshot snap = a->snapshot();
  auto b = System::batch(raw);  // the same shape; its state is replaced by the snapshot
  b->restore(snap);
  a->run(3000);
  b->run(3000);
  for (int q = 0; q < 2; ++q) {
    EXPECT_EQ(differences(make_frame(*a, q), make_frame(*b, q)), 0u) << "pile " << q;
    EXPECT_EQ(a->time(q), b->time(q)) << "pile " << q << ": each pile's clock is in the snapshot";
  }
  EXPECT_NE(a->time(0), a->time(1)) << "the piles were poured apart, so their clocks differ";
  EXPECT_EQ(a->tap_finished(1), b->tap_finished(1));
}

TEST(Batch, PileExtractedMidTapContinuesAsInTheBatch) {
  const Scene sc = small_scene(150);
  std::vector<std::unique_ptr<System>> solo;
  std::vector<System*> raw;
  for (int q = 0; q < 2; ++q) {
    solo.push_back(pour_pile(sc, derive_seed(sc.seed, static_cast<std::uint64_t>(q)), nullptr));
    raw.push_back(solo.back().get());
  }
  auto b = System::batch(raw);
  b->start_tap(0, 0.001, sc.omega);
  b->run(2500);
  b->start_tap(1, 0.0012, sc.omega);
  b->run(2500);
  auto one = b->extract(1);  // mid-tap: container moving, springs loaded
  ASSERT_FALSE(one->tap_finished());
  b->run(4000);
  one->run(4000);
  const std::size_t d = differences(make_frame(*b, 1), make_frame(*one));
  std::cout << "[measured] pile extracted mid-tap, 4000 steps on: " << d << " differing values (tolerance 0)\n";
  EXPECT_EQ(d, 0u);
  EXPECT_EQ(b->tap_time(1), one->tap_time());
}

TEST(Batch, MismatchedPilesAreRefusedWithTheRule) {
  const Scene a = small_scene(120), b = small_scene(130);
  auto pa = pour_pile(a, 1, nullptr);
  auto pb = pour_pile(b, 2, nullptr);
  try {
    System::batch({pa.get(), pb.get()});
    FAIL() << "a batch of unequal piles was accepted";
  } catch (const std::exception& e) {
    std::cout << "[measured] refusal: " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find("pile 1"), std::string::npos);
  }
  std::vector<GrainSet> many(kMaxPiles + 1, GrainSet{{0.0}, {0.0}, {0.001}, {0.0005}, {}, {}, {}, {}, {}, {}, {}});
  EXPECT_THROW(System(engine_config(a), many), std::exception);
}

}  // namespace
}  // namespace tapdem
