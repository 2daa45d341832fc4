# The engine side of rubble, cut along its seams (each library links only what it uses; the
# graph is in docs/engine.md, "Libraries"):
#
#   rubble_core      error (code, message, field/value/unit/line), version, exit statuses
#   rubble_params    parameters and their validation, run files and presets (toml++), canonical
#                    JSON (nlohmann-json): what a run is asked to do, without the engine
#   rubble_analysis  window statistics and the Mohr-Coulomb and effect fits (Eigen only)
#   rubble_engine    geometry, contact, World, breakage (Eigen, OpenMP, CGAL)
#   rubble_scene     the direct shear box: packing and the shear test
#   rubble_hdf5      the one reader and writer of packing and run files (HDF5 C API)
#
# None of them knows gRPC or SQLite; only rubble_params and rubble_hdf5 touch files.

add_library(rubble_core src/error.cpp src/read_file.cpp ${CMAKE_CURRENT_BINARY_DIR}/version.cpp)
add_library(rubble::core ALIAS rubble_core)
# The revision the binaries are built from, checked at every build (a commit or an edit since
# configuring changes it; an unchanged one recompiles nothing), and once now for a first build.
set(RUBBLE_VERSION_ARGS -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
    -DINPUT=${CMAKE_CURRENT_SOURCE_DIR}/src/version.cpp.in
    -DOUTPUT=${CMAKE_CURRENT_BINARY_DIR}/version.cpp -DPROJECT_VERSION=${PROJECT_VERSION}
    -P ${PROJECT_SOURCE_DIR}/cmake/RubbleVersion.cmake)
execute_process(COMMAND ${CMAKE_COMMAND} ${RUBBLE_VERSION_ARGS})
add_custom_target(rubble_version
  COMMAND ${CMAKE_COMMAND} ${RUBBLE_VERSION_ARGS}
  BYPRODUCTS ${CMAKE_CURRENT_BINARY_DIR}/version.cpp
  COMMENT "rubble: the git revision of this build" VERBATIM)
add_dependencies(rubble_core rubble_version)
target_include_directories(rubble_core PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_compile_features(rubble_core PUBLIC cxx_std_20)
target_link_libraries(rubble_core PRIVATE fmt::fmt)
if(RUBBLE_NATIVE)
  target_compile_options(rubble_core PUBLIC -march=native)
endif()
rubble_set_warnings(rubble_core)

# The presets are data: engine/presets/presets.toml is compiled in as a string.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/presets/presets.toml)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/presets/presets.toml RUBBLE_PRESETS_TOML)
configure_file(src/presets.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/presets.cpp @ONLY)
# So is the cost calibration measured on the development machine (rubble/cost_model.hpp): the
# estimate of a build that has not run `rubble-sim calibrate` yet.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/presets/cost-calibration.json)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/presets/cost-calibration.json RUBBLE_COST_CALIBRATION_JSON)
configure_file(src/cost_calibration.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/cost_calibration.cpp @ONLY)
add_library(rubble_params src/params.cpp src/scene_params.cpp src/config.cpp src/cost_model.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/presets.cpp ${CMAKE_CURRENT_BINARY_DIR}/cost_calibration.cpp)
add_library(rubble::params ALIAS rubble_params)
target_link_libraries(rubble_params PUBLIC rubble::core Eigen3::Eigen
  PRIVATE tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json fmt::fmt)
rubble_set_warnings(rubble_params)

add_library(rubble_analysis src/analysis.cpp)
add_library(rubble::analysis ALIAS rubble_analysis)
target_link_libraries(rubble_analysis PUBLIC rubble::core Eigen3::Eigen PRIVATE fmt::fmt)
rubble_set_warnings(rubble_analysis)

# CGAL (header-only since 5.0) supplies the exact orientation predicate of the breakage split.
add_library(rubble_engine
  src/rng.cpp
  src/polygon.cpp
  src/polyhedron.cpp
  src/polyhedron_mode.cpp
  src/overlap.cpp
  src/world.cpp
  src/world_breakage.cpp
  src/world_state.cpp
  src/bed.cpp
  src/breakage.cpp
)
add_library(rubble::engine ALIAS rubble_engine)
target_include_directories(rubble_engine PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(rubble_engine PUBLIC rubble::params Eigen3::Eigen OpenMP::OpenMP_CXX PRIVATE fmt::fmt CGAL::CGAL)
rubble_set_warnings(rubble_engine)

add_library(rubble_scene src/shear_box.cpp src/shear_test.cpp)
target_include_directories(rubble_scene PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
add_library(rubble::scene ALIAS rubble_scene)
target_link_libraries(rubble_scene PUBLIC rubble::engine rubble::analysis PRIVATE fmt::fmt)
rubble_set_warnings(rubble_scene)

add_library(rubble_hdf5 src/h5io.cpp src/checkpointer.cpp)
add_library(rubble::hdf5 ALIAS rubble_hdf5)
target_link_libraries(rubble_hdf5 PUBLIC rubble::params PRIVATE rubble_sha256 rubble_hdf5_c nlohmann_json::nlohmann_json fmt::fmt)
rubble_set_warnings(rubble_hdf5)

# The local runner.
add_executable(rubble-sim apps/rubble_sim.cpp)
target_link_libraries(rubble-sim PRIVATE rubble::scene rubble::hdf5 CLI11::CLI11 fmt::fmt nlohmann_json::nlohmann_json)
rubble_set_warnings(rubble-sim)
set_target_properties(rubble-sim PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
