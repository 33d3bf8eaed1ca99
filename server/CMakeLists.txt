# The identification server: domain code without gRPC types (iamri_server_domain), the gRPC
# callback-API adapter and server assembly (iamri_server), and the iamri-server binary.
find_package(SQLite3 REQUIRED)
find_package(ZLIB REQUIRED)
find_package(gRPC REQUIRED)
# SHA-256, constant-time comparison and the TLS files' checks (libssl-dev's libcrypto).
find_package(OpenSSL REQUIRED)
# The metrics endpoint (libcivetweb-dev) and JSON log lines (nlohmann-json3-dev).
# (Debian's civetweb CMake package names /usr/bin/civetweb of another package: the library and
# header are found directly.)
find_library(CIVETWEB_LIBRARY civetweb REQUIRED)
find_path(CIVETWEB_INCLUDE_DIR civetweb.h REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
# libpqxx (Debian's libpqxx-dev) ships a pkg-config file, no CMake package.
find_package(PkgConfig REQUIRED)
pkg_check_modules(PQXX REQUIRED IMPORTED_TARGET libpqxx)
# The image formats' own libraries, asked for an image's size before OpenCV decodes it.
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)
find_package(TIFF REQUIRED)
pkg_check_modules(WEBP REQUIRED IMPORTED_TARGET libwebp)

add_library(iamri_server_domain
  auth_tokens.cc
  frame_decoder.cc
  identification_engine.cc
  image_formats.cc
  log.cc
  metrics.cc
  metrics_http_server.cc
  postgres_template_store.cc
  sqlite_template_store.cc
  template_registry.cc
  template_store.cc
  template_sync.cc
  tls_certificates.cc
  worker_pool.cc
)
target_include_directories(iamri_server_domain PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(iamri_server_domain
  PUBLIC
    iamri::core opencv_core opencv_imgcodecs
    absl::status absl::statusor absl::strings absl::str_format absl::synchronization
    absl::time absl::base absl::flat_hash_set Threads::Threads PkgConfig::PQXX
  PRIVATE
    SQLite::SQLite3 ${CIVETWEB_LIBRARY} nlohmann_json::nlohmann_json ZLIB::ZLIB PNG::PNG JPEG::JPEG
    TIFF::TIFF PkgConfig::WEBP OpenSSL::Crypto
)

add_library(iamri_server
  grpc_services.cc
  grpc_status.cc
  proto_convert.cc
  server.cc
  server_config.cc
  tls_server_credentials.cc
)
target_link_libraries(iamri_server
  PUBLIC iamri_server_domain iamri::proto gRPC::grpc++
  PRIVATE gRPC::grpc++_reflection gRPC::grpc
)

add_executable(iamri-server main.cc)
target_link_libraries(iamri-server PRIVATE iamri_server absl::flags absl::flags_parse
                      absl::flags_usage absl::flags_reflection absl::flat_hash_set)

# Load benchmark (not a test): iamri-server-loadbench --photos=.cache/opencv-doc/data
add_executable(iamri-server-loadbench load_benchmark.cc)
# Latency percentiles from the command line's LatencyStats (client/cli_common.h).
target_link_libraries(iamri-server-loadbench PRIVATE iamri_server iamri_cli_common absl::flags
                      absl::flags_parse)
