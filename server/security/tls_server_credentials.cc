#include "server/security/tls_server_credentials.h"

#include <grpc/grpc.h>
#include <grpc/grpc_security.h>

#include <string>
#include <utility>

#include "core/status_macros.h"

namespace iamri::server {

// A grpc::ServerCredentials over C credentials: the C++ server binds a port through
// AddPortToServer, which this class overrides with the C API's grpc_server_add_http2_port.
class ReloadableTlsCredentials::Credentials final : public grpc::ServerCredentials {
 public:
  explicit Credentials(grpc_server_credentials* c_credentials) : c_(c_credentials) {}
  ~Credentials() override { grpc_server_credentials_release(c_); }

  // Authorization happens in the services (server/security/auth_tokens.h), not in gRPC's processor.
  void SetAuthMetadataProcessor(const std::shared_ptr<grpc::AuthMetadataProcessor>&) override {}

 private:
  int AddPortToServer(const std::string& address, grpc_server* server) override {
    return grpc_server_add_http2_port(server, address.c_str(), c_);
  }

  grpc_server_credentials* const c_;
};

absl::StatusOr<std::unique_ptr<ReloadableTlsCredentials>> ReloadableTlsCredentials::Create(
    const TlsOptions& options) {
  IAMRI_ASSIGN_OR_RETURN(TlsCertificates certificates, ReadTlsCertificates(options));
  std::unique_ptr<ReloadableTlsCredentials> tls(new ReloadableTlsCredentials(options));
  {
    absl::MutexLock lock(&tls->mu_);
    tls->certificates_ = std::move(certificates);
  }
  const grpc_ssl_client_certificate_request_type client_certificates =
      options.client_ca_file.empty() ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                     : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  grpc_ssl_server_credentials_options* c_options =
      grpc_ssl_server_credentials_create_options_using_config_fetcher(
          client_certificates, &ReloadableTlsCredentials::Fetch, tls.get());
  // Takes ownership of c_options.
  grpc_server_credentials* c_credentials =
      grpc_ssl_server_credentials_create_with_options(c_options);
  if (c_credentials == nullptr) {
    return absl::InternalError("gRPC could not create TLS server credentials");
  }
  tls->credentials_ = std::make_shared<Credentials>(c_credentials);
  return tls;
}

ReloadableTlsCredentials::~ReloadableTlsCredentials() = default;

absl::Status ReloadableTlsCredentials::Reload() {
  IAMRI_ASSIGN_OR_RETURN(TlsCertificates certificates, ReadTlsCertificates(options_));
  absl::MutexLock lock(&mu_);
  certificates_ = std::move(certificates);
  ++generation_;
  return absl::OkStatus();
}

grpc_ssl_certificate_config_reload_status ReloadableTlsCredentials::Fetch(
    void* self, grpc_ssl_server_certificate_config** config) {
  auto* tls = static_cast<ReloadableTlsCredentials*>(self);
  absl::MutexLock lock(&tls->mu_);
  if (tls->fetched_generation_ == tls->generation_)
    return GRPC_SSL_CERTIFICATE_CONFIG_RELOAD_UNCHANGED;
  const TlsCertificates& c = tls->certificates_;
  grpc_ssl_pem_key_cert_pair pair = {c.private_key.c_str(), c.cert_chain.c_str()};
  // gRPC's fetcher path asserts that root certificates are given even when no client
  // certificate is requested; without mutual TLS they are never used, and the server's own
  // chain stands in.
  const std::string& roots = c.client_ca.empty() ? c.cert_chain : c.client_ca;
  // gRPC takes ownership of the config (and copies the strings).
  *config = grpc_ssl_server_certificate_config_create(roots.c_str(), &pair, 1);
  tls->fetched_generation_ = tls->generation_;
  return GRPC_SSL_CERTIFICATE_CONFIG_RELOAD_NEW;
}

}  // namespace iamri::server
