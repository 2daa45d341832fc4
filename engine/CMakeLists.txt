# rubble_engine: the simulation library. Knows nothing of gRPC or SQLite, reads no files, the
# environment or the clock: a scene arrives as a value.
# CGAL (header-only since 5.0) supplies the exact orientation predicate of the breakage split.
find_package(CGAL REQUIRED)

add_library(rubble_engine
  src/error.cpp
  src/rng.cpp
  src/params.cpp
  src/polygon.cpp
  src/overlap.cpp
  src/world.cpp
  src/bed.cpp
  src/breakage.cpp
  src/analysis.cpp
  src/shear_box.cpp
)
add_library(rubble::engine ALIAS rubble_engine)
target_include_directories(rubble_engine PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_compile_features(rubble_engine PUBLIC cxx_std_20)
target_link_libraries(rubble_engine PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX PRIVATE fmt::fmt CGAL::CGAL)
configure_file(src/version.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/version.cpp @ONLY)
target_sources(rubble_engine PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/version.cpp)
if(RUBBLE_NATIVE)
  target_compile_options(rubble_engine PUBLIC -march=native)
endif()
rubble_set_warnings(rubble_engine)

# rubble_io: files. TOML parameter files and presets (toml++), canonical JSON (nlohmann-json),
# HDF5 packings and runs with XDMF beside them (HDF5 C API). Kept apart from rubble_engine so
# the simulation library itself never touches the file system.
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
# The presets are data: engine/presets/presets.toml is compiled in as a string.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/presets/presets.toml)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/presets/presets.toml RUBBLE_PRESETS_TOML)
configure_file(src/presets.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/presets.cpp @ONLY)
add_library(rubble_io
  src/config.cpp
  src/h5io.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/presets.cpp
)
add_library(rubble::io ALIAS rubble_io)
target_include_directories(rubble_io PRIVATE ${HDF5_INCLUDE_DIRS})
target_link_libraries(rubble_io PUBLIC rubble::engine
  PRIVATE ${HDF5_LIBRARIES} tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json fmt::fmt)
rubble_set_warnings(rubble_io)

# The local runner.
add_executable(rubble-sim apps/rubble_sim.cpp)
target_link_libraries(rubble-sim PRIVATE rubble::engine rubble::io CLI11::CLI11 fmt::fmt nlohmann_json::nlohmann_json)
rubble_set_warnings(rubble-sim)
set_target_properties(rubble-sim PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
