# bench: Google Benchmark kernels on settled piles in the paper's silo (particle-steps per second).
file(GLOB TAPDEM_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(TAPDEM_BENCH_SOURCES)
  add_executable(tapdem_bench ${TAPDEM_BENCH_SOURCES})
  target_link_libraries(tapdem_bench PRIVATE tapdem_host benchmark::benchmark)
  target_compile_options(tapdem_bench PRIVATE ${TAPDEM_KERNEL_FLAGS})
  tapdem_executable(tapdem_bench)
endif()
