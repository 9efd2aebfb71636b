// The one contact-force loop, instantiated for each feature combination (see forces.hpp). This file
// is compiled once per instruction set (TAPDEM_FORCE_NS); forces_dispatch.cpp picks one at run time.
#include "forces.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <type_traits>

#if !TAPDEM_OFFLOAD
#include <omp.h>
#include <sched.h>

#include <atomic>
#include <chrono>
#endif

#ifndef TAPDEM_FORCE_NS
#define TAPDEM_FORCE_NS force_base
#endif
#ifndef TAPDEM_FORCE_VECTOR
#define TAPDEM_FORCE_VECTOR 0
#endif
// Which laws this object holds: 0 all, 1 the frictional ones (the frictionless one comes from the
// object built with 2, which has flags of its own: kernels/CMakeLists.txt).
#ifndef TAPDEM_FORCE_MODES
#define TAPDEM_FORCE_MODES 0
#endif

namespace tapdem::TAPDEM_FORCE_NS {

namespace {

constexpr bool kVector = TAPDEM_FORCE_VECTOR != 0;

// A FirstHalf's advance of the grains [i0, i1): their largest squared displacement.
inline real first_half_span(const ParticleView& p, const FirstHalf& h, index_t i0, index_t i1) {
  return h.prm.rotation ? first_half_range_of<true>(p, h.prm, i0, i1)
                        : first_half_range_of<false>(p, h.prm, i0, i1);
}

#if !TAPDEM_OFFLOAD
// Raises a maximum the host threads share to `most`: the same whatever the order they come in.
inline void raise_max(real& shared, real most) {
  std::atomic_ref<real> all(shared);
  for (real cur = all.load(std::memory_order_relaxed);
       most > cur && !all.compare_exchange_weak(cur, most, std::memory_order_relaxed);) {
  }
}

// The barriers inside the host region. libgomp's last thread to arrive at a barrier always makes a
// futex system call (1.6 us a barrier on the project's VM, against 0.2 us here). The waiting threads
// spin, and yield once the wait is long, as when there are more threads than cores.
struct SpinBarrier {
  std::atomic<unsigned> arrived{0}, generation{0};

