# Every package rubble builds against, found once, here (all of them Debian packages that
# deploy/setup.sh installs; docs/engine.md says which part uses which and why).
#
#   package          Debian                         used by
#   Eigen3 3.4       libeigen3-dev                  everything numeric (header-only)
#   OpenMP           gcc's libgomp                  rubble_engine (threads of one step)
#   CGAL 5.5         libcgal-dev                    rubble_engine (exact predicates of the split)
#   fmt              libfmt-dev                     messages everywhere
#   tomlplusplus     libtomlplusplus-dev            rubble_params (run files, presets), rubble_wire, rubble_campaign
#   nlohmann_json    nlohmann-json3-dev             rubble_params (canonical JSON), rubble_hdf5, rubble_service
#   HDF5 (C)         libhdf5-dev                    rubble_hdf5 (the one reader and writer of run files)
#   CLI11            libcli11-dev                   the command lines of the four programs
#   Protobuf 3.21    libprotobuf-dev, protoc        rubble_proto
#   gRPC 1.51        libgrpc++-dev, grpc plugins    rubble_proto, rubble_net, rubble-server
#   OpenSSL Crypto   libssl-dev                     rubble_sha256 (EVP SHA-256)
#   SQLite3 3.40     libsqlite3-dev                 rubble_service (the queue)
#   spdlog           libspdlog-dev                  rubble-server, rubble-worker (logs)
#   GTest            libgtest-dev                   the ctest suite (RUBBLE_BUILD_TESTS)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED COMPONENTS CXX)
find_package(CGAL REQUIRED)
find_package(fmt REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(CLI11 CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
find_package(SQLite3 REQUIRED)
find_package(spdlog REQUIRED)
if(RUBBLE_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()

# HDF5's C API as one imported target, so that a library can link it like the others.
if(NOT TARGET rubble_hdf5_c)
  add_library(rubble_hdf5_c INTERFACE)
  target_include_directories(rubble_hdf5_c SYSTEM INTERFACE ${HDF5_INCLUDE_DIRS})
  target_link_libraries(rubble_hdf5_c INTERFACE ${HDF5_LIBRARIES})
endif()
