# tools: the tapdem command line; each cmd_*.cpp registers one subcommand.
file(GLOB TAPDEM_CMD_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tapdem/*.cpp)
add_executable(tapdem ${TAPDEM_CMD_SOURCES})
target_link_libraries(tapdem PRIVATE tapdem_host tapdem_analysis CLI11::CLI11)
target_compile_options(tapdem PRIVATE ${TAPDEM_KERNEL_FLAGS} -Wall -Wextra)
tapdem_executable(tapdem)
# MPI reaches only this executable (`tapdem sweep run` under mpirun); without it sweeps run in one process.
if(MPI_C_FOUND)
  target_link_libraries(tapdem PRIVATE MPI::MPI_C)
  target_compile_definitions(tapdem PRIVATE TAPDEM_HAVE_MPI=1)
endif()

# The demo scene is embedded so `tapdem run` without a scene file runs it.
file(READ ${PROJECT_SOURCE_DIR}/scenes/demo.toml TAPDEM_DEMO_SCENE)
configure_file(${CMAKE_CURRENT_SOURCE_DIR}/demo_scene.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/generated/demo_scene.hpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/scenes/demo.toml)
target_include_directories(tapdem PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)

# The paper's scene is embedded so that `tapdem sweep` can say what a measured rate means for it.
file(READ ${PROJECT_SOURCE_DIR}/scenes/paper.toml TAPDEM_PAPER_SCENE)
file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/generated/paper_scene.hpp
     CONTENT "// Generated from scenes/paper.toml at configure time: the paper's data set, for sweep cost summaries.\n#pragma once\nnamespace tapdem {\ninline constexpr const char* kPaperSceneToml = R\"tapdemscene(@TAPDEM_PAPER_SCENE@)tapdemscene\";\n}\n"
     @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/scenes/paper.toml)
