// Whether a server port speaks TLS, asked by a TLS handshake of OpenSSL's own (no certificate
// checked, nothing sent after it): a plaintext gRPC client at a TLS server only sees the
// connection dropped, like an unreachable server, and this tells the two apart.
#ifndef IAMRI_CLIENT_TLS_PROBE_H_
#define IAMRI_CLIENT_TLS_PROBE_H_

#include <string>

#include "absl/time/time.h"

namespace iamri::client {

// True when the first HOST:PORT of `address` answers a TLS ClientHello with a TLS handshake
// or alert record within `timeout`; false when it cannot be reached or answers otherwise.
bool ServerSpeaksTls(const std::string& address, absl::Duration timeout = absl::Seconds(1));

}  // namespace iamri::client

#endif  // IAMRI_CLIENT_TLS_PROBE_H_
