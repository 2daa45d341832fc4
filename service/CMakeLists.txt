# rubble-server: the gRPC job-queue service over SQLite (docs/service.md).
# Everything but main(): linked by the server and available to tests.
add_library(rubble_service STATIC
  src/db.cpp
  src/status.cpp
  src/run_states.cpp
  src/store.cpp
  src/submission.cpp
  src/analysis.cpp
  src/auth.cpp
  src/services.cpp
  src/stream_slots.cpp
  src/result_check.cpp
)
target_include_directories(rubble_service PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(rubble_service
  PUBLIC rubble::proto rubble::wire rubble::params rubble::analysis rubble::hdf5 rubble_sha256 rubble::net gRPC::grpc++
  PRIVATE SQLite::SQLite3 spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json)
rubble_set_warnings(rubble_service)

# gRPC's reflection library is not linked: it would register itself and serve reflection to
# anyone; --reflection loads it at run time (dlopen).
add_executable(rubble-server src/main.cpp)
target_link_libraries(rubble-server PRIVATE rubble_service gRPC::grpc++ ${CMAKE_DL_LIBS}
  spdlog::spdlog fmt::fmt CLI11::CLI11)
rubble_set_warnings(rubble-server)
set_target_properties(rubble-server PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})

# rubble-server-bench: lease -> complete round trips against a running server (by hand; not
# built by default: `cmake --build build --target rubble-server-bench`).
add_executable(rubble-server-bench EXCLUDE_FROM_ALL bench/bench_lease.cpp)
target_link_libraries(rubble-server-bench PRIVATE rubble_service rubble::proto gRPC::grpc++ CLI11::CLI11)
rubble_set_warnings(rubble-server-bench)
set_target_properties(rubble-server-bench PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
