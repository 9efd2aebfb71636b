// Where each host thread's range of grains begins in the force kernel, moved towards equal busy
// times: two vCPUs of a VM, or the dense and the sparse part of a pile in a tap, need not cost the
// same per grain.
#pragma once

#include "views.hpp"

namespace tapdem {

// Cuts are multiples of this many grains (except the last, n), so that two threads never write
// the same cache line of a grain array, and a move smaller than it is not worth the cache misses.
inline constexpr index_t kSplitAlign = 64;
inline constexpr index_t kMaxSplitThreads = 256;  // more threads than this keep their split

// split[0..threads]: the split of `schedule(static)` (the engine's other host loops use it too).
void even_split(index_t n, int threads, index_t* split);

// Moves the inner cuts of split[0..threads] half way towards the cuts that would have given each
// thread the same share of sum(busy), with each thread's cost per grain taken as uniform over its
// range. busy[t]: the seconds thread t worked on its range since the last call. Every range keeps
// at least a quarter of an even share. Returns whether a cut moved.
bool balance_split(index_t n, int threads, const double* busy, index_t* split);

}  // namespace tapdem
