# The client side: the C++ client library of the server (iamri_client, public header
# include/iamri/client.h without protobuf types), code shared by the `iamri` command line
# (iamri_cli_common: JSON output, annotated pictures, offline mode, server subcommands) and the
# `iamri` executable.
find_package(gRPC REQUIRED)
find_package(nlohmann_json 3 REQUIRED)  # The CLI's JSON Lines (client/json.h).
# The module file (client/module_file.h) and ROS camera_info files (client/camera_options.h):
# Debian's libyaml-cpp-dev (0.7: the target yaml-cpp).
find_package(yaml-cpp REQUIRED)
# The TLS probe (client/tls_probe.h): libssl-dev.
find_package(OpenSSL REQUIRED)
include(GNUInstallDirs)

add_library(iamri_client client.cc tls_probe.cc)
add_library(iamri::client ALIAS iamri_client)
target_include_directories(iamri_client PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>  # core/types.h
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
)
set_target_properties(iamri_client PROPERTIES EXPORT_NAME client)
target_link_libraries(iamri_client
  PUBLIC opencv_core absl::status absl::statusor absl::time
  PRIVATE iamri::proto gRPC::grpc++ opencv_imgcodecs absl::strings absl::str_format
          absl::synchronization OpenSSL::SSL
)

add_library(iamri_cli_common
  annotate.cc
  batch_command.cc
  camera_options.cc
  cli_common.cc
  json.cc
  load_command.cc
  module_commands.cc
  module_file.cc
  offline_identify.cc
  server_commands.cc
  stream_command.cc
)
target_include_directories(iamri_cli_common PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(iamri_cli_common PUBLIC iamri::core iamri_client opencv_imgcodecs
                      opencv_imgproc opencv_videoio absl::status absl::statusor absl::strings
                      absl::str_format absl::synchronization Threads::Threads
                      nlohmann_json::nlohmann_json
                      PRIVATE yaml-cpp)

add_executable(iamri main.cc)
target_link_libraries(iamri PRIVATE iamri_cli_common)

# `iamri health` alone, for deploy/Dockerfile's HEALTHCHECK: --as-needed keeps out the libraries
# its code never calls (videoio and what it loads), so the server image need not carry them.
add_executable(iamri-health health_main.cc)
target_link_libraries(iamri-health PRIVATE iamri_cli_common)
target_link_options(iamri-health PRIVATE LINKER:--as-needed)

# `cmake --install`: the client library (static, with the generated messages it uses), its header
# and the headers it includes (core/types.h with core/member_count.h, proto/iamri/template_info.h),
# and a CMake package: find_package(iamri CONFIG) and iamri::client.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
install(TARGETS iamri_client iamri_proto EXPORT iamriTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(FILES include/iamri/client.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/iamri)
install(FILES ${PROJECT_SOURCE_DIR}/core/types.h ${PROJECT_SOURCE_DIR}/core/member_count.h
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/core)
install(FILES ${PROJECT_SOURCE_DIR}/proto/iamri/template_info.h
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/proto/iamri)
set(iamri_cmake_dir ${CMAKE_INSTALL_LIBDIR}/cmake/iamri)
install(EXPORT iamriTargets NAMESPACE iamri:: DESTINATION ${iamri_cmake_dir})
configure_package_config_file(${PROJECT_SOURCE_DIR}/cmake/iamriConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/iamriConfig.cmake INSTALL_DESTINATION ${iamri_cmake_dir})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/iamriConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/iamriConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/iamriConfigVersion.cmake
        DESTINATION ${iamri_cmake_dir})
install(FILES ${PROJECT_SOURCE_DIR}/LICENSE DESTINATION ${CMAKE_INSTALL_DATADIR}/doc/iamri)
