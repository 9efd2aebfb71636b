// Compile-time configuration shared by every kernel: the floating-point type and the one loop pragma
// that becomes a target region under offload and a host-thread loop otherwise.
#pragma once

#include <cstdint>
#include <type_traits>

#ifndef TAPDEM_REAL_TYPE
#define TAPDEM_REAL_TYPE double
#endif
#ifndef TAPDEM_ACCUM_TYPE
#define TAPDEM_ACCUM_TYPE TAPDEM_REAL_TYPE
#endif
#ifndef TAPDEM_OFFLOAD
#define TAPDEM_OFFLOAD 0
#endif
#ifndef TAPDEM_OFFLOAD_SIMD
#define TAPDEM_OFFLOAD_SIMD 1
#endif

namespace tapdem {

using real = TAPDEM_REAL_TYPE;  // particle state; accumulations that must not drift use double
// Per-grain force/torque sums and the integrator's updates; `double` with a `float` state gives the
// "float storage, double accumulation" build (docs/accuracy.md).
using accum = TAPDEM_ACCUM_TYPE;
// Whether positions keep their rounding remainders (ParticleView::xr): with float positions a step
// below half a position's quantum was lost, so a grain whose speed is below quantum / (2 dt) kept
// its place while its velocity ran on, and a tall pile jittered and never settled
// (docs/accuracy.md, "Float positions at the paper's N").
inline constexpr bool kKeepRemainders = sizeof(real) < sizeof(double);
using index_t = std::int32_t;   // particle and slot indices (60,000 x 32 slots fits easily)
// The unsigned integer of a real's width, for tests and sign flips on its bit pattern.
using real_bits = std::conditional_t<sizeof(real) == 8, std::uint64_t, std::uint32_t>;

// Host threads pay a barrier per loop; below a few thousand grains one thread is faster, so the
// engine switches host parallelism off for small systems (results do not depend on it). One per
// thread: engines stepped side by side on their own threads (`tapdem bench --independent`) each
// set it for their own calls. Offload builds keep one (GCC refuses a thread-local in a target
// region's clauses), and their bench refuses --independent.
#if TAPDEM_OFFLOAD
inline bool g_host_parallel = true;
#else
inline thread_local bool g_host_parallel = true;
#endif

// For the contact law's helpers, which every force loop must inline to vectorise: GCC's budget
// otherwise drops them once a kernel holds more than one loop over the law.
#define TAPDEM_ALWAYS_INLINE inline __attribute__((always_inline))

}  // namespace tapdem

#define TAPDEM_STR_(x) #x
#define TAPDEM_PRAGMA_(x) _Pragma(TAPDEM_STR_(x))

// One spelling of the data-parallel loop. Under offload it is a target region that runs on the GPU
// when `on_device` is true and on host threads otherwise; pointers used inside must be locals that
// refer to buffers mapped with `target enter data` (implicit zero-length array-section mapping).
// `simd` is what puts iterations on a warp's 32 lanes: GCC's nvptx runtime maps OpenMP threads to
// warps and only simd iterations to lanes, so without it each warp runs one iteration at a time
// (docs/gpu.md, "What the compiler makes of the kernels"). The host fallback keeps the host
// build's rule for small systems (g_host_parallel): GCC evaluates `if(parallel:)` on the host, so
// the flag needs no device copy. TAPDEM_OFFLOAD_SIMD=0 (CMake TAPDEM_OFFLOAD_SIMD=OFF) drops `simd`,
// only so that tools/gpu-check can measure what it gains.
#if TAPDEM_OFFLOAD
#if TAPDEM_OFFLOAD_SIMD
#define TAPDEM_DEVICE_SIMD_ simd
#else
#define TAPDEM_DEVICE_SIMD_
#endif
#define TAPDEM_DEVICE_LOOP_IF_(on_device) \
  if(target: on_device) if(parallel: (on_device) || ::tapdem::g_host_parallel)
#define TAPDEM_PARALLEL_FOR(on_device) \
  TAPDEM_PRAGMA_(omp target teams distribute parallel for TAPDEM_DEVICE_SIMD_ TAPDEM_DEVICE_LOOP_IF_(on_device))
#define TAPDEM_PARALLEL_FOR_MAX(on_device, var) \
  TAPDEM_PRAGMA_(omp target teams distribute parallel for TAPDEM_DEVICE_SIMD_ TAPDEM_DEVICE_LOOP_IF_(on_device) reduction(max: var) map(tofrom: var))
#define TAPDEM_PARALLEL_FOR_SIMD_MAX(on_device, var) TAPDEM_PARALLEL_FOR_MAX(on_device, var)
#else
#define TAPDEM_PARALLEL_FOR(on_device) \
  TAPDEM_PRAGMA_(omp parallel for schedule(static) if(::tapdem::g_host_parallel))
#define TAPDEM_PARALLEL_FOR_MAX(on_device, var) \
  TAPDEM_PRAGMA_(omp parallel for schedule(static) reduction(max: var) if(::tapdem::g_host_parallel))
// The same with the loop also vectorised (schedule(static) keeps the thread split of the others).
#define TAPDEM_PARALLEL_FOR_SIMD_MAX(on_device, var) \
  TAPDEM_PRAGMA_(omp parallel for simd schedule(static) reduction(max: var) if(::tapdem::g_host_parallel))

#endif
