// `tapdem voronoi` end to end: the binary on FCC frames (HDF5 and LAMMPS dump) must print one JSON
// object matching the library, and bad options must exit 2 naming the option.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <memory>
#include <numbers>
#include <sstream>
#include <string>
#include <variant>
#include <vector>

#include "test_json.hpp"
#include "analysis/frame_io.hpp"
#include "analysis/voronoi.hpp"

namespace {

namespace fs = std::filesystem;
using tapdem::analysis::Frame;

using tapdem::testing::Json;
using tapdem::testing::JsonParser;

struct Outcome {
  int rc;
  std::string out, err;
};

class CliVoronoi : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("tapdem_cli_voronoi_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  Outcome run(const std::string& args) const {
    const std::string out = path("stdout"), err = path("stderr");
    const std::string cmd = std::string("'") + TAPDEM_BINARY + "' voronoi " + args + " > '" + out +
                            "' 2> '" + err + "'";
    const int status = std::system(cmd.c_str());
    auto slurp = [](const std::string& p) {
      std::ifstream in(p);
      std::stringstream ss;
      ss << in.rdbuf();
      return ss.str();
    };
    return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, slurp(out), slurp(err)};
  }
  fs::path dir_;
};

constexpr double kRadius = 6e-3;

// Perfect FCC (nearest neighbours 1 mm apart, radius 0.5 mm) in a 6 mm silo, 10 mm deep.
Frame fcc_frame() {
  const double d = 1e-3, a = d * std::numbers::sqrt2, r = 0.5e-3;
  const double basis[4][3] = {{0, 0, 0}, {0.5, 0.5, 0}, {0.5, 0, 0.5}, {0, 0.5, 0.5}};
  Frame f;
  f.container_radius = kRadius;
  for (int k = 0; k < 8; ++k)
    for (int j = -6; j <= 6; ++j)
      for (int i = -6; i <= 6; ++i)
        for (const auto& b : basis) {
          const double x = (i + b[0]) * a, y = (j + b[1]) * a, z = r + (k + b[2]) * a;
          if (std::hypot(x, y) > kRadius - r || z > 10e-3) continue;
          f.x.push_back(x), f.y.push_back(y), f.z.push_back(z), f.radius.push_back(r);
          f.id.push_back(static_cast<std::int32_t>(f.size() + 1));
        }
  return f;
}

void write_dump(const std::string& p, const Frame& f) {
  std::ofstream out(p);
  out << std::setprecision(17) << "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n" << f.size()
      << "\nITEM: BOX BOUNDS ff ff ff\n-0.006 0.006\n-0.006 0.006\n0 0.6\n"
      << "ITEM: ATOMS z type radius id y x\n";
  for (std::size_t i = 0; i < f.size(); ++i)
    out << f.z[i] << " 1 " << f.radius[i] << " " << f.id[i] << " " << f.y[i] << " " << f.x[i]
        << "\n";
}

const tapdem::analysis::LayerSpec kLayers{.z_min = 3e-3, .z_max = 7e-3, .n = 2, .wall_band = 1.5e-3};
const char* kLayerArgs = "--layers 0.003:0.002:2 --wall-band 0.0015";

