# GoogleTest suites, run by CTest. Tests that read photographs get the opencv-doc folder.
add_library(iamri_test_scene STATIC scene.cc)
target_link_libraries(iamri_test_scene PUBLIC iamri::core GTest::gtest opencv_imgcodecs
                      opencv_imgproc)
target_compile_definitions(iamri_test_scene PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")

# Every core suite, for the sanitizer presets (asan builds only these and the server suites).
add_custom_target(iamri_core_tests)
function(iamri_add_test name)
  add_executable(${name} ${ARGN})
  add_dependencies(iamri_core_tests ${name})
  target_link_libraries(${name} PRIVATE iamri::core iamri_test_scene GTest::gtest
                        GTest::gtest_main opencv_imgcodecs opencv_calib3d opencv_features2d)
  target_compile_definitions(${name} PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300 LABELS core)
endfunction()

iamri_add_test(pyramid_test pyramid_test.cc)
iamri_add_test(adaptive_fast_test adaptive_fast_test.cc)
iamri_add_test(orientation_test orientation_test.cc)
iamri_add_test(quadtree_test quadtree_test.cc)
iamri_add_test(enhancement_test enhancement_test.cc)
iamri_add_test(descriptor_test descriptor_test.cc)
iamri_add_test(matching_test matching_test.cc)
iamri_add_test(robust_homography_test robust_homography_test.cc)
iamri_add_test(outline_test outline_test.cc)
iamri_add_test(instances_test instances_test.cc)
iamri_add_test(photometric_refinement_test photometric_refinement_test.cc)
iamri_add_test(identifier_test identifier_test.cc)
target_link_libraries(identifier_test PRIVATE iamri_bench_lib)  # The SIFT reference's ratio test.
iamri_add_test(envelope_test envelope_test.cc)
iamri_add_test(real_views_test real_views_test.cc)
target_link_libraries(real_views_test PRIVATE iamri_bench_lib)  # The plain plates.
iamri_add_test(second_look_test second_look_test.cc)
iamri_add_test(template_index_test template_index_test.cc)
iamri_add_test(pose_test pose_test.cc)
iamri_add_test(lens_test lens_test.cc)
target_link_libraries(lens_test PRIVATE iamri_bench_lib)  # The bench's fisheye renderer.
iamri_add_test(module_pose_test module_pose_test.cc)
target_link_libraries(module_pose_test PRIVATE iamri_bench_lib)  # The generated box module.
iamri_add_test(tracker_test tracker_test.cc)
iamri_add_test(parallel_test parallel_test.cc)
target_link_libraries(parallel_test PRIVATE absl::synchronization)  # absl::Barrier.
add_subdirectory(bench)
add_subdirectory(server)
add_subdirectory(client)
add_subdirectory(deploy)

# The installed client: cmake --install, a consumer project built with find_package(iamri), run
# against a real iamri-server.
add_test(NAME install_consumer
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/install/run.sh ${PROJECT_BINARY_DIR}
    $<TARGET_FILE:iamri-server> ${IAMRI_DATA_DIR}/box.png)
set_tests_properties(install_consumer PROPERTIES TIMEOUT 300 LABELS client)

# The Python client (python/): against a real iamri-server, and its committed generated modules
# against proto/. Debian's python3-grpcio / -protobuf / -grpc-tools live in /usr/bin/python3.
find_program(IAMRI_DEBIAN_PYTHON python3 PATHS /usr/bin NO_DEFAULT_PATH REQUIRED)
add_test(NAME python_client
  COMMAND ${IAMRI_DEBIAN_PYTHON} ${PROJECT_SOURCE_DIR}/python/tests/test_iamri_client.py
    --server $<TARGET_FILE:iamri-server> --data ${IAMRI_DATA_DIR})
add_test(NAME python_generated_code
  COMMAND ${IAMRI_DEBIAN_PYTHON} ${PROJECT_SOURCE_DIR}/python/tests/check_generated.py)
set_tests_properties(python_client python_generated_code PROPERTIES TIMEOUT 120 LABELS client)