  void wait(unsigned threads) {
    if (threads <= 1) return;
    const unsigned g = generation.load(std::memory_order_acquire);
    if (arrived.fetch_add(1, std::memory_order_acq_rel) + 1 == threads) {
      arrived.store(0, std::memory_order_relaxed);
      generation.store(g + 1, std::memory_order_release);
      return;
    }
    for (unsigned k = 0; generation.load(std::memory_order_acquire) == g; ++k) {
      if (k < 2048) {
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
      } else {
        sched_yield();
      }
    }
  }
};

// A host thread's working time in one call (PairView::busy), its barrier waits left out. It adds to
// the thread's entry when it goes out of scope, at the end of the thread's work.
struct BusyClock {
  using Clock = std::chrono::steady_clock;
  double* out;
  Clock::time_point since{};
  double sum = 0;
  explicit BusyClock(double* o) : out(o) { resume(); }
  void resume() {
    if (out != nullptr) since = Clock::now();
  }
  void pause() {
    if (out != nullptr) sum += std::chrono::duration<double>(Clock::now() - since).count();
  }
  ~BusyClock() {
    if (out == nullptr) return;
    pause();
    *out += sum;
  }
  BusyClock(const BusyClock&) = delete;
  BusyClock& operator=(const BusyClock&) = delete;
};
#endif

// Pass 2's grain loop: a device loop under offload; on the host a thread's loop over its range.
#if TAPDEM_OFFLOAD
#define TAPDEM_GRAIN_LOOP(on_device) TAPDEM_PARALLEL_FOR(on_device)
#else
#define TAPDEM_GRAIN_LOOP(on_device)
#endif

// What the law needs of a pair's two grains: their separation, the sum and product of their radii,
// their summed inverse mass, the relative velocity and (with friction) r_i w_i + r_j w_j, summed in
// an order-free way so the law is antisymmetric: the partner's side would see exactly the opposite
// values.
struct PairInput {
  real dx, dy, dz, rsum, rprod, b, ux, uy, uz, ax, ay, az;
};

template <bool Poly, bool Friction>
inline PairInput pair_input(index_t i, index_t j, const real* x, const real* y, const real* z,
                            const real* vx, const real* vy, const real* vz, const real* wx,
                            const real* wy, const real* wz, const real* rad, const real* inv_mass,
                            real mono_r) {
  PairInput in;
  in.dx = x[i] - x[j];
  in.dy = y[i] - y[j];
  in.dz = z[i] - z[j];
  const real ri = Poly ? rad[i] : mono_r, rj = Poly ? rad[j] : mono_r;
  in.rsum = ri + rj;
  in.rprod = ri * rj;
  in.b = Poly ? inv_mass[i] + inv_mass[j] : real(0);
  in.ux = vx[i] - vx[j];
  in.uy = vy[i] - vy[j];
  in.uz = vz[i] - vz[j];
  in.ax = in.ay = in.az = real(0);
  if constexpr (Friction) {
    in.ax = ri * wx[i] + rj * wx[j];
    in.ay = ri * wy[i] + rj * wy[j];
    in.az = ri * wz[i] + rj * wz[j];
  }
  return in;
}

// One pair's results from its inputs, r2 = |dx|^2 and whether it touches (on): the force on the
// first grain and n x F_t, zeros when it does not touch, and its new tangential history (zero too
// then). xi: the pair's history before the step. Every choice is a select (hertz_mindlin with
// Branchless), so a loop of these vectorises; the scalar build calls it only for touching pairs.
struct PairOut {
  real fx, fy, fz, cx, cy, cz, hx, hy, hz;
};
template <TangentialMode Mode, bool Poly, bool Branchless>
TAPDEM_ALWAYS_INLINE PairOut pair_law(const PairInput& in, real r2, bool on, real xix, real xiy, real xiz,
                        const PairParams& gg, real dt, real mono_rstar, real mono_mstar) {
  constexpr bool kFriction = Mode != TangentialMode::none;
  const real dx = in.dx, dy = in.dy, dz = in.dz, rsum = in.rsum;
  const real r = std::sqrt(r2);
  real inv_r, r_star, m_star;
  if constexpr (Poly) {
    // One division serves 1/r, R* = r_i r_j / (r_i + r_j) and m* = 1 / (1/m_i + 1/m_j).
    const real b = in.b;
    const real inv = real(1) / (r * rsum * b);
    inv_r = rsum * b * inv;
    r_star = in.rprod * r * b * inv;
    m_star = r * rsum * inv;
  } else {
    inv_r = real(1) / r;
    r_star = mono_rstar;
    m_star = mono_mstar;
  }
  const real nx = dx * inv_r, ny = dy * inv_r, nz = dz * inv_r;
  const real delta = rsum - r;
  real ux = in.ux, uy = in.uy, uz = in.uz;
  if constexpr (kFriction) {
    // Contact-point velocity: (r_i w_i + r_j w_j) x n.
    const real ax = in.ax, ay = in.ay, az = in.az;
    ux -= ay * nz - az * ny;
    uy -= az * nx - ax * nz;
    uz -= ax * ny - ay * nx;
  }
  const ContactResult c = hertz_mindlin<Mode, Branchless>(gg, delta, r_star, m_star, nx, ny, nz, ux,
                                                          uy, uz, xix, xiy, xiz, dt);
  PairOut o;
  o.fx = on ? c.fn * nx + c.ftx : real(0);
  o.fy = on ? c.fn * ny + c.fty : real(0);
  o.fz = on ? c.fn * nz + c.ftz : real(0);
  o.cx = o.cy = o.cz = o.hx = o.hy = o.hz = real(0);
  if constexpr (kFriction) {
    o.hx = on ? xix : real(0);
    o.hy = on ? xiy : real(0);
    o.hz = on ? xiz : real(0);
    o.cx = on ? ny * c.ftz - nz * c.fty : real(0);
    o.cy = on ? nz * c.ftx - nx * c.ftz : real(0);
    o.cz = on ? nx * c.fty - ny * c.ftx : real(0);
  }
  return o;
}

// Pair k's new tangential history (PairView's xi_x ... xi_z).
template <bool Friction>
TAPDEM_ALWAYS_INLINE void store_history(index_t k, const PairOut& o, real* hx, real* hy, real* hz) {
  if constexpr (Friction) {
    hx[k] = o.hx;
    hy[k] = o.hy;
    hz[k] = o.hz;
  }
}

// Pair k's results into its row (PairView::res; the row's padding stays zero) and its new history.
template <bool Friction>
TAPDEM_ALWAYS_INLINE void store_pair(index_t k, const PairOut& o, real* res, real* hx, real* hy, real* hz) {
  real* r = res + pair_res_width(Friction) * k;
  r[0] = o.fx;
  r[1] = o.fy;
  r[2] = o.fz;
  if constexpr (Friction) {
    r[3] = o.cx;
    r[4] = o.cy;
    r[5] = o.cz;
  }
  store_history<Friction>(k, o, hx, hy, hz);
}

// Pair k's results zeroed (out of contact).
template <bool Friction>
TAPDEM_ALWAYS_INLINE void clear_pair(index_t k, real* res) {
  real* r = res + pair_res_width(Friction) * k;
  for (index_t c = 0; c < (Friction ? 6 : 3); ++c) r[c] = real(0);
}

// The vector instance reads its pairs' inputs from a staging block, so the law's loop loads them
// contiguously: an 8-wide gather costs more than eight scalar loads on the CPUs measured
// (docs/performance.md).
constexpr index_t kStage = 64;

// What the vector loop counts a block's contacts in. The smallest type in the loop sets GCC's
// vectorisation factor, and the law is bound by the latency of its square roots and divisions, so a
// narrow count puts several vectors of each value, and as many independent chains, in flight:
// 32-bit lanes give double two vectors (1.07x with AVX2, 1.05x with AVX-512; 16-bit lanes gained no
// more); float gets four 16-wide vectors with AVX-512 from 8-bit lanes (`mixed`: 1.025x settled,
// 1.03x on a tap) and two 8-wide ones with AVX2 from 16-bit lanes (1.00-1.03x; 8-bit lanes no
// more). A block's count, at most kStage, fits each. docs/performance.md.
#if TAPDEM_FORCE_VECTOR && defined(__AVX512F__)
using ContactCount = std::conditional_t<sizeof(real) == 4, std::int8_t, index_t>;
#elif TAPDEM_FORCE_VECTOR
using ContactCount = std::conditional_t<sizeof(real) == 4, std::int16_t, index_t>;
#else
using ContactCount = index_t;
#endif
static_assert(kStage <= 127, "a block's contact count must fit ContactCount");
struct PairStage {
  alignas(64) real dx[kStage], dy[kStage], dz[kStage], ux[kStage], uy[kStage], uz[kStage];
  alignas(64) real rsum[kStage], rprod[kStage], b[kStage], ax[kStage], ay[kStage], az[kStage];
};

// Pair l of a stage, written and read back: only the fields the scene's features use.
template <bool Poly, bool Friction>
inline void stage_pair(PairStage& st, index_t l, const PairInput& in) {
  st.dx[l] = in.dx;
  st.dy[l] = in.dy;
  st.dz[l] = in.dz;
  st.ux[l] = in.ux;
  st.uy[l] = in.uy;
  st.uz[l] = in.uz;
  if constexpr (Poly) {
    st.rsum[l] = in.rsum;
    st.rprod[l] = in.rprod;
    st.b[l] = in.b;
  }
  if constexpr (Friction) {
    st.ax[l] = in.ax;
    st.ay[l] = in.ay;
    st.az[l] = in.az;
  }
}
template <bool Poly, bool Friction>
TAPDEM_ALWAYS_INLINE PairInput staged_pair(const PairStage& st, index_t l, real mono_r) {
  PairInput in;
  in.dx = st.dx[l];
  in.dy = st.dy[l];
  in.dz = st.dz[l];
  in.rsum = Poly ? st.rsum[l] : mono_r + mono_r;
  in.rprod = Poly ? st.rprod[l] : real(0);
  in.b = Poly ? st.b[l] : real(0);
  in.ux = st.ux[l];
  in.uy = st.uy[l];
  in.uz = st.uz[l];
  in.ax = Friction ? st.ax[l] : real(0);
  in.ay = Friction ? st.ay[l] : real(0);
  in.az = Friction ? st.az[l] : real(0);
  return in;
}

// With a pack buffer (PairView::pack), the staging reads each grain as three 4-wide rows,
// [x y z r], [vx vy vz 1/m], [r wx, r wy, r wz, r], and builds four pairs at a time with 4-wide
// arithmetic and a transpose instead of one scalar at a time. Every value is the scalar one bit
// for bit: in the first two rows lane 3 subtracts the partner's row times -1, so
// r_i - (-r_j) = r_i + r_j exactly; the third row's sum and product are pair_input's
// r_i w_i + r_j w_j and r_i r_j.
constexpr index_t kPack = kPackWidth;
// The rows are 32 bytes in double, wider than the base instance's registers; only the vector
// instance calls these helpers, so the ABI note GCC gives for the base one does not apply.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"
typedef real Row __attribute__((vector_size(4 * sizeof(real))));
using RowIndexElement = std::conditional_t<sizeof(real) == 8, std::int64_t, std::int32_t>;
typedef RowIndexElement RowIndex __attribute__((vector_size(4 * sizeof(real))));

// A row of V's width from p and to p, at any alignment.
template <class V = Row>
inline V load_row(const real* p) {
  V r;
  __builtin_memcpy(&r, p, sizeof r);
  return r;
}
template <class V>
inline void store_row(real* p, V r) {
  __builtin_memcpy(p, &r, sizeof r);
}

// Rows a, b, c, d to columns: o_k = (a_k, b_k, c_k, d_k). The first interleave is the one each
// width has as a single instruction: per 128-bit half for double (lanes 0 and 2 of a and b, then
// 1 and 3), across the register for float (lanes 0 and 1, then 2 and 3); double's halves then
// come out with columns 1 and 2 swapped.
inline void transpose_rows(Row a, Row b, Row c, Row d, real* o0, real* o1, real* o2, real* o3) {
  constexpr bool kHalves = sizeof(real) == 8;
  constexpr RowIndex kFirst = kHalves ? RowIndex{0, 4, 2, 6} : RowIndex{0, 4, 1, 5};
  constexpr RowIndex kSecond = kHalves ? RowIndex{1, 5, 3, 7} : RowIndex{2, 6, 3, 7};
  const Row t0 = __builtin_shuffle(a, b, kFirst), t1 = __builtin_shuffle(a, b, kSecond);
  const Row t2 = __builtin_shuffle(c, d, kFirst), t3 = __builtin_shuffle(c, d, kSecond);
  store_row(o0, __builtin_shuffle(t0, t2, RowIndex{0, 1, 4, 5}));
  store_row(kHalves ? o2 : o1, __builtin_shuffle(t0, t2, RowIndex{2, 3, 6, 7}));
  store_row(kHalves ? o1 : o2, __builtin_shuffle(t1, t3, RowIndex{0, 1, 4, 5}));
  store_row(o3, __builtin_shuffle(t1, t3, RowIndex{2, 3, 6, 7}));
}

// Eight pairs' first two rows at once in float, where 8 reals fill a 256-bit register: one
// 8-wide load a grain for [x y z r vx vy vz 1/m] and an 8 x 8 transpose, instead of two 4-wide
// loads and two 4 x 4 transposes per four pairs (1.01-1.07x on the settled pile; the same in double
// with 512-bit rows was 0.97-0.99x, docs/performance.md). Each stage's interleave is one
// instruction at that width: unpacklo/hi per 128-bit lane, a shuffle, then one across halves.
constexpr bool kWideRows = sizeof(real) == 4;
typedef real Row8 __attribute__((vector_size(8 * sizeof(real))));
typedef RowIndexElement Row8Index __attribute__((vector_size(8 * sizeof(real))));

// Rows r[0..7] to columns: o[c] receives (r[0][c], ..., r[7][c]). A template, so that only the
// float instances, which call it, compile it.
template <class T = real>
inline void transpose_rows8(const Row8 (&r)[8], real* const (&o)[8]) {
  static_assert(sizeof(T) == 4, "the interleaves below are float's");
  // [a0 b0 a1 b1 | a4 b4 a5 b5] and [a2 b2 a3 b3 | a6 b6 a7 b7].
  constexpr Row8Index kLo = {0, 8, 1, 9, 4, 12, 5, 13}, kHi = {2, 10, 3, 11, 6, 14, 7, 15};
  constexpr Row8Index kPairLo = {0, 1, 8, 9, 4, 5, 12, 13}, kPairHi = {2, 3, 10, 11, 6, 7, 14, 15};
  constexpr Row8Index kHalfLo = {0, 1, 2, 3, 8, 9, 10, 11}, kHalfHi = {4, 5, 6, 7, 12, 13, 14, 15};
  Row8 t[8], u[8];
  for (int q = 0; q < 4; ++q) {
    t[2 * q] = __builtin_shuffle(r[2 * q], r[2 * q + 1], kLo);
    t[2 * q + 1] = __builtin_shuffle(r[2 * q], r[2 * q + 1], kHi);
  }
  for (int h = 0; h < 2; ++h) {
    const int b = 4 * h;
    u[b + 0] = __builtin_shuffle(t[b + 0], t[b + 2], kPairLo);
    u[b + 1] = __builtin_shuffle(t[b + 0], t[b + 2], kPairHi);
    u[b + 2] = __builtin_shuffle(t[b + 1], t[b + 3], kPairLo);
    u[b + 3] = __builtin_shuffle(t[b + 1], t[b + 3], kPairHi);
  }
  // u[m] holds columns m and m + 4 of rows 0-3, u[4 + m] those of rows 4-7.
  for (int m = 0; m < 4; ++m) {
    store_row(o[m], __builtin_shuffle(u[m], u[m + 4], kHalfLo));
    store_row(o[m + 4], __builtin_shuffle(u[m], u[m + 4], kHalfHi));
  }
}

// A pair's third row from its grains' rows: r_i w_i + r_j w_j, and r_i r_j in lane 3 (pair_input's
// products and sum).
inline Row friction_row(const real* pi, const real* pj) {
  const Row ai = load_row(pi + 8), aj = load_row(pj + 8);
  return __builtin_shuffle(ai + aj, ai * aj, RowIndex{0, 1, 2, 7});
}
#pragma GCC diagnostic pop

// A block's pair results as the vector law leaves them, one array a component (force, torque), to
// be turned into rows (PairView::res) by results_to_rows.
struct PairResults {
  alignas(64) real c[6][kStage];
};

// Results l of a block into its slot of `out`.
template <bool Friction>
TAPDEM_ALWAYS_INLINE void stage_result(PairResults& out, index_t l, const PairOut& o) {
  out.c[0][l] = o.fx;
  out.c[1][l] = o.fy;
  out.c[2][l] = o.fz;
  if constexpr (Friction) {
    out.c[3][l] = o.cx;
    out.c[4][l] = o.cy;
    out.c[5][l] = o.cz;
  }
}

// Results 0 ... m-1 of `o` to the rows row(0) ... row(m-1), by transposes: eight pairs a time in
// float with friction (an 8 x 8 transpose, rows 6 and 7 the zero padding), four otherwise (4 x 4,
// twice for double's two half rows with friction), the remainder one by one.
template <bool Friction, class RowOf>
TAPDEM_ALWAYS_INLINE void results_to(const PairResults& o, index_t m, RowOf row) {
  index_t l = 0;
  const Row zero = {0, 0, 0, 0};
  if constexpr (Friction && kWideRows) {
    for (; l + 8 <= m; l += 8) {
      const Row8 z8 = {0, 0, 0, 0, 0, 0, 0, 0};
      const Row8 r[8] = {load_row<Row8>(o.c[0] + l), load_row<Row8>(o.c[1] + l), load_row<Row8>(o.c[2] + l),
                         load_row<Row8>(o.c[3] + l), load_row<Row8>(o.c[4] + l), load_row<Row8>(o.c[5] + l),
                         z8, z8};
      transpose_rows8(r, {row(l), row(l + 1), row(l + 2), row(l + 3), row(l + 4), row(l + 5), row(l + 6),
                          row(l + 7)});
    }
  } else {
    for (; l + 4 <= m; l += 4) {
      real *b0 = row(l), *b1 = row(l + 1), *b2 = row(l + 2), *b3 = row(l + 3);
      transpose_rows(load_row(o.c[0] + l), load_row(o.c[1] + l), load_row(o.c[2] + l),
                     Friction ? load_row(o.c[3] + l) : zero, b0, b1, b2, b3);
      if constexpr (Friction)
        transpose_rows(load_row(o.c[4] + l), load_row(o.c[5] + l), zero, zero, b0 + 4, b1 + 4, b2 + 4, b3 + 4);
    }
  }
  for (; l < m; ++l)
    for (index_t c = 0; c < (Friction ? 6 : 3); ++c) row(l)[c] = o.c[c][l];
}

// A block's m results to the consecutive rows from `rows` on.
template <bool Friction>
inline void results_to_rows(const PairResults& o, index_t m, real* rows) {
  constexpr index_t W = pair_res_width(Friction);
  results_to<Friction>(o, m, [rows](index_t l) { return rows + W * l; });
}

// Where wall w (floor, side or lid) meets a grain at (x, y, z) of radius r: the overlap (<= 0:
// apart) and the unit normal pointing into the grain.
inline void wall_gap(int w, real xi, real yi, real zi, real ri, real zf, real zl, real R,
                     real& delta, real& nx, real& ny, real& nz) {
  nx = ny = nz = real(0);
  if (w == kWallFloor) {
    delta = ri - (zi - zf);
    nz = real(1);
  } else if (w == kWallSide) {
    const real rho2 = xi * xi + yi * yi;
    const real lim = R - ri;
    delta = real(-1);
    if (rho2 > lim * lim) {
      const real rho = std::sqrt(rho2);
      delta = rho + ri - R;
      nx = -xi / rho;
      ny = -yi / rho;
    }
  } else {
    delta = ri - (zl - zi);
    nz = real(-1);
  }
}

// A wall is a grain of infinite radius and mass, so R* = r_i and m* = m_i. u: the grain's
// velocity relative to the wall; returns the force on the grain and n x F_t (its torque / -r_i).
struct WallForce {
  real fx, fy, fz, cx, cy, cz;
};
template <TangentialMode Mode, bool Branchless, bool Friction>
inline WallForce wall_force(const PairParams& gw, real delta, real ri, real mi, real nx, real ny,
                            real nz, real ux, real uy, real uz, real wxi, real wyi, real wzi,
                            real& xix, real& xiy, real& xiz, real dt) {
  if constexpr (Friction) {
    ux -= ri * (wyi * nz - wzi * ny);
    uy -= ri * (wzi * nx - wxi * nz);
    uz -= ri * (wxi * ny - wyi * nx);
  }
  const ContactResult c =
      hertz_mindlin<Mode, Branchless>(gw, delta, ri, mi, nx, ny, nz, ux, uy, uz, xix, xiy, xiz, dt);
  WallForce f;
  f.fx = c.fn * nx + c.ftx;
  f.fy = c.fn * ny + c.fty;
  f.fz = c.fn * nz + c.ftz;
  f.cx = ny * c.ftz - nz * c.fty;
  f.cy = nz * c.ftx - nx * c.ftz;
  f.cz = nx * c.fty - ny * c.ftx;
  return f;
}

// A pair's row of results (PairView::res) as a vector, its bits, and the sums' vector.
typedef real ResRow4 __attribute__((vector_size(4 * sizeof(real))));
typedef real ResRow8 __attribute__((vector_size(8 * sizeof(real))));
typedef real_bits ResBits4 __attribute__((vector_size(4 * sizeof(real))));
typedef real_bits ResBits8 __attribute__((vector_size(8 * sizeof(real))));
typedef accum SumRow4 __attribute__((vector_size(4 * sizeof(accum))));
typedef accum SumRow8 __attribute__((vector_size(8 * sizeof(accum))));

// A grain's pair sum in partner-id order into s (force, then torque): one loop, the lower
// partners' results negated (a + (-b) is a - b to the last bit). The sign is built from the sign
// bit of j - lo, not selected by j < lo: GCC 12 splits a loop at such a test into a lower and an
// upper loop (-fsplit-loops), and their exits mispredict on a pile whose lists are too many for
// the predictor to learn step after step (1.20x mixed and 1.15x double on the 60,000-grain pile;
// 0.98-1.01x on the 10,000-grain one, where it learns them, docs/performance.md).
// Each slot's row is one vector: its force's sign bits flipped in the lower slots (-a exactly), its
// torque times -r_i (-(r_i c) exactly, so s - r_i c and s + (-r_i) c agree to the bit), converted
// to the sums' type and added, the padding adding zeros. Under offload, the same one lane at a time.
// s starts at zero and gets the sums.
template <bool Friction>
inline void slot_sums(index_t row, index_t m, index_t lo, real ri, const index_t* pair, const real* res,
                      accum* s) {
  constexpr index_t W = pair_res_width(Friction);
#if TAPDEM_OFFLOAD
  const real_bits one = std::bit_cast<real_bits>(real(1));
  for (index_t j = 0; j < m; ++j) {
    const real* r = res + W * pair[row + j];
    const real_bits below = static_cast<real_bits>(static_cast<std::uint32_t>(j - lo) >> 31) << (8 * sizeof(real) - 1);
    const real sgn = std::bit_cast<real>(one | below);  // -1 in the lower slots, else 1
    s[0] += sgn * r[0];
    s[1] += sgn * r[1];
    s[2] += sgn * r[2];
    if constexpr (Friction) {
      s[3] -= ri * r[3];
      s[4] -= ri * r[4];
      s[5] -= ri * r[5];
    }
  }
#else
  using V = std::conditional_t<Friction, ResRow8, ResRow4>;
  using B = std::conditional_t<Friction, ResBits8, ResBits4>;
  using A = std::conditional_t<Friction, SumRow8, SumRow4>;
  constexpr real_bits kSign = real_bits(1) << (8 * sizeof(real) - 1);
  V scale;
  B force_sign;
  if constexpr (Friction) {
    scale = V{1, 1, 1, -ri, -ri, -ri, 0, 0};
    force_sign = B{kSign, kSign, kSign, 0, 0, 0, 0, 0};
  } else {
    scale = V{1, 1, 1, 0};
    force_sign = B{kSign, kSign, kSign, 0};
  }
  A sum{};
  for (index_t j = 0; j < m; ++j) {
    V r;  // not load_row: the base instance would return a vector wider than its registers
    __builtin_memcpy(&r, res + W * pair[row + j], sizeof r);
    // All ones in the lower slots, from the sign bit of j - lo (a select on j < lo makes GCC split
    // the loop in two, whose exits mispredict: docs/performance.md).
    const real_bits below = -static_cast<real_bits>(static_cast<std::uint32_t>(j - lo) >> 31);
    const B t = reinterpret_cast<B>(r * scale) ^ (force_sign & below);  // a vector cast keeps the bits
    sum += __builtin_convertvector(reinterpret_cast<V>(t), A);
  }
  for (index_t c = 0; c < (Friction ? 6 : 3); ++c) s[c] = sum[c];
#endif
}

// Where pass 2 leaves a grain: its force and torque (and wall force for the ledger), then, with
// the fused second half step, v += dt/2 (f/m + g), w += dt/2 t/I and the ledger's trapezoid rule
// over the contact and wall powers. Built from the kernel's locals inside each loop, so that
// under offload its pointers are the device's.
struct GrainSink {
  real *fx, *fy, *fz, *tx, *ty, *tz, *fwz;
  const real *inv_mass, *inv_inertia, *wx, *wy, *wz;
  real *vx, *vy, *vz, *wxo, *wyo, *wzo;
  double *wc, *ww, *pc, *pw;
  real kh, kgx, kgy, kgz;
  double kdt;
  bool kicked, krot;

