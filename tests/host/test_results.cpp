// results.h5 and results.xmf: round trips of rows, frames and traces, truncation on resume, damaged
// files, the XDMF index, and a writer killed with SIGKILL mid-append leaving a readable file.
#include <gtest/gtest.h>

#include "test_support.hpp"
#include <hdf5.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <regex>
#include <sstream>

#include "host/results.hpp"

namespace fs = std::filesystem;
using namespace tapdem;

namespace {

struct TempDir : tapdem::testing::TempDir {
  TempDir() : tapdem::testing::TempDir("tapdem-results") {}
};

const std::vector<double> kLow = {0.00, 0.01, 0.02}, kHigh = {0.01, 0.02, 0.03};

// Every field a function of the tap index, so any row can be checked on its own.
TapRecord record(std::int64_t i) {
  TapRecord r;
  r.realization = static_cast<std::int32_t>(i / 7);
  r.leg = static_cast<std::int32_t>(i % 3);
  r.step = static_cast<std::int32_t>(i % 5);
  r.tap = i;
  r.amplitude = 1e-4 * static_cast<double>(i + 1);
  r.gamma = 0.25 * static_cast<double>(i);
  r.steps = 100000 + i;
  r.settle_time = 0.5 + 1e-3 * static_cast<double>(i);
  r.ke_final = 1e-9 / static_cast<double>(i + 1);
  r.settled = i % 4 != 3;
  r.phi = {0.60 + 1e-4 * static_cast<double>(i), 0.61, 0.62};
  r.phi_pile = 0.6 + 1e-5 * static_cast<double>(i);
  r.e_eff_mgd = {1.0 * static_cast<double>(i), 2.0, 3.0};
  if (i % 2 == 0) r.first_peak_mgd = {4.0, 5.0, static_cast<double>(i)};  // else: not computed
  r.grains_per_layer = {100, static_cast<std::int32_t>(200 + i), 300};
  return r;
}

bool same(double a, double b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

void expect_record(const TapRecord& got, std::int64_t i) {
  const TapRecord want = record(i);
  EXPECT_EQ(got.realization, want.realization);
  EXPECT_EQ(got.leg, want.leg);
  EXPECT_EQ(got.step, want.step);
  EXPECT_EQ(got.tap, want.tap);
  EXPECT_EQ(got.amplitude, want.amplitude);
  EXPECT_EQ(got.gamma, want.gamma);
  EXPECT_EQ(got.steps, want.steps);
  EXPECT_EQ(got.settle_time, want.settle_time);
  EXPECT_EQ(got.ke_final, want.ke_final);
  EXPECT_EQ(got.settled, want.settled);
  EXPECT_EQ(got.phi, want.phi);
  EXPECT_EQ(got.phi_pile, want.phi_pile);
  EXPECT_EQ(got.e_eff_mgd, want.e_eff_mgd);
  ASSERT_EQ(got.first_peak_mgd.size(), 3u);
  for (int l = 0; l < 3; ++l)
    EXPECT_TRUE(same(got.first_peak_mgd[l], want.first_peak_mgd.empty() ? std::nan("")
                                                                        : want.first_peak_mgd[l]))
        << "tap " << i << " layer " << l;
  EXPECT_EQ(got.grains_per_layer, want.grains_per_layer);
}

FrameData frame(std::int64_t tap, std::size_t n) {
  FrameData f;
  for (std::size_t i = 0; i < n; ++i) {
    const double s = static_cast<double>(i) + 0.1 * static_cast<double>(tap);
    f.x.push_back(1e-3 * std::cos(s));
    f.y.push_back(1e-3 * std::sin(s));
    f.z.push_back(1e-4 * s);
    f.radius.push_back(5e-4 + 1e-6 * static_cast<double>(i % 3));
    f.id.push_back(static_cast<std::int32_t>(n - i));
    f.vx.push_back(3.0);
    f.vy.push_back(4.0);
    f.vz.push_back(static_cast<double>(i) * 1e-3);
    f.layer.push_back(static_cast<std::int32_t>(i % 4) - 1);
  }
  f.container_radius = 0.012;
  f.floor_z = -1e-5 * static_cast<double>(tap);
  f.time = 0.1 * static_cast<double>(tap) + 0.05;
  return f;
}

TraceData trace(std::int64_t tap, std::size_t samples) {
  TraceData t;
  for (std::size_t s = 0; s < samples; ++s) {
    t.t.push_back(1e-4 * static_cast<double>(s));
    for (int l = 0; l < 3; ++l) {
      t.ke_trans_mgd.push_back(static_cast<double>(s * 10 + l));
      t.ke_rot_mgd.push_back(0.5 * static_cast<double>(s * 10 + l));
      t.pe_mgd.push_back(-static_cast<double>(l) - 1e-3 * static_cast<double>(tap));
    }
  }
  t.grains = {100, 200, 300};
  t.amplitude = 2e-4;
  t.gamma = 1.5 + static_cast<double>(tap);
  return t;
}

std::string root_string_attr(const std::string& file, const char* name) {
  hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  hid_t a = H5Aopen(f, name, H5P_DEFAULT);
  hid_t t = H5Aget_type(a);
  std::string s(H5Tget_size(t), '\0');
  H5Aread(a, t, s.data());
  H5Tclose(t);
  H5Aclose(a);
  H5Fclose(f);
  return s.substr(0, s.find('\0'));
}

std::vector<hsize_t> dims_of(const std::string& file, const std::string& dataset) {
  hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  hid_t d = H5Dopen2(f, dataset.c_str(), H5P_DEFAULT);
  hid_t s = H5Dget_space(d);
  std::vector<hsize_t> dims(static_cast<std::size_t>(H5Sget_simple_extent_ndims(s)));
  H5Sget_simple_extent_dims(s, dims.data(), nullptr);
  H5Sclose(s);
  H5Dclose(d);
  H5Fclose(f);
  return dims;
}

bool python_h5py_available() {
  return access("/usr/bin/python3", X_OK) == 0 &&
         std::system("/usr/bin/python3 -c 'import h5py' >/dev/null 2>&1") == 0;
}

// Runs a python snippet with argv[1] = arg; returns its exit status and stdout.
int run_python(const std::string& script, const std::string& arg, std::string* out) {
  const fs::path py = fs::temp_directory_path() / ("tapdem-check-" + std::to_string(getpid()) + ".py");
  std::ofstream(py) << script;
  const std::string cmd = "/usr/bin/python3 " + py.string() + " '" + arg + "' 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  char buf[512];
  out->clear();
  while (p && fgets(buf, sizeof buf, p)) *out += buf;
  const int rc = p ? pclose(p) : -1;
  fs::remove(py);
  return rc;
}

}  // namespace

TEST(Results, RowsRoundTrip) {
  TempDir dir;
  auto r = ResultsFile::create(dir.str(), "[scene]\nname = 'pile'\n", kLow, kHigh,
                               {{"threads", "2"}, {"overrides", "tap.gamma=2"}});
  EXPECT_EQ(r.n_layers(), 3);
  for (std::int64_t i = 0; i < 9; ++i) r.append_tap(record(i));
  EXPECT_EQ(r.completed_taps(), 9);
  r.close();

  EXPECT_EQ(ResultsFile::completed_taps(dir.h5()), 9);
  const auto rows = ResultsFile::read_taps(dir.h5());
  ASSERT_EQ(rows.size(), 9u);
  for (std::int64_t i = 0; i < 9; ++i) expect_record(rows[static_cast<std::size_t>(i)], i);
  EXPECT_EQ(root_string_attr(dir.h5(), "scene"), "[scene]\nname = 'pile'\n");
  EXPECT_EQ(root_string_attr(dir.h5(), "tapdem_version"), kTapdemVersion);
  EXPECT_EQ(root_string_attr(dir.h5(), "threads"), "2");
  EXPECT_EQ(dims_of(dir.h5(), "/taps/phi"), (std::vector<hsize_t>{9, 3}));
  EXPECT_EQ(dims_of(dir.h5(), "/taps/settled"), (std::vector<hsize_t>{9}));
  EXPECT_EQ(dims_of(dir.h5(), "/layers/z_high"), (std::vector<hsize_t>{3}));
  const std::string info = describe(dir.str());
  std::cout << info;
  EXPECT_NE(info.find("completed taps: 9"), std::string::npos);

  // A second create must not silently wipe a run.
  EXPECT_THROW(ResultsFile::create(dir.str(), "", kLow, kHigh, {}), IoError);
  EXPECT_THROW(ResultsFile::create(dir.str() + "/nowhere", "", kLow, kHigh, {}), IoError);
}

TEST(Results, WrongLengthsAreRejected) {
  TempDir dir;
  auto r = ResultsFile::create(dir.str(), "", kLow, kHigh, {});
  TapRecord bad = record(0);
  bad.phi = {0.6, 0.6};
  EXPECT_THROW(r.append_tap(bad), std::invalid_argument);
  FrameData f = frame(0, 10);
  f.vz.pop_back();
  EXPECT_THROW(r.write_frame(0, f), std::invalid_argument);
  EXPECT_EQ(r.completed_taps(), 0);
  EXPECT_THROW(ResultsFile::create(dir.str() + "x", "", kLow, {0.1}, {}), std::invalid_argument);
  EXPECT_THROW(ResultsFile::create(dir.str() + "x", "", kLow, kHigh, {{"scene", "x"}}),
               std::invalid_argument);
}

TEST(Results, SceneWithoutLayers) {
  TempDir dir;
  auto r = ResultsFile::create(dir.str(), "", {}, {}, {});
  EXPECT_EQ(r.n_layers(), 0);
  TapRecord rec = record(0);
  rec.phi.clear();
  rec.e_eff_mgd.clear();
  rec.first_peak_mgd.clear();
  rec.grains_per_layer.clear();
  r.append_tap(rec);
  r.append_tap(rec);
  TraceData t;
  t.t = {0.0, 1e-4};
  r.write_trace(0, t);
  r.close();
  const auto rows = ResultsFile::read_taps(dir.h5());
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_TRUE(rows[1].phi.empty());
  EXPECT_EQ(rows[1].gamma, rec.gamma);
  EXPECT_EQ(dims_of(dir.h5(), "/taps/phi"), (std::vector<hsize_t>{2, 0}));
  EXPECT_EQ(ResultsFile::read_trace(dir.h5(), 0).t.size(), 2u);
  EXPECT_NE(describe(dir.str()).find("layers: 0"), std::string::npos);
}

TEST(Results, FrameAndTraceRoundTrip) {
  TempDir dir;
  auto r = ResultsFile::create(dir.str(), "", kLow, kHigh, {});
  r.append_tap(record(0));
  const FrameData f = frame(0, 57);
  r.write_frame(0, f);
  const TraceData t = trace(0, 40);
  r.write_trace(0, t);
  r.close();

  const FrameData g = ResultsFile::read_frame(dir.h5(), 0);
  EXPECT_EQ(g.x, f.x);
  EXPECT_EQ(g.y, f.y);
  EXPECT_EQ(g.z, f.z);
  EXPECT_EQ(g.radius, f.radius);
  EXPECT_EQ(g.id, f.id);
  EXPECT_EQ(g.vx, f.vx);
  EXPECT_EQ(g.vy, f.vy);
  EXPECT_EQ(g.vz, f.vz);
  EXPECT_EQ(g.layer, f.layer);
  EXPECT_EQ(g.container_radius, f.container_radius);
  EXPECT_EQ(g.floor_z, f.floor_z);
  EXPECT_EQ(g.time, f.time);
  EXPECT_EQ(dims_of(dir.h5(), "/frames/000000/speed"), (std::vector<hsize_t>{57}));

  const TraceData u = ResultsFile::read_trace(dir.h5(), 0);
  EXPECT_EQ(u.t, t.t);
  EXPECT_EQ(u.ke_trans_mgd, t.ke_trans_mgd);
  EXPECT_EQ(u.ke_rot_mgd, t.ke_rot_mgd);
  EXPECT_EQ(u.pe_mgd, t.pe_mgd);
  EXPECT_EQ(u.grains, t.grains);
  EXPECT_EQ(u.amplitude, t.amplitude);
  EXPECT_EQ(u.gamma, t.gamma);
  EXPECT_EQ(dims_of(dir.h5(), "/traces/000000/pe_mgd"), (std::vector<hsize_t>{40, 3}));
  EXPECT_THROW(ResultsFile::read_frame(dir.h5(), 1), IoError);
}

TEST(Results, ResumeTruncatesToTheCompletedTaps) {
  TempDir dir;
  {
    auto r = ResultsFile::create(dir.str(), "", kLow, kHigh, {});
    for (std::int64_t i = 0; i < 10; ++i) {
      r.append_tap(record(i));
      if (i % 3 == 2) r.write_frame(i, frame(i, 20));
      if (i % 4 == 1) r.write_trace(i, trace(i, 5));
    }
  }
  EXPECT_THROW(ResultsFile::open_for_resume(dir.str(), 11), IoError);
  {
    // As if the checkpoint had been taken after 6 taps: taps 6..9 are run again.
    auto r = ResultsFile::open_for_resume(dir.str(), 6);
    EXPECT_EQ(r.completed_taps(), 6);
    EXPECT_EQ(ResultsFile::frame_taps(dir.h5()), (std::vector<std::int64_t>{2, 5}));
    EXPECT_EQ(ResultsFile::trace_taps(dir.h5()), (std::vector<std::int64_t>{1, 5}));
    for (const char* c : {"/taps/tap", "/taps/phi", "/taps/grains_per_layer", "/taps/settled"})
      EXPECT_EQ(dims_of(dir.h5(), c)[0], 6u) << c;
    for (std::int64_t i = 6; i < 10; ++i) {
      r.append_tap(record(i));
      if (i % 3 == 2) r.write_frame(i, frame(i, 20));
    }
  }
  const auto rows = ResultsFile::read_taps(dir.h5());
  ASSERT_EQ(rows.size(), 10u);
  for (std::int64_t i = 0; i < 10; ++i) expect_record(rows[static_cast<std::size_t>(i)], i);
  EXPECT_EQ(dims_of(dir.h5(), "/taps/gamma")[0], 10u);
  EXPECT_EQ(ResultsFile::frame_taps(dir.h5()), (std::vector<std::int64_t>{2, 5, 8}));
  // Resume to zero: an empty run with its scene kept.
  auto r = ResultsFile::open_for_resume(dir.str(), 0);
  EXPECT_EQ(r.completed_taps(), 0);
  EXPECT_TRUE(ResultsFile::frame_taps(dir.h5()).empty());
}

TEST(Results, DamagedFilesAreIoErrors) {
  TempDir dir;
  EXPECT_THROW(ResultsFile::completed_taps(dir.h5()), IoError);  // missing
  {
    auto r = ResultsFile::create(dir.str(), "", kLow, kHigh, {});
    for (std::int64_t i = 0; i < 40; ++i) r.append_tap(record(i));
    r.write_frame(39, frame(39, 5000));
  }
  const std::string copy = (dir.path / "copy.h5").string();
  fs::copy_file(dir.h5(), copy);
  fs::resize_file(copy, fs::file_size(copy) / 2);
  try {
    ResultsFile::read_taps(copy);
    FAIL() << "a truncated results file was read";
  } catch (const IoError& e) {
    std::cout << "[ value ] " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find("copy.h5"), std::string::npos);
  }
  std::ofstream(copy, std::ios::trunc) << "garbage, not HDF5";
  EXPECT_THROW(ResultsFile::completed_taps(copy), IoError);
  // A file whose committed count claims more rows than the datasets hold.
  {
    hid_t f = H5Fopen(dir.h5().c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    hid_t a = H5Aopen(f, "completed_taps", H5P_DEFAULT);
    const std::int64_t lie = 41;
    H5Awrite(a, H5T_NATIVE_INT64, &lie);
    H5Aclose(a);
    H5Fclose(f);
  }
  try {
    ResultsFile::read_taps(dir.h5());
    FAIL() << "an inconsistent row count was accepted";
  } catch (const IoError& e) {
    std::cout << "[ value ] " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find("rows"), std::string::npos);
  }
}

