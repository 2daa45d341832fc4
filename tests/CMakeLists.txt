# rubble_add_test(name LABELS l1 [l2...] SOURCES s1 [s2...]): one gtest binary, one ctest entry.
function(rubble_add_test name)
  cmake_parse_arguments(T "" "TIMEOUT" "SOURCES;LABELS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE rubble::scene rubble::hdf5 rubble::params GTest::gtest GTest::gtest_main fmt::fmt)
  rubble_set_warnings(${name})
  add_test(NAME ${name} COMMAND ${name})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 600)
  endif()
  set_tests_properties(${name} PROPERTIES LABELS "${T_LABELS}" TIMEOUT ${T_TIMEOUT})
endfunction()

rubble_add_test(test_geometry    LABELS unit         SOURCES unit/test_geometry.cpp)
# Polyhedron mode's geometry (issue 15): CGAL's exact intersection is the oracle.
rubble_add_test(test_polyhedron  LABELS unit         SOURCES unit/test_polyhedron.cpp)
target_link_libraries(test_polyhedron PRIVATE CGAL::CGAL)
rubble_add_test(test_polyhedron_world LABELS unit verification SOURCES unit/test_polyhedron_world.cpp)
rubble_add_test(test_contact_law LABELS unit         SOURCES unit/test_contact_law.cpp)
rubble_add_test(test_verification LABELS verification SOURCES unit/test_verification.cpp)
rubble_add_test(test_world       LABELS unit         SOURCES unit/test_world.cpp)
rubble_add_test(test_breakage    LABELS unit         SOURCES unit/test_breakage.cpp)
rubble_add_test(test_breakage_world LABELS unit     SOURCES unit/test_breakage_world.cpp)
rubble_add_test(test_analysis    LABELS unit         SOURCES unit/test_analysis.cpp)
rubble_add_test(test_service_analysis LABELS unit service SOURCES unit/test_service_analysis.cpp)
target_link_libraries(test_service_analysis PRIVATE rubble_service)
# The service's headers are internal to it: these tests reach them explicitly.
target_include_directories(test_service_analysis PRIVATE ${PROJECT_SOURCE_DIR}/service/src)
rubble_add_test(test_run_states  LABELS unit service SOURCES unit/test_run_states.cpp)
target_link_libraries(test_run_states PRIVATE rubble_service)
target_include_directories(test_run_states PRIVATE ${PROJECT_SOURCE_DIR}/service/src)
target_compile_definitions(test_run_states PRIVATE RUBBLE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
rubble_add_test(test_config      LABELS unit         SOURCES unit/test_config.cpp)
rubble_add_test(test_cost_model  LABELS unit         SOURCES unit/test_cost_model.cpp)
target_compile_definitions(test_config PRIVATE RUBBLE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
rubble_add_test(test_h5io        LABELS unit         SOURCES unit/test_h5io.cpp)
rubble_add_test(test_shear_box   LABELS scene        SOURCES unit/test_shear_box.cpp)
rubble_add_test(test_checkpoint  LABELS scene        SOURCES unit/test_checkpoint.cpp)
rubble_add_test(test_shear_box_polyhedron LABELS scene SOURCES unit/test_shear_box_polyhedron.cpp)
rubble_add_test(test_extremes    LABELS extremes     SOURCES unit/test_extremes.cpp)
rubble_add_test(test_wire        LABELS unit         SOURCES unit/test_wire.cpp)
target_link_libraries(test_wire PRIVATE rubble::wire)

# Tests that use the runner and read its files as a user would: Debian's /usr/bin/python3 (h5py,
# vtk); `python3` on PATH may be another interpreter without them.
set(RUBBLE_PYTHON /usr/bin/python3)
add_test(NAME test_run_file_python
         COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/python/test_run_file.py
                 --sim $<TARGET_FILE:rubble-sim>)
add_test(NAME test_cli_errors_python
         COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/python/test_cli_errors.py
                 --sim $<TARGET_FILE:rubble-sim>)
# The trade-study command on a study small enough for CI (the real one is a benchmark).
add_test(NAME test_trade_study_python
         COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/python/test_trade_study.py
                 --sim $<TARGET_FILE:rubble-sim>)
# Checkpoints of the runner: signals, kill -9, resume, refusals (docs/client.md, "Checkpoints").
add_test(NAME test_checkpoint_cli_python
         COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/python/test_checkpoint_cli.py
                 --sim $<TARGET_FILE:rubble-sim>)
# Polyhedron mode through the runner: the cost note, the run file with h5py and VTK, refusals.
add_test(NAME test_polyhedron_cli_python
         COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/python/test_polyhedron_cli.py
                 --sim $<TARGET_FILE:rubble-sim>)
set_tests_properties(test_run_file_python test_cli_errors_python test_trade_study_python test_checkpoint_cli_python
                     test_polyhedron_cli_python PROPERTIES
                     LABELS "runner" TIMEOUT 600)

add_subdirectory(service)
add_subdirectory(e2e)
add_subdirectory(slurm)
add_subdirectory(bench)
