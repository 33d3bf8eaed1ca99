// Server metrics in the Prometheus text exposition format (version 0.0.4): calls by method and
// status code, call and per-frame latency histograms, frames by outcome, detections, and
// gauges read at scrape time (queue depth, busy workers, templates held).
//
// Thread-safety: all methods may be called from any thread.
#ifndef IAMRI_SERVER_METRICS_H_
#define IAMRI_SERVER_METRICS_H_

#include <array>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <utility>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace iamri::server {

// Upper bounds of the latency histogram buckets, seconds (plus +Inf).
inline constexpr std::array<double, 14> kLatencyBucketsSeconds = {
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0};

class Metrics {
 public:
  // Values sampled at scrape time.
  struct Gauges {
    int queue_depth = 0;   // Jobs waiting for a worker.
    int workers_busy = 0;  // Jobs being run.
    int workers = 0;
    int templates = 0;
    int connections_open = 0;       // Client connections the server holds.
    int64_t log_lines_suppressed = 0;  // Rejected calls' log lines left out (rate limit).
    int64_t admitted_request_bytes = 0;  // Request bytes of the calls queued or running.
  };

  // `gauges` is called at every scrape; it must be thread-safe and outlive this object.
  explicit Metrics(std::function<Gauges()> gauges);

  // One finished RPC (a stream counts once, when it ends); `seconds` is wall-clock.
  void RecordCall(absl::string_view method, absl::StatusCode code, double seconds);
  // One frame answered by `method` with `code` (OK or its error) after `seconds` (queue wait
  // and work), with `detections` found.
  void RecordFrame(absl::string_view method, absl::StatusCode code, double seconds, int detections);
  // One frame answered as skipped (stale).
  void RecordSkippedFrame(absl::string_view method);
  // One client connection closed at once by the connection limits, for `reason`
  // (ConnectionRefusalName).
  void RecordRefusedConnection(absl::string_view reason);

  std::string RenderPrometheus() const;

 private:
  struct Histogram {
    std::array<uint64_t, kLatencyBucketsSeconds.size()> buckets{};  // Not cumulative.
    uint64_t count = 0;
    double sum = 0.0;
    void Observe(double seconds);
  };

  const std::function<Gauges()> gauges_;
  mutable absl::Mutex mu_;
  std::map<std::pair<std::string, std::string>, uint64_t> calls_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, Histogram> call_latency_ ABSL_GUARDED_BY(mu_);
  std::map<std::pair<std::string, std::string>, uint64_t> frames_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, Histogram> frame_latency_ ABSL_GUARDED_BY(mu_);
  uint64_t detections_ ABSL_GUARDED_BY(mu_) = 0;
  std::map<std::string, uint64_t> refused_connections_ ABSL_GUARDED_BY(mu_);
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_METRICS_H_
