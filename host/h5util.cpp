// HDF5 helpers shared by the results file and the checkpoints; each failure throws an IoError that
// names the file and object so a user can tell which file is damaged and how.
#include "host/h5util.hpp"

#include <algorithm>
#include <numeric>

namespace tapdem::h5 {

void silence() {
  static const bool done = [] {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    return true;
  }();
  (void)done;
}

namespace {

herr_t innermost(unsigned, const H5E_error2_t* e, void* out) {
  // Walking downward, the last entry is the deepest call, which holds the actual cause.
  if (e && e->desc && *e->desc) *static_cast<std::string*>(out) = e->desc;
  return 0;
}

std::string name_of(hid_t id, ssize_t (*get)(hid_t, char*, size_t)) {
  const ssize_t n = get(id, nullptr, 0);
  if (n <= 0) return {};
  std::string s(static_cast<std::size_t>(n) + 1, '\0');
  get(id, s.data(), s.size());
  s.resize(static_cast<std::size_t>(n));
  return s;
}

ssize_t file_name(hid_t id, char* buf, size_t size) { return H5Fget_name(id, buf, size); }
ssize_t obj_name(hid_t id, char* buf, size_t size) { return H5Iget_name(id, buf, size); }

std::string compose(const std::string& file, const std::string& object, const std::string& what,
                    const std::string& why) {
  std::string msg = file.empty() ? std::string("(unknown file)") : file;
  if (!object.empty()) msg += ": " + object;
  msg += ": " + what;
  if (!why.empty()) msg += " (HDF5: " + why + ")";
  return msg;
}

// `child` is relative to loc ("" for loc itself). The reason is taken before any other HDF5 call,
// because every successful API call clears the error stack.
[[noreturn]] void fail_at(hid_t loc, const std::string& child, const std::string& what) {
  const std::string why = hdf5_reason();
  H5Eclear2(H5E_DEFAULT);
  throw IoError(compose(file_of(loc), child.empty() ? path_of(loc) : child_path(loc, child), what,
                        why));
}

[[noreturn]] void fail_attr(hid_t obj, const std::string& name, const std::string& what) {
  const std::string why = hdf5_reason();
  H5Eclear2(H5E_DEFAULT);
  std::string p = path_of(obj);
  throw IoError(compose(file_of(obj), (p.empty() ? std::string("(object)") : p) + " attribute '" +
                                          name + "'",
                        what, why));
}

}  // namespace

std::string hdf5_reason() {
  std::string r;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, innermost, &r);
  std::replace(r.begin(), r.end(), '\n', ' ');  // write errors embed a ctime() line break
  return r;
}

void fail(const std::string& file, const std::string& object, const std::string& what) {
  const std::string why = hdf5_reason();
  H5Eclear2(H5E_DEFAULT);
  throw IoError(compose(file, object, what, why));
}

std::string file_of(hid_t id) { return id >= 0 ? name_of(id, file_name) : std::string(); }
std::string path_of(hid_t id) { return id >= 0 ? name_of(id, obj_name) : std::string(); }

std::string child_path(hid_t parent, const std::string& name) {
  std::string p = path_of(parent);
  if (p.empty()) return name;  // anonymous parent: the name is all we know
  if (p.back() != '/') p += '/';
  return p + name;
}

File create_file(const std::string& path, bool exclusive, hid_t fcpl, hid_t fapl) {
  silence();
  File f(H5Fcreate(path.c_str(), exclusive ? H5F_ACC_EXCL : H5F_ACC_TRUNC, fcpl, fapl));
  if (!f) fail(path, "", exclusive ? "cannot create (it may already exist, or the directory is not "
                                     "writable)"
                                   : "cannot create (is the directory writable?)");
  return f;
}

File open_file(const std::string& path, bool writable, hid_t fapl) {
  silence();
  File f(H5Fopen(path.c_str(), writable ? H5F_ACC_RDWR : H5F_ACC_RDONLY, fapl));
  if (!f) fail(path, "", "cannot open as an HDF5 file (missing, truncated or corrupted)");
  return f;
}

void flush(hid_t file) {
  if (H5Fflush(file, H5F_SCOPE_LOCAL) < 0) fail_at(file, "", "flush to disk failed (disk full?)");
}

Group create_group(hid_t loc, const std::string& name, hid_t gcpl) {
  silence();
  Group g(H5Gcreate2(loc, name.c_str(), H5P_DEFAULT, gcpl, H5P_DEFAULT));
  if (!g) fail_at(loc, name, "cannot create group");
  return g;
}

Group open_group(hid_t loc, const std::string& name) {
  silence();
  if (!has_link(loc, name)) fail_at(loc, name, "group is missing");
  Group g(H5Gopen2(loc, name.c_str(), H5P_DEFAULT));
  if (!g) fail_at(loc, name, "cannot open group (damaged?)");
  return g;
}

