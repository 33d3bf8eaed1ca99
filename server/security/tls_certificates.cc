#include "server/security/tls_certificates.h"

#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/evp.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <fstream>
#include <memory>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

struct BioFree {
  void operator()(BIO* bio) const { BIO_free(bio); }
};
struct X509Free {
  void operator()(X509* x) const { X509_free(x); }
};
struct KeyFree {
  void operator()(EVP_PKEY* key) const { EVP_PKEY_free(key); }
};
using Bio = std::unique_ptr<BIO, BioFree>;
using Certificate = std::unique_ptr<X509, X509Free>;
using Key = std::unique_ptr<EVP_PKEY, KeyFree>;

absl::StatusOr<std::string> ReadFile(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot read the ", what, " file ", path));
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

Bio MemoryBio(const std::string& pem) {
  return Bio(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())));
}

// The first certificate of a PEM text; null when there is none.
Certificate FirstCertificate(const std::string& pem) {
  Bio bio = MemoryBio(pem);
  Certificate certificate(PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr));
  ERR_clear_error();
  return certificate;
}

absl::StatusOr<std::string> ReadCertificates(const std::string& path, const char* what) {
  IAMRI_ASSIGN_OR_RETURN(std::string pem, ReadFile(path, what));
  if (FirstCertificate(pem) == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("the ", what, " file ", path, " holds no PEM certificate"));
  }
  return pem;
}

}  // namespace

absl::Status TlsOptions::Validate() const {
  if (cert_file.empty() != key_file.empty()) {
    return absl::InvalidArgumentError("TLS needs both a certificate file and a key file");
  }
  if (!client_ca_file.empty() && cert_file.empty()) {
    return absl::InvalidArgumentError(
        "a TLS client CA (mutual TLS) needs the server's TLS certificate and key");
  }
  return absl::OkStatus();
}

absl::StatusOr<TlsCertificates> ReadTlsCertificates(const TlsOptions& options) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  TlsCertificates out;
  IAMRI_ASSIGN_OR_RETURN(out.cert_chain, ReadCertificates(options.cert_file, "TLS certificate"));
  IAMRI_ASSIGN_OR_RETURN(out.private_key, ReadFile(options.key_file, "TLS key"));
  Bio key_bio = MemoryBio(out.private_key);
  Key key(PEM_read_bio_PrivateKey(key_bio.get(), nullptr, nullptr, nullptr));
  ERR_clear_error();
  if (key == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat(
        "the TLS key file ", options.key_file, " holds no PEM private key (or an encrypted one)"));
  }
  const Certificate leaf = FirstCertificate(out.cert_chain);
  if (X509_check_private_key(leaf.get(), key.get()) != 1) {
    ERR_clear_error();
    return absl::InvalidArgumentError(absl::StrCat("the TLS key file ", options.key_file,
                                                   " does not belong to the certificate in ",
                                                   options.cert_file));
  }
  if (!options.client_ca_file.empty()) {
    IAMRI_ASSIGN_OR_RETURN(out.client_ca,
                           ReadCertificates(options.client_ca_file, "TLS client CA"));
  }
  return out;
}

}  // namespace iamri::server
