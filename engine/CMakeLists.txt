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

# The local runner.
add_executable(rubble-sim apps/rubble_sim.cpp)
target_link_libraries(rubble-sim PRIVATE rubble::engine CLI11::CLI11 fmt::fmt)
rubble_set_warnings(rubble-sim)
set_target_properties(rubble-sim PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
