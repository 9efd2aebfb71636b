// Checkpoint files: written to a temporary, made durable, renamed into place, verified on read with
// an FNV-1a checksum over their content so damage is detected rather than resumed from.
#include "host/checkpoint.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <stdexcept>

#include "host/h5util.hpp"
#include "host/results.hpp"

namespace tapdem {

namespace fs = std::filesystem;

namespace {

static_assert(std::endian::native == std::endian::little,
              "the checksum hashes values in memory order, which must match the file's little-endian order");

constexpr const char* kFormat = "tapdem-checkpoint";
constexpr std::int64_t kFormatVersion = 1;
constexpr const char* kTmpName = "checkpoint.tmp";

// FNV-1a 64: cheap, no dependency, and any flipped byte changes it.
struct Fnv1a {
  std::uint64_t h = 14695981039346656037ull;
  void bytes(const void* p, std::size_t n) {
    const auto* b = static_cast<const unsigned char*>(p);
    for (std::size_t i = 0; i < n; ++i) {
      h ^= b[i];
      h *= 1099511628211ull;
    }
  }
  void u64(std::uint64_t v) { bytes(&v, sizeof v); }
  void text(const std::string& s) {
    u64(s.size());
    bytes(s.data(), s.size());
  }
};

// The checksum covers names, lengths and values of every entry, section by section, so a renamed,
// dropped, added or altered entry all change it.
std::uint64_t checksum(const Checkpoint& c) {
  Fnv1a f;
  f.text(kFormat);
  f.u64(static_cast<std::uint64_t>(c.completed_taps));
  auto section = [&](char tag, const auto& map) {
    f.bytes(&tag, 1);
    f.u64(map.size());
    for (const auto& [name, v] : map) {
      f.text(name);
      f.u64(v.size());
      f.bytes(v.data(), v.size() * sizeof(v[0]));
    }
  };
  section('R', c.engine.reals);
  section('I', c.engine.ints);
  section('r', c.reals);
  section('i', c.ints);
  section('s', c.strings);
  return f.h;
}

// Map keys are free text, HDF5 link names are not ('/' separates, '.' is special, NUL ends):
// percent-encode the bytes that would be misread. "%-" stands for the empty name.
std::string encode_name(const std::string& s) {
  if (s.empty()) return "%-";
  std::string out;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    if (c < 0x20 || c == '%' || c == '/' || c == 0x7f || (i == 0 && c == '.')) {
      char buf[4];
      std::snprintf(buf, sizeof buf, "%%%02X", c);
      out += buf;
    } else {
      out += static_cast<char>(c);
    }
  }
  return out;
}

bool decode_name(const std::string& s, std::string& out) {
  out.clear();
  if (s == "%-") return true;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] != '%') {
      out += s[i];
      continue;
    }
    if (i + 2 >= s.size()) return false;
    const std::string hex = s.substr(i + 1, 2);
    if (!std::isxdigit(static_cast<unsigned char>(hex[0])) ||
        !std::isxdigit(static_cast<unsigned char>(hex[1])))
      return false;
    out += static_cast<char>(std::stoi(hex, nullptr, 16));
    i += 2;
  }
  return true;
}

template <class T>
void write_section(hid_t loc, const std::string& group, const std::map<std::string, std::vector<T>>& m) {
  h5::Group g = h5::create_group(loc, group);
  for (const auto& [name, v] : m) h5::write_array(g.get(), encode_name(name), v);
}

void write_strings(hid_t loc, const std::map<std::string, std::string>& m) {
  h5::Group g = h5::create_group(loc, "strings");
  for (const auto& [name, s] : m)
    h5::write_array(g.get(), encode_name(name), std::vector<std::uint8_t>(s.begin(), s.end()));
}

template <class T>
std::map<std::string, std::vector<T>> read_section(hid_t loc, const std::string& group,
                                                   const std::string& path) {
  std::map<std::string, std::vector<T>> m;
  h5::Group g = h5::open_group(loc, group);
  for (const auto& link : h5::link_names(g.get())) {
    std::string name;
    if (!decode_name(link, name)) h5::fail(path, "/" + group + "/" + link, "entry name is malformed");
    h5::Dataset d = h5::open_dataset(g.get(), link);
    if (h5::shape(d.get()).size() != 1) h5::fail(path, "/" + group + "/" + link, "is not a 1-D array");
    m[name] = h5::read_array<T>(d.get());
  }
  return m;
}

