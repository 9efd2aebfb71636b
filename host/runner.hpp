// The tap runner: pours each realization, runs the scene's protocol tap by tap until the pile is
// static, hands settled frames to the analyzers, writes results and checkpoints, and resumes.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "host/scene.hpp"

namespace tapdem {

struct RunOptions {
  std::string out_dir;
  int threads = 0;        // 0: OpenMP default
  int realization = -1;   // -1: all realizations
  bool overwrite = false;
  int progress = -1;      // -1: a live line on a terminal, log lines otherwise; 0: quiet
  int batch = 1;          // realizations stepped together in one batched engine (1: one at a time)
  int engines = 0;        // engines a batch is dealt out to, one host thread each (0: automatic)
};

// Settling of a pile: translational kinetic energy (rotation about contact normals is undamped in
// Hertz-Mindlin and can persist forever, see docs/physics.md) below the threshold for
// `consecutive` checks in a row, after the container has come to rest.
struct SettleResult {
  bool settled = false;
  double time = 0;          // s since the start (of the tap or pour)
  double ke_trans = 0, ke_rot = 0;  // J at the end
  std::int64_t steps = 0;
};

class System;

// A realization's initial pile: grains inserted at random (seeded) in the pour region, fallen and
// settled by the scene's pour criterion.
// `one_thread`: the engine's loops stay on the calling thread (pours side by side).
std::unique_ptr<System> pour_pile(const Scene& scene, std::uint64_t seed, SettleResult* result,
                                  bool one_thread = false);

// Runs until static (see SettleResult); during a tap, `sample(t)` is called every `sample_interval`
// seconds of simulated time from the tap's start.
SettleResult settle_pile(System& sys, const Scene& scene, const Settle& c, bool tap,
                         double sample_interval, const std::function<void(double)>& sample);

// The engines a batched group of `piles` piles is dealt out to, one host thread stepping each
// (RunOptions::engines). `requested` 0 picks: one per thread where the threads divide the piles,
// or where the whole group is under `parallel_min_grains` (one engine would run on one thread);
// otherwise one engine on all threads, which an uneven deal would leave waiting on its largest
// share. Never more engines than piles; offload builds always take one (it fills the device).
int batch_engines(int piles, std::int64_t grains_per_pile, int threads, int requested,
                  std::int64_t parallel_min_grains, bool offload);

// fn(0) .. fn(count - 1) side by side on `threads` host threads (a contiguous share each; 1: in
// order on the calling thread). The first exception by index is rethrown once all have run.
void side_by_side(int count, int threads, const std::function<void(int)>& fn);

// Writes RUNDIR (refusing an existing one unless overwrite) and runs everything. Returns the exit code.
int run_scene(const Scene& scene, const RunOptions& opt);
// Continues RUNDIR from its newest valid checkpoint; the results equal an uninterrupted run's.
int resume_run(const std::string& run_dir, const RunOptions& opt);
// What a run directory holds and how far it got.
std::string run_info(const std::string& run_dir);

// Seeds derived from the scene's base seed: one per realization and re-pour.
std::uint64_t derive_seed(std::uint64_t base, std::uint64_t a, std::uint64_t b = 0);

}  // namespace tapdem
