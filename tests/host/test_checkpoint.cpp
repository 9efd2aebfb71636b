// Checkpoints: bit-exact round trips, keeping the newest two, falling back past a truncated or
// corrupted file, and failing writes (unwritable directory, full disk) that lose nothing.
#include <gtest/gtest.h>

#include "test_support.hpp"
#include <hdf5.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <csignal>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>

#include "host/checkpoint.hpp"
#include "host/errors.hpp"

namespace fs = std::filesystem;
using namespace tapdem;

namespace {

struct TempDir : tapdem::testing::TempDir {
  TempDir() : tapdem::testing::TempDir("tapdem-ckpt") {}
};

double bits_to_double(std::uint64_t b) {
  double d;
  std::memcpy(&d, &b, sizeof d);
  return d;
}

Checkpoint sample(std::int64_t taps, std::size_t n = 1000) {
  Checkpoint c;
  c.completed_taps = taps;
  std::vector<double> x(n);
  for (std::size_t i = 0; i < n; ++i) x[i] = 1e-3 * std::sin(0.37 * static_cast<double>(i + taps));
  // Values that a decimal or lossy path would not carry through unchanged.
  x[0] = -0.0;
  x[1] = bits_to_double(0x7ff8dead'beef0001ull);  // NaN with a payload
  x[2] = std::numeric_limits<double>::denorm_min();
  x[3] = -std::numeric_limits<double>::infinity();
  x[4] = std::nextafter(1.0, 2.0);
  c.engine.reals["x"] = x;
  c.engine.reals["vz"] = std::vector<double>(n, -0.125 * static_cast<double>(taps));
  c.engine.reals["empty"] = {};
  c.engine.ints["counters"] = {std::numeric_limits<std::int64_t>::min(),
                               std::numeric_limits<std::int64_t>::max(), 0, -1, taps};
  c.engine.ints["id"] = std::vector<std::int64_t>(n, 7);
  c.reals["protocol/amplitudes"] = {1e-4, 2e-4, 3.5e-4};
  c.reals["100%"] = {0.5};
  c.ints[".hidden"] = {1, 2, 3};
  c.ints[""] = {42};
  c.strings["rng/realization"] = std::string("5489 123 456\0tail", 17);
  c.strings["note"] = std::string(20000, 'r');  // longer than an attribute could hold compactly
  c.strings["empty"] = "";
  return c;
}

template <class T>
bool same_bits(const std::map<std::string, std::vector<T>>& a,
               const std::map<std::string, std::vector<T>>& b) {
  if (a.size() != b.size()) return false;
  for (auto ia = a.begin(), ib = b.begin(); ia != a.end(); ++ia, ++ib) {
    if (ia->first != ib->first || ia->second.size() != ib->second.size()) return false;
    if (!ia->second.empty() &&
        std::memcmp(ia->second.data(), ib->second.data(), ia->second.size() * sizeof(T)) != 0)
      return false;
  }
  return true;
}

void expect_identical(const Checkpoint& a, const Checkpoint& b) {
  EXPECT_EQ(a.completed_taps, b.completed_taps);
  EXPECT_TRUE(same_bits(a.engine.reals, b.engine.reals));
  EXPECT_TRUE(same_bits(a.engine.ints, b.engine.ints));
  EXPECT_TRUE(same_bits(a.reals, b.reals));
  EXPECT_TRUE(same_bits(a.ints, b.ints));
  EXPECT_EQ(a.strings, b.strings);
}

std::vector<std::string> names_in(const std::string& dir) {
  std::vector<std::string> v;
  for (auto& e : fs::directory_iterator(dir)) v.push_back(e.path().filename().string());
  std::sort(v.begin(), v.end());
  return v;
}

// File offset of a contiguous dataset's first byte, to damage exactly its values.
haddr_t data_offset(const std::string& file, const std::string& dataset) {
  hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  hid_t d = H5Dopen2(f, dataset.c_str(), H5P_DEFAULT);
  const haddr_t off = H5Dget_offset(d);
  H5Dclose(d);
  H5Fclose(f);
  return off;
}

void flip_byte(const std::string& file, std::uint64_t offset) {
  std::fstream io(file, std::ios::in | std::ios::out | std::ios::binary);
  io.seekg(static_cast<std::streamoff>(offset));
  char c = 0;
  io.read(&c, 1);
  c = static_cast<char>(c ^ 0x10);
  io.seekp(static_cast<std::streamoff>(offset));
  io.write(&c, 1);
}

}  // namespace

TEST(Checkpoint, RoundTripIsBitExact) {
  TempDir dir;
  const Checkpoint c = sample(12);
  write_checkpoint(dir.str(), c);
  EXPECT_TRUE(fs::exists(checkpoint_path(dir.str(), 12)));
  EXPECT_EQ(fs::path(checkpoint_path(dir.str(), 12)).filename(), "checkpoint-000012.h5");
  EXPECT_FALSE(fs::exists(dir.path / "checkpoint.tmp"));
  std::string warning = "stale";
  const Checkpoint back = read_latest_checkpoint(dir.str(), &warning);
  EXPECT_TRUE(warning.empty()) << warning;
  expect_identical(c, back);
  std::uint64_t nan_bits;
  std::memcpy(&nan_bits, &back.engine.reals.at("x")[1], sizeof nan_bits);
  std::cout << "[ value ] NaN payload after round trip: 0x" << std::hex << nan_bits << std::dec
            << " (expected 0x7ff8deadbeef0001)\n";
  EXPECT_EQ(nan_bits, 0x7ff8deadbeef0001ull);
  EXPECT_TRUE(std::signbit(back.engine.reals.at("x")[0]));
}

TEST(Checkpoint, KeepsOnlyTheNewestTwo) {
  TempDir dir;
  for (std::int64_t t : {10, 20, 30}) write_checkpoint(dir.str(), sample(t));
  const auto names = names_in(dir.str());
  EXPECT_EQ(names, (std::vector<std::string>{"checkpoint-000020.h5", "checkpoint-000030.h5"}));
  EXPECT_EQ(read_latest_checkpoint(dir.str(), nullptr).completed_taps, 30);
}

TEST(Checkpoint, TruncatedNewestFallsBackWithWarning) {
  TempDir dir;
  write_checkpoint(dir.str(), sample(10));
  write_checkpoint(dir.str(), sample(20));
  const std::string newest = checkpoint_path(dir.str(), 20);
  fs::resize_file(newest, fs::file_size(newest) / 2);
  EXPECT_THROW(read_checkpoint(newest), IoError);
  std::string warning;
  const Checkpoint c = read_latest_checkpoint(dir.str(), &warning);
  std::cout << "[ value ] warning: " << warning << "\n";
  EXPECT_EQ(c.completed_taps, 10);
  expect_identical(c, sample(10));
  EXPECT_NE(warning.find("checkpoint-000020.h5"), std::string::npos) << warning;
}

TEST(Checkpoint, CorruptedByteIsDetected) {
  TempDir dir;
  write_checkpoint(dir.str(), sample(10));
  write_checkpoint(dir.str(), sample(20));
  const std::string newest = checkpoint_path(dir.str(), 20);
  const haddr_t off = data_offset(newest, "/engine/reals/vz");
  ASSERT_NE(off, HADDR_UNDEF);
  flip_byte(newest, off + 8 * 300 + 3);  // one value in the middle, not its first byte
  try {
    read_checkpoint(newest);
    FAIL() << "a flipped data byte was not detected";
  } catch (const IoError& e) {
    std::cout << "[ value ] " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find("checksum"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("checkpoint-000020.h5"), std::string::npos);
  }
  std::string warning;
  EXPECT_EQ(read_latest_checkpoint(dir.str(), &warning).completed_taps, 10);
  EXPECT_NE(warning.find("checkpoint-000020.h5"), std::string::npos) << warning;

  // A flipped byte in the host layer's text is caught as well.
  const std::string older = checkpoint_path(dir.str(), 10);
  flip_byte(older, data_offset(older, "/strings/note") + 100);
  EXPECT_THROW(read_checkpoint(older), IoError);
}

TEST(Checkpoint, NoValidCheckpointIsAnIoError) {
  TempDir dir;
  EXPECT_THROW(read_latest_checkpoint(dir.str(), nullptr), IoError);
  write_checkpoint(dir.str(), sample(5));
  const std::string only = checkpoint_path(dir.str(), 5);
  fs::resize_file(only, 100);
  try {
    read_latest_checkpoint(dir.str(), nullptr);
    FAIL() << "a truncated sole checkpoint was accepted";
  } catch (const IoError& e) {
    std::cout << "[ value ] " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find("checkpoint-000005.h5"), std::string::npos);
  }
  // A file that is not HDF5 at all.
  std::ofstream(checkpoint_path(dir.str(), 6)) << "not a checkpoint";
  EXPECT_THROW(read_latest_checkpoint(dir.str(), nullptr), IoError);
}

