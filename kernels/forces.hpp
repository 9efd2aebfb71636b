// Contact forces and torques on every grain from its neighbor list and the container walls,
// specialised at compile time for the features a scene uses.
#pragma once

#include <cstddef>
#include <cstdint>

#include "hertz.hpp"
#include "integrate.hpp"
#include "views.hpp"

namespace tapdem {

// The features a kernel instance is built for; the host picks the instance once per scene.
struct Features {
  TangentialMode tangential = TangentialMode::capped;  // none: frictionless, no rotation
  bool polydisperse = true;  // false: one radius and mass for all grains (constants, fewer loads)
  bool moving_walls = true;  // false: the container never moves (no wall velocity terms)
  bool tally = false;        // per-grain energy ledger (contact and wall work)
};

struct ForceParams {
  PairParams grain;        // grain-grain pair
  PairParams wall;         // grain-wall pair
  real dt = 0;
  real mono_radius = 0;    // used when !polydisperse
  real mono_mass = 0;
};

// The velocity Verlet second half step (integrate.hpp), which contact_forces can take on: each
// grain's new force is at hand in its pass there, so the step needs no sweep of its own.
struct FirstHalf;
struct SecondHalf {
  IntegrateParams prm;
  TallyView tally;            // the energy ledger, for instances with Features::tally
  FirstHalf* first = nullptr;  // take the step's first half as well (FirstHalf)
  // Then take the next step's first half too (its moved2 out), each block of grains right after
  // its kick (the scalar instance: each thread's grains after theirs), and the next call passes no
  // `first`: on host threads a step of a run then synchronises once
  // less, and a block of grains advances while it is in cache. The same arithmetic on the same
  // values as the next step's own first half, so the same bits; nothing may read the state between.
  FirstHalf* next = nullptr;
};

// The step's first half (integrate_first_half) taken inside the force kernel's parallel region, so
// that a host step is one region: each thread advances its own grains (the same split as the
// force passes), the threads agree on the largest squared displacement since the list was built,
// and the forces follow only while it is at most `rebuild_d2`. Otherwise the kernel returns with
// the grains advanced and no forces computed: the caller rebuilds the list and calls it again
// without `first`. Each region costs a wake-up of the team and a barrier with a system call in
// libgomp (3.3 us on the project's VM, docs/performance.md). The offload build honours it too, as a
// device loop of its own ahead of the passes.
struct FirstHalf {
  IntegrateParams prm;
  real rebuild_d2 = 0;
  real moved2 = 0;  // out: the largest squared displacement
};

// With box.piles > 1 (a batched ensemble), p.pile says which container each grain is in.
// Each pair is evaluated once and every grain gathers its pairs in partner-id order (PairView, no
// atomics), so the result does not depend on the thread count or memory order. Writes f, t (and
// fwall_z when tally is on); with `kick`, also advances v and w by the second half step (and the
// ledger with a tally).
void contact_forces(const Features& feat, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, const SecondHalf* kick, bool on_device);

// Instruction sets the host force loop is built for. Every one gives the same numbers bit for bit
// (no fused multiply-add, selects instead of branches); they differ only in speed. `avx512` and
// `avx2` (the same vector loop at half the width) exist in x86-64 host builds (not under offload)
// and run only where the CPU has x86-64-v4 or x86-64-v3. The default is the widest available.
enum class ForceIsa : int { base = 0, avx512 = 1, avx2 = 2 };
inline constexpr int kNumForceIsas = 3;
// Whether the instance is the vector loop, which stages its pairs and reads the packed rows.
inline constexpr bool force_isa_vector(ForceIsa isa) { return isa != ForceIsa::base; }
const char* force_isa_name(ForceIsa isa);
bool force_isa_available(ForceIsa isa);  // built in and supported by this CPU
ForceIsa force_isa();                    // the one contact_forces uses (default: the best available)
bool set_force_isa(ForceIsa isa);        // false (and nothing changes) when it is not available

// The vector instances' rings of packed grain rows (PairView::pack): kPackRowsPerThread rows of
// kPackWidth reals per thread. The host sizes the buffer with pack_reals and hands the kernel
// pack_aligned of it (64-byte aligned, so no row straddles more cache lines than it must). In float
// a row is 16 reals, one line, so its first eight load as one aligned 256-bit vector (forces.cpp).
inline constexpr index_t kPackWidth = sizeof(real) == 4 ? 16 : 12;
inline constexpr index_t kPackRowsPerThread = 2048;
inline std::size_t pack_reals(int threads) {
  return static_cast<std::size_t>(kPackWidth) * kPackRowsPerThread * static_cast<std::size_t>(threads) +
         64 / sizeof(real);
}
inline real* pack_aligned(real* buf) {
  const auto addr = reinterpret_cast<std::uintptr_t>(buf);
  return buf + ((64 - addr % 64) % 64) / sizeof(real);
}

// One instance per instruction set (forces.cpp compiled once for each).
namespace force_base {
void contact_forces(const Features& feat, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, const SecondHalf* kick, bool on_device);
}
// A vector instance is two objects: contact_forces (the frictional laws, and the frictionless one
// through contact_forces_frictionless) and contact_forces_frictionless, built with other flags.
namespace force_avx512 {
void contact_forces(const Features& feat, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, const SecondHalf* kick, bool on_device);
void contact_forces_frictionless(const Features& feat, const ParticleView& p, const NeighborView& nl,
                                 const PairView& pv, const WallHistoryView& wh, const ContainerState& box,
                                 const ForceParams& prm, real* fwall_z, const SecondHalf* kick, bool on_device);
}
namespace force_avx2 {
void contact_forces(const Features& feat, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, const SecondHalf* kick, bool on_device);
void contact_forces_frictionless(const Features& feat, const ParticleView& p, const NeighborView& nl,
                                 const PairView& pv, const WallHistoryView& wh, const ContainerState& box,
                                 const ForceParams& prm, real* fwall_z, const SecondHalf* kick, bool on_device);
}

}  // namespace tapdem
