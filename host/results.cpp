// results.h5 and results.xmf: per-tap rows, frames and energy traces, committed so that a SIGKILL at
// any moment leaves a file a reader can open and trust up to its `completed_taps` attribute.
#include "host/results.hpp"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <stdexcept>

namespace tapdem {

namespace fs = std::filesystem;

namespace {

// What a SIGKILL can and cannot damage. HDF5 (without SWMR) writes metadata in place and in
// several separate writes, and the kernel may stop a write at a page boundary, so consistency comes
// from the layout rather than from HDF5:
//  - File space is never reused (strategy NONE) and every allocation is 8-byte aligned, so bytes a
//    flushed structure points to are never overwritten and no 8-byte field straddles a page.
//  - A tap is committed by two flushes: the rows first, then the root attribute `completed_taps`,
//    an aligned 8-byte in-place change. Rows go straight to preallocated places in large chunks
//    (no chunk cache, no fill), so an append changes only the row itself, the 8-byte extent of
//    each dataset and, once per kChunkRows taps, one entry of a chunk index. Rows below
//    `completed_taps` are never rewritten, so they survive any kill.
//  - A frame or trace is built as an anonymous group, flushed, and only then linked. The link
//    insertion changes the group index in several places; a kill inside that flush can, rarely,
//    leave /frames or /traces unlistable. Rows are unaffected, and open_for_resume sets such an
//    index aside and starts a fresh one.
constexpr hsize_t kChunkRows = 8192;
constexpr unsigned kGroupLeafK = 64;  // 128 links per symbol-table node: fewer node splits
constexpr const char* kFormat = "tapdem-results";
constexpr std::int64_t kFormatVersion = 1;

// Attributes create() writes itself; user attributes may not replace them.
const std::set<std::string> kReservedAttrs = {"format", "format_version", "tapdem_version",
                                              "scene", "completed_taps"};

struct Column {
  const char* name;
  hid_t (*ftype)();
  bool per_layer;
};

template <class T>
hid_t ft() {
  return h5::file_type<T>();
}

const Column kColumns[] = {
    {"realization", ft<std::int32_t>, false}, {"leg", ft<std::int32_t>, false},
    {"step", ft<std::int32_t>, false},        {"tap", ft<std::int64_t>, false},
    {"amplitude", ft<double>, false},         {"gamma", ft<double>, false},
    {"steps", ft<std::int64_t>, false},       {"settle_time", ft<double>, false},
    {"ke_final", ft<double>, false},          {"settled", ft<std::int8_t>, false},
    {"phi", ft<double>, true},                {"phi_pile", ft<double>, false},
    {"e_eff_mgd", ft<double>, true},          {"first_peak_mgd", ft<double>, true},
    {"grains_per_layer", ft<std::int32_t>, true},
};

h5::Plist file_creation_plist() {
  h5::Plist fcpl(H5Pcreate(H5P_FILE_CREATE));
  H5Pset_file_space_strategy(fcpl.get(), H5F_FSPACE_STRATEGY_NONE, false, 1);
  H5Pset_sym_k(fcpl.get(), 16, kGroupLeafK);
  return fcpl;
}

// Alignment is not stored in the file, so every writer must open with this list.
h5::Plist file_access_plist() {
  h5::Plist fapl(H5Pcreate(H5P_FILE_ACCESS));
  H5Pset_alignment(fapl.get(), 1, 8);
  return fapl;
}

std::string tap_name(std::int64_t tap) {
  if (tap < 0) throw std::invalid_argument("results: tap index must be >= 0, got " + std::to_string(tap));
  char buf[32];
  std::snprintf(buf, sizeof buf, "%06lld", static_cast<long long>(tap));
  return buf;
}

// Tap index of a frame or trace group name; -1 for names that are not ours.
std::int64_t parse_tap_name(const std::string& s) {
  if (s.size() < 6 || !std::all_of(s.begin(), s.end(), [](char c) { return c >= '0' && c <= '9'; }))
    return -1;
  return std::stoll(s);
}

std::vector<std::int64_t> numbered_members(hid_t group) {
  std::vector<std::int64_t> taps;
  for (const auto& n : h5::link_names(group))
    if (const std::int64_t t = parse_tap_name(n); t >= 0) taps.push_back(t);
  std::sort(taps.begin(), taps.end());
  return taps;
}

h5::File open_results(const std::string& path, bool writable) {
  if (!fs::exists(path)) h5::fail(path, "", "results file does not exist");
  h5::Plist fapl = file_access_plist();
  h5::File f = h5::open_file(path, writable, fapl.get());
  if (!h5::has_attr(f.get(), "format") || h5::read_attr_string(f.get(), "format") != kFormat)
    h5::fail(path, "/", "not a tapdem results file (root attribute format != '" +
                            std::string(kFormat) + "')");
  const auto version = h5::read_attr<std::int64_t>(f.get(), "format_version");
  if (version != kFormatVersion)
    h5::fail(path, "/", "results format version " + std::to_string(version) +
                            " is not supported (this tapdem reads version " +
                            std::to_string(kFormatVersion) + ")");
  return f;
}

std::int64_t read_completed(hid_t file, const std::string& path) {
  const auto n = h5::read_attr<std::int64_t>(file, "completed_taps");
  if (n < 0) h5::fail(path, "/", "attribute completed_taps is negative (" + std::to_string(n) + ")");
  return n;
}

int read_layer_count(hid_t file, const std::string& path) {
  h5::Group layers = h5::open_group(file, "layers");
  h5::Dataset lo = h5::open_dataset(layers.get(), "z_low");
  const auto dims = h5::shape(lo.get());
  if (dims.size() != 1) h5::fail(path, "/layers/z_low", "must be a 1-D array");
  return static_cast<int>(dims[0]);
}

template <class T>
void require_length(const std::vector<T>& v, std::size_t n, const char* what) {
  if (v.size() != n)
    throw std::invalid_argument(std::string("results: ") + what + " has " +
                                std::to_string(v.size()) + " entries, expected " + std::to_string(n));
}

// Per-layer column for the row buffer: `not_computed` fills the row when the vector is empty.
template <class T>
std::vector<T> layer_row(const std::vector<T>& v, int n_layers, T not_computed, const char* what) {
  if (v.empty()) return std::vector<T>(static_cast<std::size_t>(n_layers), not_computed);
  require_length(v, static_cast<std::size_t>(n_layers), what);
  return v;
}


std::string fmt(double v) {  // round-trips a double exactly
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::string short_fmt(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

// A group that exists only once it is linked: its content is flushed first, then the link is
// made and flushed, so a kill leaves either no entry or a complete one.
void commit_group(hid_t file, hid_t parent, hid_t anon, const std::string& name) {
  h5::flush(file);
  if (h5::has_link(parent, name)) h5::remove_link(parent, name);
  h5::silence();
  if (H5Olink(anon, parent, name.c_str(), H5P_DEFAULT, H5P_DEFAULT) < 0)
    h5::fail(h5::file_of(file), h5::child_path(parent, name), "cannot link the new group");
  h5::flush(file);
}

h5::Group new_anon_group(hid_t file, const std::string& what) {
  h5::silence();
  h5::Group g(H5Gcreate_anon(file, H5P_DEFAULT, H5P_DEFAULT));
  if (!g) h5::fail(h5::file_of(file), what, "cannot create group");
  return g;
}

}  // namespace

void write_text_atomically(const std::string& path, const std::string& text) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw IoError(tmp + ": cannot create (" + std::strerror(errno) + ")");
    out << text;
    out.flush();
    if (!out) throw IoError(tmp + ": write failed (disk full?)");
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) throw IoError(path + ": cannot replace with " + tmp + " (" + ec.message() + ")");
}

std::string ResultsFile::file_path(const std::string& run_dir) {
  return (fs::path(run_dir) / "results.h5").string();
}

ResultsFile ResultsFile::create(const std::string& run_dir, const std::string& scene_toml,
                                const std::vector<double>& layer_z_low,
                                const std::vector<double>& layer_z_high,
                                const std::map<std::string, std::string>& attrs) {
  if (layer_z_low.size() != layer_z_high.size())
    throw std::invalid_argument("results: need as many layer z_high as z_low (got " +
                                std::to_string(layer_z_low.size()) + " and " +
                                std::to_string(layer_z_high.size()) + ")");
  for (const auto& [k, v] : attrs)
    if (kReservedAttrs.count(k) || k.empty())
      throw std::invalid_argument("results: attribute name '" + k + "' is reserved");
  std::error_code ec;
  if (!fs::is_directory(run_dir, ec))
    throw IoError(run_dir + ": run directory does not exist or is not a directory");

  ResultsFile r;
  r.run_dir_ = run_dir;
  r.path_ = file_path(run_dir);
  r.n_layers_ = static_cast<int>(layer_z_low.size());
  h5::Plist fcpl = file_creation_plist(), fapl = file_access_plist();
  r.file_ = h5::create_file(r.path_, /*exclusive=*/true, fcpl.get(), fapl.get());
  const hid_t f = r.file_.get();
  // completed_taps first, so it sits at the start of the root header and is rewritten in place.
  h5::write_attr<std::int64_t>(f, "completed_taps", 0);
  h5::write_attr(f, "format", std::string(kFormat));
  h5::write_attr<std::int64_t>(f, "format_version", kFormatVersion);
  h5::write_attr(f, "tapdem_version", std::string(kTapdemVersion));
  h5::write_attr(f, "scene", scene_toml);
  for (const auto& [k, v] : attrs) h5::write_attr(f, k, v);
  {
    h5::Group layers = h5::create_group(f, "layers");
    h5::write_array(layers.get(), "z_low", layer_z_low);
    h5::write_array(layers.get(), "z_high", layer_z_high);
  }
  {
    h5::Group taps = h5::create_group(f, "taps");
    const hsize_t layers = static_cast<hsize_t>(r.n_layers_);
    for (const Column& c : kColumns)
      h5::create_rows(taps.get(), c.name, c.ftype(), kChunkRows, c.per_layer ? &layers : nullptr);
  }
  h5::create_group(f, "frames");
  h5::create_group(f, "traces");
  h5::flush(f);
  r.write_xdmf();
  return r;
}

ResultsFile ResultsFile::open_for_resume(const std::string& run_dir, std::int64_t completed_taps) {
  if (completed_taps < 0)
    throw std::invalid_argument("results: completed_taps must be >= 0, got " +
                                std::to_string(completed_taps));
  ResultsFile r;
  r.run_dir_ = run_dir;
  r.path_ = file_path(run_dir);
  r.file_ = open_results(r.path_, /*writable=*/true);
  const hid_t f = r.file_.get();
  // A kill during a flush can leave unreferenced-but-written bytes past the recorded end of the
  // file; moving the end past them keeps new allocations from landing on them.
  if (H5Fincrement_filesize(f, 0) < 0) h5::fail(r.path_, "", "cannot adopt the file's actual size");
  const std::int64_t committed = read_completed(f, r.path_);
  if (completed_taps > committed)
    h5::fail(r.path_, "/", "holds " + std::to_string(committed) +
                               " completed taps, cannot resume after tap count " +
                               std::to_string(completed_taps) + " (results file is behind the checkpoint)");
  r.n_layers_ = read_layer_count(f, r.path_);

  h5::Group taps = h5::open_group(f, "taps");
  // Frames and traces of taps without a committed row go; a batched run commits rows out of
  // tap order, so this is the set of committed taps, not the last one.
  std::set<std::int64_t> committed_taps;
  if (completed_taps > 0) {
    h5::Dataset tap = h5::open_dataset(taps.get(), "tap");
    const auto t = h5::read_array<std::int64_t>(tap.get(), completed_taps);
    committed_taps.insert(t.begin(), t.end());
  }
  // Shrink the committed count first: should this be killed half-way, every dataset still holds
  // at least `completed_taps` rows and the file stays consistent.
  h5::write_attr<std::int64_t>(f, "completed_taps", completed_taps);
  h5::flush(f);
  for (const Column& c : kColumns) {
    h5::Dataset d = h5::open_dataset(taps.get(), c.name);
    const auto dims = h5::shape(d.get());
    if (dims.empty() || static_cast<std::int64_t>(dims[0]) < completed_taps)
      h5::fail(r.path_, std::string("/taps/") + c.name,
               "has " + std::to_string(dims.empty() ? 0 : dims[0]) + " rows, fewer than " +
                   std::to_string(completed_taps) + " (file is inconsistent)");
    h5::set_rows(d.get(), static_cast<hsize_t>(completed_taps));
  }
  for (const std::string gname : {"frames", "traces"}) {
    std::vector<std::int64_t> members;
    try {
      h5::Group g = h5::open_group(f, gname);
      members = numbered_members(g.get());
    } catch (const IoError& e) {
      // Damaged by a kill during a link insertion: keep it for inspection, start afresh.
      std::string aside = gname + "-damaged";
      for (int k = 1; h5::has_link(f, aside); ++k) aside = gname + "-damaged-" + std::to_string(k);
      h5::move_link(f, gname, aside);
      h5::create_group(f, gname);
      r.warnings_.push_back(r.path_ + ": /" + gname + " could not be read (" + e.what() +
                            "); moved to /" + aside + ", earlier " + gname + " are no longer listed");
      continue;
    }
    h5::Group g = h5::open_group(f, gname);
    for (const std::int64_t t : members)
      if (!committed_taps.count(t)) h5::remove_link(g.get(), tap_name(t));
  }
  h5::flush(f);
  r.completed_ = completed_taps;
  r.load_frames();
  r.write_xdmf();
  return r;
}

std::int64_t ResultsFile::completed_taps(const std::string& path) {
  h5::File f = open_results(path, false);
  return read_completed(f.get(), path);
}

void ResultsFile::append_tap(const TapRecord& rec) {
  if (!file_) throw std::logic_error("results: append_tap on a closed file");
  const auto phi = layer_row(rec.phi, n_layers_, std::nan(""), "phi");
  const auto e_eff = layer_row(rec.e_eff_mgd, n_layers_, std::nan(""), "e_eff_mgd");
  const auto peak = layer_row(rec.first_peak_mgd, n_layers_, std::nan(""), "first_peak_mgd");
  const auto grains = layer_row<std::int32_t>(rec.grains_per_layer, n_layers_, -1, "grains_per_layer");
  const std::int8_t settled = rec.settled ? 1 : 0;

  const hid_t f = file_.get();
  h5::Group taps = h5::open_group(f, "taps");
  const hsize_t row = static_cast<hsize_t>(completed_);
  const h5::Plist direct = h5::no_chunk_cache();
  auto put = [&](const char* name, hid_t mtype, const void* data) {
    h5::Dataset d = h5::open_dataset(taps.get(), name, direct.get());
    h5::write_row(d.get(), row, mtype, data);
  };
  put("realization", H5T_NATIVE_INT32, &rec.realization);
  put("leg", H5T_NATIVE_INT32, &rec.leg);
  put("step", H5T_NATIVE_INT32, &rec.step);
  put("tap", H5T_NATIVE_INT64, &rec.tap);
  put("amplitude", H5T_NATIVE_DOUBLE, &rec.amplitude);
  put("gamma", H5T_NATIVE_DOUBLE, &rec.gamma);
  put("steps", H5T_NATIVE_INT64, &rec.steps);
  put("settle_time", H5T_NATIVE_DOUBLE, &rec.settle_time);
  put("ke_final", H5T_NATIVE_DOUBLE, &rec.ke_final);
  put("settled", H5T_NATIVE_INT8, &settled);
  put("phi", H5T_NATIVE_DOUBLE, phi.data());
  put("phi_pile", H5T_NATIVE_DOUBLE, &rec.phi_pile);
  put("e_eff_mgd", H5T_NATIVE_DOUBLE, e_eff.data());
  put("first_peak_mgd", H5T_NATIVE_DOUBLE, peak.data());
  put("grains_per_layer", H5T_NATIVE_INT32, grains.data());
  h5::flush(f);  // rows on disk before they are declared complete
  h5::write_attr<std::int64_t>(f, "completed_taps", completed_ + 1);
  h5::flush(f);
  ++completed_;
}

void ResultsFile::write_frame(std::int64_t tap, const FrameData& fr) {
  if (!file_) throw std::logic_error("results: write_frame on a closed file");
  const std::string name = tap_name(tap);
  const std::size_t n = fr.x.size();
  require_length(fr.y, n, "frame y");
  require_length(fr.z, n, "frame z");
  require_length(fr.radius, n, "frame radius");
  require_length(fr.id, n, "frame id");
  require_length(fr.vx, n, "frame vx");
  require_length(fr.vy, n, "frame vy");
  require_length(fr.vz, n, "frame vz");
  require_length(fr.layer, n, "frame layer");
  std::vector<double> speed(n);
  for (std::size_t i = 0; i < n; ++i)
    speed[i] = std::sqrt(fr.vx[i] * fr.vx[i] + fr.vy[i] * fr.vy[i] + fr.vz[i] * fr.vz[i]);

  const hid_t f = file_.get();
  h5::Group frames = h5::open_group(f, "frames");
  h5::Group g = new_anon_group(f, "/frames/" + name);
  const hid_t gid = g.get();
  h5::write_array(gid, "x", fr.x);
  h5::write_array(gid, "y", fr.y);
  h5::write_array(gid, "z", fr.z);
  h5::write_array(gid, "radius", fr.radius);
  h5::write_array(gid, "id", fr.id);
  h5::write_array(gid, "vx", fr.vx);
  h5::write_array(gid, "vy", fr.vy);
  h5::write_array(gid, "vz", fr.vz);
  h5::write_array(gid, "speed", speed);
  h5::write_array(gid, "layer", fr.layer);
  h5::write_attr(gid, "container_radius", fr.container_radius);
  h5::write_attr(gid, "floor_z", fr.floor_z);
  h5::write_attr(gid, "time", fr.time);
  h5::write_attr<std::int64_t>(gid, "tap", tap);
  commit_group(f, frames.get(), gid, name);

  auto it = std::find_if(frames_.begin(), frames_.end(), [&](auto& e) { return e.tap == tap; });
  if (it != frames_.end()) *it = {tap, n, fr.time};
  else frames_.push_back({tap, n, fr.time});
  std::sort(frames_.begin(), frames_.end(), [](auto& a, auto& b) { return a.tap < b.tap; });
  write_xdmf();
}

void ResultsFile::write_trace(std::int64_t tap, const TraceData& tr) {
  if (!file_) throw std::logic_error("results: write_trace on a closed file");
  const std::string name = tap_name(tap);
  const std::size_t s = tr.t.size(), l = static_cast<std::size_t>(n_layers_);
  require_length(tr.ke_trans_mgd, s * l, "trace ke_trans_mgd (samples x layers)");
  require_length(tr.ke_rot_mgd, s * l, "trace ke_rot_mgd (samples x layers)");
  require_length(tr.pe_mgd, s * l, "trace pe_mgd (samples x layers)");
  require_length(tr.grains, l, "trace grains (layers)");

  const hid_t f = file_.get();
  h5::Group traces = h5::open_group(f, "traces");
  h5::Group g = new_anon_group(f, "/traces/" + name);
  const hid_t gid = g.get();
  const std::vector<hsize_t> dims = {static_cast<hsize_t>(s), static_cast<hsize_t>(l)};
  h5::write_array(gid, "t", tr.t);
  h5::write_array(gid, "ke_trans_mgd", tr.ke_trans_mgd, dims);
  h5::write_array(gid, "ke_rot_mgd", tr.ke_rot_mgd, dims);
  h5::write_array(gid, "pe_mgd", tr.pe_mgd, dims);
  h5::write_array(gid, "grains", tr.grains);
  h5::write_attr(gid, "amplitude", tr.amplitude);
  h5::write_attr(gid, "gamma", tr.gamma);
  h5::write_attr<std::int64_t>(gid, "tap", tap);
  commit_group(f, traces.get(), gid, name);
}

void ResultsFile::close() {
  if (file_ && file_.close() < 0) h5::fail(path_, "", "close failed (disk full?)");
}

void ResultsFile::load_frames() {
  frames_.clear();
  h5::Group frames = h5::open_group(file_.get(), "frames");
  for (const std::int64_t t : numbered_members(frames.get())) {
    try {
      h5::Group g = h5::open_group(frames.get(), tap_name(t));
      h5::Dataset x = h5::open_dataset(g.get(), "x");
      const auto dims = h5::shape(x.get());
      frames_.push_back({t, dims.empty() ? 0 : static_cast<std::size_t>(dims[0]),
                         h5::read_attr<double>(g.get(), "time")});
    } catch (const IoError&) {
      // A damaged frame is left out of results.xmf rather than making the whole series unusable.
    }
  }
}

void ResultsFile::write_xdmf() const {
  const std::string h5name = fs::path(path_).filename().string();
  std::ostringstream x;
  x << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
    << "<Xdmf Version=\"3.0\" xmlns:xi=\"http://www.w3.org/2001/XInclude\">\n"
    << "  <Domain>\n"
    << "    <Grid Name=\"frames\" GridType=\"Collection\" CollectionType=\"Temporal\">\n";
  for (const FrameEntry& e : frames_) {
    const std::string grp = h5name + ":/frames/" + tap_name(e.tap) + "/";
    const std::string n = std::to_string(e.grains);
    auto item = [&](const char* ds, const char* type, int precision) {
      return "<DataItem Dimensions=\"" + n + "\" NumberType=\"" + type + "\" Precision=\"" +
             std::to_string(precision) + "\" Format=\"HDF\">" + grp + ds + "</DataItem>";
    };
    auto attribute = [&](const char* ds, const char* type, int precision) {
      return std::string("        <Attribute Name=\"") + ds +
             "\" AttributeType=\"Scalar\" Center=\"Node\">\n          " + item(ds, type, precision) +
             "\n        </Attribute>\n";
    };
    x << "      <Grid Name=\"tap_" << tap_name(e.tap) << "\" GridType=\"Uniform\">\n"
      << "        <Time Value=\"" << fmt(e.time) << "\"/>\n"
      << "        <Topology TopologyType=\"Polyvertex\" NumberOfElements=\"" << n
      << "\" NodesPerElement=\"1\"/>\n"
      << "        <Geometry GeometryType=\"X_Y_Z\">\n"
      << "          " << item("x", "Float", 8) << "\n"
      << "          " << item("y", "Float", 8) << "\n"
      << "          " << item("z", "Float", 8) << "\n"
      << "        </Geometry>\n"
      << attribute("speed", "Float", 8) << attribute("radius", "Float", 8)
      << attribute("layer", "Int", 4) << attribute("id", "Int", 4) << "      </Grid>\n";
  }
  x << "    </Grid>\n  </Domain>\n</Xdmf>\n";
  write_text_atomically((fs::path(run_dir_) / "results.xmf").string(), x.str());
}

std::vector<TapRecord> ResultsFile::read_taps(const std::string& path) {
  h5::File f = open_results(path, false);
  const std::int64_t n = read_completed(f.get(), path);
  const int nl = read_layer_count(f.get(), path);
  h5::Group taps = h5::open_group(f.get(), "taps");
  auto col = [&]<class T>(const char* name, T) {
    h5::Dataset d = h5::open_dataset(taps.get(), name);
    std::vector<hsize_t> dims;
    auto v = h5::read_array<T>(d.get(), n, &dims);
    const bool per_layer = dims.size() == 2;
    if (per_layer && dims[1] != static_cast<hsize_t>(nl))
      h5::fail(path, std::string("/taps/") + name,
               "has " + std::to_string(dims[1]) + " columns, expected " + std::to_string(nl) + " layers");
    return v;
  };
  const auto realization = col("realization", std::int32_t{});
  const auto leg = col("leg", std::int32_t{});
  const auto step = col("step", std::int32_t{});
  const auto tap = col("tap", std::int64_t{});
  const auto amplitude = col("amplitude", double{});
  const auto gamma = col("gamma", double{});
  const auto steps = col("steps", std::int64_t{});
  const auto settle_time = col("settle_time", double{});
  const auto ke_final = col("ke_final", double{});
  const auto settled = col("settled", std::int8_t{});
  const auto phi = col("phi", double{});
  const auto phi_pile = col("phi_pile", double{});
  const auto e_eff = col("e_eff_mgd", double{});
  const auto peak = col("first_peak_mgd", double{});
  const auto grains = col("grains_per_layer", std::int32_t{});

  std::vector<TapRecord> rows(static_cast<std::size_t>(n));
  const std::size_t L = static_cast<std::size_t>(nl);
  for (std::size_t i = 0; i < rows.size(); ++i) {
    TapRecord& r = rows[i];
    r.realization = realization[i];
    r.leg = leg[i];
    r.step = step[i];
    r.tap = tap[i];
    r.amplitude = amplitude[i];
    r.gamma = gamma[i];
    r.steps = steps[i];
    r.settle_time = settle_time[i];
    r.ke_final = ke_final[i];
    r.settled = settled[i] != 0;
    r.phi.assign(phi.begin() + i * L, phi.begin() + (i + 1) * L);
    r.phi_pile = phi_pile[i];
    r.e_eff_mgd.assign(e_eff.begin() + i * L, e_eff.begin() + (i + 1) * L);
    r.first_peak_mgd.assign(peak.begin() + i * L, peak.begin() + (i + 1) * L);
    r.grains_per_layer.assign(grains.begin() + i * L, grains.begin() + (i + 1) * L);
  }
  return rows;
}

FrameData ResultsFile::read_frame(const std::string& path, std::int64_t tap) {
  h5::File f = open_results(path, false);
  h5::Group frames = h5::open_group(f.get(), "frames");
  h5::Group g = h5::open_group(frames.get(), tap_name(tap));
  const hid_t gid = g.get();
  FrameData fr;
  fr.x = h5::read_array<double>(gid, "x");
  fr.y = h5::read_array<double>(gid, "y");
  fr.z = h5::read_array<double>(gid, "z");
  fr.radius = h5::read_array<double>(gid, "radius");
  fr.id = h5::read_array<std::int32_t>(gid, "id");
  fr.vx = h5::read_array<double>(gid, "vx");
  fr.vy = h5::read_array<double>(gid, "vy");
  fr.vz = h5::read_array<double>(gid, "vz");
  fr.layer = h5::read_array<std::int32_t>(gid, "layer");
  fr.container_radius = h5::read_attr<double>(gid, "container_radius");
  fr.floor_z = h5::read_attr<double>(gid, "floor_z");
  fr.time = h5::read_attr<double>(gid, "time");
  if (h5::read_attr<std::int64_t>(gid, "tap") != tap)
    h5::fail(path, "/frames/" + tap_name(tap), "attribute tap disagrees with the group name");
  const std::size_t n = fr.x.size();
  for (const auto* v : {&fr.y, &fr.z, &fr.radius, &fr.vx, &fr.vy, &fr.vz})
    if (v->size() != n) h5::fail(path, "/frames/" + tap_name(tap), "per-grain arrays differ in length");
  if (fr.id.size() != n || fr.layer.size() != n)
    h5::fail(path, "/frames/" + tap_name(tap), "per-grain arrays differ in length");
  return fr;
}

TraceData ResultsFile::read_trace(const std::string& path, std::int64_t tap) {
  h5::File f = open_results(path, false);
  h5::Group traces = h5::open_group(f.get(), "traces");
  h5::Group g = h5::open_group(traces.get(), tap_name(tap));
  const hid_t gid = g.get();
  TraceData tr;
  tr.t = h5::read_array<double>(gid, "t");
  tr.ke_trans_mgd = h5::read_array<double>(gid, "ke_trans_mgd");
  tr.ke_rot_mgd = h5::read_array<double>(gid, "ke_rot_mgd");
  tr.pe_mgd = h5::read_array<double>(gid, "pe_mgd");
  tr.grains = h5::read_array<std::int32_t>(gid, "grains");
  tr.amplitude = h5::read_attr<double>(gid, "amplitude");
  tr.gamma = h5::read_attr<double>(gid, "gamma");
  if (h5::read_attr<std::int64_t>(gid, "tap") != tap)
    h5::fail(path, "/traces/" + tap_name(tap), "attribute tap disagrees with the group name");
  const std::size_t want = tr.t.size() * tr.grains.size();
  if (tr.ke_trans_mgd.size() != want || tr.ke_rot_mgd.size() != want || tr.pe_mgd.size() != want)
    h5::fail(path, "/traces/" + tap_name(tap), "matrices are not samples x layers");
  return tr;
}

std::vector<std::int64_t> ResultsFile::frame_taps(const std::string& path) {
  h5::File f = open_results(path, false);
  h5::Group g = h5::open_group(f.get(), "frames");
  return numbered_members(g.get());
}

std::vector<std::int64_t> ResultsFile::trace_taps(const std::string& path) {
  h5::File f = open_results(path, false);
  h5::Group g = h5::open_group(f.get(), "traces");
  return numbered_members(g.get());
}

std::string describe(const std::string& run_dir) {
  const std::string path = ResultsFile::file_path(run_dir);
  std::ostringstream o;
  std::string version;
  std::vector<double> z_low, z_high;
  {
    h5::File f = open_results(path, false);
    version = h5::read_attr_string(f.get(), "tapdem_version");
    h5::Group layers = h5::open_group(f.get(), "layers");
    z_low = h5::read_array<double>(layers.get(), "z_low");
    z_high = h5::read_array<double>(layers.get(), "z_high");
  }
  const auto rows = ResultsFile::read_taps(path);
  std::string frames_error, traces_error;
  std::vector<std::int64_t> frames, traces;
  try {
    frames = ResultsFile::frame_taps(path);
  } catch (const IoError& e) {
    frames_error = e.what();
  }
  try {
    traces = ResultsFile::trace_taps(path);
  } catch (const IoError& e) {
    traces_error = e.what();
  }

  o << path << " (written by tapdem " << version << ")\n";
  o << "  layers: " << z_low.size();
  if (!z_low.empty())
    o << ", z from " << short_fmt(*std::min_element(z_low.begin(), z_low.end())) << " to "
      << short_fmt(*std::max_element(z_high.begin(), z_high.end())) << " m";
  o << "\n  completed taps: " << rows.size() << "\n";
  if (!rows.empty()) {
    std::set<std::int32_t> reals;
    std::set<std::pair<std::int32_t, std::int32_t>> legs;
    for (const auto& r : rows) {
      reals.insert(r.realization);
      legs.insert({r.realization, r.leg});
    }
    const std::size_t unsettled = static_cast<std::size_t>(
        std::count_if(rows.begin(), rows.end(), [](auto& r) { return !r.settled; }));
    o << "  realizations: " << reals.size() << ", legs: " << legs.size()
      << ", taps that hit the settle time limit: " << unsettled << "\n";
  }
  // As open_for_resume: a batched run commits rows out of tap order, so a resume drops every frame
  // or trace whose tap has no committed row, not those past the last row's tap (and, since it cuts
  // the rows back to its checkpoint's, those of rows after the checkpoint too: this file alone
  // does not say which).
  std::set<std::int64_t> committed;
  for (const auto& r : rows) committed.insert(r.tap);
  auto summarize = [&](const char* what, const std::vector<std::int64_t>& taps,
                       const std::string& error) {
    if (!error.empty()) {
      o << "  " << what << ": index unreadable (" << error << "); resuming the run sets it aside\n";
      return;
    }
    const auto later = std::count_if(taps.begin(), taps.end(), [&](auto t) { return committed.count(t) == 0; });
    o << "  " << what << ": " << taps.size();
    if (!taps.empty()) o << " (taps " << taps.front() << " .. " << taps.back() << ")";
    if (later > 0) o << ", " << later << " without a completed row (dropped on resume, with any past the last checkpoint)";
    o << "\n";
  };
  summarize("frames", frames, frames_error);
  summarize("traces", traces, traces_error);
  if (!rows.empty()) {
    const TapRecord& r = rows.back();
    o << "  last tap: " << r.tap << " (realization " << r.realization << ", leg " << r.leg
      << ", step " << r.step << "): Gamma = " << short_fmt(r.gamma)
      << ", A = " << short_fmt(r.amplitude) << " m, phi_pile = " << short_fmt(r.phi_pile)
      << (r.settled ? "" : ", settle time limit reached") << "\n";
  }
  return o.str();
}

}  // namespace tapdem
