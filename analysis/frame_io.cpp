// Frame files: HDF5 groups in the tapdem frame layout (C API) and LAMMPS/LIGGGHTS text dumps,
// with errors that name the file, the line or object, and what was expected.
#include "analysis/frame_io.hpp"

#include <array>
#include <charconv>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string_view>
#include <vector>

namespace tapdem::analysis {

namespace {

// ---------------------------------------------------------------- text dumps

class LineReader {
 public:
  explicit LineReader(const std::string& path) : path_(path), in_(path) {
    if (!in_) throw std::runtime_error("frame '" + path + "': cannot open for reading");
  }
  bool next() {
    if (!std::getline(in_, line_)) {
      if (in_.bad()) throw std::runtime_error("frame '" + path_ + "': read error");
      at_end_ = true;
      return false;
    }
    ++number_;
    if (!line_.empty() && line_.back() == '\r') line_.pop_back();  // files from Windows tools
    return true;
  }
  // Like next(), but the file may not end here.
  void require(const std::string& expected) {
    if (!next()) fail(expected);
  }
  const std::string& line() const { return line_; }
  [[noreturn]] void fail(const std::string& expected) const {
    std::string found = at_end_ ? "end of file" : "'" + line_.substr(0, 80) + "'";
    throw FrameInputError(path_ + ":" + std::to_string(at_end_ ? number_ + 1 : number_) +
                          ": expected " + expected + ", found " + found);
  }

 private:
  std::string path_;
  std::ifstream in_;
  std::string line_;
  long number_ = 0;
  bool at_end_ = false;
};

std::vector<std::string_view> split(std::string_view s) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < s.size()) {
    while (i < s.size() && (s[i] == ' ' || s[i] == '\t')) ++i;
    std::size_t j = i;
    while (j < s.size() && s[j] != ' ' && s[j] != '\t') ++j;
    if (j > i) out.push_back(s.substr(i, j - i));
    i = j;
  }
  return out;
}

template <class T>
bool parse_number(std::string_view s, T& v) {
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  return ec == std::errc() && end == s.data() + s.size();
}

bool blank(const std::string& s) { return s.find_first_not_of(" \t") == std::string::npos; }

struct Columns {
  int id = -1, x[3] = {-1, -1, -1}, v[3] = {-1, -1, -1}, size = -1;
  bool scaled[3] = {false, false, false}, diameter = false;
  std::size_t count = 0;
};

Columns find_columns(const std::vector<std::string_view>& names, const LineReader& r) {
  Columns c;
  c.count = names.size();
  auto find = [&](std::string_view n) {
    for (std::size_t i = 0; i < names.size(); ++i)
      if (names[i] == n) return static_cast<int>(i);
    return -1;
  };
  c.id = find("id");
  const char* axes[3] = {"x", "y", "z"};
  for (int a = 0; a < 3; ++a) {
    const std::string n = axes[a];
    // Unwrapped and wrapped agree in a walled silo; prefer the plain column when both exist.
    for (const char* suffix : {"", "u", "s", "su"}) {
      c.x[a] = find(n + suffix);
      c.scaled[a] = suffix[0] == 's';
      if (c.x[a] >= 0) break;
    }
    if (c.x[a] < 0)
      r.fail("an ATOMS header with a " + n + " column (or " + n + "u, " + n + "s, " + n + "su)");
    c.v[a] = find("v" + n);
  }
  if (c.v[0] < 0 || c.v[1] < 0 || c.v[2] < 0) c.v[0] = c.v[1] = c.v[2] = -1;
  c.size = find("radius");
  if (c.size < 0) {
    c.size = find("diameter");
    c.diameter = true;
  }
  if (c.size < 0) r.fail("an ATOMS header with a radius (or diameter) column");
  return c;
}

}  // namespace

