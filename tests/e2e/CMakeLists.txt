# End-to-end: campaign expansion and artifact checksums (unit), and a real rubble-server with real rubble-worker
# processes driven through the `rubble` client (service).
rubble_add_test(test_campaign LABELS unit SOURCES test_campaign.cpp)
target_link_libraries(test_campaign PRIVATE rubble_campaign nlohmann_json::nlohmann_json)
target_compile_definitions(test_campaign PRIVATE RUBBLE_CAMPAIGNS_DIR="${PROJECT_SOURCE_DIR}/client/campaigns")
rubble_add_test(test_sha256 LABELS unit SOURCES test_sha256.cpp)
target_link_libraries(test_sha256 PRIVATE rubble_sha256)

# The whole system on loopback: needs the server, the worker and the client.
if(TARGET rubble-server AND TARGET rubble-worker AND TARGET rubble)
  add_test(NAME test_end_to_end
           COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_end_to_end.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --client $<TARGET_FILE:rubble> --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(test_end_to_end PROPERTIES LABELS "service" TIMEOUT 900 RUN_SERIAL TRUE)

  # `rubble report` from a small finished campaign: figures that are valid images, CSVs equal to
  # the analysis RPC's numbers (about 1.5 min on 2 cores).
  add_test(NAME test_report
           COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_report.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --client $<TARGET_FILE:rubble> --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(test_report PROPERTIES LABELS "service" TIMEOUT 600 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)

  # The cost of a campaign (issue 17): rubble submit --dry-run --estimate on the reference
  # campaign, the cost model's line of rubble status, rubble-worker --threads auto.
  add_test(NAME test_estimate
           COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_estimate.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --client $<TARGET_FILE:rubble> --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(test_estimate PROPERTIES LABELS "service" TIMEOUT 300 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)

  # The Python package (client/python/rubble) against the CLI's answers on one campaign, bad
  # input, a lost server.
  add_test(NAME test_python_client
           COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_python_client.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --client $<TARGET_FILE:rubble> --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(test_python_client PROPERTIES LABELS "service" TIMEOUT 600 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)

  # `rubble dashboard` in Debian's headless Chromium against a real server and worker: the DOM
  # against the server's numbers; screenshots in build/screenshots/.
  add_test(NAME test_dashboard
           COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_dashboard.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --client $<TARGET_FILE:rubble> --chromium /usr/bin/chromium
                   --screenshots ${PROJECT_BINARY_DIR}/screenshots)
  set_tests_properties(test_dashboard PROPERTIES LABELS "service" TIMEOUT 600 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)
endif()

# The worker against a scripted WorkerService (failure paths a real server rarely takes).
add_test(NAME test_worker_protocol
         COMMAND ${RUBBLE_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_worker_protocol.py
                 --worker $<TARGET_FILE:rubble-worker> --stubs ${PROJECT_BINARY_DIR}/proto/python)
set_tests_properties(test_worker_protocol PROPERTIES LABELS "service" TIMEOUT 300 RUN_SERIAL TRUE)