[[noreturn]] void sys_fail(const std::string& path, const std::string& what) {
  throw IoError(path + ": " + what + " (" + std::strerror(errno) + ")");
}

// Durability of a completed file and of the directory entry that names it.
void fsync_path(const std::string& path, bool directory) {
  const int fd = ::open(path.c_str(), O_RDONLY | (directory ? O_DIRECTORY : 0));
  if (fd < 0) sys_fail(path, "cannot open to sync");
  // Some file systems cannot sync a directory (EINVAL); the rename is then as durable as it gets.
  if (::fsync(fd) != 0 && !(directory && errno == EINVAL)) {
    const int e = errno;
    ::close(fd);
    errno = e;
    sys_fail(path, "fsync failed (disk full or I/O error?)");
  }
  ::close(fd);
}

// completed_taps encoded in a checkpoint file name; -1 for other names.
std::int64_t checkpoint_number(const std::string& filename) {
  const std::string pre = "checkpoint-", post = ".h5";
  if (filename.size() < pre.size() + 6 + post.size() || filename.rfind(pre, 0) != 0 ||
      filename.compare(filename.size() - post.size(), post.size(), post) != 0)
    return -1;
  const std::string digits = filename.substr(pre.size(), filename.size() - pre.size() - post.size());
  if (!std::all_of(digits.begin(), digits.end(), [](char ch) { return ch >= '0' && ch <= '9'; }))
    return -1;
  return std::stoll(digits);
}

void remove_quietly(const fs::path& p) {
  std::error_code ec;
  if (fs::is_regular_file(p, ec)) fs::remove(p, ec);
}

}  // namespace

std::string checkpoint_path(const std::string& run_dir, std::int64_t completed_taps) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "checkpoint-%06lld.h5", static_cast<long long>(completed_taps));
  return (fs::path(run_dir) / buf).string();
}

