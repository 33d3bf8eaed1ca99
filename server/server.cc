#include "server/server.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/impl/server_builder_option.h>
#include <grpcpp/impl/server_builder_plugin.h>
#include <grpcpp/resource_quota.h>

#include <algorithm>
#include <chrono>
#include <limits>
#include <mutex>
#include <opencv2/core/utility.hpp>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/time/clock.h"
#include "core/heap.h"
#include "core/status_macros.h"
#include "core/timing.h"
#include "iamri/v1/identification_service.grpc.pb.h"
#include "iamri/v1/template_service.grpc.pb.h"
#include "server/security/auth_tokens.h"
#include "server/security/connection_guard.h"
#include "server/api/grpc_services.h"
#include "server/identification/admission.h"
#include "server/identification/cpu_quota.h"
#include "server/identification/identification_engine.h"
#include "server/identification/stream_session.h"
#include "server/observability/log.h"
#include "server/observability/metrics.h"
#include "server/observability/metrics_http_server.h"
#include "server/store/template_registry.h"
#include "server/store/template_store.h"
#include "server/store/template_sync.h"
#include "server/security/tls_server_credentials.h"
#include "server/identification/worker_pool.h"

namespace iamri::server {
namespace {

// Largest TCP port number.
constexpr int kMaxPort = 65535;

// The worker pool's options of `o` with `workers` workers.
WorkerPool::Options PoolOptions(const Server::Options& o, int workers) {
  WorkerPool::Options pool;
  pool.workers = workers;
  pool.queue_depth = o.queue_depth;
  pool.warm_heap_bytes = o.warm_heap_bytes;
  return pool;
}

// Leaves the reflection service out of one server (its plugin is registered process-wide).
class WithoutReflection final : public grpc::ServerBuilderOption {
 public:
  void UpdateArguments(grpc::ChannelArguments*) override {}
  void UpdatePlugins(std::vector<std::unique_ptr<grpc::ServerBuilderPlugin>>* plugins) override {
    const std::string reflection = grpc::reflection::ProtoServerReflectionPlugin().name();
    plugins->erase(std::remove_if(plugins->begin(), plugins->end(),
                                  [&](const std::unique_ptr<grpc::ServerBuilderPlugin>& plugin) {
                                    return plugin->name() == reflection;
                                  }),
                   plugins->end());
  }
};

// True for 127.0.0.0/8 and ::1, whose traffic never leaves the machine.
bool IsLoopback(const std::string& host) {
  return absl::StartsWith(host, "127.") || host == "::1" || host == "localhost";
}

// The connection guard's limits for a process that may open `descriptors` files.
absl::StatusOr<ConnectionGuard::Options> GuardOptions(const Server::Options& o, int descriptors) {
  ConnectionGuard::Options guard;
  const int usable = descriptors - Server::kReservedDescriptors;
  if (o.max_connections > usable) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "max connections %d leaves too few of the %d file descriptors this process may open "
        "(at most %d; or raise the limit: ulimit -n, LimitNOFILE=)",
        o.max_connections, descriptors, usable));
  }
  guard.max_connections =
      o.max_connections > 0 ? o.max_connections : std::max(1, descriptors * 3 / 4);
  guard.max_connections_per_peer = o.max_connections_per_peer > 0
                                       ? o.max_connections_per_peer
                                       : std::max(1, guard.max_connections / 4);
  IAMRI_RETURN_IF_ERROR(guard.Validate());
  return guard;
}

// Logs what CheckTokenFilePermissions has to say about a tokens file it accepted.
void WarnAboutTokenFile(const std::string& path) {
  const absl::StatusOr<std::string> warning = CheckTokenFilePermissions(path);
  if (warning.ok() && !warning->empty()) Log(LogLevel::kWarning, "%s", *warning);
}

std::string HostPort(const std::string& host, int port) {
  const bool ipv6 = absl::StrContains(host, ':') && !absl::StartsWith(host, "[");
  return ipv6 ? absl::StrFormat("[%s]:%d", host, port) : absl::StrFormat("%s:%d", host, port);
}

}  // namespace

