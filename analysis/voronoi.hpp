// Voronoi (or radical) tessellation of a frame inside its silo and the per-layer packing fraction
// the paper measures after each tap: phi_i = grain volume / cell volume, averaged per layer.
#pragma once

#include <vector>

#include "analysis/frame.hpp"

namespace tapdem::analysis {

// n horizontal slabs between z_min and z_max; slab k is [lower(k), lower(k+1)), half-open so a
// centre exactly on a boundary belongs to the upper slab only. Grains whose centre lies farther
// than R - wall_band from the silo axis are excluded, as the paper drops the wall band.
struct LayerSpec {
  double z_min = 0, z_max = 0;  // m
  int n = 1;
  double wall_band = 0;  // m
  // Lower edge of slab k; lower(n) is z_max exactly, so rounding in h never moves the top edge.
  double lower(int k) const;
  // Throws std::invalid_argument unless n >= 1, z_max > z_min and wall_band >= 0 (all finite).
  void validate() const;
};

// Slab index of each grain, -1 when it is outside [z_min, z_max) or inside the wall band.
std::vector<int> layer_labels(const Frame& frame, const LayerSpec& spec, double container_radius);

struct VoronoiOptions {
  bool radical = false;  // Laguerre cells weighted by grain radius (voro::container_poly)
  int threads = 0;       // 0 = OpenMP default; results are bit-identical for every count
  // Reference path: the whole frame in one Voro++ container, computed serially. The default
  // splits the column into z slabs with halos (see docs/voronoi.md) so threads can share work.
  bool single_container = false;
};

// What a tessellation did, for diagnostics and tests.
struct VoronoiStats {
  int failed_cells = 0;    // grains left NaN: centre outside the silo, or cell removed by a wall
  int slabs = 0;           // z slabs used (1 for the single container)
  int fallback_cells = 0;  // slab cells whose halo could not prove them exact, recomputed globally
  double box_bottom = 0, box_top = 0;  // z extent (m) of the tessellated region: floor .. open top
};

// Cell volume of every grain (m^3), NaN where no cell exists. The region is the silo: floor plane
// at floor_z, cylindrical side wall of container_radius about the z axis, and an open top placed
// three largest diameters above the highest centre.
std::vector<double> cell_volumes(const Frame& frame, double container_radius, double floor_z,
                                 const VoronoiOptions& options = {}, VoronoiStats* stats = nullptr);

// Local packing fraction phi_i = (4/3 pi r_i^3) / V_i of every grain, NaN where no cell exists.
std::vector<double> local_packing(const Frame& frame, double container_radius, double floor_z,
                                  const VoronoiOptions& options = {},
                                  VoronoiStats* stats = nullptr);

struct LayerResult {
  std::vector<double> z_low, z_high, phi;  // per layer; phi is NaN for a layer with no grains
  std::vector<int> grains;                 // grains with a cell whose centre is in the layer
  double phi_region = 0;                   // mean local phi over all included grains
  int grains_region = 0;
  int failed_cells = 0;  // over the whole frame; such grains are left out of every mean
};

// The paper's measurement: tessellate the whole frame, then average phi_i over the grains whose
// centres fall in each layer (and over all included grains for phi_region).
LayerResult analyse_layers(const Frame& frame, const LayerSpec& spec, double container_radius,
                           double floor_z, const VoronoiOptions& options = {});

}  // namespace tapdem::analysis
