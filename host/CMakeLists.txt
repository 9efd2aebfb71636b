# host: engine buffers, stepping and dispatch, materials and time-step rules, scenes, protocols,
# results and checkpoints, the impact driver and the tap runner.
file(GLOB TAPDEM_HOST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(tapdem_host STATIC ${TAPDEM_HOST_SOURCES})
target_include_directories(tapdem_host PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(tapdem_host PUBLIC tapdem_kernels tapdem_analysis hdf5::hdf5
                      tomlplusplus::tomlplusplus Eigen3::Eigen)
target_compile_options(tapdem_host PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
