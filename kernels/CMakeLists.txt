# kernels: pure loops over SoA views (no I/O, no allocation), host threads or OpenMP target offload.
add_library(tapdem_kernels STATIC neighbor.cpp forces.cpp forces_dispatch.cpp integrate.cpp reduce.cpp balance.cpp)
target_include_directories(tapdem_kernels PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(tapdem_kernels PUBLIC ${TAPDEM_OFFLOAD_DEFINE} TAPDEM_REAL_TYPE=${TAPDEM_REAL} TAPDEM_ACCUM_TYPE=${TAPDEM_ACCUM_RESOLVED})
target_link_libraries(tapdem_kernels PUBLIC OpenMP::OpenMP_CXX)
# No fused multiply-add anywhere in the kernels, so every instruction-set instance agrees bitwise,
# the fused and the separate first half kick agree under any -march, and the device's arithmetic
# can be made the host's (GCC contracts a * b + c into fma.rn on the device by default; ptxas may
# still fuse, unless the JIT runs at -O0: docs/gpu.md, "Exact agreement").
set_source_files_properties(neighbor.cpp forces.cpp forces_dispatch.cpp integrate.cpp reduce.cpp
                            PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
target_compile_options(tapdem_kernels PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
target_link_options(tapdem_kernels INTERFACE ${TAPDEM_KERNEL_LINK})

# forces.cpp twice more as the vector instance `force_<isa>` (TAPDEM_FORCE_VECTOR), built with the
# given instruction-set flags and picked at run time where the CPU has them (forces_dispatch.cpp):
# one object for the frictional laws, one for the frictionless law. GCC 12 sinks the frictionless
# law's stage loads under the in-contact test and leaves its loop scalar unless -fno-tree-sink is
# given, and that flag makes the frictional loops 3-5 % slower (docs/performance.md), so only the
# frictionless object has it.
function(tapdem_force_object name ns modes)
  add_library(tapdem_forces_${name} OBJECT forces.cpp)
  target_link_libraries(tapdem_forces_${name} PRIVATE OpenMP::OpenMP_CXX)
  target_include_directories(tapdem_forces_${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(tapdem_forces_${name} PRIVATE ${TAPDEM_OFFLOAD_DEFINE}
    TAPDEM_REAL_TYPE=${TAPDEM_REAL} TAPDEM_ACCUM_TYPE=${TAPDEM_ACCUM_RESOLVED}
    TAPDEM_FORCE_NS=${ns} TAPDEM_FORCE_VECTOR=1 TAPDEM_FORCE_MODES=${modes})
  target_compile_options(tapdem_forces_${name} PRIVATE ${TAPDEM_KERNEL_FLAGS} ${ARGN} -Wall -Wextra)
  target_sources(tapdem_kernels PRIVATE $<TARGET_OBJECTS:tapdem_forces_${name}>)
endfunction()
# The vector instances are unrolled as well: 1.07-1.12 x on one thread (AVX-512 and AVX2 alike,
# bitwise the same), where the same flag made the scalar `base` loop 5 % slower (docs/performance.md).
function(tapdem_force_instance isa define)
  tapdem_force_object(${isa} force_${isa} 1 ${ARGN} -funroll-loops)
  tapdem_force_object(${isa}_frictionless force_${isa} 2 ${ARGN} -funroll-loops -fno-tree-sink)
  target_compile_definitions(tapdem_kernels PRIVATE ${define}=1)
endfunction()

include(CheckCXXCompilerFlag)
set(TAPDEM_X86_HOST OFF)
if(NOT TAPDEM_OFFLOAD AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(TAPDEM_X86_HOST ON)
endif()

# AVX-512 (x86-64-v4). Gathers are enabled explicitly: GCC's generic tuning emulates them with
# scalar loads, which made the loop no faster than the scalar one here (docs/performance.md).
check_cxx_compiler_flag("-march=x86-64-v4 -mtune-ctrl=use_gather" TAPDEM_CXX_HAS_V4)
if(TAPDEM_X86_HOST AND TAPDEM_CXX_HAS_V4)
  tapdem_force_instance(avx512 TAPDEM_HAVE_FORCE_AVX512 -march=x86-64-v4 -mtune-ctrl=use_gather)
endif()

# AVX2 (x86-64-v3: 4 doubles or 8 floats a vector), for the x86-64 CPUs without AVX-512. Its pairs
# are staged and read contiguously, so it needs no gathers (AVX2's made the gathering loop slower
# than the scalar one, docs/performance.md); FMA is off with the rest. Without AVX-512's masks
# GCC 12 if-converts the law's selects only when it may compute both sides of a division or
# square root (-fno-trapping-math: no FP traps, the IEEE results are unchanged).
check_cxx_compiler_flag("-march=x86-64-v3" TAPDEM_CXX_HAS_V3)
if(TAPDEM_X86_HOST AND TAPDEM_CXX_HAS_V3)
  tapdem_force_instance(avx2 TAPDEM_HAVE_FORCE_AVX2 -march=x86-64-v3 -fno-trapping-math)
endif()
