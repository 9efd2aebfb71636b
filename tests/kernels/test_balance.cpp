// The force kernel's thread ranges (balance.hpp): from made-up busy times with a known cost per
// grain, the cuts reach equal busy times within a stated tolerance and keep their invariants.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <iostream>
#include <vector>

#include "kernels/balance.hpp"

namespace tapdem {
namespace {

// Each thread's busy time for the cuts: the sum of cost(i) over its grains, times its slowness.
std::vector<double> busy_of(const std::vector<index_t>& split, const std::function<double(index_t)>& cost,
                            const std::vector<double>& slowness) {
  std::vector<double> b(slowness.size(), 0.0);
  for (std::size_t t = 0; t < b.size(); ++t) {
    for (index_t i = split[t]; i < split[t + 1]; ++i) b[t] += cost(i);
    b[t] *= slowness[t];
  }
  return b;
}

double spread(const std::vector<double>& b) {
  return *std::max_element(b.begin(), b.end()) / *std::min_element(b.begin(), b.end());
}

void expect_invariants(const std::vector<index_t>& split, index_t n, const std::string& what) {
  const index_t nt = static_cast<index_t>(split.size()) - 1;
  EXPECT_EQ(split.front(), 0) << what;
  EXPECT_EQ(split.back(), n) << what;
  for (index_t t = 0; t < nt; ++t) EXPECT_GE(split[t + 1] - split[t], n / (4 * nt)) << what;
}

TEST(Balance, EvenSplitIsTheStaticSchedule) {
  std::vector<index_t> s(4);
  even_split(10, 3, s.data());
  EXPECT_EQ(s, (std::vector<index_t>{0, 4, 7, 10}));
  std::vector<index_t> one(2);
  even_split(5, 1, one.data());
  EXPECT_EQ(one, (std::vector<index_t>{0, 5}));
}

// Cases the kernel meets: one vCPU slower than the other (a VM), the dense bottom of a pile in
// the landing of a tap (grains at low memory index cost three times the others), and four
// threads with both at once. The cuts are multiples of 64 grains and a move of less than that is
// not made, so a cut may stay up to 96 grains off its ideal place: the busy times end within
// 1 + 6 x 64 x threads / n of each other (3: the costliest grain against the mean).
TEST(Balance, CutsReachEqualBusyTimes) {
  struct Case {
    const char* name;
    index_t n;
    std::function<double(index_t)> cost;
    std::vector<double> slowness;
  };
  const index_t n = 10000;
  const Case cases[] = {
      {"a slower second vCPU", n, [](index_t) { return 1.0; }, {1.0, 1.3}},
      {"a dense bottom", n, [](index_t i) { return i < 3000 ? 3.0 : 1.0; }, {1.0, 1.0}},
      {"four threads, a ramp and a slow one", n, [](index_t i) { return 1.0 + 2e-4 * i; }, {1.0, 1.0, 1.5, 1.0}},
  };
  for (const Case& c : cases) {
    const int nt = static_cast<int>(c.slowness.size());
    std::vector<index_t> split(static_cast<std::size_t>(nt) + 1);
    even_split(c.n, nt, split.data());
    const double before = spread(busy_of(split, c.cost, c.slowness));
    int moves = 0, calls = 0;
    for (; calls < 40; ++calls) {
      const auto b = busy_of(split, c.cost, c.slowness);
      if (!balance_split(c.n, nt, b.data(), split.data())) break;
      ++moves;
      expect_invariants(split, c.n, c.name);
      for (int t = 1; t < nt; ++t) EXPECT_EQ(split[t] % kSplitAlign, 0) << c.name;
    }
    const double after = spread(busy_of(split, c.cost, c.slowness));
    const double tol = 1 + 2.0 * kSplitAlign * nt / static_cast<double>(c.n) * 3.0;
    std::cout << "[balance] " << c.name << ": busy max/min " << before << " -> " << after << " after "
              << moves << " moves (tolerance " << tol << ")\n";
    EXPECT_LT(after, tol) << c.name;
    EXPECT_LT(calls, 40) << c.name << ": the cuts kept moving";
    EXPECT_GT(moves, 0) << c.name;
  }
}

// Balanced times leave the cuts alone; so do a thread that timed nothing and a single thread.
TEST(Balance, LeavesCutsAloneWithoutReason) {
  const index_t n = 8192;
  std::vector<index_t> split(3);
  even_split(n, 2, split.data());
  const std::vector<index_t> even = split;
  const std::vector<double> equal = {1.0, 1.0}, unknown = {1.0, 0.0}, broken = {1.0, NAN};
  EXPECT_FALSE(balance_split(n, 2, equal.data(), split.data()));
  EXPECT_FALSE(balance_split(n, 2, unknown.data(), split.data()));
  EXPECT_FALSE(balance_split(n, 2, broken.data(), split.data()));
  EXPECT_EQ(split, even);
  std::vector<index_t> one = {0, n};
  const double t = 1.0;
  EXPECT_FALSE(balance_split(n, 1, &t, one.data()));
  // A thread 100 times slower still keeps a quarter of an even share.
  const std::vector<double> stalled = {1.0, 100.0};
  for (int k = 0; k < 10; ++k) balance_split(n, 2, stalled.data(), split.data());
  expect_invariants(split, n, "a stalled thread");
  EXPECT_EQ(split[1], n - n / 8);
}

}  // namespace
}  // namespace tapdem
