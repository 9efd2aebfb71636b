# analysis: reads settled frames and energy traces; independent of the engine (no kernels/ or host/).
file(GLOB TAPDEM_ANALYSIS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(tapdem_analysis STATIC ${TAPDEM_ANALYSIS_SOURCES})
target_include_directories(tapdem_analysis PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(tapdem_analysis PUBLIC tapdem_voro hdf5::hdf5 Eigen3::Eigen OpenMP::OpenMP_CXX)
target_compile_options(tapdem_analysis PRIVATE -Wall -Wextra)