  template <bool Friction, bool Tally>
  void store(index_t i, real vxi, real vyi, real vzi, accum sfx, accum sfy, accum sfz, accum stx,
             accum sty, accum stz, accum fwall, real vwall) const {
    const real fxi = static_cast<real>(sfx), fyi = static_cast<real>(sfy),
               fzi = static_cast<real>(sfz);
    fx[i] = fxi;
    fy[i] = fyi;
    fz[i] = fzi;
    real txi = 0, tyi = 0, tzi = 0;
    if constexpr (Friction) {
      txi = static_cast<real>(stx);
      tyi = static_cast<real>(sty);
      tzi = static_cast<real>(stz);
      tx[i] = txi;
      ty[i] = tyi;
      tz[i] = tzi;
    }
    real fw = 0;
    if constexpr (Tally) {
      fw = static_cast<real>(fwall);
      fwz[i] = fw;
    }
    if (!kicked) return;
    const real a = kh * inv_mass[i];
    const real vx1 = vxi + (a * fxi + kh * kgx), vy1 = vyi + (a * fyi + kh * kgy),
               vz1 = vzi + (a * fzi + kh * kgz);
    vx[i] = vx1;
    vy[i] = vy1;
    vz[i] = vz1;
    real wx1 = 0, wy1 = 0, wz1 = 0;
    if (krot) {
      // Without friction the torque is zero and w keeps its value (tx, ty, tz hold zeros).
      if constexpr (!Friction) {
        txi = tx[i];
        tyi = ty[i];
        tzi = tz[i];
      }
      const real b = kh * inv_inertia[i];
      wx1 = wx[i] + b * txi;
      wy1 = wy[i] + b * tyi;
      wz1 = wz[i] + b * tzi;
      wxo[i] = wx1;
      wyo[i] = wy1;
      wzo[i] = wz1;
    }
    if constexpr (Tally) {
      double power = double(fxi) * vx1 + double(fyi) * vy1 + double(fzi) * vz1;
      if (krot) power += double(txi) * wx1 + double(tyi) * wy1 + double(tzi) * wz1;
      const double pwall = double(fw) * double(vwall);
      wc[i] += 0.5 * kdt * (pc[i] + power);
      ww[i] += 0.5 * kdt * (pw[i] + pwall);
      pc[i] = power;
      pw[i] = pwall;
    }
  }
};

// A block of grains in pass 2 of the vector instance: the sums so far, and the block's wall
// contacts staged for one vector loop (l: the grain's place in the block).
struct GrainSums {
  accum s[6][kStage];
  accum fwall[kStage];
};
struct WallStage {
  alignas(64) real d[kStage], nx[kStage], ny[kStage], nz[kStage], r[kStage], im[kStage];
  alignas(64) real vx[kStage], vy[kStage], vz[kStage], vw[kStage], wx[kStage], wy[kStage], wz[kStage];
  alignas(64) real hx[kStage], hy[kStage], hz[kStage];
  alignas(64) real fx[kStage], fy[kStage], fz[kStage], cx[kStage], cy[kStage], cz[kStage];
  index_t l[kStage];
};

// Stages a block's contacts with wall w for the vector law: the grains [k0, k1) from `base`, or
// with Listed the grains list[k0..k1) (the side wall's near grains); an idle grain's history is
// cleared on the way. A function of its own, so the pass's other loops compile as without it.
template <bool Listed, bool Poly, bool Batched, bool Moving, bool Friction>
[[gnu::noinline]] index_t stage_walls(WallStage& ws, int w, const index_t* list, index_t k0,
                                      index_t k1, index_t base, const ParticleView& p,
                                      const ContainerState& bx, const WallHistoryView& wh,
                                      real mono_r) {
  const real *x = p.x, *y = p.y, *z = p.z, *vx = p.vx, *vy = p.vy, *vz = p.vz;
  const real *wx = p.wx, *wy = p.wy, *wz = p.wz, *rad = p.radius, *inv_mass = p.inv_mass;
  real *whx = wh.xi_x, *why = wh.xi_y, *whz = wh.xi_z;
  const index_t* pile = p.pile;
  const index_t n = p.n;
  const real R = bx.radius;
  index_t nc = 0;
  for (index_t k = k0; k < k1; ++k) {
    const index_t i = Listed ? list[k] : k;
    const real ri = Poly ? rad[i] : mono_r;
    const index_t q = Batched ? pile[i] : 0;
    real delta, nx, ny, nz;
    wall_gap(w, x[i], y[i], z[i], ri, bx.z_floor[q], bx.z_lid[q], R, delta, nx, ny, nz);
    const index_t h = w * n + i;
    if (delta <= real(0)) {
      if constexpr (Friction) {
        if (history_set(whx[h], why[h], whz[h])) whx[h] = why[h] = whz[h] = real(0);
      }
      continue;
    }
    ws.l[nc] = i - base;
    ws.d[nc] = delta;
    ws.nx[nc] = nx;
    ws.ny[nc] = ny;
    ws.nz[nc] = nz;
    ws.r[nc] = ri;
    ws.im[nc] = Poly ? inv_mass[i] : real(0);
    ws.vx[nc] = vx[i];
    ws.vy[nc] = vy[i];
    ws.vz[nc] = vz[i];
    ws.vw[nc] = Moving ? bx.vz[q] : real(0);
    if constexpr (Friction) {
      ws.wx[nc] = wx[i];
      ws.wy[nc] = wy[i];
      ws.wz[nc] = wz[i];
      ws.hx[nc] = whx[h];
      ws.hy[nc] = why[h];
      ws.hz[nc] = whz[h];
    }
    ++nc;
  }
  return nc;
}

// Whether the scalar staging of the floor or the lid (w) would do anything in the grains
// [ib, ie): a grain that may touch it (wall_gap's test on the same values) or that holds a
// history to clear. One branch-free vector sweep: most blocks of a pile lie far from both, and a
// scalar test per grain cost more than the few contacts' law. (The side wall has its near list.)
template <bool Poly, bool Batched, bool Friction>
[[gnu::noinline]] bool wall_block_busy(int w, index_t ib, index_t ie, index_t n, const real* z,
                                       const real* rad, real mono_r, const index_t* pile,
                                       const ContainerState& bx, const real* whx, const real* why,
                                       const real* whz) {
  const bool floor = w == kWallFloor;
  int any = 0;
#pragma omp simd reduction(| : any)
  for (index_t i = ib; i < ie; ++i) {
    const real ri = Poly ? rad[i] : mono_r;
    const index_t q = Batched ? pile[i] : 0;
    const real delta = floor ? ri - (z[i] - bx.z_floor[q]) : ri - (bx.z_lid[q] - z[i]);
    int touch = delta <= real(0) ? 0 : 1;
    if constexpr (Friction) {
      const index_t h = w * n + i;
      touch |= history_set(whx[h], why[h], whz[h]) ? 1 : 0;
    }
    any |= touch;
  }
  return any != 0;
}

// Pass 1 of a sparse call of the vector instance (PairView::hot: few pairs touch, a pile in
// flight) over the pairs [k0, k1): each pair's distance first, from the arrays, then the law only
// for the pairs that touch, staged into a block's first places, and zeros for the others unless
// they are known to hold zeros (PairView::live). The same test on the same values as the staged
// loop's, so the same bits. Marks the grains of every touching pair; returns how many touch. A
// function of its own, so that the dense loop is compiled as it is without it.
template <TangentialMode Mode, bool Poly>
[[gnu::noinline]] index_t sparse_pairs(index_t k0, index_t k1, const ParticleView& p, const PairView& pv,
                                       const ForceParams& prm) {
  constexpr bool kFriction = Mode != TangentialMode::none;
  constexpr index_t kRes = pair_res_width(kFriction);
  const real *x = p.x, *y = p.y, *z = p.z, *rad = p.radius;
  const index_t *first = pv.first, *second = pv.second;
  real* res = pv.res;
  real *hx = pv.xi_x, *hy = pv.xi_y, *hz = pv.xi_z;
  unsigned char *hot = pv.hot, *live = pv.live;
  const bool known = live != nullptr && pv.live_known;
  const PairParams gg = prm.grain;
  const real dt = prm.dt, mono_r = prm.mono_radius;
  const real mono_rstar = mono_r * real(0.5), mono_mstar = prm.mono_mass * real(0.5);
  index_t touching = 0;
  // The pairs are tested in chunks, and a block's touching pairs are evaluated once the next chunk
  // could overflow its lists, so the law's loop runs whole vectors of them: evaluated per 64 pairs
  // tested, the few touching pairs of a block in flight ran the loop's scalar remainder.
  constexpr index_t kChunk = 16;
  static_assert(kStage % kChunk == 0, "a flush's lists hold whole chunks");
  index_t touch[kStage], clear[kStage];
  for (index_t kb = k0; kb < k1;) {
    index_t m = 0, mc = 0;
    // Both counts by bitwise operations on the tests: with `&&`, GCC 12 branched on each pair's
    // contact, an outcome the predictor cannot learn once a thread holds many pairs.
    auto test = [&](index_t c0, index_t c1, auto kn) {
      for (index_t k = c0; k < c1; ++k) {
        const index_t i = first[k], j = second[k];
        const real dx = x[i] - x[j], dy = y[i] - y[j], dz = z[i] - z[j];
        const real rs = Poly ? rad[i] + rad[j] : mono_r + mono_r;
        const auto on = static_cast<index_t>(dx * dx + dy * dy + dz * dz < rs * rs);
        touch[m] = k;
        m += on;
        // Out of contact, and not known to be cleared.
        clear[mc] = k;
        if constexpr (decltype(kn)::value)
          mc += (on ^ 1) & static_cast<index_t>(live[k] != 0);
        else
          mc += on ^ 1;
      }
    };
    while (kb < k1 && m <= kStage - kChunk && mc <= kStage - kChunk) {
      const index_t ke = std::min<index_t>(kb + kChunk, k1);
      if (known)
        test(kb, ke, std::true_type{});
      else
        test(kb, ke, std::false_type{});
      kb = ke;
    }
    PairStage st;
    alignas(64) real sx[kStage], sy[kStage], sz[kStage];
    for (index_t l = 0; l < m; ++l) {
      // Scalar on purpose: the empty asm keeps GCC from vectorising this with gathers.
      asm volatile("");
      const index_t k = touch[l];
      const PairInput in = pair_input<Poly, kFriction>(first[k], second[k], x, y, z, p.vx, p.vy, p.vz,
                                                       p.wx, p.wy, p.wz, rad, p.inv_mass, mono_r);
      stage_pair<Poly, kFriction>(st, l, in);
      if constexpr (kFriction) {
        sx[l] = hx[k];
        sy[l] = hy[k];
        sz[l] = hz[k];
      }
    }
    for (index_t l = 0; l < mc; ++l) {
      const index_t k = clear[l];
      clear_pair<kFriction>(k, res);
      if constexpr (kFriction) hx[k] = hy[k] = hz[k] = real(0);
    }
    if (live != nullptr) {
      for (index_t l = 0; l < mc; ++l) live[clear[l]] = 0;
      for (index_t l = 0; l < m; ++l) live[touch[l]] = 1;
    }
    // The results and histories are staged, then written to their pairs (the rows by transposes):
    // stored from the loop, a row's fields were a scatter with a stride GCC 12 has no instruction
    // for, and AVX2 has no scatter at all, and either left the whole loop scalar.
    PairResults out;
#pragma omp simd
    for (index_t l = 0; l < m; ++l) {
      const PairInput in = staged_pair<Poly, kFriction>(st, l, mono_r);
      const real r2 = in.dx * in.dx + in.dy * in.dy + in.dz * in.dz;
      const PairOut o = pair_law<Mode, Poly, true>(in, r2, true, kFriction ? sx[l] : real(0),
                                                   kFriction ? sy[l] : real(0), kFriction ? sz[l] : real(0),
                                                   gg, dt, mono_rstar, mono_mstar);
      stage_result<kFriction>(out, l, o);
      if constexpr (kFriction) {
        sx[l] = o.hx;
        sy[l] = o.hy;
        sz[l] = o.hz;
      }
    }
    results_to<kFriction>(out, m, [&](index_t l) { return res + kRes * touch[l]; });
    if constexpr (kFriction) {
      for (index_t l = 0; l < m; ++l) {
        const index_t k = touch[l];
        hx[k] = sx[l];
        hy[k] = sy[l];
        hz[k] = sz[l];
      }
    }
    for (index_t l = 0; l < m; ++l) {
      // Another thread may mark the same grain: a relaxed atomic store (a plain one here).
      __atomic_store_n(hot + first[touch[l]], static_cast<unsigned char>(1), __ATOMIC_RELAXED);
      __atomic_store_n(hot + second[touch[l]], static_cast<unsigned char>(1), __ATOMIC_RELAXED);
    }
    touching += m;
  }
  return touching;
}

template <TangentialMode Mode, bool Poly, bool Moving, bool Batched, bool Tally>
void contact_forces_impl(const ParticleView& p, const NeighborView& nl, const PairView& pv,
                         const WallHistoryView& wh, const ContainerState& box,
                         const ForceParams& prm, real* fwall_z, const SecondHalf* kick, bool on_device) {
  (void)on_device;
  constexpr bool kFriction = Mode != TangentialMode::none;
  constexpr index_t kRes = pair_res_width(kFriction);
  const index_t n = p.n, stride = nl.stride;
  const real *x = p.x, *y = p.y, *z = p.z, *vx = p.vx, *vy = p.vy, *vz = p.vz;
  const real *wx = p.wx, *wy = p.wy, *wz = p.wz, *rad = p.radius, *inv_mass = p.inv_mass;
  real *fx = p.fx, *fy = p.fy, *fz = p.fz, *tx = p.tx, *ty = p.ty, *tz = p.tz;
  const index_t* cnt = nl.count;
  real *hx = pv.xi_x, *hy = pv.xi_y, *hz = pv.xi_z;
  const index_t *lower = pv.lower, *pair = pv.pair;
  const index_t *first = pv.first, *second = pv.second;
  const index_t np = pv.npairs;
  real* res = pv.res;
  real *whx = wh.xi_x, *why = wh.xi_y, *whz = wh.xi_z;
  [[maybe_unused]] unsigned char* hot = pv.hot;
  real* fwz = fwall_z;
  const PairParams gg = prm.grain, gw = prm.wall;
  const real dt = prm.dt;
  const real mono_r = prm.mono_radius, mono_m = prm.mono_mass;
  const real mono_rstar = mono_r * real(0.5), mono_mstar = mono_m * real(0.5);
  const real R = box.radius;
  const bool side = box.has_side, lid = box.has_lid;
  const ContainerState bx = box;  // by value: each pile's floor, lid and velocity
  const index_t* pile = p.pile;
  // The fused second half step (SecondHalf), v += dt/2 (f/m + g), w += dt/2 t/I, and the ledger's
  // trapezoid rule over the contact and wall powers.
  const bool kicked = kick != nullptr;
  const IntegrateParams kp = kicked ? kick->prm : IntegrateParams{};
  const real kh = real(0.5) * kp.dt, kgx = kp.gx, kgy = kp.gy, kgz = kp.gz;
  const double kdt = kp.dt;
  const bool krot = kp.rotation;
  real *vx_out = p.vx, *vy_out = p.vy, *vz_out = p.vz, *wx_out = p.wx, *wy_out = p.wy, *wz_out = p.wz;
  const real* inv_inertia = p.inv_inertia;
  double *wc = nullptr, *ww = nullptr, *pc = nullptr, *pw = nullptr;
  if (kicked && Tally) {
    wc = kick->tally.work_contact;
    ww = kick->tally.work_wall;
    pc = kick->tally.power_contact;
    pw = kick->tally.power_wall;
  }

  // Host threads share one parallel region, and each keeps one range of grains throughout: the
  // fused first half (FirstHalf) over those grains, a barrier, pass 1 over the pairs they own, a
  // barrier, then pass 2 over the grains. A grain's data thus stays in one core's cache from step to
  // step; handing out chunks dynamically made both threads read what the other core wrote, 0.6x as
  // fast here. Offload runs each pass as one device loop over everything.
  FirstHalf* fused = kicked ? kick->first : nullptr;
  FirstHalf* ahead = kicked ? kick->next : nullptr;
#if TAPDEM_OFFLOAD
  // A device loop of its own: launches are asynchronous there, so no region is saved by fusing.
  if (fused != nullptr) {
    fused->moved2 = integrate_first_half(p, fused->prm, on_device);
    if (fused->moved2 > fused->rebuild_d2) return;
  }
#else
  SpinBarrier barrier;
  if (fused != nullptr) fused->moved2 = 0;
  if (ahead != nullptr) ahead->moved2 = 0;
#pragma omp parallel if(::tapdem::g_host_parallel)
#endif
  {
    index_t g0 = 0, g1 = n, k0 = 0, k1 = np;
#if !TAPDEM_OFFLOAD
    const auto threads = static_cast<unsigned>(omp_get_num_threads());
    BusyClock clock(pv.busy != nullptr ? pv.busy + omp_get_thread_num() : nullptr);
    {
      const index_t nt = omp_get_num_threads(), t = omp_get_thread_num();
      // Every thread makes the same choice, so the ranges cover the grains once either way.
      bool given = pv.split != nullptr && pv.split_threads == nt && pv.split[0] == 0 && pv.split[nt] == n;
      for (index_t u = 0; given && u < nt; ++u) given = pv.split[u] <= pv.split[u + 1];
      if (given) {
        g0 = pv.split[t];
        g1 = pv.split[t + 1];
      } else {
        // The split of `schedule(static)`, which the engine's other host loops use as well.
        const index_t q = n / nt, r = n % nt;
        g0 = t * q + std::min(t, r);
        g1 = g0 + q + (t < r ? 1 : 0);
      }
      // Pairs are numbered by owner, so a range of grains owns one run of the compact list.
      k0 = g0 < n ? pv.offset[g0] : np;
      k1 = g1 < n ? pv.offset[g1] : np;
    }
    bool go = true;
    if (fused != nullptr) {
      // The fused first half step (FirstHalf) over this thread's grains, then the largest
      // displacement of all: a maximum, the same whatever the order the threads arrive in.
      raise_max(fused->moved2, first_half_span(p, *fused, g0, g1));
      clock.pause();
      barrier.wait(threads);  // every grain has moved, and moved2 holds the maximum
      clock.resume();
      go = !(std::atomic_ref<real>(fused->moved2).load(std::memory_order_relaxed) > fused->rebuild_d2);
    }
    if (go) {
#endif
    // This thread's ring of pack rows (PairView::pack). Rows are written just ahead of the pairs
    // that read them, so they are still in the core's cache and cost no memory traffic of their
    // own; a pair whose partner the ring does not hold (another thread's grain, or one further
    // ahead than the ring reaches) is staged from the arrays.
    [[maybe_unused]] real* ring = nullptr;
    [[maybe_unused]] index_t ring_mask = 0, built = g0, start = g0, ring_end = n;
#if TAPDEM_FORCE_VECTOR
    if (pv.pack != nullptr) {
      const index_t nt = omp_get_num_threads(), t = omp_get_thread_num();
      index_t rows = std::min<index_t>(pv.pack_rows / nt, kPackRowsPerThread);
      while (rows & (rows - 1)) rows &= rows - 1;  // a power of two, so a slot is i & mask
      if (rows >= kStage) {
        ring = pv.pack + static_cast<std::size_t>(t) * rows * kPack;
        ring_mask = rows - 1;
        // Partners lie on both sides of their owners, also across the ends of this thread's
        // range, so the ring starts the list's reach before it and runs on past it (rows only
        // copy grains that pass 1 reads anyway): ended at the range, it left the pairs within
        // reach of a boundary to the scalar staging (1.00-1.03x, docs/performance.md).
        const index_t behind = std::min(pv.pack_reach, rows / 2 - rows / 32);
        if (behind > 0) start = built = std::max<index_t>(0, g0 - behind);
        if (bx.piles > 1 && pile != nullptr && g0 < g1) {
          // No pair joins two piles, so rows of the piles around this thread's are never read,
          // and copying them pulled lines from the core that writes them (a range that ends at a
          // pile's end, System's split, then shares nothing). The piles are equal and lie pile by
          // pile (PileLayout); were they not, the rows built would merely differ, since every
          // pair is still checked against them.
          const index_t size = n / bx.piles;
          start = built = std::max(start, pile[g0] * size);
          ring_end = std::min(n, (pile[g1 - 1] + 1) * size);
        }
      }
    }
#endif
    // This thread's pairs in contact (PairView::contacts).
    [[maybe_unused]] std::int64_t touching = 0;
    {
      // Pass 1: every pair once, over the compact list. A pair out of contact gets zero results
      // (and a broken contact forgets its tangential spring): the scalar build skips its law, the
      // vector build evaluates it like the others and selects the zeros, so its loop has no
      // branches and vectorises, except in a sparse call (sparse_pairs).

      index_t dense_end = k1;
      if constexpr (kVector) {
        if (hot != nullptr) {
          touching = sparse_pairs<Mode, Poly>(k0, k1, p, pv, prm);
          dense_end = k0;
        }
      }
      for (index_t kb = k0; kb < dense_end; kb += kVector ? kStage : k1 - k0) {
        const index_t ke = kVector ? std::min<index_t>(kb + kStage, k1) : k1;
        [[maybe_unused]] PairStage st;
        [[maybe_unused]] PairResults out;
        if constexpr (kVector) {
          // Stages pair k from the arrays.
          auto stage_scalar = [&](index_t k) {
            // Scalar on purpose: the empty asm keeps GCC from vectorising this with gathers.
            asm volatile("");
            const PairInput in = pair_input<Poly, kFriction>(first[k], second[k], x, y, z, vx, vy,
                                                             vz, wx, wy, wz, rad, inv_mass, mono_r);
            stage_pair<Poly, kFriction>(st, k - kb, in);
          };
          index_t kr = kb;  // first pair left to the scalar staging
          if (ring != nullptr) {
            // Rows are written in grain order, so the ring holds the grains [wlo, built). Owners
            // only grow along the list and partners lie near them on either side (cell order), so
            // the ring reaches half its length past the block's first owner and keeps the other
            // half behind it. So far ahead, a row's scalar stores have retired before its 4-wide
            // loads come (a load cannot take its value from several pending stores), and a 32nd
            // less than half keeps the rows being written half a page from the owners' rows being
            // read (half the ring is a multiple of 4 KiB). Neither hazard was measured apart: the
            // variants tried with them also tested every four pairs, which cost the gain.
            const index_t ahead = (ring_mask + 1) / 2 - (ring_mask + 1) / 32;
            const index_t hi = std::min(ring_end, first[kb] + ahead);
            for (; built < hi; ++built) {
              real* o = ring + kPack * (built & ring_mask);
              const index_t i = built;
              o[0] = x[i];
              o[1] = y[i];
              o[2] = z[i];
              o[3] = Poly ? rad[i] : mono_r;
              o[4] = vx[i];
              o[5] = vy[i];
              o[6] = vz[i];
              o[7] = Poly ? inv_mass[i] : real(0);
              if constexpr (kFriction) {
                // r w, the product each pair needs of its grains, once per grain here.
                const real r = o[3];
                o[8] = r * wx[i];
                o[9] = r * wy[i];
                o[10] = r * wz[i];
                o[11] = r;
              }
            }
            const index_t wlo = std::max(start, built - ring_mask - 1);
            const Row flip = {1, 1, 1, -1};
            // Whether every pair of the block is inside, from the list's reach (no pair's grains
            // further apart in memory than that): one comparison per block, where a test per four
            // pairs cost the whole gain. Without a known reach every four pairs are tested.
            const bool inside = pv.pack_reach >= 0 &&
                                std::min(n - 1, first[ke - 1] + pv.pack_reach) < built &&
                                std::max<index_t>(0, first[kb] - pv.pack_reach) >= wlo;
            // Four pairs from their rows: 4-wide differences, then a transpose into the stage.
            auto stage_rows = [&](index_t k4) {
              Row d[4], u[4];
              [[maybe_unused]] Row a[4];
              for (int q = 0; q < 4; ++q) {
                const real* pi = ring + kPack * (first[k4 + q] & ring_mask);
                const real* pj = ring + kPack * (second[k4 + q] & ring_mask);
                d[q] = load_row(pi) - load_row(pj) * flip;
                u[q] = load_row(pi + 4) - load_row(pj + 4) * flip;
                if constexpr (kFriction) {
                  a[q] = friction_row(pi, pj);
                } else if constexpr (Poly) {
                  st.rprod[k4 - kb + q] = pi[3] * pj[3];
                }
              }
              const index_t l = k4 - kb;
              transpose_rows(d[0], d[1], d[2], d[3], st.dx + l, st.dy + l, st.dz + l, st.rsum + l);
              transpose_rows(u[0], u[1], u[2], u[3], st.ux + l, st.uy + l, st.uz + l, st.b + l);
              if constexpr (kFriction)
                transpose_rows(a[0], a[1], a[2], a[3], st.ax + l, st.ay + l, st.az + l, st.rprod + l);
            };
            // Eight pairs from their rows (kWideRows): [x y z r vx vy vz 1/m] as one row a grain.
            // Generic, so that the double instances, which never call it, do not compile its body.
            [[maybe_unused]] auto stage_rows8 = [&](auto k8) {
              const Row8 flip8 = {1, 1, 1, -1, 1, 1, 1, -1};
              Row8 d[8];
              [[maybe_unused]] Row a[8];
              for (int q = 0; q < 8; ++q) {
                const real* pi = ring + kPack * (first[k8 + q] & ring_mask);
                const real* pj = ring + kPack * (second[k8 + q] & ring_mask);
                d[q] = load_row<Row8>(pi) - load_row<Row8>(pj) * flip8;
                if constexpr (kFriction) {
                  a[q] = friction_row(pi, pj);
                } else if constexpr (Poly) {
                  st.rprod[k8 - kb + q] = pi[3] * pj[3];
                }
              }
              const index_t l = k8 - kb;
              transpose_rows8(d, {st.dx + l, st.dy + l, st.dz + l, st.rsum + l, st.ux + l, st.uy + l,
                                  st.uz + l, st.b + l});
              if constexpr (kFriction) {
                transpose_rows(a[0], a[1], a[2], a[3], st.ax + l, st.ay + l, st.az + l, st.rprod + l);
                transpose_rows(a[4], a[5], a[6], a[7], st.ax + l + 4, st.ay + l + 4, st.az + l + 4,
                               st.rprod + l + 4);
              }
            };
            if (inside) {
              if constexpr (kWideRows)
                for (; kr + 8 <= ke; kr += 8) stage_rows8(kr);
              for (; kr + 4 <= ke; kr += 4) stage_rows(kr);
            } else {
              for (; kr + 4 <= ke; kr += 4) {
                const index_t f = std::max(std::max(second[kr], second[kr + 1]),
                                           std::max(second[kr + 2], std::max(second[kr + 3], first[kr + 3])));
                const index_t m = std::min(std::min(second[kr], second[kr + 1]),
                                           std::min(second[kr + 2], second[kr + 3]));
                if (f < built && m >= wlo) {
                  stage_rows(kr);
                } else {
                  for (int q = 0; q < 4; ++q) stage_scalar(kr + q);
                }
              }
            }
          }
          for (; kr < ke; ++kr) stage_scalar(kr);
        }
        // The block's pairs in contact, counted in a type (ContactCount) whose width sets GCC's
        // vectorisation factor, so that several independent chains of the law's square roots and
        // divisions are in flight at once.
        [[maybe_unused]] ContactCount block_touching = 0;
#if TAPDEM_OFFLOAD
        TAPDEM_PARALLEL_FOR(on_device)
#elif TAPDEM_FORCE_VECTOR
#pragma omp simd reduction(+ : block_touching)
#endif
        for (index_t k = kb; k < ke; ++k) {
          PairInput in;
          if constexpr (kVector) {
            in = staged_pair<Poly, kFriction>(st, k - kb, mono_r);
          } else {
            in = pair_input<Poly, kFriction>(first[k], second[k], x, y, z, vx, vy, vz, wx, wy, wz,
                                             rad, inv_mass, mono_r);
          }
          const real dx = in.dx, dy = in.dy, dz = in.dz, rsum = in.rsum;
          const real r2 = dx * dx + dy * dy + dz * dz;
          const bool on = r2 < rsum * rsum;
          if constexpr (!kVector) {
            if (!on) {
              clear_pair<kFriction>(k, res);
              if constexpr (kFriction) {
                if (history_set(hx[k], hy[k], hz[k])) hx[k] = hy[k] = hz[k] = real(0);
              }
              continue;
            }
#if !TAPDEM_OFFLOAD
            ++block_touching;
#endif
          }
          const PairOut o = pair_law<Mode, Poly, kVector>(
              in, r2, on, kFriction ? hx[k] : real(0), kFriction ? hy[k] : real(0),
              kFriction ? hz[k] : real(0), gg, dt, mono_rstar, mono_mstar);
          if constexpr (kVector) {
            stage_result<kFriction>(out, k - kb, o);
            store_history<kFriction>(k, o, hx, hy, hz);
            block_touching += on ? 1 : 0;
          } else {
            store_pair<kFriction>(k, o, res, hx, hy, hz);
          }
        }
        if constexpr (kVector) results_to_rows<kFriction>(out, ke - kb, res + kRes * kb);
        touching += block_touching;
      }
    }
#if !TAPDEM_OFFLOAD
    if (pv.ncross > 0) {
      // This thread's crossing pairs (PairView::cross) to the packed entries their partners read.
      const index_t *cb = pv.cross, *ce = pv.cross + pv.ncross;
      const index_t e0 = static_cast<index_t>(std::lower_bound(cb, ce, k0) - cb);
      const index_t e1 = static_cast<index_t>(std::lower_bound(cb + e0, ce, k1) - cb);
      for (index_t e = e0; e < e1; ++e) {
        const index_t k = cb[e], d = np + e;
        for (index_t c = 0; c < kRes; ++c) res[kRes * d + c] = res[kRes * k + c];
      }
    }
    if (pv.contacts != nullptr) pv.contacts[omp_get_thread_num()] = static_cast<index_t>(touching);
#endif
#if !TAPDEM_OFFLOAD
    clock.pause();
    barrier.wait(threads);
    clock.resume();
#endif
    [[maybe_unused]] real ahead_most = 0;  // the next step's first half (SecondHalf::next)
    {
      // Pass 2: each grain sums its pairs in partner-id order (a lower partner's result negated),
      // reading every result through its slot's compact pair, then its walls (floor, side, lid),
      // then it stores its force and takes the second half kick. Pairs out of contact add zeros:
      // a test per slot cost more than the additions (docs/performance.md).
      if constexpr (kVector) {
        // Blocks of grains: the walls' contact law runs as one vector loop over the block's
        // grains that touch a wall (about a fifth of a settled pile in the paper's silo), where a
        // branchy scalar law per grain cost a sixth of the step. Each grain still adds its walls
        // after its pairs and in wall order, so the sums are those of the grain-by-grain loop bit
        // for bit.
        // This thread's first grain in the side wall's near list.
        index_t sc = 0;
        if (wh.side_near != nullptr)
          sc = static_cast<index_t>(std::lower_bound(wh.side_near, wh.side_near + wh.side_near_count, g0) -
                                    wh.side_near);
        for (index_t ib = g0; ib < g1; ib += kStage) {
          const index_t ie = std::min<index_t>(ib + kStage, g1);
          GrainSums acc;
          // Both branches write a grain's sums out in full: one lambda for the two made the dense
          // steps 2-4 % slower (docs/performance.md).
          if (hot == nullptr) {
            for (index_t i = ib; i < ie; ++i) {
              const index_t l = i - ib;
              const real ri = Poly ? rad[i] : mono_r;
              accum s[6] = {0, 0, 0, 0, 0, 0};
              slot_sums<kFriction>(i * stride, cnt[i], lower[i], ri, pair, res, s);
              for (int c = 0; c < 6; ++c) acc.s[c][l] = s[c];
              acc.fwall[l] = 0;
            }
          } else {
            // A sparse call: the block's marked grains listed first (no branch per grain, where
            // the rare marks mispredicted), every sum zeroed and the marks cleared as vectors,
            // then the sums of the marked grains alone.
            index_t marked[kStage];
            index_t nm = 0;
            for (index_t l = 0; l < ie - ib; ++l) {
              marked[nm] = l;
              nm += hot[ib + l] != 0 ? 1 : 0;
            }
#pragma omp simd
            for (index_t l = 0; l < ie - ib; ++l) {
              for (int c = 0; c < 6; ++c) acc.s[c][l] = 0;
              acc.fwall[l] = 0;
              hot[ib + l] = 0;
            }
            for (index_t u = 0; u < nm; ++u) {
              const index_t l = marked[u], i = ib + l;
              const real ri = Poly ? rad[i] : mono_r;
              accum s[6] = {0, 0, 0, 0, 0, 0};
              slot_sums<kFriction>(i * stride, cnt[i], lower[i], ri, pair, res, s);
              for (int c = 0; c < 6; ++c) acc.s[c][l] = s[c];
            }
          }
          for (int w = 0; w < kNumWalls; ++w) {
            if ((w == kWallSide && !side) || (w == kWallLid && !lid)) continue;
            const bool listed = w == kWallSide && wh.side_near != nullptr;
            if (w != kWallSide && !wall_block_busy<Poly, Batched, kFriction>(
                                      w, ib, ie, n, z, rad, mono_r, pile, bx, whx, why, whz))
              continue;
            WallStage ws;
            index_t nc;
            if (listed) {
              index_t sc1 = sc;
              while (sc1 < wh.side_near_count && wh.side_near[sc1] < ie) ++sc1;
              nc = stage_walls<true, Poly, Batched, Moving, kFriction>(ws, w, wh.side_near, sc, sc1,
                                                                       ib, p, bx, wh, mono_r);
              sc = sc1;
            } else {
              nc = stage_walls<false, Poly, Batched, Moving, kFriction>(ws, w, nullptr, ib, ie, ib,
                                                                        p, bx, wh, mono_r);
            }
#pragma omp simd
            for (index_t c = 0; c < nc; ++c) {
              real xix = kFriction ? ws.hx[c] : real(0), xiy = kFriction ? ws.hy[c] : real(0),
                   xiz = kFriction ? ws.hz[c] : real(0);
              const real mi = Poly ? real(1) / ws.im[c] : mono_m;
              const WallForce f = wall_force<Mode, true, kFriction>(
                  gw, ws.d[c], ws.r[c], mi, ws.nx[c], ws.ny[c], ws.nz[c], ws.vx[c], ws.vy[c],
                  ws.vz[c] - ws.vw[c], kFriction ? ws.wx[c] : real(0),
                  kFriction ? ws.wy[c] : real(0), kFriction ? ws.wz[c] : real(0), xix, xiy, xiz, dt);
              ws.fx[c] = f.fx;
              ws.fy[c] = f.fy;
              ws.fz[c] = f.fz;
              if constexpr (kFriction) {
                ws.cx[c] = f.cx;
                ws.cy[c] = f.cy;
                ws.cz[c] = f.cz;
                ws.hx[c] = xix;
                ws.hy[c] = xiy;
                ws.hz[c] = xiz;
              }
            }
            for (index_t c = 0; c < nc; ++c) {
              const index_t l = ws.l[c];
              acc.s[0][l] += ws.fx[c];
              acc.s[1][l] += ws.fy[c];
              acc.s[2][l] += ws.fz[c];
              if constexpr (Tally) acc.fwall[l] += ws.fz[c];
              if constexpr (kFriction) {
                const real ri = ws.r[c];
                acc.s[3][l] -= ri * ws.cx[c];
                acc.s[4][l] -= ri * ws.cy[c];
                acc.s[5][l] -= ri * ws.cz[c];
                const index_t h = w * n + ib + l;
                whx[h] = ws.hx[c];
                why[h] = ws.hy[c];
                whz[h] = ws.hz[c];
              }
            }
          }
          const GrainSink sink{fx, fy, fz, tx, ty, tz, fwz, inv_mass, inv_inertia, wx, wy, wz,
                               vx_out, vy_out, vz_out, wx_out, wy_out, wz_out, wc, ww, pc, pw,
                               kh, kgx, kgy, kgz, kdt, kicked, krot};
          // GCC cannot tell the sink's pointers apart (vx_out is vx, wx_out is wx), but every
          // write is at i, after its read there, so no iteration sees another's: a vector loop.
#pragma omp simd
          for (index_t i = ib; i < ie; ++i) {
            const index_t l = i - ib;
            const index_t q = Batched ? pile[i] : 0;
            sink.template store<kFriction, Tally>(i, vx[i], vy[i], vz[i], acc.s[0][l], acc.s[1][l],
                                                  acc.s[2][l], acc.s[3][l], acc.s[4][l],
                                                  acc.s[5][l], acc.fwall[l],
                                                  Moving ? bx.vz[q] : real(0));
          }
#if !TAPDEM_OFFLOAD
          if (ahead != nullptr) {
            // The block's grains are still in this core's cache.
            const real most = first_half_span(p, *ahead, ib, ie);
            ahead_most = ahead_most < most ? most : ahead_most;
          }
#endif
        }
      } else {
        TAPDEM_GRAIN_LOOP(on_device)
        for (index_t i = g0; i < g1; ++i) {
          const real xi = x[i], yi = y[i], zi = z[i];
          const real vxi = vx[i], vyi = vy[i], vzi = vz[i];
          const real ri = Poly ? rad[i] : mono_r;
          real wxi = 0, wyi = 0, wzi = 0;
          if constexpr (kFriction) {
            wxi = wx[i];
            wyi = wy[i];
            wzi = wz[i];
          }
          const index_t q = Batched ? pile[i] : 0;
          const real zf = bx.z_floor[q], zl = bx.z_lid[q];
          const real vwall = Moving ? bx.vz[q] : real(0);
          accum s[6] = {0, 0, 0, 0, 0, 0};
          slot_sums<kFriction>(i * stride, cnt[i], lower[i], ri, pair, res, s);
          accum fwall = 0;
          for (int w = 0; w < kNumWalls; ++w) {
            if ((w == kWallSide && !side) || (w == kWallLid && !lid)) continue;
            real delta, nx, ny, nz;
            wall_gap(w, xi, yi, zi, ri, zf, zl, R, delta, nx, ny, nz);
            const index_t h = w * n + i;
            if (delta <= real(0)) {
              if constexpr (kFriction) {
                if (history_set(whx[h], why[h], whz[h])) whx[h] = why[h] = whz[h] = real(0);
              }
              continue;
            }
            const real mi = Poly ? real(1) / inv_mass[i] : mono_m;  // only a touching wall needs it
            real xix = 0, xiy = 0, xiz = 0;
            if constexpr (kFriction) {
              xix = whx[h];
              xiy = why[h];
              xiz = whz[h];
            }
            const WallForce f = wall_force<Mode, false, kFriction>(
                gw, delta, ri, mi, nx, ny, nz, vxi, vyi, vzi - vwall, wxi, wyi, wzi, xix, xiy, xiz, dt);
            s[0] += f.fx;
            s[1] += f.fy;
            s[2] += f.fz;
            if constexpr (Tally) fwall += f.fz;
            if constexpr (kFriction) {
              whx[h] = xix;
              why[h] = xiy;
              whz[h] = xiz;
              s[3] -= ri * f.cx;
              s[4] -= ri * f.cy;
              s[5] -= ri * f.cz;
            }
          }
          const GrainSink sink{fx, fy, fz, tx, ty, tz, fwz, inv_mass, inv_inertia, wx, wy, wz,
                               vx_out, vy_out, vz_out, wx_out, wy_out, wz_out, wc, ww, pc, pw,
                               kh, kgx, kgy, kgz, kdt, kicked, krot};
          sink.template store<kFriction, Tally>(i, vxi, vyi, vzi, s[0], s[1], s[2], s[3], s[4],
                                                s[5], fwall, vwall);
        }
#if !TAPDEM_OFFLOAD
        if (ahead != nullptr) ahead_most = first_half_span(p, *ahead, g0, g1);
#endif
      }
    }
#if !TAPDEM_OFFLOAD
    // The region's end is the barrier that makes the largest displacement whole.
    if (ahead != nullptr) raise_max(ahead->moved2, ahead_most);
    }  // go
#endif
  }
#if TAPDEM_OFFLOAD
  if (ahead != nullptr) ahead->moved2 = integrate_first_half(p, ahead->prm, on_device);
#endif
}

template <TangentialMode Mode, bool Poly, bool Moving, bool Batched>
void pick_tally(const Features& f, const ParticleView& p, const NeighborView& nl,
                const PairView& pv, const WallHistoryView& wh, const ContainerState& box,
                const ForceParams& prm, real* fwall_z, const SecondHalf* kick, bool dev) {
  if (f.tally)
    contact_forces_impl<Mode, Poly, Moving, Batched, true>(p, nl, pv, wh, box, prm, fwall_z, kick, dev);
  else
    contact_forces_impl<Mode, Poly, Moving, Batched, false>(p, nl, pv, wh, box, prm, fwall_z, kick, dev);
}

template <TangentialMode Mode, bool Poly>
void pick_moving(const Features& f, const ParticleView& p, const NeighborView& nl,
                 const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                 real* fwall_z, const SecondHalf* kick, bool dev) {
  // Static containers are the same for every pile, so only moving ones need the per-pile lookup.
  if (f.moving_walls && box.piles > 1)
    pick_tally<Mode, Poly, true, true>(f, p, nl, pv, wh, box, prm, fwall_z, kick, dev);
  else if (f.moving_walls)
    pick_tally<Mode, Poly, true, false>(f, p, nl, pv, wh, box, prm, fwall_z, kick, dev);
  else
    pick_tally<Mode, Poly, false, false>(f, p, nl, pv, wh, box, prm, fwall_z, kick, dev);
}

template <TangentialMode Mode>
void pick_poly(const Features& f, const ParticleView& p, const NeighborView& nl,
               const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
               real* fwall_z, const SecondHalf* kick, bool dev) {
  if (f.polydisperse)
    pick_moving<Mode, true>(f, p, nl, pv, wh, box, prm, fwall_z, kick, dev);
  else
    pick_moving<Mode, false>(f, p, nl, pv, wh, box, prm, fwall_z, kick, dev);
}

}  // namespace

#if TAPDEM_FORCE_MODES == 2
void contact_forces_frictionless(const Features& f, const ParticleView& p, const NeighborView& nl,
                                 const PairView& pv, const WallHistoryView& wh, const ContainerState& box,
                                 const ForceParams& prm, real* fwall_z, const SecondHalf* kick, bool on_device) {
  pick_poly<TangentialMode::none>(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
}
#else
void contact_forces(const Features& f, const ParticleView& p, const NeighborView& nl,
                    const PairView& pv, const WallHistoryView& wh, const ContainerState& box, const ForceParams& prm,
                    real* fwall_z, const SecondHalf* kick, bool on_device) {
  switch (f.tangential) {
    case TangentialMode::none:
#if TAPDEM_FORCE_MODES == 1
      return contact_forces_frictionless(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
#else
      return pick_poly<TangentialMode::none>(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
#endif
    case TangentialMode::capped:
      return pick_poly<TangentialMode::capped>(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
    case TangentialMode::liggghts:
      return pick_poly<TangentialMode::liggghts>(f, p, nl, pv, wh, box, prm, fwall_z, kick, on_device);
  }
}
#endif

}  // namespace tapdem::TAPDEM_FORCE_NS