Frame read_lammps_dump(const std::string& path, int snapshot_index) {
  if (snapshot_index < 0)
    throw FrameInputError("frame '" + path + "': snapshot index " +
                          std::to_string(snapshot_index) + " must be >= 0");
  LineReader r(path);
  int snapshot = 0;
  long long atoms = -1;
  double lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
  bool triclinic = false;
  while (r.next()) {
    const std::string& line = r.line();
    if (blank(line)) continue;
    if (line.rfind("ITEM:", 0) != 0) r.fail("an 'ITEM:' header");
    std::string item = line.substr(5);
    item.erase(0, item.find_first_not_of(" \t"));
    if (item == "TIMESTEP") {
      r.require("the timestep (an integer)");
      long long step = 0;
      const auto tok = split(r.line());
      if (tok.size() != 1 || !parse_number(tok[0], step)) r.fail("the timestep (an integer)");
    } else if (item == "TIME" || item == "UNITS") {
      r.require("the value of ITEM: " + item);
    } else if (item == "NUMBER OF ATOMS") {
      r.require("the number of atoms (an integer >= 0)");
      const auto tok = split(r.line());
      if (tok.size() != 1 || !parse_number(tok[0], atoms) || atoms < 0 ||
          atoms > std::numeric_limits<std::int32_t>::max())
        r.fail("the number of atoms (an integer >= 0)");
    } else if (item.rfind("BOX BOUNDS", 0) == 0) {
      triclinic = item.find("xy") != std::string::npos;
      for (int a = 0; a < 3; ++a) {
        const std::string want = triclinic ? "three numbers (lo hi tilt)" : "two numbers (lo hi)";
        r.require(want);
        const auto tok = split(r.line());
        if (tok.size() != (triclinic ? 3u : 2u) || !parse_number(tok[0], lo[a]) ||
            !parse_number(tok[1], hi[a]))
          r.fail(want);
      }
    } else if (item.rfind("ATOMS", 0) == 0) {
      if (atoms < 0) r.fail("'ITEM: NUMBER OF ATOMS' before 'ITEM: ATOMS'");
      const std::string header = line;
      const auto names = split(std::string_view(header).substr(header.find("ATOMS") + 5));
      if (snapshot != snapshot_index) {
        for (long long i = 0; i < atoms; ++i) r.require("an atom line");
        ++snapshot;
        atoms = -1;
        continue;
      }
      const Columns c = find_columns(names, r);
      if (triclinic && (c.scaled[0] || c.scaled[1] || c.scaled[2]))
        r.fail("unscaled coordinates (x y z) in a triclinic box");
      Frame f;
      const auto n = static_cast<std::size_t>(atoms);
      f.x.resize(n), f.y.resize(n), f.z.resize(n), f.radius.resize(n), f.id.resize(n);
      if (c.v[0] >= 0) f.vx.resize(n), f.vy.resize(n), f.vz.resize(n);
      std::vector<double>* pos[3] = {&f.x, &f.y, &f.z};
      std::vector<double>* vel[3] = {&f.vx, &f.vy, &f.vz};
      const std::string want = std::to_string(c.count) + " numbers per atom line";
      for (std::size_t i = 0; i < n; ++i) {
        r.require("atom line " + std::to_string(i + 1) + " of " + std::to_string(n));
        const auto tok = split(r.line());
        if (tok.size() != c.count) r.fail(want);
        auto num = [&](int col, const char* what) {
          double v;
          if (!parse_number(tok[col], v)) r.fail("a number in column '" + std::string(what) + "'");
          return v;
        };
        for (int a = 0; a < 3; ++a) {
          const double v = num(c.x[a], "position");
          (*pos[a])[i] = c.scaled[a] ? lo[a] + v * (hi[a] - lo[a]) : v;
          if (c.v[0] >= 0) (*vel[a])[i] = num(c.v[a], "velocity");
        }
        const double size = num(c.size, c.diameter ? "diameter" : "radius");
        f.radius[i] = c.diameter ? 0.5 * size : size;
        if (c.id >= 0) {
          long long id = 0;
          if (!parse_number(tok[c.id], id) || id < std::numeric_limits<std::int32_t>::min() ||
              id > std::numeric_limits<std::int32_t>::max())
            r.fail("an integer id that fits 32 bits");
          f.id[i] = static_cast<std::int32_t>(id);
        } else {
          f.id[i] = static_cast<std::int32_t>(i + 1);  // LAMMPS numbers atoms from 1
        }
      }
      try {
        f.validate();
      } catch (const std::invalid_argument& e) {
        throw FrameInputError(path + ": snapshot " + std::to_string(snapshot) + ": " + e.what());
      }
      return f;
    } else {
      r.fail("'ITEM: TIMESTEP', 'NUMBER OF ATOMS', 'BOX BOUNDS' or 'ATOMS'");
    }
  }
  if (snapshot == 0)
    throw FrameInputError(path + ": expected a LAMMPS text dump with an 'ITEM: ATOMS' section, "
                                 "found none");
  throw FrameInputError(path + ": snapshot " + std::to_string(snapshot_index) +
                        " requested, but the dump holds " + std::to_string(snapshot));
}

// ---------------------------------------------------------------- HDF5

