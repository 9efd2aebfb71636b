// Frame files: LAMMPS dump parsing by column name, HDF5 round trips in the frame layout, format
// detection by signature, and errors that name the file, the line and what was expected.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>

#include "analysis/frame_io.hpp"

namespace tapdem::analysis {
namespace {

namespace fs = std::filesystem;

class FrameIo : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("tapdem_frame_io_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string file(const std::string& name, const std::string& text = "") {
    const std::string p = (dir_ / name).string();
    if (!text.empty()) std::ofstream(p) << text;
    return p;
  }
  fs::path dir_;
};

// Columns deliberately out of the usual order, two snapshots.
const char* kDump =
    "ITEM: TIMESTEP\n"
    "1000\n"
    "ITEM: NUMBER OF ATOMS\n"
    "3\n"
    "ITEM: BOX BOUNDS ff ff ff\n"
    "-0.012 0.012\n"
    "-0.012 0.012\n"
    "0 0.6\n"
    "ITEM: ATOMS radius vz z id x type vy y vx\n"
    "0.0005 0.3 0.0011 7 0.001 1 0.2 -0.002 0.1\n"
    "0.00051 -0.3 0.0021 3 -0.001 1 -0.2 0.002 -0.1\n"
    "0.0005 0 0.0031 5 0 2 0 0 0\n"
    "ITEM: TIMESTEP\n"
    "2000\n"
    "ITEM: NUMBER OF ATOMS\n"
    "2\n"
    "ITEM: BOX BOUNDS ff ff ff\n"
    "-0.012 0.012\n"
    "-0.012 0.012\n"
    "0 0.6\n"
    "ITEM: ATOMS radius vz z id x type vy y vx\n"
    "0.0005 0 0.0005 1 0.003 1 0 0.004 0\n"
    "0.00051 0 0.0015 2 0.005 1 0 0.006 0\n";

TEST_F(FrameIo, LammpsDumpColumnsAreFoundByName) {
  const std::string p = file("pile.dump", kDump);
  const Frame f = read_frame(p);
  ASSERT_EQ(f.size(), 3u);
  std::cout << "grain 1: id " << f.id[1] << " x " << f.x[1] << " y " << f.y[1] << " z " << f.z[1]
            << " r " << f.radius[1] << " v (" << f.vx[1] << ", " << f.vy[1] << ", " << f.vz[1]
            << "), expected id 3 x -0.001 y 0.002 z 0.0021 r 0.00051 v (-0.1, -0.2, -0.3) exact\n";
  EXPECT_EQ(f.id[0], 7);
  EXPECT_EQ(f.id[1], 3);
  EXPECT_EQ(f.id[2], 5);
  EXPECT_EQ(f.x[1], -0.001);
  EXPECT_EQ(f.y[1], 0.002);
  EXPECT_EQ(f.z[1], 0.0021);
  EXPECT_EQ(f.radius[1], 0.00051);
  EXPECT_EQ(f.vx[1], -0.1);
  EXPECT_EQ(f.vy[1], -0.2);
  EXPECT_EQ(f.vz[1], -0.3);
  EXPECT_EQ(f.container_radius, 0.0);

  const Frame second = read_lammps_dump(p, 1);
  ASSERT_EQ(second.size(), 2u);
  EXPECT_EQ(second.x[1], 0.005);
  EXPECT_EQ(second.y[1], 0.006);
  EXPECT_EQ(read_frame(p + ":1").z[0], 0.0005);
  EXPECT_THROW(read_lammps_dump(p, 2), FrameInputError);
}

TEST_F(FrameIo, ScaledCoordinatesAndDiameterColumn) {
  const std::string p = file("scaled.dump",
                             "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\n"
                             "ITEM: BOX BOUNDS pp pp ff\n-0.01 0.01\n-0.02 0.02\n0.0 0.5\n"
                             "ITEM: ATOMS diameter zs ys xs\n"
                             "0.001 0.1 0.5 0.25\n"
                             "0.002 0.2 0.75 1.0\n");
  const Frame f = read_frame(p);
  ASSERT_EQ(f.size(), 2u);
  std::cout << "grain 0: x " << f.x[0] << " y " << f.y[0] << " z " << f.z[0] << " r "
            << f.radius[0] << " expected -0.005 0 0.05 0.0005 (tol 1e-15)\n";
  EXPECT_NEAR(f.x[0], -0.005, 1e-15);
  EXPECT_NEAR(f.y[0], 0.0, 1e-15);
  EXPECT_NEAR(f.z[0], 0.05, 1e-15);
  EXPECT_NEAR(f.radius[0], 0.0005, 1e-15);
  EXPECT_NEAR(f.x[1], 0.01, 1e-15);
  EXPECT_NEAR(f.y[1], 0.01, 1e-15);
  EXPECT_EQ(f.id[0], 1);  // no id column: numbered from 1 as LAMMPS does
  EXPECT_EQ(f.id[1], 2);
  EXPECT_TRUE(f.vx.empty());
}

void expect_input_error(const std::string& spec, const std::string& needle) {
  try {
    read_frame(spec);
    ADD_FAILURE() << "no error for " << spec;
  } catch (const FrameInputError& e) {
    std::cout << "error: " << e.what() << "\n";
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos)
        << "message lacks '" << needle << "': " << e.what();
  }
}

