# deploy/ without a container engine: every manifest parsed and checked (python3-yaml), the
# Kubernetes objects rendered by `kubectl kustomize` and checked, and the health binary of the
# image loading nothing the server does not. deploy/test-image.sh builds and runs the image.
find_program(IAMRI_SYSTEM_PYTHON python3 PATHS /usr/bin NO_DEFAULT_PATH REQUIRED)
add_test(NAME deploy_manifests
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/check_manifests.py"
    "${PROJECT_SOURCE_DIR}/deploy")
add_test(NAME deploy_kustomize
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/check_kustomize.py"
    "${PROJECT_SOURCE_DIR}/deploy")
add_test(NAME deploy_health_libraries
  COMMAND ${IAMRI_SYSTEM_PYTHON} "${CMAKE_CURRENT_SOURCE_DIR}/check_health_libraries.py"
    $<TARGET_FILE:iamri-server> $<TARGET_FILE:iamri-health>)
set_tests_properties(deploy_manifests deploy_kustomize deploy_health_libraries PROPERTIES
  TIMEOUT 120 LABELS deploy)
# No kubectl with kustomize v4+ here: skipped, not passed.
set_tests_properties(deploy_kustomize PROPERTIES SKIP_RETURN_CODE 77)
