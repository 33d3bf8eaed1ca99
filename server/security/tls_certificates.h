// The server's TLS files: the certificate chain and private key it presents, and the CA whose
// client certificates it requires (mutual TLS). Read and checked with OpenSSL's libcrypto
// before gRPC sees them, so that a bad file is refused with its name at start and on reload.
//
// Thread-safety: stateless functions.
#ifndef IAMRI_SERVER_TLS_CERTIFICATES_H_
#define IAMRI_SERVER_TLS_CERTIFICATES_H_

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace iamri::server {

struct TlsOptions {
  // PEM certificate chain the server presents (leaf first) and its PEM private key; both empty
  // for a plaintext server.
  std::string cert_file;
  std::string key_file;
  // PEM CA certificate(s): when given, every client must present a certificate signed by one of
  // them (mutual TLS). Needs cert_file.
  std::string client_ca_file;

  bool enabled() const { return !cert_file.empty() || !key_file.empty(); }
  // InvalidArgument: a certificate without a key (or the reverse), a client CA without TLS.
  absl::Status Validate() const;
};

// The PEM texts of the files, checked.
struct TlsCertificates {
  std::string cert_chain;
  std::string private_key;
  std::string client_ca;  // Empty without mutual TLS.
};

// Reads the files of `options` (enabled). Errors name the file: NotFound (cannot be read),
// InvalidArgument (no PEM certificate or key in it, or a key that does not belong to the
// certificate).
absl::StatusOr<TlsCertificates> ReadTlsCertificates(const TlsOptions& options);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_TLS_CERTIFICATES_H_
