// RUNDIR/results.h5: one row per completed tap, settled frames (with a ParaView-ready results.xmf
// beside it) and per-layer energy traces; written so that a kill at any moment leaves a readable
// file whose root attribute `completed_taps` says how many rows are valid. Layout: docs/output.md.
#pragma once

#include <cstdint>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include "host/h5util.hpp"

namespace tapdem {

#ifndef TAPDEM_VERSION
#define TAPDEM_VERSION "unknown"
#endif
inline constexpr const char* kTapdemVersion = TAPDEM_VERSION;  // project(VERSION) in CMakeLists.txt

// One completed tap. Per-layer vectors have n_layers entries; an empty vector means "not computed"
// and is stored as NaN (doubles) or -1 (grains_per_layer).
struct TapRecord {
  std::int32_t realization = 0, leg = 0, step = 0;
  std::int64_t tap = 0;          // global tap index
  double amplitude = 0;          // A (m)
  double gamma = 0;              // Gamma = A omega^2 / g
  std::int64_t steps = 0;        // engine steps of the tap, settling included
  double settle_time = 0;        // s
  double ke_final = 0;           // J, total kinetic energy when the tap ended
  bool settled = false;          // false: max settle time reached before the criterion
  std::vector<double> phi;       // packing fraction per layer
  double phi_pile = std::numeric_limits<double>::quiet_NaN();  // packing fraction of the pile
  std::vector<double> e_eff_mgd;       // E_eff: last kinetic-energy peak before settling, m g d
  std::vector<double> first_peak_mgd;  // first kinetic-energy peak, ~ (A omega)^2 / (2 g d), m g d
  std::vector<std::int32_t> grains_per_layer;
};

// A frame of the pile: per-grain arrays of equal length, container geometry and time. The tap index
// is write_frame's argument and the group name.
struct FrameData {
  std::vector<double> x, y, z, radius;  // m
  std::vector<std::int32_t> id;
  std::vector<double> vx, vy, vz;       // m/s
  std::vector<std::int32_t> layer;      // layer index, -1 outside every layer
  double container_radius = 0;          // m
  double floor_z = 0;                   // m
  double time = 0;                      // s
};

// Per-layer energy traces of one tap, sampled at times t; matrices are samples x layers, row-major,
// each a mean per grain in units of m g d.
struct TraceData {
  std::vector<double> t;                              // s
  std::vector<double> ke_trans_mgd, ke_rot_mgd, pe_mgd;
  std::vector<std::int32_t> grains;                   // grains per layer
  double amplitude = 0;                               // m
  double gamma = 0;
};

class ResultsFile {
 public:
  static std::string file_path(const std::string& run_dir);  // RUNDIR/results.h5

  // A new results file; refuses to replace an existing one (resume with open_for_resume).
  static ResultsFile create(const std::string& run_dir, const std::string& scene_toml,
                            const std::vector<double>& layer_z_low,
                            const std::vector<double>& layer_z_high,
                            const std::map<std::string, std::string>& attrs);
  // Reopens and cuts the file back to exactly `completed_taps` rows, removing frames and traces of
  // later taps, so a run resumed from a checkpoint neither duplicates nor loses a tap. IoError when
  // the file holds fewer completed taps than asked for.
  static ResultsFile open_for_resume(const std::string& run_dir, std::int64_t completed_taps);
  // Rows a reader may trust: the root attribute `completed_taps`.
  static std::int64_t completed_taps(const std::string& path);

  // Readers for tests, `tapdem info` and post-processing; they trust `completed_taps`.
  static std::vector<TapRecord> read_taps(const std::string& path);
  static FrameData read_frame(const std::string& path, std::int64_t tap);
  static TraceData read_trace(const std::string& path, std::int64_t tap);
  static std::vector<std::int64_t> frame_taps(const std::string& path);
  static std::vector<std::int64_t> trace_taps(const std::string& path);

  // Appends one row and commits it (flushed; `completed_taps` advanced only after every row is on
  // disk).
  void append_tap(const TapRecord& rec);
  // /frames/NNNNNN (replaces an existing frame of the same tap), then rewrites results.xmf.
  void write_frame(std::int64_t tap, const FrameData& f);
  // /traces/NNNNNN (replaces an existing trace of the same tap).
  void write_trace(std::int64_t tap, const TraceData& tr);

  std::int64_t completed_taps() const { return completed_; }
  // Problems open_for_resume repaired (a damaged frame or trace index set aside), for the log.
  const std::vector<std::string>& warnings() const { return warnings_; }
  int n_layers() const { return n_layers_; }
  const std::string& path() const { return path_; }
  void close();

  ResultsFile(ResultsFile&&) = default;
  ResultsFile& operator=(ResultsFile&&) = default;
  ~ResultsFile() = default;

 private:
  ResultsFile() = default;
  struct FrameEntry {
    std::int64_t tap;
    std::size_t grains;
    double time;
  };
  void load_frames();
  void write_xdmf() const;

  std::string run_dir_, path_;
  h5::File file_;
  int n_layers_ = 0;
  std::int64_t completed_ = 0;
  std::vector<FrameEntry> frames_;
  std::vector<std::string> warnings_;
};

// Writes the text through a temporary and renames it, so a reader never sees half a file.
void write_text_atomically(const std::string& path, const std::string& text);

// A short summary of RUNDIR/results.h5 for `tapdem info`.
std::string describe(const std::string& run_dir);

}  // namespace tapdem
