// The Prometheus endpoint (GET /metrics answers the rendered text; any other path 404, any
// other method 405) on civetweb: a few threads, so a slow or idle client holds one of them at
// most, and a request timeout after which such a client is dropped.
//
// Thread-safety: Start and the destructor from one thread; `render` runs on civetweb's threads
// and must be thread-safe.
#ifndef IAMRI_SERVER_METRICS_HTTP_SERVER_H_
#define IAMRI_SERVER_METRICS_HTTP_SERVER_H_

#include <functional>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"

struct mg_context;
struct mg_connection;

namespace iamri::server {

class MetricsHttpServer {
 public:
  struct Options {
    // An IPv4 or IPv6 literal, and a port (0: any free port).
    std::string address = "127.0.0.1";
    int port = 0;
    // Connections served at once (civetweb worker threads).
    // A connection that sends nothing holds its thread until request_timeout: with 64 threads,
    // 50 idle connections leave a scrape its thread at once.
    int threads = 64;
    // A client that has not sent its whole request, or not taken the answer, within this is
    // dropped.
    absl::Duration request_timeout = absl::Seconds(5);
  };

  // Unavailable when the socket cannot be bound (the message names address and port and
  // civetweb's reason). `render` must outlive the server.
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(
      const Options& options, std::function<std::string()> render);

  // Stops civetweb (joins its threads).
  ~MetricsHttpServer();

  MetricsHttpServer(const MetricsHttpServer&) = delete;
  MetricsHttpServer& operator=(const MetricsHttpServer&) = delete;

  int port() const { return port_; }

 private:
  explicit MetricsHttpServer(std::function<std::string()> render);
  static int Handle(mg_connection* connection, void* self);

  const std::function<std::string()> render_;
  mg_context* context_ = nullptr;
  int port_ = 0;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_METRICS_HTTP_SERVER_H_
