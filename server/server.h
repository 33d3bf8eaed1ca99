// The identification server assembled: template store, registry, worker pool, gRPC services
// with health and reflection, and the metrics endpoint.
//
// Thread-safety: Start() and Shutdown() from one thread; the accessors from any thread.
#ifndef IAMRI_SERVER_SERVER_H_
#define IAMRI_SERVER_SERVER_H_

#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "core/identifier.h"
#include "server/identification/frame_decoder.h"
#include "server/identification/stream_session.h"
#include "server/security/tls_certificates.h"

namespace grpc {
class Server;
namespace experimental {
class ExternalConnectionAcceptor;
}  // namespace experimental
}  // namespace grpc

namespace iamri::server {

class Admission;
class ConnectionGuard;
class IdentificationEngine;
class LogRateLimiter;
class IdentificationServiceImpl;
class Metrics;
class MetricsHttpServer;
class OpenStreams;
class ReloadableTlsCredentials;
class TokenFile;
class TemplateRegistry;
class TemplateStore;
class TemplateSync;
class TemplateServiceImpl;
class WorkerPool;
struct ServiceContext;

class Server {
 public:
  struct Options {
    // Address of the gRPC service, an IPv4 or IPv6 literal; 0.0.0.0 in containers.
    std::string listen = "127.0.0.1";
    // gRPC port; 0 picks a free one (see port()).
    int port = 50051;
    // Folder of the SQLite template store (created if missing) when `store` is empty.
    std::string data_dir = "iamri-data";
    // Template store: empty for the SQLite store in data_dir, "sqlite:PATH" for a SQLite
    // database file, "postgresql://USER@HOST:PORT/DB" for a PostgreSQL database that several
    // replicas share (see OpenTemplateStore).
    std::string store;
    // Shared stores: full comparison of the templates held with the store's, besides the
    // change notices that arrive within a second (see TemplateSync).
    absl::Duration resync_interval = absl::Seconds(30);
    // Worker threads; 0 means one per CPU the process may use (its cores within its cgroup's
    // CPU quota: server/identification/cpu_quota.h).
    int workers = 0;
    // Jobs that may wait for a worker; beyond, calls get RESOURCE_EXHAUSTED at once.
    int queue_depth = 64;
    // Jobs of one peer address queued or running at once (server/identification/admission.h);
    // beyond, its calls get RESOURCE_EXHAUSTED at once. 0: a quarter of workers + queue_depth.
    int max_jobs_per_peer = 0;
    // A frame's parts (iamri::IdentifyOptions::parallel_for) run on the idle workers too, when
    // there are any (WorkerPool::ParallelFor): fewer frames in flight than workers (one stream,
    // one caller) then get their answer sooner. It changes no answer, and under full load no
    // worker is idle to help.
    bool split_frames = true;
    // Heap each worker faults in when it starts (WorkerPool::Options::warm_heap_bytes), bytes;
    // it stays resident. 0: none. With 4 streams of 848 x 800 frames (bench/stream_load.sh)
    // 24 MiB spared the first frames their page faults. Below kMmapThreshold (core/heap.h).
    int64_t warm_heap_bytes = int64_t{24} << 20;
    // Largest encoded frame or raw pixel buffer, bytes (16 MiB). gRPC messages may be up to
    // kMessageOverheadBytes larger.
    int64_t max_frame_bytes = int64_t{16} << 20;
    // Largest width * height of a frame or template image, pixels (a 3840 x 2160 frame).
    int64_t max_frame_pixels = DecodeLimits().max_pixels;
    // Templates held at most.
    int max_templates = 1000;
    // How long in-flight calls may take to finish after Shutdown() starts.
    absl::Duration grace_period = absl::Seconds(10);
    // Address and port of the Prometheus endpoint (its own address: loopback unless metrics
    // are to be scraped from elsewhere); port 0 picks a free one, -1 disables.
    std::string metrics_listen = "127.0.0.1";
    int metrics_port = 9464;
    // IdentifyStream: frames read ahead of the one being worked on (without skip_stale).
    int stream_read_ahead = kDefaultStreamReadAhead;
    // BatchIdentify: frames of one batch in the pool at once; 0 means the worker count.
    int batch_max_in_flight = 0;
    // HTTP/2 streams (calls) one client connection may have open at once; further calls of
    // that connection wait for one to end (gRPC's own default is unlimited).
    int max_concurrent_streams = 100;
    // Memory for requests, bytes: half is gRPC's for all connections' buffers and messages
    // being read (a grpc::ResourceQuota; under pressure gRPC shrinks its read buffers and
    // refuses new calls), half bounds the requests the calls queued or running hold (each
    // counted twice: gRPC's copy and the parsed one), beyond which calls get RESOURCE_EXHAUSTED
    // at admission. Each half must hold a message of the largest size.
    int64_t memory_quota_bytes = int64_t{1} << 30;
    // Client connections held at once over the gRPC and health ports; beyond, new ones are
    // closed at once (server/security/connection_guard.h). 0: three quarters of the file
    // descriptors the process may open (read at start, after raising the soft limit to the hard
    // one); a given value must leave kReservedDescriptors of them.
    int max_connections = 0;
    // Connections held at once from one peer address; 0: a quarter of max_connections. Behind
    // a proxy or a NAT that gives every client one address, raise it to max_connections.
    int max_connections_per_peer = 0;
    // Time a new connection has to finish its TLS handshake and send its HTTP/2 settings, or it
    // is closed (gRPC's default is 120 s: idle connections would hold their places that long).
    absl::Duration handshake_timeout = absl::Seconds(10);
    // A connection without a call for this long is closed (an HTTP/2 GOAWAY; gRPC clients
    // connect again at their next call), so that a connection its client no longer uses does
    // not hold its place under max_connections(_per_peer) and gRPC's buffers for ever; an open
    // stream is a call. Zero: never (gRPC's default).
    absl::Duration max_connection_idle = absl::Seconds(30);
    // gRPC server reflection (grpcurl, grpc_cli); false: not served.
    bool reflection = true;
    // TLS of the gRPC service (plaintext when not enabled); mutual TLS with a client CA.
    TlsOptions tls;
    // With TLS: a plaintext port on `listen` for health checks that cannot speak TLS (such as
    // Kubernetes' gRPC probes); every other call arriving on it is refused UNAUTHENTICATED.
    // -1: none; 0 picks a free one (see health_port()).
    int health_port = -1;
    // Role tokens file (server/security/auth_tokens.h); empty: every call is allowed.
    std::string auth_tokens;
    // The algorithm's options.
    iamri::IdentifierOptions identifier;

