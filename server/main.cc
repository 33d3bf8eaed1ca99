// iamri-server: reads the configuration (--config FILE, protobuf text format of
// iamri.v1.ServerConfig) and the flags into Server::Options, runs the server until SIGTERM or
// SIGINT, then shuts it down gracefully; SIGHUP reads the TLS files and the tokens file again.
// Flags may be spelled with dashes or underscores (--data-dir or --data_dir, one dash or two);
// each flag given on the command line, in a --flagfile (one flag a line, names with
// underscores: absl reads the file itself) or through --fromenv=NAME,... (the variable
// FLAGS_NAME) overrides the config field of its name.
#include <csignal>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/internal/parse.h"
#include "absl/flags/parse.h"
#include "absl/flags/reflection.h"
#include "absl/flags/usage.h"
#include "absl/flags/usage_config.h"
#include "absl/strings/match.h"
#include "absl/time/time.h"
#include "core/status_macros.h"
#include "server/observability/log.h"
#include "server/server.h"
#include "server/server_config.h"

namespace {
const iamri::server::Server::Options kDefaults;

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
constexpr bool kSanitized = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer)
constexpr bool kSanitized = true;
#else
constexpr bool kSanitized = false;
#endif
#else
constexpr bool kSanitized = false;
#endif
}  // namespace

ABSL_FLAG(std::string, config, "",
          "Configuration file: protobuf text format of iamri.v1.ServerConfig "
          "(proto/iamri/v1/server_config.proto), every server and identifier option; the flags "
          "below override it.");
ABSL_FLAG(std::string, listen, kDefaults.listen,
          "Address of the gRPC service (IPv4 or IPv6 literal); 0.0.0.0 in containers.");
ABSL_FLAG(int, port, kDefaults.port, "gRPC port; 0 picks a free one (logged at start).");
ABSL_FLAG(std::string, data_dir, kDefaults.data_dir,
          "Folder of the SQLite template store (created if missing) when --store is not given.");
ABSL_FLAG(std::string, store, kDefaults.store,
          "Template store: postgresql://USER@HOST:PORT/DB (shared by replicas) or sqlite:PATH; "
          "empty for the SQLite store in --data-dir.");
ABSL_FLAG(absl::Duration, resync_interval, kDefaults.resync_interval,
          "Shared store: full comparison with the database besides its change notices, e.g. 30s.");
ABSL_FLAG(int, workers, kDefaults.workers,
          "Worker threads; 0 means one per CPU the process may use (its cores within its "
          "cgroup's CPU quota, e.g. a container's CPU limit).");
ABSL_FLAG(int, queue_depth, kDefaults.queue_depth,
          "Jobs that may wait for a worker; beyond, calls get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int, max_jobs_per_peer, kDefaults.max_jobs_per_peer,
          "Calls of one client address queued or running at once; beyond, RESOURCE_EXHAUSTED at "
          "once. 0: a quarter of --workers + --queue-depth.");
ABSL_FLAG(bool, split_frames, kDefaults.split_frames,
          "Run a frame's parts (pyramid levels, templates, second-look regions) on the idle "
          "workers too, when there are any (lower latency with fewer frames in flight than "
          "workers); --nosplit-frames: one worker per frame.");
ABSL_FLAG(int64_t, warm_heap_bytes, kDefaults.warm_heap_bytes,
          "Heap each worker faults in at start, so that the first frames pay no page faults; "
          "bytes, 0: none. Stays resident.");
ABSL_FLAG(int64_t, max_frame_bytes, kDefaults.max_frame_bytes,
          "Largest encoded frame or raw pixel buffer, bytes.");
ABSL_FLAG(int64_t, max_frame_pixels, kDefaults.max_frame_pixels,
          "Largest width * height of a frame or template image, pixels.");
ABSL_FLAG(int, max_templates, kDefaults.max_templates, "Templates held at most.");
ABSL_FLAG(absl::Duration, grace_period, kDefaults.grace_period,
          "Time in-flight calls get to finish at shutdown, e.g. 10s.");
ABSL_FLAG(std::string, metrics_listen, kDefaults.metrics_listen,
          "Address of the Prometheus /metrics endpoint (IPv4 or IPv6 literal).");
