#include "server/observability/metrics.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace iamri::server {
namespace {

constexpr char kSkipped[] = "SKIPPED";

}  // namespace

void Metrics::Histogram::Observe(double seconds) {
  ++count;
  sum += seconds;
  for (size_t i = 0; i < kLatencyBucketsSeconds.size(); ++i) {
    if (seconds <= kLatencyBucketsSeconds[i]) {
      ++buckets[i];
      return;
    }
  }
}

Metrics::Metrics(std::function<Gauges()> gauges) : gauges_(std::move(gauges)) {}

void Metrics::RecordCall(absl::string_view method, absl::StatusCode code, double seconds) {
  absl::MutexLock lock(&mu_);
  ++calls_[{std::string(method), absl::StatusCodeToString(code)}];
  call_latency_[std::string(method)].Observe(seconds);
}

void Metrics::RecordFrame(absl::string_view method, absl::StatusCode code, double seconds,
                          int detections) {
  absl::MutexLock lock(&mu_);
  ++frames_[{std::string(method), absl::StatusCodeToString(code)}];
  frame_latency_[std::string(method)].Observe(seconds);
  detections_ += detections;
}

void Metrics::RecordSkippedFrame(absl::string_view method) {
  absl::MutexLock lock(&mu_);
  ++frames_[{std::string(method), kSkipped}];
}

void Metrics::RecordRefusedConnection(absl::string_view reason) {
  absl::MutexLock lock(&mu_);
  ++refused_connections_[std::string(reason)];
}

std::string Metrics::RenderPrometheus() const {
  const Gauges g = gauges_();
  std::string out;
  auto histograms = [&out](absl::string_view name, absl::string_view help,
                           const std::map<std::string, Histogram>& by_method) {
    absl::StrAppend(&out, "# HELP ", name, " ", help, "\n# TYPE ", name, " histogram\n");
    for (const auto& [method, h] : by_method) {
      uint64_t cumulative = 0;
      for (size_t i = 0; i < kLatencyBucketsSeconds.size(); ++i) {
        cumulative += h.buckets[i];
        absl::StrAppendFormat(&out, "%s_bucket{method=\"%s\",le=\"%g\"} %d\n", name, method,
                              kLatencyBucketsSeconds[i], cumulative);
      }
      absl::StrAppendFormat(&out, "%s_bucket{method=\"%s\",le=\"+Inf\"} %d\n", name, method,
                            h.count);
      absl::StrAppendFormat(&out, "%s_sum{method=\"%s\"} %.9g\n", name, method, h.sum);
      absl::StrAppendFormat(&out, "%s_count{method=\"%s\"} %d\n", name, method, h.count);
    }
  };
  auto gauge = [&out](absl::string_view name, absl::string_view help, int64_t value) {
    absl::StrAppend(&out, "# HELP ", name, " ", help, "\n# TYPE ", name, " gauge\n", name, " ",
                    value, "\n");
  };
  absl::MutexLock lock(&mu_);
  absl::StrAppend(&out,
                  "# HELP iamri_rpc_calls_total Finished RPCs by method and status code.\n"
                  "# TYPE iamri_rpc_calls_total counter\n");
  for (const auto& [key, count] : calls_) {
    absl::StrAppendFormat(&out, "iamri_rpc_calls_total{method=\"%s\",code=\"%s\"} %d\n", key.first,
                          key.second, count);
  }
  histograms("iamri_rpc_duration_seconds", "Wall-clock duration of finished RPCs.", call_latency_);
  absl::StrAppend(&out,
                  "# HELP iamri_frames_total Frames answered by method and outcome (a status "
                  "code, or SKIPPED for stale stream frames).\n"
                  "# TYPE iamri_frames_total counter\n");
  for (const auto& [key, count] : frames_) {
    absl::StrAppendFormat(&out, "iamri_frames_total{method=\"%s\",outcome=\"%s\"} %d\n", key.first,
                          key.second, count);
  }
  histograms("iamri_frame_duration_seconds",
             "Time from receiving a frame to its answer (queue wait and work).", frame_latency_);
  absl::StrAppend(&out,
                  "# HELP iamri_detections_total Template instances found in frames.\n"
                  "# TYPE iamri_detections_total counter\niamri_detections_total ",
                  detections_, "\n");
  gauge("iamri_queue_depth", "Jobs waiting for a worker.", g.queue_depth);
  gauge("iamri_workers_busy", "Workers running a job.", g.workers_busy);
  gauge("iamri_workers", "Worker threads.", g.workers);
  gauge("iamri_templates", "Templates held in memory.", g.templates);
  gauge("iamri_connections_open", "Client connections held (gRPC and health ports).",
        g.connections_open);
  gauge("iamri_admitted_request_bytes",
        "Request bytes held by the calls queued or running (at most half the memory quota).",
        g.admitted_request_bytes);
  absl::StrAppend(&out,
                  "# HELP iamri_connections_refused_total Client connections closed at once by "
                  "the connection limits, by reason (total, per_peer, descriptors).\n"
                  "# TYPE iamri_connections_refused_total counter\n");
  for (const auto& [reason, count] : refused_connections_) {
    absl::StrAppendFormat(&out, "iamri_connections_refused_total{reason=\"%s\"} %d\n", reason,
                          count);
  }
  absl::StrAppend(
      &out,
      "# HELP iamri_log_lines_suppressed_total Log lines of rejected calls left out "
      "by the log's rate limit (each call is still counted in iamri_rpc_calls_total).\n"
      "# TYPE iamri_log_lines_suppressed_total counter\niamri_log_lines_suppressed_total ",
      g.log_lines_suppressed, "\n");
  return out;
}

}  // namespace iamri::server
