# tools: the tapdem command line; each cmd_*.cpp registers one subcommand.
file(GLOB TAPDEM_CMD_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tapdem/*.cpp)
add_executable(tapdem ${TAPDEM_CMD_SOURCES})
target_link_libraries(tapdem PRIVATE tapdem_host tapdem_analysis CLI11::CLI11)
target_compile_options(tapdem PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
tapdem_executable(tapdem)
