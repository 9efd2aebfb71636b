// Consistency check of a frame before any analyzer trusts it.
#include "analysis/frame.hpp"

#include <cmath>
#include <stdexcept>

namespace tapdem::analysis {

void Frame::validate() const {
  const std::size_t n = x.size();
  if (y.size() != n || z.size() != n || radius.size() != n || id.size() != n)
    throw std::invalid_argument("frame: x, y, z, radius and id must have the same length");
  if ((!vx.empty() || !vy.empty() || !vz.empty()) && (vx.size() != n || vy.size() != n || vz.size() != n))
    throw std::invalid_argument("frame: velocities must be absent or have one entry per grain");
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(x[i]) || !std::isfinite(y[i]) || !std::isfinite(z[i]))
      throw std::invalid_argument("frame: grain id " + std::to_string(id[i]) +
                                  " has a non-finite position");
    if (!(radius[i] > 0))
      throw std::invalid_argument("frame: grain id " + std::to_string(id[i]) +
                                  " has radius <= 0");
  }
}

}  // namespace tapdem::analysis