TEST(Checkpoint, FailedWriteLeavesThePreviousCheckpointIntact) {
  TempDir dir;
  const Checkpoint good = sample(10);
  write_checkpoint(dir.str(), good);
  // The temporary name is taken by a directory, so creating the file fails.
  fs::create_directory(dir.path / "checkpoint.tmp");
  try {
    write_checkpoint(dir.str(), sample(20));
    FAIL() << "writing over a directory succeeded";
  } catch (const IoError& e) {
    std::cout << "[ value ] " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find("checkpoint.tmp"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(checkpoint_path(dir.str(), 20)));
  expect_identical(read_latest_checkpoint(dir.str(), nullptr), good);

  EXPECT_THROW(write_checkpoint((dir.path / "missing").string(), good), IoError);
}

TEST(Checkpoint, UnwritableDirectoryIsAnIoError) {
  TempDir dir;
  const Checkpoint good = sample(10);
  write_checkpoint(dir.str(), good);
  ASSERT_EQ(chmod(dir.str().c_str(), 0555), 0);
  // Root ignores permission bits; then this case cannot be produced here.
  const std::string probe = (dir.path / "probe").string();
  if (FILE* p = std::fopen(probe.c_str(), "w")) {
    std::fclose(p);
    std::remove(probe.c_str());
    chmod(dir.str().c_str(), 0755);
    GTEST_SKIP() << "running as root: a read-only directory is still writable";
  }
  EXPECT_THROW(write_checkpoint(dir.str(), sample(20)), IoError);
  chmod(dir.str().c_str(), 0755);
  expect_identical(read_latest_checkpoint(dir.str(), nullptr), good);
}

TEST(Checkpoint, FullDiskLeavesThePreviousCheckpointIntact) {
  TempDir dir;
  const Checkpoint good = sample(10);
  write_checkpoint(dir.str(), good);
  int fds[2];
  ASSERT_EQ(pipe(fds), 0);
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    // A file-size limit makes every write past 64 KiB fail with EFBIG, as a full disk would.
    close(fds[0]);
    std::signal(SIGXFSZ, SIG_IGN);
    rlimit rl{65536, 65536};
    setrlimit(RLIMIT_FSIZE, &rl);
    int rc = 1;
    std::string msg = "write succeeded";
    try {
      write_checkpoint(dir.str(), sample(20, 200000));
    } catch (const IoError& e) {
      rc = 0;
      msg = e.what();
    } catch (const std::exception& e) {
      rc = 2;
      msg = e.what();
    }
    (void)!write(fds[1], msg.data(), msg.size());
    _exit(rc);
  }
  close(fds[1]);
  std::string msg;
  char buf[512];
  for (ssize_t k; (k = read(fds[0], buf, sizeof buf)) > 0;) msg.append(buf, static_cast<std::size_t>(k));
  close(fds[0]);
  int status = 0;
  waitpid(pid, &status, 0);
  std::cout << "[ value ] writer reported: " << msg << "\n";
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0) << msg;
  EXPECT_FALSE(fs::exists(checkpoint_path(dir.str(), 20)));
  EXPECT_FALSE(fs::exists(dir.path / "checkpoint.tmp"));
  expect_identical(read_latest_checkpoint(dir.str(), nullptr), good);
}

TEST(Checkpoint, ResumingFromAnOlderCheckpointDropsTheAbandonedFuture) {
  TempDir dir;
  for (std::int64_t t : {10, 20, 30}) write_checkpoint(dir.str(), sample(t));
  const std::string newest = checkpoint_path(dir.str(), 30);
  fs::resize_file(newest, fs::file_size(newest) / 3);
  std::string warning;
  ASSERT_EQ(read_latest_checkpoint(dir.str(), &warning).completed_taps, 20);
  write_checkpoint(dir.str(), sample(25));
  EXPECT_EQ(names_in(dir.str()),
            (std::vector<std::string>{"checkpoint-000020.h5", "checkpoint-000025.h5"}));
  EXPECT_EQ(read_latest_checkpoint(dir.str(), &warning).completed_taps, 25);
  EXPECT_TRUE(warning.empty());
}
