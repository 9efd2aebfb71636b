# tapdem: data-parallel DEM for tapped granular piles, and the analysis of its settled frames.
cmake_minimum_required(VERSION 3.25)
project(tapdem VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(TAPDEM_OFFLOAD "Build the kernels with OpenMP target offload for NVIDIA GPUs (GCC nvptx)" OFF)
option(TAPDEM_SANITIZE "Build with address and undefined-behaviour sanitizers" OFF)
option(TAPDEM_BUILD_TESTS "Build the GoogleTest suite" ON)
option(TAPDEM_BUILD_BENCH "Build the Google Benchmark suite" ON)
option(TAPDEM_BUILD_FUZZ "Build the libFuzzer scene-loader target (needs clang)" OFF)
set(TAPDEM_REAL "double" CACHE STRING "Floating-point type of the particle state (double or float)")

# One version string for the binary and the files it writes.
add_compile_definitions(TAPDEM_VERSION="${PROJECT_VERSION}")

include(cmake/TapdemDeps.cmake)
include(cmake/TapdemOffload.cmake)

if(TAPDEM_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

add_subdirectory(kernels)
add_subdirectory(host)
add_subdirectory(analysis)
add_subdirectory(tools)
if(TAPDEM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(TAPDEM_BUILD_BENCH)
  add_subdirectory(bench)
endif()
