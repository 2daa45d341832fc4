find_package(GTest REQUIRED)

# rubble_add_test(name LABELS l1 [l2...] SOURCES s1 [s2...]): one gtest binary, one ctest entry.
function(rubble_add_test name)
  cmake_parse_arguments(T "" "TIMEOUT" "SOURCES;LABELS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE rubble::engine GTest::gtest GTest::gtest_main fmt::fmt)
  rubble_set_warnings(${name})
  add_test(NAME ${name} COMMAND ${name})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 600)
  endif()
  set_tests_properties(${name} PROPERTIES LABELS "${T_LABELS}" TIMEOUT ${T_TIMEOUT})
endfunction()

rubble_add_test(test_geometry    LABELS unit         SOURCES unit/test_geometry.cpp)
rubble_add_test(test_contact_law LABELS unit         SOURCES unit/test_contact_law.cpp)
rubble_add_test(test_verification LABELS verification SOURCES unit/test_verification.cpp)
rubble_add_test(test_world       LABELS unit         SOURCES unit/test_world.cpp)
rubble_add_test(test_breakage    LABELS unit         SOURCES unit/test_breakage.cpp)
rubble_add_test(test_breakage_world LABELS unit     SOURCES unit/test_breakage_world.cpp)
rubble_add_test(test_analysis    LABELS unit         SOURCES unit/test_analysis.cpp)

add_subdirectory(bench)