bool has_link(hid_t loc, const std::string& name) {
  silence();
  const htri_t r = H5Lexists(loc, name.c_str(), H5P_DEFAULT);
  if (r < 0) fail_at(loc, name, "cannot look up link");
  return r > 0;
}

namespace {
herr_t collect_name(hid_t, const char* name, const H5L_info_t*, void* out) {
  static_cast<std::vector<std::string>*>(out)->emplace_back(name);
  return 0;
}
}  // namespace

std::vector<std::string> link_names(hid_t group) {
  silence();
  std::vector<std::string> names;
  hsize_t idx = 0;
  if (H5Literate(group, H5_INDEX_NAME, H5_ITER_INC, &idx, collect_name, &names) < 0)
    fail_at(group, "", "cannot list group members (damaged?)");
  return names;
}

void remove_link(hid_t loc, const std::string& name) {
  silence();
  if (H5Ldelete(loc, name.c_str(), H5P_DEFAULT) < 0)
    fail_at(loc, name, "cannot remove");
}

void move_link(hid_t loc, const std::string& from, const std::string& to) {
  silence();
  if (H5Lmove(loc, from.c_str(), loc, to.c_str(), H5P_DEFAULT, H5P_DEFAULT) < 0)
    fail_at(loc, from, "cannot rename to '" + to + "'");
}

bool has_attr(hid_t obj, const std::string& name) {
  silence();
  const htri_t r = H5Aexists(obj, name.c_str());
  if (r < 0) fail_at(obj, "", "cannot look up attribute '" + name + "'");
  return r > 0;
}

namespace {

// Opens an existing attribute if it already has this type class and size, so it can be
// rewritten in place; otherwise removes it so it can be created afresh.
Attribute reusable_attr(hid_t obj, const std::string& name, hid_t ftype, bool is_string) {
  if (!has_attr(obj, name)) return Attribute();
  Attribute a(H5Aopen(obj, name.c_str(), H5P_DEFAULT));
  if (a) {
    Datatype t(H5Aget_type(a.get()));
    Dataspace s(H5Aget_space(a.get()));
    const bool same = t && s && !is_string && H5Tequal(t.get(), ftype) > 0 &&
                      H5Sget_simple_extent_type(s.get()) == H5S_SCALAR;
    if (same) return a;
  }
  a.reset();
  if (H5Adelete(obj, name.c_str()) < 0) fail_attr(obj, name, "cannot replace");
  return Attribute();
}

}  // namespace

template <class T>
void write_attr(hid_t obj, const std::string& name, T value) {
  silence();
  Attribute a = reusable_attr(obj, name, file_type<T>(), false);
  if (!a) {
    Dataspace s(H5Screate(H5S_SCALAR));
    a = Attribute(H5Acreate2(obj, name.c_str(), file_type<T>(), s.get(), H5P_DEFAULT, H5P_DEFAULT));
    if (!a) fail_attr(obj, name, "cannot create");
  }
  if (H5Awrite(a.get(), mem_type<T>(), &value) < 0) fail_attr(obj, name, "cannot write");
}

void write_attr(hid_t obj, const std::string& name, const std::string& value) {
  silence();
  reusable_attr(obj, name, H5T_C_S1, true);
  Datatype t(H5Tcopy(H5T_C_S1));
  // Fixed-length, NUL-padded: h5py returns it as bytes/str without a variable-length heap.
  H5Tset_size(t.get(), std::max<std::size_t>(value.size(), 1));
  H5Tset_strpad(t.get(), H5T_STR_NULLPAD);
  H5Tset_cset(t.get(), H5T_CSET_UTF8);
  Dataspace s(H5Screate(H5S_SCALAR));
  Attribute a(H5Acreate2(obj, name.c_str(), t.get(), s.get(), H5P_DEFAULT, H5P_DEFAULT));
  if (!a) fail_attr(obj, name, "cannot create (text of " +
                                                   std::to_string(value.size()) + " bytes)");
  const std::string buf = value.empty() ? std::string(1, '\0') : value;
  if (H5Awrite(a.get(), t.get(), buf.data()) < 0) fail_attr(obj, name, "cannot write");
}

namespace {

Attribute open_attr(hid_t obj, const std::string& name) {
  silence();
  if (!has_attr(obj, name)) fail_attr(obj, name, "is missing");
  Attribute a(H5Aopen(obj, name.c_str(), H5P_DEFAULT));
  if (!a) fail_attr(obj, name, "cannot open");
  Dataspace s(H5Aget_space(a.get()));
  if (!s || H5Sget_simple_extent_npoints(s.get()) != 1)
    fail_attr(obj, name, "is not a single value");
  return a;
}

}  // namespace

