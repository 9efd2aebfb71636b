# kernels: pure loops over SoA views (no I/O, no allocation), host threads or OpenMP target offload.
add_library(tapdem_kernels STATIC neighbor.cpp forces.cpp forces_dispatch.cpp integrate.cpp reduce.cpp)
target_include_directories(tapdem_kernels PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(tapdem_kernels PUBLIC ${TAPDEM_OFFLOAD_DEFINE} TAPDEM_REAL_TYPE=${TAPDEM_REAL} TAPDEM_ACCUM_TYPE=${TAPDEM_ACCUM_RESOLVED})
target_link_libraries(tapdem_kernels PUBLIC OpenMP::OpenMP_CXX)
# No fused multiply-add anywhere in the force loop, so every instruction-set instance agrees bitwise.
set_source_files_properties(forces.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
target_compile_options(tapdem_kernels PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
target_link_options(tapdem_kernels INTERFACE ${TAPDEM_KERNEL_LINK})

# The same force loop vectorised for AVX-512 (x86-64-v4), chosen at run time where the CPU has it.
# Gathers are enabled explicitly: GCC's generic tuning emulates them with scalar loads, which made
# the loop no faster than the scalar one here (docs/performance.md).
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag("-march=x86-64-v4 -mtune-ctrl=use_gather" TAPDEM_CXX_HAS_V4)
if(NOT TAPDEM_OFFLOAD AND TAPDEM_CXX_HAS_V4 AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  add_library(tapdem_forces_avx512 OBJECT forces.cpp)
  target_link_libraries(tapdem_forces_avx512 PRIVATE OpenMP::OpenMP_CXX)
  target_include_directories(tapdem_forces_avx512 PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(tapdem_forces_avx512 PRIVATE ${TAPDEM_OFFLOAD_DEFINE}
    TAPDEM_REAL_TYPE=${TAPDEM_REAL} TAPDEM_ACCUM_TYPE=${TAPDEM_ACCUM_RESOLVED}
    TAPDEM_FORCE_NS=force_avx512 TAPDEM_FORCE_VECTOR=1)
  target_compile_options(tapdem_forces_avx512 PRIVATE ${TAPDEM_KERNEL_FLAGS} -march=x86-64-v4
    -mtune-ctrl=use_gather -Wall -Wextra)
  target_sources(tapdem_kernels PRIVATE $<TARGET_OBJECTS:tapdem_forces_avx512>)
  target_compile_definitions(tapdem_kernels PRIVATE TAPDEM_HAVE_FORCE_AVX512=1)
endif()