TEST(Results, XdmfIsWellFormedAndPointsAtExistingData) {
  TempDir dir;
  auto r = ResultsFile::create(dir.str(), "", kLow, kHigh, {});
  const std::vector<std::size_t> sizes = {31, 32, 33};
  for (std::int64_t i = 0; i < 3; ++i) {
    r.append_tap(record(i));
    r.write_frame(i, frame(i, sizes[static_cast<std::size_t>(i)]));
  }
  r.write_frame(1, frame(1, 40));  // a rewrite replaces the frame and its XDMF entry
  r.close();
  const std::string xmf = (dir.path / "results.xmf").string();
  std::stringstream ss;
  ss << std::ifstream(xmf).rdbuf();
  const std::string text = ss.str();

  hid_t f = H5Fopen(dir.h5().c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(f, 0);
  const std::regex item(R"re(<DataItem Dimensions="(\d+)"[^>]*>results\.h5:([^<]+)</DataItem>)re");
  int refs = 0;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), item); it != std::sregex_iterator(); ++it) {
    const std::string path = (*it)[2];
    ASSERT_GT(H5Oexists_by_name(f, path.c_str(), H5P_DEFAULT), 0) << path;
    hid_t d = H5Dopen2(f, path.c_str(), H5P_DEFAULT);
    hid_t s = H5Dget_space(d);
    EXPECT_EQ(static_cast<std::size_t>(H5Sget_simple_extent_npoints(s)), std::stoul((*it)[1])) << path;
    H5Sclose(s);
    H5Dclose(d);
    ++refs;
  }
  H5Fclose(f);
  std::cout << "[ value ] XDMF data references: " << refs << " (expected 3 frames x 7)\n";
  EXPECT_EQ(refs, 21);
  EXPECT_NE(text.find("CollectionType=\"Temporal\""), std::string::npos);
  EXPECT_NE(text.find("TopologyType=\"Polyvertex\" NumberOfElements=\"40\""), std::string::npos);
  EXPECT_EQ(text.find("NumberOfElements=\"32\""), std::string::npos);  // the replaced frame

  if (!python_h5py_available()) GTEST_SKIP() << "no /usr/bin/python3 with h5py for the XML parse";
  const std::string script = R"py(
import sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
assert root.tag == 'Xdmf' and root.get('Version') == '3.0'
coll = root.find('Domain/Grid')
assert coll.get('CollectionType') == 'Temporal'
times = [float(g.find('Time').get('Value')) for g in coll.findall('Grid')]
assert times == sorted(times), times
for g in coll.findall('Grid'):
    assert g.find('Geometry').get('GeometryType') == 'X_Y_Z'
    assert len(g.find('Geometry').findall('DataItem')) == 3
    assert sorted(a.get('Name') for a in g.findall('Attribute')) == ['id', 'layer', 'radius', 'speed']
print(len(times))
)py";
  std::string out;
  EXPECT_EQ(run_python(script, xmf, &out), 0) << out;
  EXPECT_EQ(out, "3\n");
}

// Frames and traces the child of the kill test writes can be read back (or their index is
// reported unreadable, see results.cpp: a kill inside a link insertion); returns false then.
bool check_frames_and_traces(const std::string& h5) {
  try {
    for (const std::int64_t t : ResultsFile::frame_taps(h5))
      EXPECT_EQ(ResultsFile::read_frame(h5, t).time, frame(t, 1).time) << "frame " << t;
    for (const std::int64_t t : ResultsFile::trace_taps(h5))
      EXPECT_EQ(ResultsFile::read_trace(h5, t).gamma, trace(t, 1).gamma) << "trace " << t;
    return true;
  } catch (const IoError& e) {
    std::cout << "[ value ] frame or trace index unreadable after the kill: " << e.what() << "\n";
    return false;
  }
}

