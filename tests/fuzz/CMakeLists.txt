# fuzz: the libFuzzer scene-loader target (tools/run-fuzz builds and runs it). Only the scene,
# protocol and material sources are compiled in, with toml++ header-only so its parser is
# instrumented too; the OpenMP kernels stay out.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "TAPDEM_BUILD_FUZZ needs clang (libFuzzer); configure with CMAKE_CXX_COMPILER=clang++-14")
endif()
add_executable(fuzz_scene fuzz_scene.cpp
  ${PROJECT_SOURCE_DIR}/host/scene.cpp
  ${PROJECT_SOURCE_DIR}/host/protocol.cpp
  ${PROJECT_SOURCE_DIR}/host/material.cpp)
target_include_directories(fuzz_scene PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_definitions(fuzz_scene PRIVATE TAPDEM_REAL_TYPE=${TAPDEM_REAL} TAPDEM_OFFLOAD=0)
set(TAPDEM_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
    -fno-omit-frame-pointer -g)
target_compile_options(fuzz_scene PRIVATE ${TAPDEM_FUZZ_FLAGS} -Wno-unknown-pragmas)
target_link_options(fuzz_scene PRIVATE ${TAPDEM_FUZZ_FLAGS})
