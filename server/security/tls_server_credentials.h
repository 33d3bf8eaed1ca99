// gRPC server credentials for TLS whose certificates can be replaced while the server runs
// (SIGHUP): connections made after Reload() get the new certificate, key and client CA;
// connections already open keep theirs.
//
// Why hand-made: gRPC 1.51's C++ TLS credentials take a certificate provider that is either
// static or polls files on a timer, and a custom provider needs gRPC's internal headers. gRPC's
// C API has SSL server credentials that ask a callback for the certificates at every new
// handshake; this class wraps them as a grpc::ServerCredentials.
//
// Thread-safety: Reload() from any thread; gRPC calls the fetcher from its own threads.
#ifndef IAMRI_SERVER_TLS_SERVER_CREDENTIALS_H_
#define IAMRI_SERVER_TLS_SERVER_CREDENTIALS_H_

#include <grpcpp/security/server_credentials.h>

#include <cstdint>
#include <memory>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/security/tls_certificates.h"

struct grpc_ssl_server_certificate_config;

namespace iamri::server {

class ReloadableTlsCredentials {
 public:
  // Reads and checks the files (see ReadTlsCertificates).
  static absl::StatusOr<std::unique_ptr<ReloadableTlsCredentials>> Create(
      const TlsOptions& options);
  ~ReloadableTlsCredentials();

  ReloadableTlsCredentials(const ReloadableTlsCredentials&) = delete;
  ReloadableTlsCredentials& operator=(const ReloadableTlsCredentials&) = delete;

  // For ServerBuilder::AddListeningPort. This object must outlive the gRPC server.
  std::shared_ptr<grpc::ServerCredentials> credentials() const { return credentials_; }

  // Reads the files again; new connections use them from now on. On an error the certificates
  // in use stay.
  absl::Status Reload();

 private:
  explicit ReloadableTlsCredentials(const TlsOptions& options) : options_(options) {}
  class Credentials;
  // gRPC's certificate-config callback (grpc_ssl_server_certificate_config_callback).
  static grpc_ssl_certificate_config_reload_status Fetch(
      void* self, grpc_ssl_server_certificate_config** config);

  const TlsOptions options_;
  std::shared_ptr<grpc::ServerCredentials> credentials_;
  absl::Mutex mu_;
  TlsCertificates certificates_ ABSL_GUARDED_BY(mu_);
  // Bumped by every successful Reload(); the fetcher hands gRPC new certificates when the
  // generation it handed last is older.
  uint64_t generation_ ABSL_GUARDED_BY(mu_) = 1;
  uint64_t fetched_generation_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_TLS_SERVER_CREDENTIALS_H_