absl::Status Server::Options::Validate() const {
  if (listen.empty()) return absl::InvalidArgumentError("listen address is empty");
  if (metrics_listen.empty() && metrics_port >= 0) {
    return absl::InvalidArgumentError("metrics listen address is empty");
  }
  if (port < 0 || port > kMaxPort) {
    return absl::InvalidArgumentError(
        absl::StrFormat("port must be in [0, %d], got %d", kMaxPort, port));
  }
  if (health_port < -1 || health_port > kMaxPort) {
    return absl::InvalidArgumentError(
        absl::StrFormat("health port must be in [-1, %d], got %d", kMaxPort, health_port));
  }
  if (health_port >= 0 && !tls.enabled()) {
    return absl::InvalidArgumentError(
        "a health port is for TLS servers (--tls-cert): without TLS the gRPC port serves the "
        "health service in plaintext already");
  }
  if (health_port > 0 && health_port == port) {
    return absl::InvalidArgumentError(
        absl::StrFormat("the health port must differ from the gRPC port %d", port));
  }
  if (metrics_port < -1 || metrics_port > kMaxPort) {
    return absl::InvalidArgumentError(
        absl::StrFormat("metrics port must be in [-1, %d], got %d", kMaxPort, metrics_port));
  }
  if (data_dir.empty() && store.empty()) {
    return absl::InvalidArgumentError("data dir is empty");
  }
  if (resync_interval <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("resync interval must be > 0");
  }
  if (workers < 0) {
    return absl::InvalidArgumentError(absl::StrFormat("workers must be >= 0, got %d", workers));
  }
  // The pool's own checks (queue depth, warm heap); a count of 0 workers means one per core.
  IAMRI_RETURN_IF_ERROR(PoolOptions(*this, std::max(1, workers)).Validate());
  if (grace_period < absl::ZeroDuration()) {
    return absl::InvalidArgumentError("grace period must be >= 0");
  }
  if (stream_read_ahead < 0 || batch_max_in_flight < 0) {
    return absl::InvalidArgumentError("stream read-ahead and batch in-flight must be >= 0");
  }
  if (max_connections < 0 || max_connections_per_peer < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max connections (%d) and per peer (%d) must be >= 0 (0: automatic)",
                        max_connections, max_connections_per_peer));
  }
  if (max_connections > 0 && max_connections_per_peer > max_connections) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max connections per peer %d is above max connections %d",
                        max_connections_per_peer, max_connections));
  }
  if (handshake_timeout <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("handshake timeout must be > 0");
  }
  if (max_connection_idle < absl::ZeroDuration() ||
      max_connection_idle > absl::Milliseconds(std::numeric_limits<int>::max())) {
    return absl::InvalidArgumentError(absl::StrCat(
        "max connection idle must be >= 0 (0: never) and within 24 days, got ",
        absl::FormatDuration(max_connection_idle)));
  }
  if (max_concurrent_streams < 1) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max concurrent streams must be >= 1, got %d", max_concurrent_streams));
  }
  if (max_frame_bytes > std::numeric_limits<int>::max() - kMessageOverheadBytes) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max frame bytes must be below %d (gRPC's message size is an int), got %d",
                        std::numeric_limits<int>::max() - kMessageOverheadBytes, max_frame_bytes));
  }
  if (memory_quota_bytes / 2 < max_frame_bytes + kMessageOverheadBytes) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "memory quota must hold two messages of the largest size (>= %d bytes: half for gRPC's "
        "buffers, half for the requests admitted), got %d",
        2 * (max_frame_bytes + kMessageOverheadBytes), memory_quota_bytes));
  }
  if (max_jobs_per_peer < 0) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "max jobs per peer must be >= 0 (0: automatic), got %d", max_jobs_per_peer));
  }
  IAMRI_RETURN_IF_ERROR(tls.Validate());
  IAMRI_RETURN_IF_ERROR(DecodeLimits{max_frame_bytes, max_frame_pixels}.Validate());
  TemplateRegistry::Options registry;
  registry.max_templates = max_templates;
  IAMRI_RETURN_IF_ERROR(registry.Validate());
  return identifier.Validate();
}

