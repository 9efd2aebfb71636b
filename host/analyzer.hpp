// The host's analyzer interface: settled frames (and, during a tap, sampled per-layer energies)
// go to analyzers that fill the tap's results row; an analyzer the scene does not enable is never
// constructed, so it costs nothing.
#pragma once

#include <memory>
#include <vector>

#include "analysis/frame.hpp"
#include "analysis/voronoi.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"
#include "host/scene.hpp"
#include "host/system.hpp"

namespace tapdem {

struct TapContext {
  const Scene& scene;
  const TapSpec& spec;
  std::int64_t tap;    // global tap index (row of /taps)
  std::int64_t index;  // position in the realization's schedule
  int realization;
  int pile = 0;  // the pile of a batched engine this tap runs in
};

class Analyzer {
 public:
  virtual ~Analyzer() = default;
  // The static frame the tap starts from (layer labels are taken here).
  virtual void before_tap(const TapContext&, const analysis::Frame&, System&) {}
  // Seconds between samples during the tap; 0: this analyzer does not sample.
  virtual double sample_interval() const { return 0; }
  // One sample, `t` seconds after the tap started; reads reductions from the engine.
  virtual void sample(double /*t*/, System&) {}
  // The settled frame after the tap: fill the results row, write extra output.
  virtual void after_tap(const TapContext&, const analysis::Frame&, TapRecord&, ResultsFile&) {}
};

// The analyzers the scene enables (Voronoi packing per layer and tap energies when it has layers).
std::vector<std::unique_ptr<Analyzer>> make_analyzers(const Scene& s);

// The scene's analysis layers as the analysis library takes them.
analysis::LayerSpec layer_spec(const Scene& s);

// One pile of the engine as an analysis frame, grains in id order (syncs the device copy first).
analysis::Frame make_frame(System& sys, int pile = 0);

}  // namespace tapdem