template <class T>
T read_attr(hid_t obj, const std::string& name) {
  Attribute a = open_attr(obj, name);
  Datatype t(H5Aget_type(a.get()));
  if (!t || H5Tget_class(t.get()) != type_class<T>())
    fail_attr(obj, name,
            std::string("has the wrong type (expected ") +
                (type_class<T>() == H5T_FLOAT ? "a float)" : "an integer)"));
  T v{};
  if (H5Aread(a.get(), mem_type<T>(), &v) < 0) fail_attr(obj, name, "cannot read");
  return v;
}

std::string read_attr_string(hid_t obj, const std::string& name) {
  Attribute a = open_attr(obj, name);
  Datatype t(H5Aget_type(a.get()));
  if (!t || H5Tget_class(t.get()) != H5T_STRING)
    fail_attr(obj, name, "has the wrong type (expected text)");
  if (H5Tis_variable_str(t.get()) > 0) {
    // Written by another tool (h5py writes variable-length strings by default).
    Datatype m(H5Tcopy(H5T_C_S1));
    H5Tset_size(m.get(), H5T_VARIABLE);
    H5Tset_cset(m.get(), H5Tget_cset(t.get()));
    char* p = nullptr;
    if (H5Aread(a.get(), m.get(), &p) < 0) fail_attr(obj, name, "cannot read");
    std::string s = p ? p : "";
    H5free_memory(p);
    return s;
  }
  const std::size_t n = H5Tget_size(t.get());
  std::string s(n, '\0');
  if (H5Aread(a.get(), t.get(), s.data()) < 0) fail_attr(obj, name, "cannot read");
  const auto end = s.find('\0');
  if (end != std::string::npos) s.resize(end);
  return s;
}

template <class T>
void write_array(hid_t loc, const std::string& name, const std::vector<T>& v,
                 std::vector<hsize_t> dims) {
  silence();
  if (dims.empty()) dims = {static_cast<hsize_t>(v.size())};
  const hsize_t n = std::accumulate(dims.begin(), dims.end(), hsize_t{1}, std::multiplies<>());
  if (n != v.size())
    fail_at(loc, name, "internal: array of " + std::to_string(v.size()) +
                                            " values does not match its shape");
  Dataspace s(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr));
  Plist dcpl(H5Pcreate(H5P_DATASET_CREATE));
  H5Pset_obj_track_times(dcpl.get(), false);  // identical content gives identical bytes
  Dataset d(H5Dcreate2(loc, name.c_str(), file_type<T>(), s.get(), H5P_DEFAULT, dcpl.get(),
                       H5P_DEFAULT));
  if (!d) fail_at(loc, name, "cannot create dataset");
  if (n > 0 && H5Dwrite(d.get(), mem_type<T>(), H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) < 0)
    fail_at(loc, name, "cannot write dataset (disk full?)");
}

Dataset open_dataset(hid_t loc, const std::string& name, hid_t dapl) {
  silence();
  if (!has_link(loc, name)) fail_at(loc, name, "dataset is missing");
  Dataset d(H5Dopen2(loc, name.c_str(), dapl));
  if (!d) fail_at(loc, name, "cannot open dataset (damaged?)");
  return d;
}

std::vector<hsize_t> shape(hid_t dset) {
  Dataspace s(H5Dget_space(dset));
  const int rank = s ? H5Sget_simple_extent_ndims(s.get()) : -1;
  if (rank < 0) fail_at(dset, "", "cannot read the shape");
  std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
  H5Sget_simple_extent_dims(s.get(), dims.data(), nullptr);
  return dims;
}

template <class T>
std::vector<T> read_array(hid_t dset, std::int64_t rows, std::vector<hsize_t>* dims_out) {
  silence();
  Datatype t(H5Dget_type(dset));
  if (!t || H5Tget_class(t.get()) != type_class<T>())
    fail_at(dset, "",
            std::string("has the wrong element type (expected ") +
                (type_class<T>() == H5T_FLOAT ? "float)" : "integer)"));
  std::vector<hsize_t> dims = shape(dset);
  Dataspace fs(H5Dget_space(dset));
  if (rows >= 0) {
    if (dims.empty() || dims[0] < static_cast<hsize_t>(rows))
      fail_at(dset, "",
              "has " + std::to_string(dims.empty() ? 0 : dims[0]) + " rows, expected at least " +
                  std::to_string(rows) + " (file is inconsistent or truncated)");
    dims[0] = static_cast<hsize_t>(rows);
  }
  const hsize_t n = std::accumulate(dims.begin(), dims.end(), hsize_t{1}, std::multiplies<>());
  std::vector<hsize_t> start(dims.size(), 0);
  if (rows >= 0 && n > 0 &&
      H5Sselect_hyperslab(fs.get(), H5S_SELECT_SET, start.data(), nullptr, dims.data(), nullptr) < 0)
    fail_at(dset, "", "cannot select rows");
  std::vector<T> v(n);
  if (n > 0) {
    Dataspace ms(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr));
    if (H5Dread(dset, mem_type<T>(), ms.get(), fs.get(), H5P_DEFAULT, v.data()) < 0)
      fail_at(dset, "", "cannot read (damaged?)");
  }
  if (dims_out) *dims_out = dims;
  return v;
}

