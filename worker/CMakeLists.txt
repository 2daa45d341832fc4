# worker/: the rubble-worker process (the network side is rubble_net, net/; SHA-256 rubble_sha256).

add_executable(rubble-worker src/main.cpp src/worker.cpp src/lease_keeper.cpp src/engine_job.cpp)
target_link_libraries(rubble-worker PRIVATE rubble::net rubble_sha256 rubble::scene rubble::hdf5 rubble::params rubble::proto
  CLI11::CLI11 fmt::fmt spdlog::spdlog)
rubble_set_warnings(rubble-worker)
set_target_properties(rubble-worker PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
