// `iamri load`: N concurrent IdentifyStream calls at F frames/s each for S seconds.
#include <chrono>
#include <iostream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <thread>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "client/cli_common.h"
#include "client/commands.h"
#include "client/json.h"
#include "core/timing.h"

namespace iamri::cli {
namespace {

constexpr char kLoadUsage[] =
    "usage: iamri load [--server HOST:PORT] [--clients N] [--fps F] [--duration S] [--raw]\n"
    "                  [--no-skip-stale] [--full-frames inline|deferred] [--no-tracking]\n"
    "                  [--aligned] [--template-id ID ...] [--json] FRAMES...\n"
    "  A bounded load generator: N concurrent IdentifyStream calls (default 1), each sending\n"
    "  the frames in turn at F frames/s (default 30) for S seconds (default 10), then it stops\n"
    "  and reports achieved frames/s, latency percentiles, errors by status code, skipped\n"
    "  frames, and the server's milliseconds of frames identified whole and of frames its\n"
    "  tracks followed alone. --raw sends decoded pixels instead of the files' encoded bytes.\n"
    "  Like a real-time module controller, the streams let the server skip stale frames;\n"
    "  --no-skip-stale makes it queue every frame instead (latency then grows without bound\n"
    "  under overload). For the same reason the server identifies the streams' whole frames\n"
    "  apart, on its spare CPU, and answers every frame by its tracks (--full-frames deferred,\n"
    "  the default here; see iamri stream); --full-frames inline identifies them in their own\n"
    "  frame's answer; --no-tracking identifies every frame whole, with no tracks (as iamri\n"
    "  stream --no-tracking does). The streams' frames are spread evenly over each period\n"
    "  (stream i sends i/N of a period after stream 0), as independent cameras' frames are;\n"
    "  --aligned sends every stream's frame at the same instant (the worst case of a burst).\n";

// Time every stream gets, after its last frame was sent, to answer the frames in flight.
constexpr absl::Duration kDrainGrace = absl::Seconds(30);

struct LoadArgs {
  GlobalFlags flags;
  int clients = 1;
  double fps = 30.0;
  double duration_s = 10.0;
  bool raw = false;
  bool skip_stale = true;
  bool defer_full_frames = true;
  bool tracking = true;
  bool aligned = false;  // Every stream sends at the same instants (else spread over a period).
  client::IdentifyOptions identify;
  std::vector<std::string> frames;
};

// Counters of all streams; thread-safe.
class LoadStats {
 public:
  void Answered(const client::FrameOutcome& outcome, double latency_ms) {
    absl::MutexLock lock(&mu_);
    if (!outcome.status.ok()) {
      ++errors_[absl::StatusCodeToString(outcome.status.code())];
    } else if (outcome.skipped) {
      ++skipped_;
    } else {
      ++identified_;
      latency_.Add(latency_ms);
      // Only a whole-frame identification extracts the frame's features.
      const IdentifyResult& r = outcome.result;
      (r.frame_features > 0 ? whole_ms_ : followed_ms_).Add(r.timings.total_ms);
      decode_ms_.Add(r.timings.decode_ms);
      detections_ += r.detections.size();
      for (const Detection& d : r.detections) tracked_detections_ += d.tracked ? 1 : 0;
    }
    last_answer_ = Clock::now();
  }
  void Sent() {
    absl::MutexLock lock(&mu_);
    ++sent_;
  }
  void NotSent() {
    absl::MutexLock lock(&mu_);
    ++not_sent_;
  }
  void CallFailed(const absl::Status& status, uint64_t unanswered) {
    absl::MutexLock lock(&mu_);
    errors_[absl::StatusCodeToString(status.code())] += unanswered;
    if (first_call_error_.ok()) first_call_error_ = status;
  }

