# client/: the `rubble` CLI (docs/client.md) and its campaign files (client/campaigns/).
# rubble_campaign: campaign file -> CampaignSpec, a library so that tests/e2e can reach it.
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json REQUIRED)

add_library(rubble_campaign src/campaign.cpp)
target_include_directories(rubble_campaign PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(rubble_campaign PUBLIC rubble::proto rubble::wire rubble::io
  PRIVATE tomlplusplus::tomlplusplus fmt::fmt)
rubble_set_warnings(rubble_campaign)

# `rubble report` reads the runs' /series with the HDF5 C API and draws with report/figures.py
# (found at this source path unless RUBBLE_REPORT_SCRIPT says otherwise, run by --python).
find_package(HDF5 REQUIRED COMPONENTS C)
add_executable(rubble src/main.cpp src/session.cpp src/output.cpp src/submit.cpp src/status.cpp src/runs.cpp
  src/analysis.cpp src/report.cpp)
target_include_directories(rubble PRIVATE ${HDF5_INCLUDE_DIRS})
target_link_libraries(rubble PRIVATE rubble_campaign rubble_transport rubble::proto rubble::engine
  CLI11::CLI11 fmt::fmt ${HDF5_LIBRARIES})
target_compile_definitions(rubble PRIVATE
  RUBBLE_REPORT_SCRIPT_DEFAULT="${CMAKE_CURRENT_SOURCE_DIR}/report/figures.py"
  RUBBLE_REPORT_PYTHON_DEFAULT="/usr/bin/python3")
rubble_set_warnings(rubble)
set_target_properties(rubble PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
