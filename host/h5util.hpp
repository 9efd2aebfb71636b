// Thin RAII layer over the HDF5 C API for the results and checkpoint files: every failure becomes an
// IoError that names the file, the object and HDF5's own reason, instead of a printed error stack.
#pragma once

#include <hdf5.h>

#include <cstdint>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "host/errors.hpp"

namespace tapdem::h5 {

// HDF5 prints its error stack to stderr by default; we report through exceptions instead. Safe to
// call any number of times; every helper below calls it.
void silence();

// The innermost message of HDF5's current error stack ("" when empty): the root cause, which is
// what a user can act on ("unable to open file", "truncated file: eof = ...").
std::string hdf5_reason();

// "FILE: OBJECT: what (HDF5: reason)". OBJECT may be empty.
[[noreturn]] void fail(const std::string& file, const std::string& object, const std::string& what);

// File name and object path of an open identifier, for messages.
std::string file_of(hid_t id);
std::string path_of(hid_t id);
// "PARENT/name" for messages about a child that may not exist yet.
std::string child_path(hid_t parent, const std::string& name);

// Owns one identifier; the closer is the matching H5?close. Closing errors in the destructor are
// ignored (nothing can be done there); call close() where a failed close must be reported, e.g.
// the final write-back of a checkpoint.
template <herr_t (*Close)(hid_t)>
class Handle {
 public:
  Handle() = default;
  explicit Handle(hid_t id) : id_(id) {}
  ~Handle() { reset(); }
  Handle(Handle&& o) noexcept : id_(std::exchange(o.id_, H5I_INVALID_HID)) {}
  Handle& operator=(Handle&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = std::exchange(o.id_, H5I_INVALID_HID);
    }
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;

  hid_t get() const { return id_; }
  explicit operator bool() const { return id_ >= 0; }
  // Returns the status of the close so callers can turn a failure into an IoError.
  herr_t close() { return id_ >= 0 ? Close(std::exchange(id_, H5I_INVALID_HID)) : 0; }
  void reset() {
    if (id_ >= 0) Close(std::exchange(id_, H5I_INVALID_HID));
  }

 private:
  hid_t id_ = H5I_INVALID_HID;
};

using File = Handle<H5Fclose>;
using Group = Handle<H5Gclose>;
using Dataset = Handle<H5Dclose>;
using Dataspace = Handle<H5Sclose>;
using Attribute = Handle<H5Aclose>;
using Datatype = Handle<H5Tclose>;
using Plist = Handle<H5Pclose>;

// Memory and file types for the element types we store. File types are fixed little-endian so a
// file is the same bytes whichever machine wrote it.
template <class T>
hid_t mem_type() {
  if constexpr (std::is_same_v<T, double>) return H5T_NATIVE_DOUBLE;
  else if constexpr (std::is_same_v<T, std::int64_t>) return H5T_NATIVE_INT64;
  else if constexpr (std::is_same_v<T, std::uint64_t>) return H5T_NATIVE_UINT64;
  else if constexpr (std::is_same_v<T, std::int32_t>) return H5T_NATIVE_INT32;
  else if constexpr (std::is_same_v<T, std::int8_t>) return H5T_NATIVE_INT8;
  else if constexpr (std::is_same_v<T, std::uint8_t>) return H5T_NATIVE_UINT8;
  else static_assert(sizeof(T) == 0, "unsupported element type");
}
template <class T>
hid_t file_type() {
  if constexpr (std::is_same_v<T, double>) return H5T_IEEE_F64LE;
  else if constexpr (std::is_same_v<T, std::int64_t>) return H5T_STD_I64LE;
  else if constexpr (std::is_same_v<T, std::uint64_t>) return H5T_STD_U64LE;
  else if constexpr (std::is_same_v<T, std::int32_t>) return H5T_STD_I32LE;
  else if constexpr (std::is_same_v<T, std::int8_t>) return H5T_STD_I8LE;
  else if constexpr (std::is_same_v<T, std::uint8_t>) return H5T_STD_U8LE;
  else static_assert(sizeof(T) == 0, "unsupported element type");
}
template <class T>
constexpr H5T_class_t type_class() {
  return std::is_floating_point_v<T> ? H5T_FLOAT : H5T_INTEGER;
}

// Files. create_file refuses to replace an existing file when exclusive.
File create_file(const std::string& path, bool exclusive, hid_t fcpl = H5P_DEFAULT,
                 hid_t fapl = H5P_DEFAULT);
File open_file(const std::string& path, bool writable, hid_t fapl = H5P_DEFAULT);
void flush(hid_t file);

// Groups and links.
Group create_group(hid_t loc, const std::string& name, hid_t gcpl = H5P_DEFAULT);
Group open_group(hid_t loc, const std::string& name);
bool has_link(hid_t loc, const std::string& name);
std::vector<std::string> link_names(hid_t group);  // in name order
void remove_link(hid_t loc, const std::string& name);
void move_link(hid_t loc, const std::string& from, const std::string& to);

// Attributes. Rewriting an attribute of the same type and size updates it in place, which keeps the
// object header where it is (the crash-consistency rules of results.h5 rely on that).
bool has_attr(hid_t obj, const std::string& name);
template <class T>
void write_attr(hid_t obj, const std::string& name, T value);
void write_attr(hid_t obj, const std::string& name, const std::string& value);
template <class T>
T read_attr(hid_t obj, const std::string& name);
std::string read_attr_string(hid_t obj, const std::string& name);

// Fixed-size datasets: a whole array, shape `dims` (empty: 1-D of v.size()).
template <class T>
void write_array(hid_t loc, const std::string& name, const std::vector<T>& v,
                 std::vector<hsize_t> dims = {});
Dataset open_dataset(hid_t loc, const std::string& name, hid_t dapl = H5P_DEFAULT);
std::vector<hsize_t> shape(hid_t dset);
// Reads all of a dataset (or only its first `rows` rows when rows >= 0), after checking that its
// element class matches T.
template <class T>
std::vector<T> read_array(hid_t dset, std::int64_t rows = -1, std::vector<hsize_t>* dims = nullptr);
template <class T>
std::vector<T> read_array(hid_t loc, const std::string& name);

// Row-extendible chunked datasets: 1-D (rows), or rows x cols when `cols` is given (cols may be
// 0). Rows beyond the extent are never filled: open with no_chunk_cache() and each row is written
// straight to its place in the file, leaving every other byte of the chunk untouched.
Dataset create_rows(hid_t loc, const std::string& name, hid_t file_type, hsize_t chunk_rows,
                    const hsize_t* cols = nullptr);
Plist no_chunk_cache();
// Sets the row count to `row + 1` and writes one row (cols elements, or one for 1-D).
void write_row(hid_t dset, hsize_t row, hid_t mem_type, const void* data);
void set_rows(hid_t dset, hsize_t rows);

}  // namespace tapdem::h5