ABSL_FLAG(int, metrics_port, kDefaults.metrics_port,
          "Port of the Prometheus /metrics endpoint; 0 picks a free one, -1 disables it.");
ABSL_FLAG(int, stream_read_ahead, kDefaults.stream_read_ahead,
          "IdentifyStream: frames read ahead of the one being worked on.");
ABSL_FLAG(int, batch_max_in_flight, kDefaults.batch_max_in_flight,
          "Frames of one BatchIdentify call in the work queue at once; 0 means --workers.");
ABSL_FLAG(int, max_concurrent_streams, kDefaults.max_concurrent_streams,
          "Calls (HTTP/2 streams) one client connection may have open at once; more wait.");
ABSL_FLAG(int64_t, memory_quota_bytes, kDefaults.memory_quota_bytes,
          "Memory for requests, bytes: half for gRPC's connection buffers and messages (a "
          "resource quota), half for the requests of the calls queued or running (beyond, "
          "RESOURCE_EXHAUSTED).");
ABSL_FLAG(int, max_connections, kDefaults.max_connections,
          "Client connections held at once (gRPC and health ports); beyond, new ones are closed "
          "at once. 0: three quarters of the file descriptor limit (ulimit -n, raised to the "
          "hard limit at start).");
ABSL_FLAG(int, max_connections_per_peer, kDefaults.max_connections_per_peer,
          "Connections held at once from one peer address; 0: a quarter of --max-connections. "
          "Behind a proxy that gives every client its own address this may be raised.");
ABSL_FLAG(absl::Duration, handshake_timeout, kDefaults.handshake_timeout,
          "Time a new connection has to finish its TLS handshake and HTTP/2 settings, e.g. 10s.");
ABSL_FLAG(absl::Duration, max_connection_idle, kDefaults.max_connection_idle,
          "A connection without a call for this long is closed (clients connect again at their "
          "next call), giving back its place and buffers, e.g. 30s; 0: never.");
ABSL_FLAG(bool, reflection, kDefaults.reflection,
          "Serve gRPC server reflection (grpcurl); --noreflection or --reflection=false: not.");
ABSL_FLAG(std::string, tls_cert, kDefaults.tls.cert_file,
          "TLS: PEM certificate chain of the server (with --tls-key); reloaded on SIGHUP.");
ABSL_FLAG(std::string, tls_key, kDefaults.tls.key_file, "TLS: PEM private key of --tls-cert.");
ABSL_FLAG(std::string, tls_client_ca, kDefaults.tls.client_ca_file,
          "Mutual TLS: PEM CA certificate(s); clients must present a certificate it signed.");
ABSL_FLAG(int, health_port, kDefaults.health_port,
          "With TLS: a plaintext port (on --listen) serving only the health service, for probes "
          "that cannot speak TLS (Kubernetes' gRPC probes); -1: none, 0 picks a free one.");
ABSL_FLAG(std::string, auth_tokens, kDefaults.auth_tokens,
          "Role tokens file, lines `ROLE SHA256HEX [NAME]` (reader or admin, the hex SHA-256 of "
          "the bearer token); reloaded on SIGHUP. Empty: no tokens needed.");
ABSL_FLAG(std::string, log_level, "info", "debug, info, warning or error.");
ABSL_FLAG(std::string, log_format, "text",
          "text, or json: one JSON object per line (one line per request, with its request id).");
ABSL_FLAG(std::string, preset, "default",
          "The identifier's configuration: default, or paper (the paper as published); the "
          "config's identifier fields change it.");

