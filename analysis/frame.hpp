// A settled (or sampled) frame as the analyzers see it: plain arrays, no engine types, so frames
// from tapdem, LAMMPS or LIGGGHTS are analysed alike.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace tapdem::analysis {

struct Frame {
  std::vector<double> x, y, z, radius;   // m
  std::vector<double> vx, vy, vz;        // m/s, may be empty for static frames
  std::vector<std::int32_t> id;          // stable grain ids
  double container_radius = 0;           // side wall radius (m), 0 if unknown
  double floor_z = 0;                    // floor height (m)
  std::size_t size() const { return x.size(); }
  // Throws std::invalid_argument when the arrays disagree in length or hold non-finite values.
  void validate() const;
};

}  // namespace tapdem::analysis