template <class T>
std::vector<T> read_array(hid_t loc, const std::string& name) {
  Dataset d = open_dataset(loc, name);
  return read_array<T>(d.get());
}

Dataset create_rows(hid_t loc, const std::string& name, hid_t ftype, hsize_t chunk_rows,
                    const hsize_t* cols) {
  silence();
  const int rank = cols ? 2 : 1;
  const hsize_t ncols = cols ? *cols : 0;
  // A fixed dimension may not be smaller than its chunk, so a 0-column table grows in both.
  const hsize_t dims[2] = {0, ncols};
  const hsize_t maxdims[2] = {H5S_UNLIMITED, ncols > 0 ? ncols : H5S_UNLIMITED};
  const hsize_t chunk[2] = {chunk_rows, ncols > 0 ? ncols : 1};
  Dataspace s(H5Screate_simple(rank, dims, maxdims));
  Plist dcpl(H5Pcreate(H5P_DATASET_CREATE));
  H5Pset_chunk(dcpl.get(), rank, chunk);
  H5Pset_fill_time(dcpl.get(), H5D_FILL_TIME_NEVER);
  H5Pset_obj_track_times(dcpl.get(), false);
  Dataset d(H5Dcreate2(loc, name.c_str(), ftype, s.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT));
  if (!d) fail_at(loc, name, "cannot create dataset");
  return d;
}

Plist no_chunk_cache() {
  Plist dapl(H5Pcreate(H5P_DATASET_ACCESS));
  H5Pset_chunk_cache(dapl.get(), 0, 0, 1.0);
  return dapl;
}

void write_row(hid_t dset, hsize_t row, hid_t mtype, const void* data) {
  std::vector<hsize_t> dims = shape(dset);
  dims[0] = row + 1;
  if (H5Dset_extent(dset, dims.data()) < 0) fail_at(dset, "", "cannot extend");
  Dataspace fs(H5Dget_space(dset));
  std::vector<hsize_t> start(dims.size(), 0), count = dims;
  start[0] = row;
  count[0] = 1;
  if (std::accumulate(count.begin(), count.end(), hsize_t{1}, std::multiplies<>()) == 0) return;
  H5Sselect_hyperslab(fs.get(), H5S_SELECT_SET, start.data(), nullptr, count.data(), nullptr);
  Dataspace ms(H5Screate_simple(static_cast<int>(count.size()), count.data(), nullptr));
  if (H5Dwrite(dset, mtype, ms.get(), fs.get(), H5P_DEFAULT, data) < 0)
    fail_at(dset, "", "cannot write row " + std::to_string(row) + " (disk full?)");
}

void set_rows(hid_t dset, hsize_t rows) {
  std::vector<hsize_t> dims = shape(dset);
  if (dims.empty()) fail_at(dset, "", "is a scalar, expected rows");
  dims[0] = rows;
  if (H5Dset_extent(dset, dims.data()) < 0)
    fail_at(dset, "", "cannot resize to " + std::to_string(rows) + " rows");
}

#define TAPDEM_H5_INSTANTIATE(T)                                                           \
  template void write_attr<T>(hid_t, const std::string&, T);                               \
  template T read_attr<T>(hid_t, const std::string&);                                      \
  template void write_array<T>(hid_t, const std::string&, const std::vector<T>&,           \
                               std::vector<hsize_t>);                                      \
  template std::vector<T> read_array<T>(hid_t, std::int64_t, std::vector<hsize_t>*);       \
  template std::vector<T> read_array<T>(hid_t, const std::string&);
TAPDEM_H5_INSTANTIATE(double)
TAPDEM_H5_INSTANTIATE(std::int64_t)
TAPDEM_H5_INSTANTIATE(std::uint64_t)
TAPDEM_H5_INSTANTIATE(std::int32_t)
TAPDEM_H5_INSTANTIATE(std::int8_t)
TAPDEM_H5_INSTANTIATE(std::uint8_t)
#undef TAPDEM_H5_INSTANTIATE

}  // namespace tapdem::h5
