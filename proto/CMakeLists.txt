# rubble_proto: the wire contract (proto/rubble/v1/rubble.proto) compiled once, C++ messages and
# gRPC stubs, linked by the server, the worker and the client.
set(RUBBLE_PROTO_SRC ${CMAKE_CURRENT_SOURCE_DIR}/rubble/v1/rubble.proto)
set(RUBBLE_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${RUBBLE_PROTO_OUT})
set(RUBBLE_PROTO_GENERATED
  ${RUBBLE_PROTO_OUT}/rubble/v1/rubble.pb.cc ${RUBBLE_PROTO_OUT}/rubble/v1/rubble.pb.h
  ${RUBBLE_PROTO_OUT}/rubble/v1/rubble.grpc.pb.cc ${RUBBLE_PROTO_OUT}/rubble/v1/rubble.grpc.pb.h)
add_custom_command(
  OUTPUT ${RUBBLE_PROTO_GENERATED}
  COMMAND protobuf::protoc
  ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --cpp_out=${RUBBLE_PROTO_OUT} --grpc_out=${RUBBLE_PROTO_OUT}
       --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin> ${RUBBLE_PROTO_SRC}
  DEPENDS ${RUBBLE_PROTO_SRC}
  COMMENT "protoc rubble/v1/rubble.proto")

add_library(rubble_proto ${RUBBLE_PROTO_GENERATED})
add_library(rubble::proto ALIAS rubble_proto)
target_include_directories(rubble_proto PUBLIC ${RUBBLE_PROTO_OUT})
target_link_libraries(rubble_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
# Generated code: no project warnings.

# rubble_wire: ShearParameters <-> engine parameters (through the run file's TOML and the
# engine's parser, so files and the wire share one set of rules).
add_library(rubble_wire src/wire.cpp)
add_library(rubble::wire ALIAS rubble_wire)
target_include_directories(rubble_wire PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(rubble_wire PUBLIC rubble::proto rubble::params PRIVATE tomlplusplus::tomlplusplus fmt::fmt)
rubble_set_warnings(rubble_wire)

# rubble_sha256: SHA-256 of artifacts and run identities, OpenSSL's (libcrypto, EVP) behind one
# small wrapper; the server, the worker and the client link the same target so that they agree.
add_library(rubble_sha256 src/sha256.cpp)
target_include_directories(rubble_sha256 PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(rubble_sha256 PUBLIC rubble::core PRIVATE OpenSSL::Crypto fmt::fmt)
rubble_set_warnings(rubble_sha256)


# Python stubs of the same contract (Debian's protoc with the gRPC Python plugin), for the
# second, independent client and the service tests: build/proto/python/rubble/v1/*_pb2*.py.
set(RUBBLE_PY_OUT ${CMAKE_CURRENT_BINARY_DIR}/python)
file(MAKE_DIRECTORY ${RUBBLE_PY_OUT})
add_custom_command(
  OUTPUT ${RUBBLE_PY_OUT}/rubble/v1/rubble_pb2.py ${RUBBLE_PY_OUT}/rubble/v1/rubble_pb2_grpc.py
  COMMAND protobuf::protoc
  ARGS --proto_path=${CMAKE_CURRENT_SOURCE_DIR} --python_out=${RUBBLE_PY_OUT} --grpc_out=${RUBBLE_PY_OUT}
       --plugin=protoc-gen-grpc=/usr/bin/grpc_python_plugin ${RUBBLE_PROTO_SRC}
  DEPENDS ${RUBBLE_PROTO_SRC}
  COMMENT "protoc rubble/v1/rubble.proto (Python)")
add_custom_target(rubble_proto_python ALL
  DEPENDS ${RUBBLE_PY_OUT}/rubble/v1/rubble_pb2.py ${RUBBLE_PY_OUT}/rubble/v1/rubble_pb2_grpc.py)
