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

// An even split's cuts go onto pile starts within n / (16 threads) grains, never further and never
// leaving a range below a quarter of an even share; a single pile keeps its cuts.
TEST(Balance, EvenCutsSnapToPileStartsNearby) {
  const auto snapped = [](index_t n, const PileLayout& piles, std::vector<index_t> split) {
    snap_split_to_piles(n, static_cast<int>(split.size()) - 1, piles, split.data());
    return split;
  };
  const PileLayout two{5000, 2};  // two piles of 5,000 grains: reach 312
  EXPECT_EQ(snapped(10000, two, {0, 5248, 10000}), (std::vector<index_t>{0, 5000, 10000}));
  EXPECT_EQ(snapped(10000, two, {0, 5313, 10000})[1], 5313);
  EXPECT_EQ(snapped(10000, two, {0, 4688, 10000})[1], 5000);

  const PileLayout eight{2000, 8};  // 8 piles of 2,000 grains: reach 500
  EXPECT_EQ(snapped(16000, eight, {0, 9600, 16000})[1], 10000);
  EXPECT_EQ(snapped(16000, eight, {0, 8832, 16000})[1], 8832);

  // Four threads over piles of 700 grains (n = 7000: reach 109, a quarter share 437): the cut
  // within reach of a start moves onto it, the two others stay.
  const auto four = snapped(7000, PileLayout{700, 10}, {0, 1728, 3456, 5184, 7000});
  EXPECT_EQ(four, (std::vector<index_t>{0, 1728, 3500, 5184, 7000}));
  expect_invariants(four, 7000, "four threads");
  // A start that would leave a range short stays unused: 6650 is 30 grains from the last cut, but
  // the last range would keep 350 grains.
  EXPECT_EQ(snapped(7000, PileLayout{350, 20}, {0, 1750, 3500, 6620, 7000})[3], 6620);

  EXPECT_EQ(snapped(10000, PileLayout{10000, 1}, {0, 5120, 10000})[1], 5120);
}

// The balance with pile starts, two equal piles. With the second thread 1.05 or 1.12 times slower
// the balanced cut (5122, 5283) lies within the reach (312 grains) of the piles' boundary: the cut
// goes there and stays, the busy times differing by the thread's slowness alone. With 1.3 (5652)
// it does not: the cut is balanced as without piles, within the same tolerance, however close
// its half-way moves pass by the boundary. Without pile starts the cuts are those of the plain
// balance.
TEST(Balance, CutsGoOntoPileStartsNearTheBalance) {
  const index_t n = 10000;
  const PileLayout ps{5000, 2};
  const auto flat = [](index_t) { return 1.0; };
  for (const double slow : {1.05, 1.12, 1.3}) {
    std::vector<index_t> split(3), plain(3);
    even_split(n, 2, split.data());
    even_split(n, 2, plain.data());
    for (int call = 0; call < 40; ++call) {
      balance_split(n, 2, busy_of(split, flat, {1.0, slow}).data(), split.data(), ps);
      balance_split(n, 2, busy_of(plain, flat, {1.0, slow}).data(), plain.data());
      expect_invariants(split, n, "with piles");
    }
    const double after = spread(busy_of(split, flat, {1.0, slow}));
    std::cout << "[balance] two piles, second thread " << slow << "x: cut " << split[1]
              << " (without piles " << plain[1] << "), busy max/min " << after << "\n";
    if (slow < 1.2) {
      EXPECT_EQ(split[1], 5000);
      EXPECT_NEAR(after, slow, 1e-12);
    } else {
      EXPECT_EQ(split, plain);
      EXPECT_LT(after, 1 + 2.0 * kSplitAlign * 2 / static_cast<double>(n) * 3.0);
    }
  }
}

}  // namespace
}  // namespace tapdem
