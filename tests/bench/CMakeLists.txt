# rubble-bench: throughput benchmarks (not tests). Run with no arguments for every case.
add_executable(rubble-bench bench_main.cpp)
target_link_libraries(rubble-bench PRIVATE rubble::engine rubble::hdf5 CLI11::CLI11 fmt::fmt)
rubble_set_warnings(rubble-bench)
set_target_properties(rubble-bench PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
