# client/: the `rubble` CLI (docs/client.md) and its campaign files (client/campaigns/).
# rubble_campaign: campaign file -> CampaignSpec, a library so that tests/e2e can reach it.
add_library(rubble_campaign src/campaign.cpp)
target_include_directories(rubble_campaign PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(rubble_campaign PUBLIC rubble::proto rubble::wire rubble::params
  PRIVATE tomlplusplus::tomlplusplus fmt::fmt)
rubble_set_warnings(rubble_campaign)

# `rubble report` reads the runs' /series with rubble_hdf5 (read_run_series) and draws with
# report/figures.py (found at this source path unless RUBBLE_REPORT_SCRIPT says otherwise, run by --python).
add_executable(rubble src/main.cpp src/session.cpp src/output.cpp src/submit.cpp src/status.cpp src/runs.cpp
  src/analysis.cpp src/report.cpp src/dashboard.cpp src/estimate.cpp)
# `rubble dashboard`: cpp-httplib (Debian's libcpp-httplib-dev, found with pkg-config) serves the
# pages of client/dashboard (the charting library from its node_modules, installed by npm in
# deploy/setup.sh).
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
target_link_libraries(rubble PRIVATE rubble_campaign rubble::net rubble::hdf5 rubble::proto CLI11::CLI11 fmt::fmt
  PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
target_compile_definitions(rubble PRIVATE
  RUBBLE_DASHBOARD_ASSETS_DEFAULT="${CMAKE_CURRENT_SOURCE_DIR}/dashboard"
  RUBBLE_REPORT_SCRIPT_DEFAULT="${CMAKE_CURRENT_SOURCE_DIR}/report/figures.py"
  RUBBLE_REPORT_PYTHON_DEFAULT="/usr/bin/python3")
rubble_set_warnings(rubble)
set_target_properties(rubble PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
