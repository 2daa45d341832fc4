# Service tests: real rubble-server processes on 127.0.0.1 (port 0, own temp data directory),
# Python clients and fake workers from the generated stubs (no mocks of the server). Debian's
# /usr/bin/python3 has grpcio and protobuf; `python3` on PATH may not.
set(RUBBLE_SERVICE_TESTS
  test_submit
  test_auth
  test_queue
  test_race
  test_crash
  test_analysis
  test_trust_server
)
foreach(t IN LISTS RUBBLE_SERVICE_TESTS)
  add_test(NAME service_${t}
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/${t}.py
                   --server $<TARGET_FILE:rubble-server> --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(service_${t} PROPERTIES LABELS "service" TIMEOUT 120 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)
endforeach()

# Issue 12 («8»): the client and worker findings, with the real `rubble` and `rubble-worker`.
if(TARGET rubble AND TARGET rubble-worker)
  add_test(NAME service_test_trust_client
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_trust_client.py
                   --server $<TARGET_FILE:rubble-server> --client $<TARGET_FILE:rubble>
                   --worker $<TARGET_FILE:rubble-worker> --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(service_test_trust_client PROPERTIES LABELS "service" TIMEOUT 180 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)
  # Issue 14 («10»): checkpoints through the service, with real workers (kill -9, SIGTERM,
  # stale and damaged uploads, the server killed mid-upload).
  add_test(NAME service_test_checkpoints
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_checkpoints.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(service_test_checkpoints PROPERTIES LABELS "service" TIMEOUT 300 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)
  # Issue 15 («11»): polyhedron mode through the service, with a real worker.
  add_test(NAME service_test_polyhedron_campaign
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_polyhedron_campaign.py
                   --server $<TARGET_FILE:rubble-server> --worker $<TARGET_FILE:rubble-worker>
                   --stubs ${PROJECT_BINARY_DIR}/proto/python)
  set_tests_properties(service_test_polyhedron_campaign PROPERTIES LABELS "service" TIMEOUT 300 RUN_SERIAL TRUE
                       ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)
endif()
