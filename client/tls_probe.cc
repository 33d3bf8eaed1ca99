#include "client/tls_probe.h"

#include <netdb.h>
#include <openssl/err.h>
#include <openssl/ssl.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <memory>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace iamri::client {
namespace {

// A connected TCP socket to HOST:PORT with send and receive timeouts (Linux applies the send
// timeout to connect() too); -1 when it cannot connect.
int Connect(absl::string_view entry, absl::Duration timeout) {
  const size_t colon = entry.rfind(':');
  if (colon == absl::string_view::npos) return -1;
  absl::string_view host = entry.substr(0, colon);
  host = absl::StripSuffix(absl::StripPrefix(host, "["), "]");
  const std::string host_text(host);
  const std::string port(entry.substr(colon + 1));
  addrinfo hints = {};
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  if (getaddrinfo(host_text.c_str(), port.c_str(), &hints, &found) != 0) return -1;
  const timeval limit = absl::ToTimeval(timeout);
  int fd = -1;
  for (const addrinfo* a = found; a != nullptr && fd < 0; a = a->ai_next) {
    fd = socket(a->ai_family, a->ai_socktype, a->ai_protocol);
    if (fd < 0) continue;
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &limit, sizeof(limit));
    setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &limit, sizeof(limit));
    if (connect(fd, a->ai_addr, a->ai_addrlen) != 0) {
      close(fd);
      fd = -1;
    }
  }
  freeaddrinfo(found);
  return fd;
}

struct SslFree {
  void operator()(SSL* ssl) const { SSL_free(ssl); }
  void operator()(SSL_CTX* ctx) const { SSL_CTX_free(ctx); }
};

// OpenSSL's message callback: a handshake or alert message read from the peer is TLS.
void NoteRecord(int write_p, int /*version*/, int content_type, const void* /*buf*/,
                size_t /*len*/, SSL* /*ssl*/, void* arg) {
  if (write_p == 0 && (content_type == SSL3_RT_HANDSHAKE || content_type == SSL3_RT_ALERT)) {
    *static_cast<bool*>(arg) = true;
  }
}

}  // namespace

bool ServerSpeaksTls(const std::string& address, absl::Duration timeout) {
  const std::vector<absl::string_view> entries = absl::StrSplit(address, ',');
  const absl::string_view first = absl::StripAsciiWhitespace(entries.front());
  const int fd = Connect(absl::StripPrefix(absl::StripPrefix(first, "ipv4:"), "ipv6:"), timeout);
  if (fd < 0) return false;
  std::unique_ptr<SSL_CTX, SslFree> ctx(SSL_CTX_new(TLS_client_method()));
  std::unique_ptr<SSL, SslFree> ssl(ctx ? SSL_new(ctx.get()) : nullptr);
  bool tls = false;
  if (ssl != nullptr) {
    SSL_set_verify(ssl.get(), SSL_VERIFY_NONE, nullptr);
    SSL_set_msg_callback(ssl.get(), NoteRecord);
    SSL_set_msg_callback_arg(ssl.get(), &tls);
    SSL_set_fd(ssl.get(), fd);
    SSL_connect(ssl.get());
    ERR_clear_error();
  }
  ssl.reset();
  close(fd);
  return tls;
}

}  // namespace iamri::client
