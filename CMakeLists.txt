# rubble — DEM simulation service for ice-rubble direct shear box experiments.
#
# Layout (see README.md, "Architecture"):
#   cmake/    every dependency (RubbleDependencies.cmake) and the warning flags
#   engine/   core, parameters, analysis, the engine, the shear box, HDF5 files; the local runner
#   proto/    the wire contract rubble.v1, its C++/Python stubs, the wire layer, SHA-256
#   net/      the client side of the network: connection, token files, exit statuses of calls
#   service/  rubble-server: the gRPC services over the SQLite store
#   worker/   rubble-worker
#   client/   rubble, the CLI client, and the campaign files
#   tests/    unit and verification tests (ctest), benchmarks in tests/bench
#   deploy/   setup and run scripts, service units
cmake_minimum_required(VERSION 3.25)
project(rubble VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "DEM of ice rubble in a direct shear box, with particle breakage")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

# Tests and benchmarks are on by default only when rubble is the top-level project.
if(CMAKE_SOURCE_DIR STREQUAL PROJECT_SOURCE_DIR)
  set(RUBBLE_TOP_LEVEL ON)
else()
  set(RUBBLE_TOP_LEVEL OFF)
endif()
option(RUBBLE_BUILD_TESTS "Build the ctest suite" ${RUBBLE_TOP_LEVEL})
option(RUBBLE_BUILD_BENCH "Build rubble-bench" ${RUBBLE_TOP_LEVEL})
option(RUBBLE_NATIVE "Tune for the build machine (-march=native)" OFF)

list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(RubbleWarnings)

include(RubbleDependencies)

# Version and git revision, recorded in every output the engine writes: engine/CMakeLists.txt
# writes them at every build (cmake/RubbleVersion.cmake).

add_subdirectory(engine)
add_subdirectory(proto)
add_subdirectory(net)
add_subdirectory(service)
add_subdirectory(worker)
add_subdirectory(client)

if(RUBBLE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
elseif(RUBBLE_BUILD_BENCH)
  add_subdirectory(tests/bench)
endif()
