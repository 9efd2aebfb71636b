# tools: the tapdem command line; each cmd_*.cpp registers one subcommand.
file(GLOB TAPDEM_CMD_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tapdem/*.cpp)
add_executable(tapdem ${TAPDEM_CMD_SOURCES})
target_link_libraries(tapdem PRIVATE tapdem_host tapdem_analysis CLI11::CLI11)
target_compile_options(tapdem PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
tapdem_executable(tapdem)

# The demo scene is embedded so `tapdem run` without a scene file runs it.
file(READ ${PROJECT_SOURCE_DIR}/scenes/demo.toml TAPDEM_DEMO_SCENE)
configure_file(${CMAKE_CURRENT_SOURCE_DIR}/demo_scene.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/generated/demo_scene.hpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/scenes/demo.toml)
target_include_directories(tapdem PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