    absl::Status Validate() const;
  };

  // File descriptors max_connections must leave to the rest of the server (store, metrics
  // endpoint, logs, gRPC's own).
  static constexpr int kReservedDescriptors = 64;

  // Bytes a gRPC message may carry beyond max_frame_bytes (ids, parameters, framing).
  static constexpr int64_t kMessageOverheadBytes = 64 << 10;

  // Opens the store, loads and prepares every template, starts the workers, the gRPC server
  // (health SERVING once it is up) and the metrics endpoint. Errors: InvalidArgument (options),
  // Unavailable (store or port cannot be opened), DataLoss (a corrupt store row, naming file
  // and row), or a template that cannot be prepared again.
  static absl::StatusOr<std::unique_ptr<Server>> Start(const Options& options);

  // Shutdown() if it was not called.
  ~Server();

  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // Graceful stop: health NOT_SERVING, new calls refused, open streams ended at once (UNAVAILABLE,
  // once the frames being identified are answered), in-flight calls get grace_period to finish
  // (then they are cancelled), workers drained, template sync and metrics endpoint stopped,
  // store closed.
  // Idempotent; returns the store's close status.
  absl::Status Shutdown();

  // SIGHUP: reads the TLS files and the tokens file again (what is configured); new
  // connections get the new certificates, new calls the new tokens. Each is replaced whole or
  // kept whole: on an error (naming the file) that one stays as it was, and the other is still
  // reloaded. The error lists what was kept.
  absl::Status Reload();

  int port() const { return port_; }
  // -1 when disabled.
  int metrics_port() const { return metrics_port_; }
  int health_port() const { return health_port_; }
  // Client connections held now (within a second).
  int connections() const;
  const Options& options() const { return options_; }
  // The calls counted so far; valid until the server is destroyed (also after Shutdown()).
  const Metrics& metrics() const { return *metrics_; }
  // The address clients connect to, e.g. "127.0.0.1:50051".
  std::string target() const;

 private:
  explicit Server(const Options& options);
  // The steps of Start(), in this order.
  absl::Status LoadTemplates();  // Identifier, store, registry.
  absl::Status StartWorkers(int workers);  // Pool, engine, metrics, services.
  absl::Status StartGrpc();
  // The accept loop of the gRPC (and health) port, handing connections to `acceptors_`.
  absl::Status StartConnectionGuard();
  absl::Status StartMetrics();
  void StartTrimmer();

  Options options_;
  int port_ = 0;
  int metrics_port_ = -1;
  int health_port_ = -1;
  bool shut_down_ = false;
  std::unique_ptr<TemplateStore> store_;
  std::unique_ptr<iamri::Identifier> identifier_;
  std::unique_ptr<TemplateRegistry> registry_;
  std::unique_ptr<TemplateSync> sync_;
  std::unique_ptr<WorkerPool> pool_;
  std::unique_ptr<IdentificationEngine> engine_;
  std::unique_ptr<Metrics> metrics_;
  std::unique_ptr<OpenStreams> open_streams_;
  std::unique_ptr<Admission> admission_;
  std::unique_ptr<ServiceContext> context_;
  std::unique_ptr<TemplateServiceImpl> template_service_;
  std::unique_ptr<IdentificationServiceImpl> identification_service_;
  std::unique_ptr<TokenFile> tokens_;
  std::unique_ptr<ReloadableTlsCredentials> tls_;  // Outlives grpc_server_.
  std::unique_ptr<LogRateLimiter> rejection_log_;
  std::unique_ptr<grpc::Server> grpc_server_;
  // gRPC port, then the health port (if any); they outlive guard_.
  std::vector<std::unique_ptr<grpc::experimental::ExternalConnectionAcceptor>> acceptors_;
  std::unique_ptr<ConnectionGuard> guard_;
  // Gives freed heap back to the OS when the workers are idle (ReleaseFreedMemory).
  std::thread trimmer_;
  absl::Notification stop_trimmer_;
  std::unique_ptr<MetricsHttpServer> metrics_http_;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_SERVER_H_
