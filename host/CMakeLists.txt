# host: engine buffers, stepping and dispatch, materials and time-step rules, the impact driver.
file(GLOB TAPDEM_HOST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(tapdem_host STATIC ${TAPDEM_HOST_SOURCES})
target_include_directories(tapdem_host PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(tapdem_host PUBLIC tapdem_kernels)
target_compile_options(tapdem_host PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
