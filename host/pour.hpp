// Initial conditions: grains placed without overlap in the silo, either at random in an insertion
// region (the pour) or on a jittered lattice (fast, for tests and benchmarks); reproducible from a seed.
#pragma once

#include <cstdint>
#include <vector>

#include "host/system.hpp"

namespace tapdem {

// Counter-based generator (SplitMix64): the same seed gives the same numbers on every platform,
// unlike the standard distributions.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : state_(seed) {}
  std::uint64_t next() {
    std::uint64_t z = (state_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }  // [0, 1)
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  std::uint64_t state() const { return state_; }
  void set_state(std::uint64_t s) { state_ = s; }

 private:
  std::uint64_t state_;
};

struct InsertionRegion {
  double container_radius = 0.012;
  double z_low = 0, z_high = 0.3;  // the region grows upwards if it cannot hold every grain
  double wall_gap = 0;             // extra clearance from the side wall (m)
  double max_speed = 0;            // random initial speed up to this (m/s), downward-biased
};

// Random sequential insertion of grains with the given diameters (in that order, ids 0..n-1).
// Throws InputError if the grains cannot fit even after growing the region to z_limit.
GrainSet random_insertion(const std::vector<double>& diameters, const InsertionRegion& region,
                          double z_limit, std::uint64_t seed);

// A column on a square lattice of pitch `pitch` (>= largest diameter) starting at z0, with a small
// random jitter that keeps every gap positive.
GrainSet lattice_column(const std::vector<double>& diameters, double container_radius, double z0,
                        double pitch, std::uint64_t seed);

}  // namespace tapdem