Server::Server(const Options& options) : options_(options) {}

Server::~Server() { Shutdown().IgnoreError(); }

std::string Server::target() const { return HostPort(options_.listen, port_); }

absl::StatusOr<std::unique_ptr<Server>> Server::Start(const Options& options) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<Server> s(new Server(options));
  // The cores this process may use: a container's CPU limit counts, not the node's cores.
  const int cores = AvailableCpus();
  const int workers = options.workers > 0 ? options.workers : cores;
  // OpenCV's own thread pool, set here, once, before anything calls OpenCV: each worker runs
  // one frame on one core, so with one worker per core (the default) OpenCV runs sequentially
  // in the worker (1 thread; its pool would only add threads that compete for the same cores).
  // With fewer workers than cores, each worker's OpenCV calls may use the cores left over.
  // Process-wide (cv::setNumThreads is global).
  const int opencv_threads = std::max(1, cores / workers);
  cv::setNumThreads(opencv_threads);
  // Freed frame buffers stay in the heap (process-wide; see core/heap.h), before the workers
  // start.
  KeepFreedMemory();

  IAMRI_RETURN_IF_ERROR(s->LoadTemplates());
  IAMRI_RETURN_IF_ERROR(s->StartWorkers(workers));
  IAMRI_RETURN_IF_ERROR(s->StartGrpc());
  IAMRI_RETURN_IF_ERROR(s->StartConnectionGuard());
  IAMRI_RETURN_IF_ERROR(s->StartMetrics());
  s->StartTrimmer();
  if (!options.auth_tokens.empty() && !options.tls.enabled() && !IsLoopback(options.listen)) {
    Log(LogLevel::kWarning,
        "role tokens over plaintext: every token crosses the network readable by anyone on the "
        "path, who can then call as its owner; give the server --tls-cert and --tls-key");
  }
  Log(LogLevel::kInfo,
      "listening on %s (%s, %s; metrics on %s port %d%s), %d workers (%s), %d OpenCV thread(s) "
      "each, queue depth %d (%d jobs per peer address), connections at most %d (%d per peer "
      "address)",
      s->target(),
      !options.tls.enabled()               ? "plaintext"
      : options.tls.client_ca_file.empty() ? "TLS"
                                           : "mutual TLS",
      options.auth_tokens.empty() ? "no tokens" : "role tokens", options.metrics_listen,
      s->metrics_port_,
      s->health_port_ > 0 ? absl::StrFormat("; plaintext health on port %d", s->health_port_) : "",
      workers,
      options.split_frames ? "frames split over the idle ones" : "one frame per worker",
      opencv_threads, options.queue_depth, s->admission_->options().max_jobs_per_peer,
      s->guard_->options().max_connections,
      s->guard_->options().max_connections_per_peer);
  return s;
}

absl::Status Server::LoadTemplates() {
  IAMRI_ASSIGN_OR_RETURN(iamri::Identifier identifier,
                         iamri::Identifier::Create(options_.identifier));
  identifier_ = std::make_unique<iamri::Identifier>(std::move(identifier));
  IAMRI_ASSIGN_OR_RETURN(store_, OpenTemplateStore(options_.store, options_.data_dir));
  TemplateRegistry::Options registry_options;
  registry_options.max_templates = options_.max_templates;
  const Clock::time_point load_start = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(
      registry_, TemplateRegistry::Create(registry_options, identifier_.get(), store_.get()));
  Log(LogLevel::kInfo, "loaded %d templates from %s in %.0f ms", registry_->size(), store_->name(),
      MillisecondsSince(load_start));
  if (store_->shared()) {
    TemplateSync::Options sync_options;
    sync_options.resync_interval = options_.resync_interval;
    IAMRI_ASSIGN_OR_RETURN(sync_, TemplateSync::Start(sync_options, store_.get(), registry_.get()));
  }
  return absl::OkStatus();
}

