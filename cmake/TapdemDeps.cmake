# Finds the Debian 12 packages tapdem builds on (tools/install-deps installs them).
find_package(OpenMP REQUIRED COMPONENTS CXX)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(tomlplusplus 3 REQUIRED)
find_package(CLI11 2 REQUIRED CONFIG)
find_package(Threads REQUIRED)
# Optional: MPI for `tapdem sweep run` under mpirun (Debian: libopenmpi-dev); linked into tapdem only.
option(TAPDEM_WITH_MPI "Link MPI into the tapdem executable when found" ON)
if(TAPDEM_WITH_MPI)
  find_package(MPI COMPONENTS C)
endif()

# Voro++ ships neither a CMake config nor a pkg-config file.
find_path(VORO_INCLUDE_DIR voro++/voro++.hh REQUIRED)
find_library(VORO_LIBRARY voro++ REQUIRED)
add_library(tapdem_voro UNKNOWN IMPORTED)
set_target_properties(tapdem_voro PROPERTIES IMPORTED_LOCATION "${VORO_LIBRARY}"
                      INTERFACE_INCLUDE_DIRECTORIES "${VORO_INCLUDE_DIR}")

if(TAPDEM_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()
if(TAPDEM_BUILD_BENCH)
  find_package(benchmark REQUIRED)
endif()
