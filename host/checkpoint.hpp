// Exact restart files RUNDIR/checkpoint-NNNNNN.h5: the engine snapshot plus the host layer's own
// state, written atomically and checksummed, with fallback to the previous file if the newest is bad.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "host/errors.hpp"
#include "host/system.hpp"

namespace tapdem {

struct Checkpoint {
  System::Snapshot engine;  // round-trips bit-exactly
  // Host-layer state (protocol position, RNG state text, counters); names are free text.
  std::map<std::string, std::vector<double>> reals;
  std::map<std::string, std::vector<std::int64_t>> ints;
  std::map<std::string, std::string> strings;
  std::int64_t completed_taps = 0;
};

// RUNDIR/checkpoint-<completed_taps, 6 digits>.h5.
std::string checkpoint_path(const std::string& run_dir, std::int64_t completed_taps);

// Writes RUNDIR/checkpoint.tmp, fsyncs it, renames it into place and fsyncs the directory; then
// keeps only this checkpoint and the newest older one. Any failure is an IoError and leaves the
// existing checkpoints as they were.
void write_checkpoint(const std::string& run_dir, const Checkpoint& c);

// Reads one checkpoint file and verifies its checksum; IoError if it is truncated or corrupt.
Checkpoint read_checkpoint(const std::string& path);

// The newest checkpoint that reads back intact. When newer ones are damaged, *warning (if given)
// names each bad file and why; IoError when none is valid.
Checkpoint read_latest_checkpoint(const std::string& run_dir, std::string* warning);

// Checkpoint files in RUNDIR, newest (most completed taps) first.
std::vector<std::string> list_checkpoints(const std::string& run_dir);

}  // namespace tapdem
