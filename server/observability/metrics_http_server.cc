#include "server/observability/metrics_http_server.h"

#include <civetweb.h>

#include <cstring>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace iamri::server {
namespace {

constexpr char kMetricsPath[] = "/metrics";
constexpr char kContentType[] = "text/plain; version=0.0.4";
constexpr size_t kErrorTextBytes = 256;

// civetweb's listening_ports entry: "ADDRESS:PORT", IPv6 in brackets.
std::string ListenSpec(const std::string& address, int port) {
  const bool ipv6 = absl::StrContains(address, ':') && !absl::StartsWith(address, "[");
  return ipv6 ? absl::StrFormat("[%s]:%d", address, port) : absl::StrFormat("%s:%d", address, port);
}

}  // namespace

MetricsHttpServer::MetricsHttpServer(std::function<std::string()> render)
    : render_(std::move(render)) {}

MetricsHttpServer::~MetricsHttpServer() {
  if (context_ != nullptr) mg_stop(context_);
}

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const Options& options, std::function<std::string()> render) {
  std::unique_ptr<MetricsHttpServer> server(new MetricsHttpServer(std::move(render)));
  const std::string listen = ListenSpec(options.address, options.port);
  const std::string threads = absl::StrCat(options.threads);
  const std::string timeout_ms = absl::StrCat(absl::ToInt64Milliseconds(options.request_timeout));
  // No document root: nothing but the handler below is served.
  const char* config[] = {"listening_ports", listen.c_str(),        "num_threads",
                          threads.c_str(),   "request_timeout_ms",  timeout_ms.c_str(),
                          "enable_keep_alive", "no",                nullptr};
  mg_callbacks callbacks;
  std::memset(&callbacks, 0, sizeof(callbacks));
  mg_init_data init{&callbacks, server.get(), config};
  char error_text[kErrorTextBytes] = {};
  unsigned error_code = 0;
  mg_error_data error{&error_code, error_text, sizeof(error_text)};
  server->context_ = mg_start2(&init, &error);
  if (server->context_ == nullptr) {
    return absl::UnavailableError(absl::StrFormat("cannot serve metrics on %s: %s", listen,
                                                  error_text[0] != '\0' ? error_text : "unknown"));
  }
  mg_set_request_handler(server->context_, "/", &MetricsHttpServer::Handle, server.get());
  mg_server_port ports[1] = {};
  if (mg_get_server_ports(server->context_, 1, ports) < 1) {
    return absl::UnavailableError(absl::StrCat("metrics server on ", listen, " has no port"));
  }
  server->port_ = ports[0].port;
  return server;
}

int MetricsHttpServer::Handle(mg_connection* connection, void* self) {
  const mg_request_info* request = mg_get_request_info(connection);
  if (std::strcmp(request->request_method, "GET") != 0) {
    mg_send_http_error(connection, 405, "only GET is served");
    return 405;
  }
  if (std::strcmp(request->local_uri, kMetricsPath) != 0) {
    mg_send_http_error(connection, 404, "only /metrics is served");
    return 404;
  }
  const std::string body = static_cast<MetricsHttpServer*>(self)->render_();
  mg_send_http_ok(connection, kContentType, static_cast<long long>(body.size()));
  mg_write(connection, body.data(), body.size());
  return 200;
}

}  // namespace iamri::server