namespace {

bool IsServerFlagFile(absl::string_view file) { return absl::EndsWith(file, "server/main.cc"); }

// absl flags are identifiers: --data-dir (or -data-dir) becomes --data_dir.
std::vector<std::string> Underscored(int argc, char** argv) {
  std::vector<std::string> args(argv, argv + argc);
  for (std::string& arg : args) {
    if (arg == "--") break;
    if (arg.size() < 2 || arg[0] != '-') continue;
    for (size_t i = arg[1] == '-' ? 2 : 1; i < arg.size() && arg[i] != '='; ++i) {
      if (arg[i] == '-') arg[i] = '_';
    }
  }
  return args;
}

// True when the flag `name` was set by the parse: on the command line (--name, -name, --noname),
// in a --flagfile or through --fromenv / --tryfromenv. (absl 20220623 answers this only in
// flags_internal; the public CommandLineFlag does not say where a value came from.)
bool GivenFlag(absl::string_view name) {
  return absl::flags_internal::WasPresentOnCommandLine(name);
}

// The config file (if any) with every flag given written over it.
absl::StatusOr<iamri::v1::ServerConfig> ConfigWithFlags() {
  iamri::v1::ServerConfig config;
  if (!absl::GetFlag(FLAGS_config).empty()) {
    IAMRI_ASSIGN_OR_RETURN(config, iamri::server::ReadServerConfig(absl::GetFlag(FLAGS_config)));
  }
  for (const auto& [name, flag] : absl::GetAllFlags()) {
    if (!IsServerFlagFile(flag->Filename()) || !GivenFlag(name) || name == "config") continue;
    absl::Status status = iamri::server::SetConfigField(name, flag->CurrentValue(), &config);
    // A flag that is no config field is applied by its own code.
    if (!status.ok() && !absl::IsNotFound(status)) return status;
  }
  return config;
}

}  // namespace

int main(int argc, char** argv) {
  // Block the stop and reload signals before any thread starts (the library-output reader below
  // and the server's threads inherit this mask: a thread started earlier would take a SIGTERM
  // with its default action and kill the process), and take them synchronously at the end.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  absl::FlagsUsageConfig usage;
  usage.contains_help_flags = IsServerFlagFile;
  usage.contains_helpshort_flags = IsServerFlagFile;
  absl::SetFlagsUsageConfig(usage);
  absl::SetProgramUsageMessage(
      "Serves IAMRI robot-module identification over gRPC.\n"
      "Usage: iamri-server [--config=FILE] [--data-dir=DIR | "
      "--store=postgresql://USER@HOST:PORT/DB]\n"
      "                    [--port=50051] [--listen=127.0.0.1] ...");
  std::vector<std::string> args = Underscored(argc, argv);
  std::vector<char*> arg_pointers;
  for (std::string& arg : args) arg_pointers.push_back(arg.data());
  absl::ParseCommandLine(static_cast<int>(arg_pointers.size()), arg_pointers.data());

  absl::StatusOr<iamri::v1::ServerConfig> config = ConfigWithFlags();
  absl::StatusOr<iamri::server::ServerSettings> settings =
      config.ok() ? iamri::server::ToServerSettings(*config) : config.status();
  if (!settings.ok()) {
    std::fprintf(stderr, "iamri-server: %s\n", std::string(settings.status().message()).c_str());
    return 2;
  }
  iamri::server::SetLogLevel(settings->log_level);
  iamri::server::SetLogFormat(settings->log_format);
  // Sanitizer builds keep stderr as it is: their reports, written there at any moment up to the
  // process's exit, must reach it whole.
  if (!kSanitized) {
    if (absl::Status captured = iamri::server::CaptureLibraryOutput(); !captured.ok()) {
      iamri::server::Log(iamri::server::LogLevel::kWarning,
                         "library messages stay on stderr as they are: %s", captured.ToString());
    }
  }

  absl::StatusOr<std::unique_ptr<iamri::server::Server>> server =
      iamri::server::Server::Start(settings->server);
  if (!server.ok()) {
    iamri::server::Log(iamri::server::LogLevel::kError, "cannot start: %s",
                       server.status().ToString());
    return 1;
  }
  int signal = 0;
  while (sigwait(&signals, &signal) == 0 && signal == SIGHUP) {
    iamri::server::Log(iamri::server::LogLevel::kInfo, "received SIGHUP");
    if (absl::Status status = (*server)->Reload(); !status.ok()) {
      iamri::server::Log(iamri::server::LogLevel::kError, "reload: %s",
                         status.ToString());
    }
  }
  iamri::server::Log(iamri::server::LogLevel::kInfo, "received %s",
                     signal == SIGTERM ? "SIGTERM" : "SIGINT");
  if (absl::Status status = (*server)->Shutdown(); !status.ok()) {
    iamri::server::Log(iamri::server::LogLevel::kError, "shutdown: %s", status.ToString());
    return 1;
  }
  return 0;
}