TEST_F(FrameIo, MalformedDumpsNameFileLineAndExpectation) {
  const std::string head =
      "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\n"
      "ITEM: BOX BOUNDS ff ff ff\n-1 1\n-1 1\n0 1\n";
  const std::string short_row = file("short.dump", head + "ITEM: ATOMS id x y z radius\n"
                                                          "1 0 0 0.1 0.01\n"
                                                          "2 0 0.1 0.01\n");
  expect_input_error(short_row, short_row + ":11: expected 5 numbers per atom line");
  const std::string bad_number = file("nan.dump", head + "ITEM: ATOMS id x y z radius\n"
                                                           "1 0 0 0.1 0.01\n"
                                                           "2 0 zero 0.1 0.01\n");
  expect_input_error(bad_number, bad_number + ":11: expected a number in column 'position'");
  const std::string no_radius = file("norad.dump", head + "ITEM: ATOMS id x y z\n1 0 0 0 \n");
  expect_input_error(no_radius, no_radius + ":9: expected an ATOMS header with a radius");
  const std::string truncated = file("trunc.dump", head + "ITEM: ATOMS id x y z radius\n"
                                                          "1 0 0 0.1 0.01\n");
  expect_input_error(truncated, truncated + ":11: expected atom line 2 of 2");
  const std::string not_a_dump = file("junk.txt", "hello\n");
  expect_input_error(not_a_dump, not_a_dump + ":1: expected an 'ITEM:' header");
  expect_input_error(file("absent.dump"), "no such file");
  expect_input_error(short_row + ":x", "snapshot index");
}

Frame sample_frame(bool velocities) {
  Frame f;
  for (int i = 0; i < 5; ++i) {
    f.x.push_back(1e-3 * i + 1e-17), f.y.push_back(-2e-3 * i), f.z.push_back(0.5e-3 + 1e-3 * i);
    f.radius.push_back(0.5e-3 + 1e-5 * i);
    f.id.push_back(100 - i);
    if (velocities) f.vx.push_back(0.1 * i), f.vy.push_back(-0.2 * i), f.vz.push_back(1.0 / 3 * i);
  }
  f.container_radius = 12e-3;
  f.floor_z = -1.25e-3;
  return f;
}

void expect_same(const Frame& a, const Frame& b) {
  EXPECT_EQ(a.x, b.x);
  EXPECT_EQ(a.y, b.y);
  EXPECT_EQ(a.z, b.z);
  EXPECT_EQ(a.radius, b.radius);
  EXPECT_EQ(a.id, b.id);
  EXPECT_EQ(a.vx, b.vx);
  EXPECT_EQ(a.vy, b.vy);
  EXPECT_EQ(a.vz, b.vz);
  EXPECT_EQ(a.container_radius, b.container_radius);
  EXPECT_EQ(a.floor_z, b.floor_z);
}

TEST_F(FrameIo, Hdf5RootGroupRoundTripIsExact) {
  for (bool velocities : {true, false}) {
    const Frame f = sample_frame(velocities);
    // Named .txt on purpose: the format is told by the HDF5 signature, not the name.
    const std::string p = file(velocities ? "frame.txt" : "frame.h5");
    write_frame_file(p, f);
    const Frame g = read_frame(p);
    std::cout << "round trip (velocities " << velocities << "): n " << g.size() << " x[4] "
              << g.x[4] << " vs " << f.x[4] << ", container_radius " << g.container_radius
              << " (exact equality required)\n";
    expect_same(g, f);
  }
}

TEST_F(FrameIo, Hdf5FrameInsideAResultsFile) {
  const Frame f = sample_frame(true);
  const std::string p = file("results.h5");
  {
    const hid_t file_id = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(file_id, 0);
    const hid_t lcpl = H5Pcreate(H5P_LINK_CREATE);
    H5Pset_create_intermediate_group(lcpl, 1);
    const hid_t g = H5Gcreate2(file_id, "/frames/000012", lcpl, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(g, 0);
    write_frame_h5(g, f);
    write_frame_h5(g, f);  // writing again replaces, as a rerun of a tap would
    H5Gclose(g);
    H5Pclose(lcpl);
    H5Fclose(file_id);
  }
  const Frame g = read_frame(p + ":/frames/000012");
  std::cout << "group read: n " << g.size() << " id[0] " << g.id[0] << " expected 100 (exact)\n";
  expect_same(g, f);
  expect_input_error(p + ":/frames/000013", "no such group");
  expect_input_error(p, "dataset 'x' is missing");  // the root of a results file is no frame
}

TEST_F(FrameIo, TextDumpNamedLikeHdf5IsStillADump) {
  const std::string p = file("pile.h5", kDump);
  const Frame f = read_frame(p);
  std::cout << "dump named .h5: n " << f.size() << " expected 3\n";
  EXPECT_EQ(f.size(), 3u);
}

}  // namespace
}  // namespace tapdem::analysis