// A child appends taps (and frames and traces) as fast as it can and is killed with SIGKILL at a
// random moment; the file must open, with H5 and h5py, and every row up to completed_taps must be
// the one the child wrote. Each round resumes the previous round's file, as a restarted run would,
// and resuming must succeed whatever the kill hit.
TEST(Results, SigkillDuringAppendLeavesAReadableFile) {
  TempDir dir;
  std::mt19937 rng(20240607);
  std::int64_t committed = 0;
  const int rounds = 12;
  int unreadable_indexes = 0;
  for (int round = 0; round < rounds; ++round) {
    int fds[2];
    ASSERT_EQ(pipe(fds), 0);
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      close(fds[0]);
      try {
        auto r = round == 0 ? ResultsFile::create(dir.str(), "scene", kLow, kHigh, {})
                            : ResultsFile::open_for_resume(dir.str(), committed);
        for (std::int64_t i = r.completed_taps();; ++i) {
          if (i % 5 == 0) r.write_frame(i, frame(i, 2000));  // before the tap completes
          r.append_tap(record(i));
          if (i % 3 == 0) r.write_trace(i, trace(i, 50));
          (void)!write(fds[1], "x", 1);
        }
      } catch (const std::exception& e) {
        std::fprintf(stderr, "child: %s\n", e.what());
      }
      _exit(3);
    }
    close(fds[1]);
    const int wait_for = 1 + static_cast<int>(rng() % 25);
    int seen = 0;
    char c;
    while (seen < wait_for && read(fds[0], &c, 1) == 1) ++seen;
    usleep(rng() % 3000);  // land anywhere inside the next append
    kill(pid, SIGKILL);
    int status = 0;
    waitpid(pid, &status, 0);
    close(fds[0]);
    ASSERT_TRUE(WIFSIGNALED(status)) << "child ended on its own in round " << round;

    const std::int64_t n = ResultsFile::completed_taps(dir.h5());
    EXPECT_GE(n, committed + seen) << "round " << round;  // every acknowledged tap survived
    const auto rows = ResultsFile::read_taps(dir.h5());
    ASSERT_EQ(static_cast<std::int64_t>(rows.size()), n);
    for (std::int64_t i = 0; i < n; ++i) expect_record(rows[static_cast<std::size_t>(i)], i);
    if (!check_frames_and_traces(dir.h5())) ++unreadable_indexes;
    committed = n;
  }
  std::cout << "[ value ] taps committed over " << rounds << " killed writers: " << committed
            << "; frame/trace index unreadable after " << unreadable_indexes << " kills\n";

  if (!python_h5py_available()) GTEST_SKIP() << "no /usr/bin/python3 with h5py";
  const std::string script = R"py(
