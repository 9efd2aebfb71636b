// Host-side load balance of the force kernel's thread ranges (balance.hpp): a few arithmetic
// operations every few dozen steps, no allocation.
#include "balance.hpp"

#include <algorithm>
#include <array>
#include <cmath>

namespace tapdem {

void even_split(index_t n, int threads, index_t* split) {
  const index_t nt = std::max(1, threads), q = n / nt, r = n % nt;
  for (index_t t = 0; t <= nt; ++t) split[t] = t * q + std::min(t, r);
}

namespace {

// The inner pile start nearest to `target` if one lies within `reach` grains of it, else -1.
index_t near_start(const PileLayout& piles, double target, index_t reach) {
  if (piles.count < 2 || piles.size < 1) return -1;
  const double size = static_cast<double>(piles.size);
  const index_t q = std::clamp<index_t>(static_cast<index_t>(std::llround(target / size)), 1, piles.count - 1);
  const index_t start = q * piles.size;
  return std::abs(static_cast<double>(start) - target) <= static_cast<double>(reach) ? start : -1;
}

}  // namespace

void snap_split_to_piles(index_t n, int threads, const PileLayout& ps, index_t* split) {
  const index_t nt = threads;
  if (nt < 2 || nt > kMaxSplitThreads) return;
  const index_t least = n / (4 * nt);
  for (index_t t = 1; t < nt; ++t) {
    const index_t b = near_start(ps, static_cast<double>(split[t]), n / (16 * nt));
    if (b >= 0 && b - split[t - 1] >= least && split[t + 1] - b >= least) split[t] = b;
  }
}

bool balance_split(index_t n, int threads, const double* busy, index_t* split, const PileLayout& ps) {
  const index_t nt = threads;
  std::array<index_t, kMaxSplitThreads + 1> old;
  if (nt < 2 || nt > kMaxSplitThreads || n < nt * kSplitAlign * 4) return false;
  std::copy(split, split + nt + 1, old.begin());
  double total = 0;
  for (index_t t = 0; t < nt; ++t) {
    // A thread that timed nothing (or a clock that went wrong) tells nothing about its cost.
    if (!(busy[t] > 0) || !std::isfinite(busy[t]) || split[t + 1] <= split[t]) return false;
    total += busy[t];
  }
  const index_t least = n / (4 * nt);
  bool moved = false;
  index_t r = 0;  // the range in which the cumulative busy time reaches the next target
  double before = 0;  // busy time of the ranges left of r
  for (index_t t = 1; t < nt; ++t) {
    const double want = total * static_cast<double>(t) / static_cast<double>(nt);
    while (r < nt - 1 && before + busy[r] < want) before += busy[r++];
    const double per_grain = busy[r] / static_cast<double>(old[r + 1] - old[r]);
    const double target = static_cast<double>(old[r]) + (want - before) / per_grain;
    // A pile start near the balanced cut is taken as it is; otherwise the cut goes half way.
    const index_t start = near_start(ps, target, n / (16 * nt));
    const double half = 0.5 * (static_cast<double>(old[t]) + target);
    index_t cut = start >= 0 ? start : static_cast<index_t>(std::llround(half / kSplitAlign)) * kSplitAlign;
    // Room for this range and the ones after it, each at least `least` grains.
    const index_t lo = split[t - 1] + least;
    cut = std::clamp(cut, lo, std::max(lo, n - (nt - t) * least));
    if (start >= 0 ? cut != old[t] : std::abs(cut - old[t]) >= kSplitAlign) {
      split[t] = cut;
      moved = true;
    }
  }
  return moved;
}

}  // namespace tapdem