absl::Status Server::StartWorkers(int workers) {
  IAMRI_ASSIGN_OR_RETURN(pool_, WorkerPool::Create(PoolOptions(options_, workers)));
  const DecodeLimits limits{options_.max_frame_bytes, options_.max_frame_pixels};
  engine_ = std::make_unique<IdentificationEngine>(
      identifier_.get(), registry_.get(), limits,
      options_.split_frames ? pool_->AsParallelFor() : iamri::ParallelFor());
  rejection_log_ = std::make_unique<LogRateLimiter>();
  metrics_ = std::make_unique<Metrics>([this, pool = pool_.get(), reg = registry_.get()] {
    Metrics::Gauges g;
    g.queue_depth = pool->queued();
    g.workers_busy = pool->running();
    g.workers = pool->options().workers;
    g.templates = reg->size();
    g.connections_open = connections();
    g.log_lines_suppressed = rejection_log_->suppressed_total();
    g.admitted_request_bytes = admission_->bytes();
    return g;
  });
  open_streams_ = std::make_unique<OpenStreams>();
  Admission::Options admission;
  admission.max_jobs = workers + options_.queue_depth;
  admission.max_jobs_per_peer = options_.max_jobs_per_peer > 0
                                    ? options_.max_jobs_per_peer
                                    : std::max(1, (workers + options_.queue_depth) / 4);
  admission.max_bytes = options_.memory_quota_bytes / 2;
  IAMRI_RETURN_IF_ERROR(admission.Validate());
  admission_ = std::make_unique<Admission>(admission);
  context_ = std::make_unique<ServiceContext>();
  context_->open_streams = open_streams_.get();
  context_->admission = admission_.get();
  context_->registry = registry_.get();
  context_->engine = engine_.get();
  context_->pool = pool_.get();
  context_->metrics = metrics_.get();
  context_->rejection_log = rejection_log_.get();
  context_->limits = limits;
  context_->stream_read_ahead = options_.stream_read_ahead;
  if (!options_.auth_tokens.empty()) {
    IAMRI_ASSIGN_OR_RETURN(tokens_, TokenFile::Open(options_.auth_tokens));
    WarnAboutTokenFile(options_.auth_tokens);
  }
  context_->tokens = tokens_.get();
  context_->require_tls = options_.tls.enabled();
  context_->batch_max_in_flight = options_.batch_max_in_flight;
  template_service_ = std::make_unique<TemplateServiceImpl>(context_.get());
  identification_service_ = std::make_unique<IdentificationServiceImpl>(context_.get());
  return absl::OkStatus();
}

