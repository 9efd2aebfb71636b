# kernels: pure loops over SoA views (no I/O, no allocation), host threads or OpenMP target offload.
add_library(tapdem_kernels STATIC neighbor.cpp forces.cpp integrate.cpp reduce.cpp)
target_include_directories(tapdem_kernels PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(tapdem_kernels PUBLIC ${TAPDEM_OFFLOAD_DEFINE} TAPDEM_REAL_TYPE=${TAPDEM_REAL} TAPDEM_ACCUM_TYPE=${TAPDEM_ACCUM_RESOLVED})
target_link_libraries(tapdem_kernels PUBLIC OpenMP::OpenMP_CXX)
target_compile_options(tapdem_kernels PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
target_link_options(tapdem_kernels INTERFACE ${TAPDEM_KERNEL_LINK})