import sys, h5py, numpy as np
with h5py.File(sys.argv[1], 'r') as f:
    n = int(f.attrs['completed_taps'])
    for name, d in f['taps'].items():
        assert d.shape[0] >= n, (name, d.shape, n)
    assert (f['taps/tap'][:n] == np.arange(n)).all()
    assert np.allclose(f['taps/phi'][:n, 0], 0.60 + 1e-4 * np.arange(n))
    assert (f['taps/grains_per_layer'][:n, 1] == 200 + np.arange(n)).all()
    try:
        frames = list(f['frames'].items())
    except Exception:
        frames = []  # index hit by the kill; rows above are what must hold
    for name, g in frames:
        assert g['x'].shape == g['speed'].shape == (2000,), name
        assert int(g.attrs['tap']) == int(name)
    print(n)
)py";
  std::string out;
  EXPECT_EQ(run_python(script, dir.h5(), &out), 0) << out;
  EXPECT_EQ(out, std::to_string(committed) + "\n");
}

TEST(Results, ResumeSetsAnUnreadableFrameIndexAside) {
  TempDir dir;
  {
    auto r = ResultsFile::create(dir.str(), "", kLow, kHigh, {});
    for (std::int64_t i = 0; i < 4; ++i) r.append_tap(record(i));
    r.write_frame(1, frame(1, 10));
  }
  {
    // Stand-in for an index a kill has damaged: /frames can no longer be opened.
    hid_t f = H5Fopen(dir.h5().c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    H5Lmove(f, "frames", f, "old", H5P_DEFAULT, H5P_DEFAULT);
    H5Lcreate_external("missing.h5", "/", f, "frames", H5P_DEFAULT, H5P_DEFAULT);
    H5Fclose(f);
  }
  EXPECT_THROW(ResultsFile::frame_taps(dir.h5()), IoError);
  EXPECT_NE(describe(dir.str()).find("frames: index unreadable"), std::string::npos);
  auto r = ResultsFile::open_for_resume(dir.str(), 3);
  ASSERT_EQ(r.warnings().size(), 1u);
  std::cout << "[ value ] " << r.warnings()[0] << "\n";
  EXPECT_NE(r.warnings()[0].find("frames-damaged"), std::string::npos);
  r.append_tap(record(3));
  r.write_frame(3, frame(3, 10));
  r.close();
  EXPECT_EQ(ResultsFile::frame_taps(dir.h5()), (std::vector<std::int64_t>{3}));
  EXPECT_EQ(ResultsFile::read_taps(dir.h5()).size(), 4u);
}
