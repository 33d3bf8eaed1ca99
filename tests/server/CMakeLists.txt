# Server tests: domain parts alone, then everything through a real in-process gRPC server on a
# free loopback port, persistence across restarts and a SIGKILL, and a Python client.
find_package(gRPC REQUIRED)
find_package(SQLite3 REQUIRED)
# Debian's python3-grpcio and python3-protobuf install into the system interpreter, which a
# python3 earlier on PATH (pyenv, venv) would not see.
find_program(IAMRI_SYSTEM_PYTHON python3 PATHS /usr/bin NO_DEFAULT_PATH REQUIRED)

# The health protocol's C++ stubs come with iamri::proto (proto/grpc/health/v1). The reflection
# messages come with libgrpc++_reflection and are used through the descriptor pool.
add_library(iamri_server_test_support test_util.cc)
target_link_libraries(iamri_server_test_support PUBLIC iamri_server GTest::gtest
                      opencv_imgcodecs opencv_imgproc)
target_compile_definitions(iamri_server_test_support PUBLIC IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")

# Every server suite and what they run, for the sanitizer presets.
add_custom_target(iamri_server_tests)
function(iamri_server_test name)
  add_executable(${name} ${ARGN})
  add_dependencies(iamri_server_tests ${name})
  target_link_libraries(${name} PRIVATE iamri_server_test_support GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120 LABELS server)
endfunction()

iamri_server_test(server_domain_test server_domain_test.cc)
iamri_server_test(server_auth_tokens_test auth_tokens_test.cc)
iamri_server_test(server_stream_session_test stream_session_test.cc)
iamri_server_test(server_settings_test server_settings_test.cc)
target_link_libraries(server_domain_test PRIVATE SQLite::SQLite3)
# The store conformance suite runs as one process: one throwaway PostgreSQL cluster for all.
add_executable(server_template_store_test template_store_test.cc)
target_link_libraries(server_template_store_test PRIVATE iamri_server_test_support GTest::gtest_main
                      SQLite::SQLite3 iamri_client_test_support)
add_test(NAME server_template_store_test COMMAND server_template_store_test)
set_tests_properties(server_template_store_test PROPERTIES TIMEOUT 300 LABELS server)
add_dependencies(iamri_server_tests server_template_store_test)
iamri_server_test(server_api_test server_api_test.cc)
iamri_server_test(server_observability_test server_observability_test.cc)
find_package(nlohmann_json 3 REQUIRED)
target_link_libraries(server_observability_test PRIVATE nlohmann_json::nlohmann_json)
iamri_server_test(server_persistence_test server_persistence_test.cc)
target_link_libraries(server_persistence_test PRIVATE SQLite::SQLite3)
target_compile_definitions(server_persistence_test PRIVATE
                           IAMRI_SERVER_BINARY="$<TARGET_FILE:iamri-server>")
add_dependencies(server_persistence_test iamri-server)

# Python client: stubs generated from our protos with grpc_python_plugin.
set(python_out "${CMAKE_CURRENT_BINARY_DIR}/python")
set(python_stubs)
foreach(proto ${IAMRI_PROTO_FILES_ABS})
  file(RELATIVE_PATH rel "${IAMRI_PROTO_DIR}" "${proto}")
  string(REGEX REPLACE "\\.proto$" "" stem "${rel}")
  list(APPEND python_stubs "${python_out}/${stem}_pb2.py" "${python_out}/${stem}_pb2_grpc.py")
endforeach()
add_custom_command(
  OUTPUT ${python_stubs}
  COMMAND ${CMAKE_COMMAND} -E make_directory "${python_out}"
  COMMAND protobuf::protoc --proto_path=${IAMRI_PROTO_DIR} --python_out=${python_out}
    --grpc_python_out=${python_out}
    --plugin=protoc-gen-grpc_python=$<TARGET_FILE:gRPC::grpc_python_plugin>
    ${IAMRI_PROTO_FILES_ABS}
  DEPENDS ${IAMRI_PROTO_FILES_ABS}
  COMMENT "protoc iamri.v1 Python stubs"
  VERBATIM)
add_custom_target(iamri_python_stubs ALL DEPENDS ${python_stubs} iamri-server)
add_dependencies(iamri_server_tests iamri_python_stubs)
add_test(NAME server_python_client
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/python_client_test.py"
    --server $<TARGET_FILE:iamri-server> --stubs "${python_out}" --data "${IAMRI_DATA_DIR}")
set_tests_properties(server_python_client PROPERTIES TIMEOUT 120 LABELS server)

# Malformed request bytes sent raw to every RPC of a real iamri-server process.
add_test(NAME server_malformed_requests
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/malformed_requests_test.py"
    --server $<TARGET_FILE:iamri-server> --stubs "${python_out}" --data "${IAMRI_DATA_DIR}")
set_tests_properties(server_malformed_requests PROPERTIES TIMEOUT 120 LABELS server)

# Hostile peers (issue 38): descriptor exhaustion under a descriptor limit, floods of rejected
# calls, idle connections to the metrics endpoint, reflection off, open streams at SIGTERM; real
# iamri-server processes.
add_test(NAME server_hostile_peers
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/hostile_peers_test.py"
    --server $<TARGET_FILE:iamri-server> --stubs "${python_out}")
# Its own label: it asserts recovery within a second, which the sanitizer builds (label server)
# need not keep; the guard itself runs under them in every server suite.
set_tests_properties(server_hostile_peers PROPERTIES TIMEOUT 180 LABELS hostile)