  // Prints the report; returns the exit code.
  int Report(const LoadArgs& args, Clock::time_point start, const std::string& frame_kind,
             std::ostream& out) const {
    absl::MutexLock lock(&mu_);
    const double elapsed_s =
        std::chrono::duration<double>(std::max(last_answer_, start) - start).count();
    const double achieved = elapsed_s > 0.0 ? identified_ / elapsed_s : 0.0;
    uint64_t error_count = 0;
    std::string errors_text;
    Json errors_json = Json::object();
    for (const auto& [code, n] : errors_) {
      error_count += n;
      absl::StrAppend(&errors_text, errors_text.empty() ? "" : ", ", code, " ", n);
      errors_json[code] = n;
    }
    if (args.flags.json) {
      Json summary;
      summary["clients"] = args.clients;
      summary["fps_per_client"] = args.fps;
      summary["aligned"] = args.aligned;
      summary["tracking"] = args.tracking;
      summary["duration_s"] = args.duration_s;
      summary["frames"] = frame_kind;
      summary["sent"] = sent_;
      summary["identified"] = identified_;
      summary["skipped"] = skipped_;
      summary["not_sent"] = not_sent_;
      summary["achieved_fps"] = achieved;
      summary["latency_ms"] = latency_.JsonObject();
      summary["whole_frames"] = whole_ms_.count();
      summary["whole_frame_server_ms"] = whole_ms_.JsonObject();
      summary["followed_frames"] = followed_ms_.count();
      summary["followed_frame_server_ms"] = followed_ms_.JsonObject();
      summary["decode_ms"] = decode_ms_.JsonObject();
      summary["detections"] = detections_;
      summary["tracked_detections"] = tracked_detections_;
      summary["errors"] = std::move(errors_json);
      out << JsonLine(summary) << "\n";
    } else {
      out << absl::StrFormat(
          "load: %d client(s) x %g frames/s for %g s, %s frames, %s\n"
          "  sent %d, identified %d, skipped by the server %d, not sent (client behind) %d\n"
          "  achieved %.1f frames/s (offered %.1f)\n"
          "  latency (send to answer): %s\n"
          "  server: %d frames identified whole in their answer (%s), %d followed by their\n"
          "    tracks only (%s);\n"
          "    decode %s; %d detections, %d of them tracked\n"
          "  errors: %s\n",
          args.clients, args.fps, args.duration_s, frame_kind,
          args.aligned ? "sent at the same instants" : "spread over each period", sent_,
          identified_, skipped_, not_sent_, achieved, args.clients * args.fps, latency_.Summary(),
          whole_ms_.count(), whole_ms_.Summary(), followed_ms_.count(), followed_ms_.Summary(),
          decode_ms_.Summary(), detections_, tracked_detections_,
          errors_text.empty() ? "none" : errors_text);
    }
    if (!first_call_error_.ok()) {
      std::cerr << "iamri: load: " << Explain(first_call_error_, args.flags.server) << "\n";
    }
    return error_count == 0 ? kExitOk : kExitFailed;
  }

 private:
  mutable absl::Mutex mu_;
  uint64_t sent_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t not_sent_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t identified_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t skipped_ ABSL_GUARDED_BY(mu_) = 0;
  std::map<std::string, uint64_t> errors_ ABSL_GUARDED_BY(mu_);
  LatencyStats latency_ ABSL_GUARDED_BY(mu_);
  // The server's own milliseconds (decode excluded) of the frames identified whole and of
  // those its tracks followed alone, and its decode milliseconds.
  LatencyStats whole_ms_ ABSL_GUARDED_BY(mu_);
  LatencyStats followed_ms_ ABSL_GUARDED_BY(mu_);
  LatencyStats decode_ms_ ABSL_GUARDED_BY(mu_);
  uint64_t detections_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t tracked_detections_ ABSL_GUARDED_BY(mu_) = 0;
  Clock::time_point last_answer_ ABSL_GUARDED_BY(mu_);
  absl::Status first_call_error_ ABSL_GUARDED_BY(mu_);
};

// One stream: a paced writer thread and this thread reading the answers.
void RunClient(const LoadArgs& args, int index, const std::vector<client::Frame>& frames,
               Clock::time_point start, client::Client& client, LoadStats& stats) {
  const auto period =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / args.fps));
  const auto end = start + std::chrono::duration_cast<Clock::duration>(
                               std::chrono::duration<double>(args.duration_s));
  const auto phase = args.aligned ? Clock::duration::zero() : period * index / args.clients;
  const uint64_t ticks = static_cast<uint64_t>(args.duration_s * args.fps);
  client::StreamOptions options;
  options.skip_stale = args.skip_stale;
  options.defer_full_frames = args.defer_full_frames;
  options.tracking = args.tracking;
  options.deadline = args.flags.deadline_given ? args.flags.deadline
                                               : absl::Seconds(args.duration_s) + kDrainGrace;
  absl::StatusOr<std::unique_ptr<client::Stream>> stream = client.OpenStream(options);
  if (!stream.ok()) {
    stats.CallFailed(stream.status(), ticks);
    return;
  }
  absl::Mutex mu;
  std::map<uint64_t, Clock::time_point> sent_at;  // Guarded by mu.
  std::thread writer([&] {
    for (uint64_t k = 0; k < ticks; ++k) {
      const Clock::time_point due = start + phase + period * k;
      if (due >= end) break;
      // A writer held up by flow control drops the ticks it missed by more than a period.
      if (Clock::now() > due + period) {
        stats.NotSent();
        continue;
      }
      std::this_thread::sleep_until(due);
      {
        absl::MutexLock lock(&mu);
        sent_at[k] = Clock::now();
      }
      const client::Frame& frame = frames[(k + index) % frames.size()];
      if (!(*stream)->Write(k, frame, args.identify).ok()) break;
      stats.Sent();
    }
    (*stream)->WritesDone().IgnoreError();
  });
  while (std::optional<client::FrameOutcome> outcome = (*stream)->Read()) {
    Clock::time_point sent;
    {
      absl::MutexLock lock(&mu);
      auto it = sent_at.find(outcome->frame_id);
      if (it == sent_at.end()) continue;
      sent = it->second;
      sent_at.erase(it);
    }
    stats.Answered(*outcome, MillisecondsSince(sent));
  }
  writer.join();
  const absl::Status finished = (*stream)->Finish();
  if (!finished.ok()) {
    absl::MutexLock lock(&mu);
    stats.CallFailed(finished, sent_at.size());
  }
}

}  // namespace

