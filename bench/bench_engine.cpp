// Kernel and whole-step throughput on dense piles in the paper's silo (D = 24 mm), reported as
// particle-steps per second, plus what each compile-time specialisation saves.
#include <benchmark/benchmark.h>

#include <map>
#include <memory>

#include "host/pour.hpp"
#include "host/system.hpp"
#include "kernels/forces.hpp"

namespace {
using namespace tapdem;

// A dense bidisperse pile: a square lattice of pitch 1.005 mm in the silo, so neighbouring
// 1.00/1.02 mm grains overlap slightly and each touches up to six others, the coordination of a
// settled pile (~6). Settling a real 60,000-grain pile would take longer than the benchmark.
GrainSet dense_pile(std::size_t n) {
  const double pitch = 1.005e-3, lim = 0.012 - 0.51e-3;
  std::vector<std::pair<double, double>> sites;
  const int m = static_cast<int>(lim / pitch);
  for (int j = -m; j <= m; ++j)
    for (int i = -m; i <= m; ++i)
      if ((i * i + j * j) * pitch * pitch <= lim * lim) sites.emplace_back(i * pitch, j * pitch);
  GrainSet g;
  for (std::size_t k = 0; k < n; ++k) {
    const auto& s = sites[k % sites.size()];
    g.x.push_back(s.first);
    g.y.push_back(s.second);
    g.z.push_back(0.51e-3 + static_cast<double>(k / sites.size()) * pitch);
    g.radius.push_back(k % 2 ? 0.51e-3 : 0.50e-3);
    g.id.push_back(static_cast<std::int32_t>(k));
  }
  return g;
}

EngineConfig paper(bool friction = true, bool liggghts = false, bool tally = false, bool moving = true) {
  EngineConfig c;
  c.grain = {1e8, 0.3, 0.5, friction ? 0.5 : 0.0, 2500};
  c.wall = c.grain;
  c.liggghts_tangential = liggghts;
  c.tally = tally;
  c.moving_walls = moving;
  c.container_radius = 0.012;
  c.dt = 1e-6;
  c.skin = 0.5e-3;
  c.guard_every = 0;
  c.v_max = 1.07;
  return c;
}

void set_counters(benchmark::State& st, std::size_t n) {
  st.counters["particle_steps_per_s"] =
      benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsIterationInvariantRate);
  st.counters["grains"] = static_cast<double>(n);
}

void BM_NeighborBuild(benchmark::State& st) {
  const auto n = static_cast<std::size_t>(st.range(0));
  System s(paper(), dense_pile(n));
  for (auto _ : st) s.force_rebuild();
  set_counters(st, n);
}

void BM_ContactForces(benchmark::State& st) {
  const auto n = static_cast<std::size_t>(st.range(0));
  System s(paper(), dense_pile(n));
  for (auto _ : st) s.compute_forces();
  set_counters(st, n);
  st.counters["contacts_per_grain"] = 2.0 * static_cast<double>(s.count_contacts()) / n;
}

void BM_FullStep(benchmark::State& st) {
  const auto n = static_cast<std::size_t>(st.range(0));
  System s(paper(), dense_pile(n));
  for (auto _ : st) s.step();
  set_counters(st, n);
  st.counters["rebuild_fraction"] =
      static_cast<double>(s.stats().rebuilds) / static_cast<double>(std::max<std::int64_t>(1, s.stats().steps));
  st.counters["bytes_per_grain"] = static_cast<double>(s.buffer_bytes()) / static_cast<double>(n);
}

// The neighbor skin (arg 1, in micrometres): fewer listed partners against more frequent rebuilds.
void BM_FullStepSkin(benchmark::State& st) {
  const auto n = static_cast<std::size_t>(st.range(0));
  EngineConfig c = paper();
  c.skin = static_cast<double>(st.range(1)) * 1e-6;
  System s(c, dense_pile(n));
  s.run(200);  // the lattice relaxes: rebuilds then come at their steady rate
  const auto r0 = s.stats().rebuilds, s0 = s.stats().steps;
  for (auto _ : st) s.step();
  set_counters(st, n);
  st.counters["rebuild_fraction"] = static_cast<double>(s.stats().rebuilds - r0) /
                                    static_cast<double>(std::max<std::int64_t>(1, s.stats().steps - s0));
  st.counters["slots_per_grain"] = static_cast<double>(s.stride());
}

// Specialisations at N = 10,000: arg 0 = friction capped (reference), 1 = frictionless,
// 2 = LIGGGHTS tangential, 3 = energy tally on, 4 = static walls, 5 = monodisperse.
void BM_ForcesVariant(benchmark::State& st) {
  const std::size_t n = 10000;
  GrainSet g = dense_pile(n);
  EngineConfig c = paper();
  switch (st.range(0)) {
    case 1: c = paper(false); break;
    case 2: c = paper(true, true); break;
    case 3: c = paper(true, false, true); break;
    case 4: c = paper(true, false, false, false); break;
    case 5: for (auto& r : g.radius) r = 0.505e-3; break;  // same lattice overlap as the 1.00/1.02 pairs
    default: break;
  }
  static const char* names[] = {"friction_capped", "frictionless", "liggghts_tangential",
                                "energy_tally", "static_walls", "monodisperse"};
  st.SetLabel(names[st.range(0)]);
  System s(c, g);
  for (auto _ : st) s.compute_forces();
  set_counters(st, n);
}

// The force loop's instruction-set instances side by side (arg 0: 0 = base, 1 = avx512, 2 = avx2) at the
// engine's default skin of 0.1 mm and at LIGGGHTS's usual 0.5 mm (arg 1, micrometres), N = 10,000,
// capped and LIGGGHTS tangential laws (arg 2: 0, 1). All instances give the same forces bit for bit.
void BM_ForcesIsa(benchmark::State& st) {
  const auto isa = static_cast<ForceIsa>(st.range(0));
  if (!force_isa_available(isa)) {
    st.SkipWithError("instruction set not available on this CPU or build");
    return;
  }
  const ForceIsa before = force_isa();
  set_force_isa(isa);
  const std::size_t n = 10000;
  EngineConfig c = paper(true, st.range(2) != 0);
  c.skin = static_cast<double>(st.range(1)) * 1e-6;
  System s(c, dense_pile(n));
  for (auto _ : st) s.compute_forces();
  set_force_isa(before);
  set_counters(st, n);
  st.SetLabel(force_isa_name(isa));
}

BENCHMARK(BM_NeighborBuild)->Arg(2000)->Arg(10000)->Arg(60000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ContactForces)->Arg(2000)->Arg(10000)->Arg(60000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_FullStep)->Arg(1000)->Arg(2000)->Arg(10000)->Arg(60000)->Arg(200000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_FullStepSkin)->ArgsProduct({{10000}, {50, 100, 250, 500}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ForcesVariant)->DenseRange(0, 5)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ForcesIsa)->ArgsProduct({{0, 1, 2}, {100, 500}, {0, 1}})->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
