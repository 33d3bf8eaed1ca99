# The identification server, in rooms: identification/ (engine, decoding, worker pool), store/
# (template stores, synchronisation, registry), security/ (tokens, TLS files), observability/
# (metrics, logs) make iamri_server_domain, which knows no gRPC; api/ (the gRPC adapter) with
# security/'s gRPC credentials and the assembly here (server.cc, server_config.cc, identifier_config.cc) make
# iamri_server; main.cc the iamri-server binary.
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
  identification/admission.cc
  identification/cpu_quota.cc
  identification/frame_decoder.cc
  identification/identification_engine.cc
  identification/image_formats.cc
  identification/stream_session.cc
  identification/worker_pool.cc
  store/postgres_template_store.cc
  store/sqlite_template_store.cc
  store/template_registry.cc
  store/template_store.cc
  store/template_sync.cc
  security/auth_tokens.cc
  security/connection_guard.cc
  security/tls_certificates.cc
  observability/log.cc
  observability/metrics.cc
  observability/metrics_http_server.cc
)
target_include_directories(iamri_server_domain PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(iamri_server_domain
  PUBLIC
    iamri::core opencv_core opencv_imgcodecs
    absl::status absl::statusor absl::strings absl::str_format absl::synchronization
    absl::time absl::base absl::flat_hash_set absl::flat_hash_map Threads::Threads PkgConfig::PQXX
  PRIVATE
    SQLite::SQLite3 ${CIVETWEB_LIBRARY} nlohmann_json::nlohmann_json ZLIB::ZLIB PNG::PNG JPEG::JPEG
    TIFF::TIFF PkgConfig::WEBP OpenSSL::Crypto
)

add_library(iamri_server
  api/grpc_services.cc
  api/grpc_status.cc
  api/proto_convert.cc
  server.cc
  identifier_config.cc
  server_config.cc
  security/tls_server_credentials.cc
)
target_link_libraries(iamri_server
  PUBLIC iamri_server_domain iamri::proto gRPC::grpc++
  PRIVATE gRPC::grpc++_reflection gRPC::grpc
)

add_executable(iamri-server main.cc)
target_link_libraries(iamri-server PRIVATE iamri_server absl::flags absl::flags_parse
                      absl::flags_usage absl::flags_reflection absl::flat_hash_set)
