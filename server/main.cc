// iamri-server: parses the command line into Server::Options, runs the server until SIGTERM or
// SIGINT, then shuts it down gracefully. Flags may be spelled with dashes or underscores
// (--data-dir or --data_dir).
#include <csignal>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/time/time.h"
#include "core/identifier.h"
#include "server/log.h"
#include "server/server.h"

namespace {
const iamri::server::Server::Options kDefaults;
}  // namespace

ABSL_FLAG(std::string, listen, kDefaults.listen,
          "Address to listen on (IPv4 or IPv6 literal); 0.0.0.0 in containers.");
ABSL_FLAG(int, port, kDefaults.port, "gRPC port; 0 picks a free one (logged at start).");
ABSL_FLAG(std::string, data_dir, kDefaults.data_dir,
          "Folder of the SQLite template store (created if missing) when --store is not given.");
ABSL_FLAG(std::string, store, kDefaults.store,
          "Template store: postgresql://USER@HOST:PORT/DB (shared by replicas) or sqlite:PATH; "
          "empty for the SQLite store in --data-dir.");
ABSL_FLAG(absl::Duration, resync_interval, kDefaults.resync_interval,
          "Shared store: full comparison with the database besides its change notices, e.g. 30s.");
ABSL_FLAG(int, workers, kDefaults.workers, "Worker threads; 0 means one per core.");
ABSL_FLAG(int, queue_depth, kDefaults.queue_depth,
          "Jobs that may wait for a worker; beyond, calls get RESOURCE_EXHAUSTED.");
ABSL_FLAG(int64_t, max_frame_bytes, kDefaults.max_frame_bytes,
          "Largest encoded frame or raw pixel buffer, bytes.");
ABSL_FLAG(int64_t, max_frame_pixels, kDefaults.max_frame_pixels,
          "Largest width * height of a frame or template image, pixels.");
ABSL_FLAG(int, max_templates, kDefaults.max_templates, "Templates held at most.");
ABSL_FLAG(absl::Duration, grace_period, kDefaults.grace_period,
          "Time in-flight calls get to finish at shutdown, e.g. 10s.");
ABSL_FLAG(int, metrics_port, kDefaults.metrics_port,
          "Port of the Prometheus /metrics endpoint; 0 picks a free one, -1 disables it.");
ABSL_FLAG(int, batch_max_in_flight, kDefaults.batch_max_in_flight,
          "Frames of one BatchIdentify call in the work queue at once; 0 means --workers.");
ABSL_FLAG(std::string, log_level, "info", "debug, info, warning or error.");
ABSL_FLAG(std::string, preset, "default",
          "The identifier's configuration: default, or paper (the paper as published).");

int main(int argc, char** argv) {
  // absl flags are identifiers: accept --data-dir for --data_dir.
  std::vector<std::string> args(argv, argv + argc);
  std::vector<char*> argv_underscored;
  for (std::string& arg : args) {
    if (arg.rfind("--", 0) == 0) {
      for (size_t i = 2; i < arg.size() && arg[i] != '='; ++i) {
        if (arg[i] == '-') arg[i] = '_';
      }
    }
    argv_underscored.push_back(arg.data());
  }
  absl::SetProgramUsageMessage(
      "Serves IAMRI robot-module identification over gRPC.\n"
      "Usage: iamri-server [--data-dir=DIR | --store=postgresql://USER@HOST:PORT/DB] [--port=50051]\n"
      "                    [--listen=127.0.0.1] ...");
  absl::ParseCommandLine(static_cast<int>(argv_underscored.size()), argv_underscored.data());

  absl::StatusOr<iamri::server::LogLevel> level =
      iamri::server::ParseLogLevel(absl::GetFlag(FLAGS_log_level));
  if (!level.ok()) {
    std::fprintf(stderr, "iamri-server: %s\n", std::string(level.status().message()).c_str());
    return 2;
  }
  iamri::server::SetLogLevel(*level);

  iamri::server::Server::Options options;
  absl::StatusOr<iamri::IdentifierOptions> preset =
      iamri::IdentifierOptions::Preset(absl::GetFlag(FLAGS_preset));
  if (!preset.ok()) {
    std::fprintf(stderr, "iamri-server: %s\n", std::string(preset.status().message()).c_str());
    return 2;
  }
  options.identifier = *preset;
  options.listen = absl::GetFlag(FLAGS_listen);
  options.port = absl::GetFlag(FLAGS_port);
  options.data_dir = absl::GetFlag(FLAGS_data_dir);
  options.store = absl::GetFlag(FLAGS_store);
  options.resync_interval = absl::GetFlag(FLAGS_resync_interval);
  options.workers = absl::GetFlag(FLAGS_workers);
  options.queue_depth = absl::GetFlag(FLAGS_queue_depth);
  options.max_frame_bytes = absl::GetFlag(FLAGS_max_frame_bytes);
  options.max_frame_pixels = absl::GetFlag(FLAGS_max_frame_pixels);
  options.max_templates = absl::GetFlag(FLAGS_max_templates);
  options.grace_period = absl::GetFlag(FLAGS_grace_period);
  options.metrics_port = absl::GetFlag(FLAGS_metrics_port);
  options.batch_max_in_flight = absl::GetFlag(FLAGS_batch_max_in_flight);

  // Block the stop signals in every thread (the server's threads inherit this mask) and take
  // them synchronously below.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGTERM);
  sigaddset(&stop_signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  absl::StatusOr<std::unique_ptr<iamri::server::Server>> server =
      iamri::server::Server::Start(options);
  if (!server.ok()) {
    iamri::server::Log(iamri::server::LogLevel::kError, "cannot start: %s",
                       server.status().ToString());
    return 1;
  }
  int signal = 0;
  sigwait(&stop_signals, &signal);
  iamri::server::Log(iamri::server::LogLevel::kInfo, "received %s",
                     signal == SIGTERM ? "SIGTERM" : "SIGINT");
  if (absl::Status status = (*server)->Shutdown(); !status.ok()) {
    iamri::server::Log(iamri::server::LogLevel::kError, "shutdown: %s", status.ToString());
    return 1;
  }
  return 0;
}