namespace {

// The C API's default error handler prints a stack trace for every probe that fails; the errors
// are reported here as exceptions instead, so printing is off for the duration of a call.
class QuietHdf5 {
 public:
  QuietHdf5() {
    H5Eget_auto2(H5E_DEFAULT, &func_, &data_);
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~QuietHdf5() { H5Eset_auto2(H5E_DEFAULT, func_, data_); }
  QuietHdf5(const QuietHdf5&) = delete;
  QuietHdf5& operator=(const QuietHdf5&) = delete;

 private:
  H5E_auto2_t func_ = nullptr;
  void* data_ = nullptr;
};

class Handle {
 public:
  Handle(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  ~Handle() {
    if (id_ >= 0) close_(id_);
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  operator hid_t() const { return id_; }
  bool ok() const { return id_ >= 0; }
  herr_t release() {
    const herr_t rc = close_(id_);
    id_ = H5I_INVALID_HID;
    return rc;
  }

 private:
  hid_t id_;
  herr_t (*close_)(hid_t);
};

template <class T>
bool read_dataset(hid_t g, const char* name, hid_t mem_type, const std::string& where,
                  std::vector<T>& out) {
  if (H5Lexists(g, name, H5P_DEFAULT) <= 0) return false;
  Handle d(H5Dopen2(g, name, H5P_DEFAULT), H5Dclose);
  if (!d.ok()) throw FrameInputError(where + ": '" + name + "' is not a dataset");
  Handle space(H5Dget_space(d), H5Sclose);
  Handle type(H5Dget_type(d), H5Tclose);
  const H5T_class_t cls = H5Tget_class(type);
  if (cls != H5T_FLOAT && cls != H5T_INTEGER)
    throw FrameInputError(where + ": dataset '" + name + "' must hold numbers");
  if (H5Sget_simple_extent_ndims(space) != 1)
    throw FrameInputError(where + ": dataset '" + name + "' must be one-dimensional");
  hsize_t n = 0;
  H5Sget_simple_extent_dims(space, &n, nullptr);
  out.resize(n);
  if (n > 0 && H5Dread(d, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()) < 0)
    throw std::runtime_error(where + ": cannot read dataset '" + name + "'");
  return true;
}

void read_attribute(hid_t g, const char* name, const std::string& where, double& out) {
  if (H5Aexists(g, name) <= 0) return;
  Handle a(H5Aopen(g, name, H5P_DEFAULT), H5Aclose);
  if (!a.ok()) throw std::runtime_error(where + ": cannot open attribute '" + name + "'");
  Handle space(H5Aget_space(a), H5Sclose);
  if (H5Sget_simple_extent_npoints(space) != 1)
    throw FrameInputError(where + ": attribute '" + name + "' must be a single number");
  if (H5Aread(a, H5T_NATIVE_DOUBLE, &out) < 0)
    throw FrameInputError(where + ": attribute '" + name + "' must be a number");
}

template <class T>
void write_dataset(hid_t g, const char* name, hid_t file_type, hid_t mem_type,
                   const std::vector<T>& v) {
  if (H5Lexists(g, name, H5P_DEFAULT) > 0 && H5Ldelete(g, name, H5P_DEFAULT) < 0)
    throw std::runtime_error(std::string("HDF5: cannot replace dataset '") + name + "'");
  const hsize_t n = v.size();
  Handle space(H5Screate_simple(1, &n, nullptr), H5Sclose);
  Handle d(H5Dcreate2(g, name, file_type, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
           H5Dclose);
  if (!d.ok() || (n > 0 && H5Dwrite(d, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) < 0))
    throw std::runtime_error(std::string("HDF5: cannot write dataset '") + name + "'");
}

void write_attribute(hid_t g, const char* name, double value) {
  if (H5Aexists(g, name) > 0 && H5Adelete(g, name) < 0)
    throw std::runtime_error(std::string("HDF5: cannot replace attribute '") + name + "'");
  Handle space(H5Screate(H5S_SCALAR), H5Sclose);
  Handle a(H5Acreate2(g, name, H5T_IEEE_F64LE, space, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (!a.ok() || H5Awrite(a, H5T_NATIVE_DOUBLE, &value) < 0)
    throw std::runtime_error(std::string("HDF5: cannot write attribute '") + name + "'");
}

bool has_hdf5_signature(const std::string& path) {
  static constexpr std::array<char, 8> magic = {'\x89', 'H', 'D', 'F', '\r', '\n', '\x1a', '\n'};
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("frame '" + path + "': cannot open for reading");
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  // The superblock sits at 0, or after a user block of 512, 1024, 2048, ... bytes.
  for (std::streamoff at = 0; at + 8 <= size; at = at == 0 ? 512 : 2 * at) {
    std::array<char, 8> head{};
    in.seekg(at);
    if (!in.read(head.data(), head.size())) break;
    if (head == magic) return true;
  }
  return false;
}

}  // namespace

Frame read_frame_h5(const std::string& path, const std::string& group) {
  QuietHdf5 quiet;
  Handle file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  if (!file.ok()) throw FrameInputError(path + ": cannot open as an HDF5 file");
  const std::string where = path + ":" + group;
  Handle g(H5Gopen2(file, group.c_str(), H5P_DEFAULT), H5Gclose);
  if (!g.ok()) throw FrameInputError(where + ": no such group");
  Frame f;
  const std::pair<const char*, std::vector<double>*> required[] = {
      {"x", &f.x}, {"y", &f.y}, {"z", &f.z}, {"radius", &f.radius}};
  for (auto [name, vec] : required)
    if (!read_dataset(g, name, H5T_NATIVE_DOUBLE, where, *vec))
      throw FrameInputError(where + ": expected a frame group, dataset '" + name + "' is missing");
  if (!read_dataset(g, "id", H5T_NATIVE_INT32, where, f.id))
    throw FrameInputError(where + ": expected a frame group, dataset 'id' is missing");
  const bool vx = read_dataset(g, "vx", H5T_NATIVE_DOUBLE, where, f.vx);
  const bool vy = read_dataset(g, "vy", H5T_NATIVE_DOUBLE, where, f.vy);
  const bool vz = read_dataset(g, "vz", H5T_NATIVE_DOUBLE, where, f.vz);
  if (vx != vy || vy != vz)
    throw FrameInputError(where + ": datasets vx, vy, vz must be all present or all absent");
  read_attribute(g, "container_radius", where, f.container_radius);
  read_attribute(g, "floor_z", where, f.floor_z);
  try {
    f.validate();
  } catch (const std::invalid_argument& e) {
    throw FrameInputError(where + ": " + e.what());
  }
  return f;
}

void write_frame_h5(hid_t group, const Frame& f) {
  f.validate();
  QuietHdf5 quiet;
  write_dataset(group, "x", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.x);
  write_dataset(group, "y", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.y);
  write_dataset(group, "z", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.z);
  write_dataset(group, "radius", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.radius);
  write_dataset(group, "id", H5T_STD_I32LE, H5T_NATIVE_INT32, f.id);
  if (!f.vx.empty()) {
    write_dataset(group, "vx", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.vx);
    write_dataset(group, "vy", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.vy);
    write_dataset(group, "vz", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, f.vz);
  }
  write_attribute(group, "container_radius", f.container_radius);
  write_attribute(group, "floor_z", f.floor_z);
}

void write_frame_file(const std::string& path, const Frame& f) {
  f.validate();
  QuietHdf5 quiet;
  Handle file(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose);
  if (!file.ok()) throw std::runtime_error(path + ": cannot create HDF5 file");
  {
    Handle root(H5Gopen2(file, "/", H5P_DEFAULT), H5Gclose);
    try {
      write_frame_h5(root, f);
    } catch (const std::runtime_error& e) {
      throw std::runtime_error(path + ": " + e.what());
    }
  }
  if (file.release() < 0) throw std::runtime_error(path + ": cannot finish writing HDF5 file");
}

Frame read_frame(const std::string& spec) {
  namespace fs = std::filesystem;
  std::error_code ec;
  std::string path = spec, part;
  if (!fs::is_regular_file(spec, ec)) {
    const std::size_t colon = spec.rfind(':');
    if (colon == std::string::npos || colon == 0 || !fs::is_regular_file(spec.substr(0, colon), ec))
      throw FrameInputError("frame '" + spec + "': no such file");
    path = spec.substr(0, colon);
    part = spec.substr(colon + 1);
  }
  if (has_hdf5_signature(path)) return read_frame_h5(path, part.empty() ? "/" : part);
  int snapshot = 0;
  if (!part.empty() && (!parse_number(std::string_view(part), snapshot) || snapshot < 0))
    throw FrameInputError("frame '" + spec + "': '" + part +
                          "' after ':' must be a snapshot index (integer >= 0) for a text dump");
  return read_lammps_dump(path, snapshot);
}

}  // namespace tapdem::analysis