absl::Status Server::StartGrpc() {
  static std::once_flag grpc_plugins;
  std::call_once(grpc_plugins, [] {
    grpc::EnableDefaultHealthCheckService(true);
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  });
  std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
  if (options_.tls.enabled()) {
    IAMRI_ASSIGN_OR_RETURN(tls_, ReloadableTlsCredentials::Create(options_.tls));
    credentials = tls_->credentials();
  }
  // The ports are the connection guard's (StartConnectionGuard); gRPC serves what it hands over.
  grpc::ServerBuilder builder;
  using ConnectionType = grpc::ServerBuilder::experimental_type::ExternalConnectionType;
  acceptors_.push_back(
      builder.experimental().AddExternalConnectionAcceptor(ConnectionType::FROM_FD, credentials));
  if (options_.health_port >= 0) {
    acceptors_.push_back(builder.experimental().AddExternalConnectionAcceptor(
        ConnectionType::FROM_FD, grpc::InsecureServerCredentials()));
  }
  if (!options_.reflection) builder.SetOption(std::make_unique<WithoutReflection>());
  builder.AddChannelArgument(
      GRPC_ARG_SERVER_HANDSHAKE_TIMEOUT_MS,
      static_cast<int>(absl::ToInt64Milliseconds(options_.handshake_timeout)));
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS, options_.max_concurrent_streams);
  if (options_.max_connection_idle > absl::ZeroDuration()) {
    builder.AddChannelArgument(
        GRPC_ARG_MAX_CONNECTION_IDLE_MS,
        static_cast<int>(absl::ToInt64Milliseconds(options_.max_connection_idle)));
  }
  grpc::ResourceQuota quota("iamri-server");
  quota.Resize(static_cast<size_t>(options_.memory_quota_bytes / 2));
  builder.SetResourceQuota(quota);
  builder.SetMaxReceiveMessageSize(
      static_cast<int>(options_.max_frame_bytes + kMessageOverheadBytes));
  builder.RegisterService(template_service_.get());
  builder.RegisterService(identification_service_.get());
  grpc_server_ = builder.BuildAndStart();
  if (grpc_server_ == nullptr) return absl::InternalError("gRPC could not start its server");
  grpc::HealthCheckServiceInterface* health = grpc_server_->GetHealthCheckService();
  health->SetServingStatus(true);
  for (const char* service :
       {v1::TemplateService::service_full_name(), v1::IdentificationService::service_full_name()}) {
    health->SetServingStatus(service, true);
  }
  return absl::OkStatus();
}

absl::Status Server::StartConnectionGuard() {
  const int descriptors = RaiseDescriptorLimit();
  IAMRI_ASSIGN_OR_RETURN(const ConnectionGuard::Options guard, GuardOptions(options_, descriptors));
  std::vector<ConnectionGuard::Port> ports;
  for (size_t i = 0; i < acceptors_.size(); ++i) {
    ConnectionGuard::Port port;
    port.address = options_.listen;
    port.port = i == 0 ? options_.port : options_.health_port;
    port.hand_over = [acceptor = acceptors_[i].get()](int fd, int listener_fd) {
      grpc::experimental::ExternalConnectionAcceptor::NewConnectionParameters connection;
      connection.fd = fd;
      connection.listener_fd = listener_fd;
      acceptor->HandleNewConnection(&connection);
    };
    ports.push_back(std::move(port));
  }
  auto on_refused = [metrics = metrics_.get(), log = rejection_log_.get()](
                        ConnectionRefusal refusal, const std::string& peer) {
    metrics->RecordRefusedConnection(ConnectionRefusalName(refusal));
    int64_t suppressed = 0;
    if (!log->Admit(absl::StrCat(peer, " connection ", ConnectionRefusalName(refusal)),
                    &suppressed)) {
      return;
    }
    LogFields fields;
    fields.Add("peer", peer).Add("reason", ConnectionRefusalName(refusal));
    if (suppressed > 0) fields.Add("suppressed", suppressed);
    LogLine(LogLevel::kWarning, "connection refused", fields);
  };
  IAMRI_ASSIGN_OR_RETURN(guard_, ConnectionGuard::Start(guard, std::move(ports), on_refused));
  port_ = guard_->port(0);
  if (acceptors_.size() > 1) health_port_ = guard_->port(1);
  return absl::OkStatus();
}

void Server::StartTrimmer() {
  // Freed heap beyond what the workers keep warm plus this much is given back once the pool
  // has been idle for a check interval: a burst of large frames leaves up to kTrimThreshold per
  // allocator arena in the heap otherwise. Until work comes, what is freed then goes back at
  // once (GiveBackOnFree): malloc_trim leaves the threads' arena tops, which shrink only at a
  // free, such as gRPC's buffers of the connections it closes when idle.
  constexpr int64_t kKeptFreedBytes = int64_t{64} << 20;
  const absl::Duration interval = absl::Seconds(1);
  const int64_t keep = kKeptFreedBytes + options_.warm_heap_bytes * pool_->options().workers;
  trimmer_ = std::thread([this, keep, interval] {
    bool idle_before = false;
    bool giving_back = false;  // GiveBackOnFree is on.
    while (!stop_trimmer_.WaitForNotificationWithTimeout(interval)) {
      const bool idle = pool_->running() == 0 && pool_->queued() == 0;
      if (idle && idle_before && FreedHeapBytes() > keep) {
        ReleaseFreedMemory();
        // What is freed from now on (the threads' arena tops shrink at their next free) goes
        // back too, until work comes.
        if (!giving_back) GiveBackOnFree(giving_back = true);
      } else if (!idle && giving_back) {
        GiveBackOnFree(giving_back = false);
      }
      idle_before = idle;
    }
  });
}