void check_json(const Outcome& r, const Frame& f) {
  ASSERT_EQ(r.rc, 0) << r.err;
  const Json j = JsonParser(r.out).document();  // throws unless the output is one JSON value
  const auto ref = tapdem::analysis::analyse_layers(f, kLayers, kRadius, 0.0);
  const auto& layers = j["layers"].array();
  ASSERT_EQ(layers.size(), 2u);
  const double phi_fcc = std::numbers::pi / (3 * std::numbers::sqrt2);
  for (std::size_t k = 0; k < layers.size(); ++k) {
    const double phi = layers[k]["phi"].number();
    std::cout << "layer " << k << " z [" << layers[k]["z_low"].number() << ", "
              << layers[k]["z_high"].number() << ") grains " << layers[k]["grains"].number()
              << " phi " << phi << " library " << ref.phi[k] << " (exact) FCC " << phi_fcc
              << " tol 2e-3 rel\n";
    EXPECT_EQ(phi, ref.phi[k]);
    EXPECT_EQ(layers[k]["grains"].number(), ref.grains[k]);
    EXPECT_EQ(layers[k]["z_low"].number(), ref.z_low[k]);
    EXPECT_EQ(layers[k]["z_high"].number(), ref.z_high[k]);
    EXPECT_NEAR(phi / phi_fcc, 1.0, 2e-3);
    EXPECT_GT(ref.grains[k], 50);
  }
  std::cout << "phi_region " << j["phi_region"].number() << " library " << ref.phi_region
            << " (exact); grains_region " << j["grains_region"].number() << "\n";
  EXPECT_EQ(j["phi_region"].number(), ref.phi_region);
  EXPECT_EQ(j["grains_region"].number(), ref.grains_region);
}

TEST_F(CliVoronoi, JsonFromHdf5FrameMatchesLibrary) {
  const Frame f = fcc_frame();
  const std::string h5 = path("fcc.h5");
  tapdem::analysis::write_frame_file(h5, f);
  // --radius comes from the frame's container_radius attribute.
  check_json(run("'" + h5 + "' " + kLayerArgs + " --json"), f);
  check_json(run("'" + h5 + "' " + kLayerArgs + " --json --threads 2 --radical"), f);
}

TEST_F(CliVoronoi, JsonFromLammpsDumpMatchesLibrary) {
  const Frame f = fcc_frame();
  const std::string dump = path("fcc.dump");
  write_dump(dump, f);
  check_json(run("'" + dump + "' --radius 0.006 " + kLayerArgs + " --json"), f);
  const Outcome table = run("'" + dump + "' --radius 0.006 " + kLayerArgs);
  std::cout << table.out;
  EXPECT_EQ(table.rc, 0);
  EXPECT_NE(table.out.find("0.740480"), std::string::npos) << "table lacks phi 0.740480";
}

TEST_F(CliVoronoi, BadOptionsExitTwoNamingTheOption) {
  const Frame f = fcc_frame();
  const std::string h5 = path("fcc.h5"), dump = path("fcc.dump");
  tapdem::analysis::write_frame_file(h5, f);
  write_dump(dump, f);
  const struct {
    std::string args, needle;
  } cases[] = {
      {"'" + h5 + "' --radius 0 " + kLayerArgs, "--radius"},
      {"'" + h5 + "' --radius -0.01 " + kLayerArgs, "--radius"},
      {"'" + h5 + "' --layers 0.003:0:2 --wall-band 0.0015", "--layers"},
      {"'" + h5 + "' --layers 0.003:0.002:0 --wall-band 0.0015", "--layers"},
      {"'" + h5 + "' --layers 0.003:0.002 --wall-band 0.0015", "--layers"},
      {"'" + h5 + "' --layers a:b:c --wall-band 0.0015", "--layers"},
      {"'" + h5 + "' " + kLayerArgs + " --threads -1", "--threads"},
      {"'" + h5 + "' --layers 0.003:0.002:2 --wall-band 0.007", "--wall-band"},
      {"'" + dump + "' " + kLayerArgs, "--radius"},  // a dump carries no silo radius
      {"'" + path("missing.h5") + "' " + kLayerArgs, "FRAME"},
  };
  for (const auto& c : cases) {
    const Outcome r = run(c.args);
    std::cout << "args: " << c.args << "\n  exit " << r.rc << " (expected 2), stderr: " << r.err;
    EXPECT_EQ(r.rc, 2) << c.args;
    EXPECT_NE(r.err.find(c.needle), std::string::npos) << "stderr lacks '" << c.needle << "'";
    EXPECT_TRUE(r.out.empty()) << r.out;
  }
}

}  // namespace
