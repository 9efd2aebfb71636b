// Reading frames from tapdem HDF5 files and LAMMPS/LIGGGHTS text dumps, and writing them in the
// HDF5 frame layout the results writer follows (docs/voronoi.md, "Frame files").
#pragma once

#include <hdf5.h>

#include <stdexcept>
#include <string>

#include "analysis/frame.hpp"

namespace tapdem::analysis {

// The spec does not name a usable frame: missing file or group, or content that is not a frame.
// Any other std::runtime_error from these functions is an I/O failure on an existing file.
struct FrameInputError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Spec forms: "file" (HDF5 root group, or the first snapshot of a dump), "file.h5:/frames/000012"
// (an HDF5 group), "dump.txt:3" (snapshot 3 of a dump, counted from 0). HDF5 is recognised by its
// signature, not the file name.
Frame read_frame(const std::string& spec);

// Snapshot `snapshot_index` (from 0) of a LAMMPS/LIGGGHTS "dump custom" text file. Columns are
// found by name: id, x|xu|xs|xsu (and y, z alike), radius or diameter, optional vx vy vz; the rest
// are ignored. The dump knows no silo, so container_radius is 0 and floor_z is 0.
Frame read_lammps_dump(const std::string& path, int snapshot_index = 0);

// The frame in `group` (a file's root group or /frames/NNNNNN) of an HDF5 file.
Frame read_frame_h5(const std::string& path, const std::string& group = "/");

// Writes datasets x y z radius (float64), id (int32), vx vy vz when present, and float64
// attributes container_radius and floor_z into an open group, replacing any already there.
void write_frame_h5(hid_t group, const Frame& frame);

// A standalone frame file: the frame in the root group of a new (truncated) HDF5 file.
void write_frame_file(const std::string& path, const Frame& frame);

}  // namespace tapdem::analysis
