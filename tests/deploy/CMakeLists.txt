# deploy/ without a Docker engine or a cluster: the image's runtime packages against ldd of the
# built binaries, and every manifest parsed and checked (python3-yaml).
find_program(IAMRI_SYSTEM_PYTHON python3 PATHS /usr/bin NO_DEFAULT_PATH REQUIRED)
add_test(NAME deploy_runtime_packages
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/check_runtime_packages.py"
    --dockerfile "${PROJECT_SOURCE_DIR}/deploy/Dockerfile"
    $<TARGET_FILE:iamri-server> $<TARGET_FILE:iamri>)
add_test(NAME deploy_manifests
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/check_manifests.py"
    "${PROJECT_SOURCE_DIR}/deploy")
set_tests_properties(deploy_runtime_packages deploy_manifests PROPERTIES TIMEOUT 120 LABELS deploy)
