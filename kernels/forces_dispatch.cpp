// Picks the contact-force instance for this CPU once, so one binary runs everywhere and uses AVX-512
// or AVX2 where the CPU has it; tests and benchmarks can force an instance to compare them.
#include "forces.hpp"

namespace tapdem {

namespace {

bool cpu_has(ForceIsa isa) {
  switch (isa) {
    case ForceIsa::base:
      return true;
    case ForceIsa::avx512:
#if TAPDEM_HAVE_FORCE_AVX512
      // The x86-64-v4 set the instance is compiled for (libgcc also checks that the OS saves the
      // AVX-512 registers).
      __builtin_cpu_init();
      return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
             __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512dq") &&
             __builtin_cpu_supports("avx512cd");
#else
      return false;
#endif
    case ForceIsa::avx2:
#if TAPDEM_HAVE_FORCE_AVX2
      __builtin_cpu_init();
      return __builtin_cpu_supports("x86-64-v3");
#else
      return false;
#endif
  }
  return false;
}

ForceIsa best_isa() {
  if (cpu_has(ForceIsa::avx512)) return ForceIsa::avx512;
  return cpu_has(ForceIsa::avx2) ? ForceIsa::avx2 : ForceIsa::base;
}

ForceIsa g_isa = best_isa();

}  // namespace

const char* force_isa_name(ForceIsa isa) {
  switch (isa) {
    case ForceIsa::base: return "base";
    case ForceIsa::avx512: return "avx512";
    case ForceIsa::avx2: return "avx2";
  }
  return "?";
}

bool force_isa_available(ForceIsa isa) { return cpu_has(isa); }

ForceIsa force_isa() { return g_isa; }

bool set_force_isa(ForceIsa isa) {
  if (!cpu_has(isa)) return false;
  g_isa = isa;
  return true;
}

void contact_forces(const Features& f, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box,
                    const ForceParams& prm, real* fwall_z, const SecondHalf* kick, bool on_device) {
  // Only host builds have the vector instances (an offload build runs its one instance everywhere).
#if TAPDEM_HAVE_FORCE_AVX512
  if (g_isa == ForceIsa::avx512)
    return force_avx512::contact_forces(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
#endif
#if TAPDEM_HAVE_FORCE_AVX2
  if (g_isa == ForceIsa::avx2)
    return force_avx2::contact_forces(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
#endif
  force_base::contact_forces(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
}

}  // namespace tapdem
