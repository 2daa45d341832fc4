# rubble_net: the client side of the network, shared by `rubble` and `rubble-worker` (and the
# token-file rules by `rubble-server`): the channel (plain or TLS) and the bearer token, the one
# reader of token files, readable names and exit statuses of gRPC codes, verified artifact
# downloads, and printable() for text that comes from the server. Its headers are
# rubble/net/*.hpp; nothing of the engine.
add_library(rubble_net src/connection.cpp src/printable.cpp src/token_file.cpp)
add_library(rubble::net ALIAS rubble_net)
target_include_directories(rubble_net PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(rubble_net PUBLIC rubble::proto rubble::core PRIVATE rubble_sha256 fmt::fmt)
rubble_set_warnings(rubble_net)
