# Client tests: the iamri_client library and the real `iamri` binary against a real iamri-server
# process started on a free loopback port with a temporary data folder.
find_package(nlohmann_json 3 REQUIRED)
# PostgreSQL 15 server programs (Debian's postgresql-15) for the throwaway test cluster.
find_program(IAMRI_INITDB initdb PATHS /usr/lib/postgresql/15/bin NO_DEFAULT_PATH REQUIRED)
get_filename_component(IAMRI_PG_BIN_DIR "${IAMRI_INITDB}" DIRECTORY)

add_library(iamri_client_test_support STATIC test_support.cc)
target_link_libraries(iamri_client_test_support PUBLIC iamri::client GTest::gtest opencv_imgcodecs
                      opencv_imgproc absl::strings)
target_include_directories(iamri_client_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(iamri_client_test_support PRIVATE
  IAMRI_DATA_DIR="${IAMRI_DATA_DIR}"
  IAMRI_SERVER_BINARY="$<TARGET_FILE:iamri-server>"
  IAMRI_CLI_BINARY="$<TARGET_FILE:iamri>"
  IAMRI_PG_BIN_DIR="${IAMRI_PG_BIN_DIR}")
add_dependencies(iamri_client_test_support iamri iamri-server)

function(iamri_client_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE iamri_client_test_support GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120 LABELS client)
endfunction()

iamri_client_test(client_library_test client_library_test.cc)
iamri_client_test(server_config_test server_config_test.cc)
iamri_client_test(client_security_test security_test.cc)
find_package(OpenSSL REQUIRED)
target_link_libraries(client_security_test PRIVATE OpenSSL::Crypto)
iamri_client_test(client_cli_test cli_test.cc)
target_link_libraries(client_cli_test PRIVATE nlohmann_json::nlohmann_json opencv_videoio
                      iamri_test_scene iamri_bench_lib)  # The bench's fisheye renderer.

# Modules through a real server on SQLite and on PostgreSQL: one process, one throwaway cluster.
add_executable(client_modules_test modules_test.cc)
target_link_libraries(client_modules_test PRIVATE iamri_client_test_support GTest::gtest_main
                      nlohmann_json::nlohmann_json)
add_test(NAME client_modules_test COMMAND client_modules_test)
set_tests_properties(client_modules_test PROPERTIES TIMEOUT 300 LABELS client)

# The module file parser (client/module_file.h): no server.
add_executable(client_module_file_test module_file_test.cc)
target_link_libraries(client_module_file_test PRIVATE iamri_cli_common GTest::gtest_main)
gtest_discover_tests(client_module_file_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 60
                     LABELS client)

# Three iamri-server processes on one throwaway PostgreSQL cluster; run alone, since it loads
# the machine for 30 s and times how fast changes propagate.
add_executable(client_replicas_test replicas_test.cc)
target_link_libraries(client_replicas_test PRIVATE iamri_client_test_support GTest::gtest_main)
add_test(NAME client_replicas_test COMMAND client_replicas_test)
set_tests_properties(client_replicas_test PROPERTIES TIMEOUT 600 LABELS client RUN_SERIAL TRUE)

# Writes 848 x 800 frames of box.png at known poses (for `iamri load` and the demo).
add_executable(client_make_scenes make_scenes.cc)
target_link_libraries(client_make_scenes PRIVATE iamri_client_test_support)
