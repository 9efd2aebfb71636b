// Where each host thread's range of grains begins in the force kernel, moved towards equal busy
// times: two vCPUs of a VM, or the dense and the sparse part of a pile in a tap, need not cost the
// same per grain.
#pragma once

#include "views.hpp"

namespace tapdem {

// Cuts are multiples of this many grains (except the last, n, and pile starts, PileLayout), so that
// two threads never write the same cache line of a grain array, and a move smaller than it is not
// worth the cache misses.
inline constexpr index_t kSplitAlign = 64;
inline constexpr index_t kMaxSplitThreads = 256;  // more threads than this keep their split

// split[0..threads]: the split of `schedule(static)` (the engine's other host loops use it too).
void even_split(index_t n, int threads, index_t* split);

// A batched ensemble's grains: `count` piles of `size` grains each, pile by pile (as System holds
// them), so pile q starts at q * size. Threads that hold whole piles read no grain that another
// core writes, which was worth more than the up to 1/8 of a range of uneven work a cut on a pile
// start may leave (docs/performance.md, batched ensembles); so a cut goes onto a start that lies
// within n / (16 threads) grains of where the balance would put it. count < 2: no piles to keep.
struct PileLayout {
  index_t size = 0;
  int count = 0;
};

// Moves the inner cuts of split[0..threads] half way towards the cuts that would have given each
// thread the same share of sum(busy), with each thread's cost per grain taken as uniform over its
// range, or onto a pile start near those (PileLayout). busy[t]: the seconds thread t worked on its
// range since the last call. Every range keeps at least a quarter of an even share. Returns whether
// a cut moved.
bool balance_split(index_t n, int threads, const double* busy, index_t* split,
                   const PileLayout& piles = {});

// The cuts of a split made without busy times (even_split) onto the pile starts near them, each
// range keeping a quarter of an even share.
void snap_split_to_piles(index_t n, int threads, const PileLayout& piles, index_t* split);

}  // namespace tapdem