int RunLoad(const std::vector<std::string>& argv) {
  LoadArgs args;
  args.flags = DefaultGlobalFlags();
  ArgReader reader(argv);
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &args.flags)) continue;
    if (arg == "--clients") {
      reader.IntValue(arg, 1, &args.clients);
    } else if (arg == "--fps") {
      reader.DoubleValue(arg, 0.0, &args.fps);
    } else if (arg == "--duration") {
      reader.DoubleValue(arg, 0.0, &args.duration_s);
    } else if (arg == "--raw") {
      args.raw = true;
    } else if (arg == "--no-skip-stale") {
      args.skip_stale = false;
    } else if (arg == "--full-frames") {
      reader.FullFramesValue(arg, &args.defer_full_frames);
    } else if (arg == "--no-tracking") {
      args.tracking = false;
    } else if (arg == "--aligned") {
      args.aligned = true;
    } else if (arg == "--template-id") {
      std::string id;
      if (reader.Value(arg, &id)) args.identify.template_ids.push_back(id);
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kLoadUsage;
      return kExitOk;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      args.frames.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kLoadUsage);
  if (args.frames.empty()) return UsageError("load needs at least one frame file", kLoadUsage);
  if (args.fps <= 0.0 || args.duration_s <= 0.0) {
    return UsageError("--fps and --duration must be positive", kLoadUsage);
  }

  std::vector<client::Frame> frames;
  cv::Size size;
  for (const std::string& path : args.frames) {
    absl::StatusOr<std::string> bytes = ReadFileBytes(path);
    if (!bytes.ok()) {
      std::cerr << "iamri: load: " << bytes.status().message() << "\n";
      return kExitFailed;
    }
    const cv::Mat image = DecodeImageBytes(*bytes, cv::IMREAD_COLOR);
    if (image.empty()) {
      std::cerr << "iamri: load: cannot decode " << path << " as an image\n";
      return kExitFailed;
    }
    size = image.size();
    frames.push_back(args.raw ? client::Frame::Pixels(image)
                              : client::Frame::Encoded(*std::move(bytes)));
  }
  std::unique_ptr<client::Client> client = ConnectOrReport(args.flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  if (absl::StatusOr<client::ServingStatus> health = client->Health(); !health.ok()) {
    std::cerr << "iamri: load: " << Explain(health.status(), args.flags.server) << "\n";
    return ExitCodeFor(health.status());
  }

  LoadStats stats;
  const Clock::time_point start = Clock::now();
  std::vector<std::thread> clients;
  for (int i = 0; i < args.clients; ++i) {
    clients.emplace_back([&, i] { RunClient(args, i, frames, start, *client, stats); });
  }
  for (std::thread& t : clients) t.join();
  const std::string frame_kind =
      absl::StrCat(size.width, "x", size.height, args.raw ? " raw BGR" : " encoded");
  return stats.Report(args, start, frame_kind, std::cout);
}

}  // namespace iamri::cli
