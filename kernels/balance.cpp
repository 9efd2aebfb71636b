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

bool balance_split(index_t n, int threads, const double* busy, index_t* split) {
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
    const double half = 0.5 * (static_cast<double>(old[t]) + target);
    index_t cut = static_cast<index_t>(std::llround(half / kSplitAlign)) * kSplitAlign;
    // Room for this range and the ones after it, each at least `least` grains.
    const index_t lo = split[t - 1] + least;
    cut = std::clamp(cut, lo, std::max(lo, n - (nt - t) * least));
    if (std::abs(cut - old[t]) >= kSplitAlign) {
      split[t] = cut;
      moved = true;
    }
  }
  return moved;
}

}  // namespace tapdem