std::vector<std::string> list_checkpoints(const std::string& run_dir) {
  std::vector<std::pair<std::int64_t, std::string>> found;
  std::error_code ec;
  for (fs::directory_iterator it(run_dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::int64_t n = checkpoint_number(it->path().filename().string());
    if (n >= 0) found.emplace_back(n, it->path().string());
  }
  if (ec) throw IoError(run_dir + ": cannot list the run directory (" + ec.message() + ")");
  std::sort(found.begin(), found.end(), [](auto& a, auto& b) { return a.first > b.first; });
  std::vector<std::string> out;
  for (auto& f : found) out.push_back(std::move(f.second));
  return out;
}

void write_checkpoint(const std::string& run_dir, const Checkpoint& c) {
  if (c.completed_taps < 0)
    throw std::invalid_argument("checkpoint: completed_taps must be >= 0, got " +
                                std::to_string(c.completed_taps));
  std::error_code ec;
  if (!fs::is_directory(run_dir, ec))
    throw IoError(run_dir + ": run directory does not exist or is not a directory");
  const fs::path tmp = fs::path(run_dir) / kTmpName;
  const std::string final_path = checkpoint_path(run_dir, c.completed_taps);
  remove_quietly(tmp);  // left by a run killed while writing; never a valid checkpoint
  try {
    h5::File f = h5::create_file(tmp.string(), /*exclusive=*/false);
    const hid_t fid = f.get();
    h5::write_attr(fid, "format", std::string(kFormat));
    h5::write_attr<std::int64_t>(fid, "format_version", kFormatVersion);
    h5::write_attr(fid, "tapdem_version", std::string(kTapdemVersion));
    h5::write_attr<std::int64_t>(fid, "completed_taps", c.completed_taps);
    h5::write_attr<std::uint64_t>(fid, "checksum", checksum(c));
    {
      h5::Group engine = h5::create_group(fid, "engine");
      write_section(engine.get(), "reals", c.engine.reals);
      write_section(engine.get(), "ints", c.engine.ints);
    }
    write_section(fid, "reals", c.reals);
    write_section(fid, "ints", c.ints);
    write_strings(fid, c.strings);
    h5::flush(fid);
    if (f.close() < 0) h5::fail(tmp.string(), "", "close failed (disk full?)");
    fsync_path(tmp.string(), false);
  } catch (...) {
    remove_quietly(tmp);
    throw;
  }
  if (std::rename(tmp.c_str(), final_path.c_str()) != 0) {
    const int e = errno;
    remove_quietly(tmp);
    errno = e;
    sys_fail(final_path, "cannot rename " + tmp.string() + " into place");
  }
  fsync_path(run_dir, true);

  // Keep this checkpoint and the newest older one. Newer-numbered files belong to a future this run
  // abandoned when it resumed from an older checkpoint, so they go too.
  bool kept_older = false;
  for (const std::string& p : list_checkpoints(run_dir)) {
    const std::int64_t n = checkpoint_number(fs::path(p).filename().string());
    if (n == c.completed_taps) continue;
    if (n < c.completed_taps && !kept_older) {
      kept_older = true;
      continue;
    }
    fs::remove(p, ec);  // a stale file left behind costs space, not correctness
  }
}

Checkpoint read_checkpoint(const std::string& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw IoError(path + ": checkpoint file does not exist");
  h5::File f = h5::open_file(path, false);
  const hid_t fid = f.get();
  if (!h5::has_attr(fid, "format") || h5::read_attr_string(fid, "format") != kFormat)
    h5::fail(path, "/", "not a tapdem checkpoint (root attribute format != '" + std::string(kFormat) + "')");
  const auto version = h5::read_attr<std::int64_t>(fid, "format_version");
  if (version != kFormatVersion)
    h5::fail(path, "/", "checkpoint format version " + std::to_string(version) + " is not supported");
  Checkpoint c;
  c.completed_taps = h5::read_attr<std::int64_t>(fid, "completed_taps");
  const auto stored = h5::read_attr<std::uint64_t>(fid, "checksum");
  {
    h5::Group engine = h5::open_group(fid, "engine");
    c.engine.reals = read_section<double>(engine.get(), "reals", path);
    c.engine.ints = read_section<std::int64_t>(engine.get(), "ints", path);
  }
  c.reals = read_section<double>(fid, "reals", path);
  c.ints = read_section<std::int64_t>(fid, "ints", path);
  for (auto& [name, bytes] : read_section<std::uint8_t>(fid, "strings", path))
    c.strings[name] = std::string(bytes.begin(), bytes.end());
  const std::uint64_t actual = checksum(c);
  if (actual != stored) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "stored %016llx, content gives %016llx",
                  static_cast<unsigned long long>(stored), static_cast<unsigned long long>(actual));
    h5::fail(path, "", std::string("checksum mismatch, the file is corrupted (") + buf + ")");
  }
  return c;
}

Checkpoint read_latest_checkpoint(const std::string& run_dir, std::string* warning) {
  if (warning) warning->clear();
  const auto files = list_checkpoints(run_dir);
  if (files.empty()) throw IoError(run_dir + ": no checkpoint (checkpoint-NNNNNN.h5) to resume from");
  std::vector<std::string> bad;
  for (const std::string& p : files) {
    try {
      Checkpoint c = read_checkpoint(p);
      const std::int64_t n = checkpoint_number(fs::path(p).filename().string());
      if (c.completed_taps != n)
        throw IoError(p + ": holds completed_taps = " + std::to_string(c.completed_taps) +
                      ", which disagrees with its name");
      if (warning && !bad.empty()) {
        std::string w = "skipped damaged checkpoint";
        w += bad.size() > 1 ? "s: " : ": ";
        for (std::size_t k = 0; k < bad.size(); ++k) w += (k ? "; " : "") + bad[k];
        *warning = w + "; resuming from " + p;
      }
      return c;
    } catch (const IoError& e) {
      bad.emplace_back(e.what());
    }
  }
  std::string msg = run_dir + ": no valid checkpoint:";
  for (const auto& b : bad) msg += "\n  " + b;
  throw IoError(msg);
}

}  // namespace tapdem