int Server::connections() const { return guard_ == nullptr ? 0 : guard_->open(); }

absl::Status Server::StartMetrics() {
  if (options_.metrics_port < 0) return absl::OkStatus();
  MetricsHttpServer::Options http;
  http.address = options_.metrics_listen;
  http.port = options_.metrics_port;
  IAMRI_ASSIGN_OR_RETURN(metrics_http_, MetricsHttpServer::Start(http, [metrics = metrics_.get()] {
                           return metrics->RenderPrometheus();
                         }));
  metrics_port_ = metrics_http_->port();
  return absl::OkStatus();
}

absl::Status Server::Reload() {
  // Each part is read whole and replaced whole, or kept whole; one part's error never keeps
  // another from being reloaded (a revoked token must go, whatever the TLS files hold).
  std::vector<std::string> kept;
  if (tls_ != nullptr) {
    if (absl::Status status = tls_->Reload(); status.ok()) {
      Log(LogLevel::kInfo, "reloaded the TLS certificate %s", options_.tls.cert_file);
    } else {
      kept.push_back(absl::StrCat("TLS files kept as they were: ", status.message()));
    }
  }
  if (tokens_ != nullptr) {
    if (absl::StatusOr<size_t> tokens = tokens_->Reload(); tokens.ok()) {
      Log(LogLevel::kInfo, "reloaded %d tokens from %s", *tokens, options_.auth_tokens);
      WarnAboutTokenFile(options_.auth_tokens);
    } else {
      kept.push_back(absl::StrCat("tokens kept as they were: ", tokens.status().message()));
    }
  }
  if (kept.empty()) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrJoin(kept, "; "));
}

absl::Status Server::Shutdown() {
  if (shut_down_) return absl::OkStatus();
  shut_down_ = true;
  if (grpc_server_ != nullptr) {
    Log(LogLevel::kInfo, "shutting down: NOT_SERVING, %s grace for in-flight calls",
        absl::FormatDuration(options_.grace_period));
    grpc_server_->GetHealthCheckService()->SetServingStatus(false);
    // New connections are refused by the kernel from now on; gRPC ends the open ones.
    if (guard_ != nullptr) guard_->Stop();
    // Calls still running when 80% of the grace period is over stop and answer UNAVAILABLE
    // themselves; the rest of the grace period carries the answers out.
    context_->stop_at_unix_ns.store(absl::GetCurrentTimeNanos() +
                                    absl::ToInt64Nanoseconds(options_.grace_period * 0.8));
    // An open stream would wait for its client's next frame until gRPC cancels it at the end of
    // the grace period: it ends now, with a status its client can act on.
    open_streams_->EndAll(absl::UnavailableError(
        "the server is shutting down: the stream ends here (frames not yet answered were not "
        "identified); open a new one"));
    grpc_server_->Shutdown(std::chrono::system_clock::now() +
                           absl::ToChronoMilliseconds(options_.grace_period));
    grpc_server_->Wait();
  }
  if (trimmer_.joinable()) {
    stop_trimmer_.Notify();
    trimmer_.join();
  }
  if (pool_ != nullptr) pool_->Shutdown();
  if (sync_ != nullptr) sync_->Stop();
  metrics_http_.reset();
  absl::Status status = absl::OkStatus();
  if (store_ != nullptr) status = store_->Close();
  Log(LogLevel::kInfo, "stopped");
  return status;
}

}  // namespace iamri::server
