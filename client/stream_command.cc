// `iamri stream`: a video file or camera through IdentifyStream at the source rate.
#include <chrono>
#include <filesystem>
#include <iostream>
#include <map>
#include <opencv2/videoio.hpp>
#include <optional>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "client/annotate.h"
#include "client/cli_common.h"
#include "client/commands.h"
#include "client/json.h"
#include "core/timing.h"

namespace iamri::cli {
namespace {

constexpr char kStreamUsage[] =
    "usage: iamri stream [--server HOST:PORT] [--fps F] [--max-frames N] [--skip-stale]\n"
    "                    [--annotate-video OUT.avi] [--template-id ID ...] [--max-instances N]\n"
    "                    [--camera [fisheye:]fx,fy,cx,cy[,k...] | --camera-file YAML]\n"
    "                    [--module-id ID ...] [--camera-mount r11,...,r33,tx,ty,tz]\n"
    "                    [--no-tracking]\n"
    "                    [--full-frame-every N] [--full-frames inline|deferred] [--json]\n"
    "                    VIDEO|DEVICE\n"
    "  Sends the frames of a video file (or camera number DEVICE) over IdentifyStream at the\n"
    "  source's frame rate (or --fps F; 0 sends as fast as the server takes them) and prints\n"
    "  one line per frame and a summary. The server follows each module from frame to frame\n"
    "  (track ids; the whole frame identified at least every N frames, server default 15);\n"
    "  --no-tracking identifies every frame whole. --full-frames deferred answers every frame\n"
    "  by its tracks alone and identifies the whole frames apart, on the server's spare CPU\n"
    "  (a live camera's choice: no answer waits for a whole frame; new modules show up that\n"
    "  much later); inline (the default) identifies them in their own frame's answer.\n";

// Frame rate used when the source does not report one (many cameras), frames per second.
constexpr double kFallbackFps = 30.0;
// Codec of --annotate-video (Motion JPEG, readable by every OpenCV build and most players).
const int kAnnotateFourcc = cv::VideoWriter::fourcc('M', 'J', 'P', 'G');

struct StreamArgs {
  GlobalFlags flags;
  double fps = -1.0;   // < 0: the source's rate; 0: unpaced.
  int max_frames = 0;  // 0: the whole source.
  bool skip_stale = false;
  bool tracking = true;
  int full_frame_every = 0;    // 0: the server's default.
  bool defer_full_frames = false;
  std::string annotate_video;  // Empty: none.
  client::IdentifyOptions identify;
  std::string source;
};

std::string DetectionsText(const std::vector<Detection>& detections) {
  if (detections.empty()) return "nothing";
  std::string out;
  for (size_t i = 0; i < detections.size(); ++i) {
    const Detection& d = detections[i];
    absl::StrAppendFormat(&out, "%s%s", i > 0 ? ", " : "", d.template_id);
    if (d.track_id > 0) {
      absl::StrAppendFormat(&out, " #%d %s", d.track_id, d.tracked ? "tracked" : "detected");
    }
    absl::StrAppendFormat(&out, " at (%.1f, %.1f) score %.2f", d.center.x, d.center.y, d.score);
  }
  return out;
}

std::string OutcomeJson(const client::FrameOutcome& o, double latency_ms) {
  if (!o.status.ok()) {
    return absl::StrCat("{\"frame_id\":", o.frame_id,
                        ",\"ok\":false,\"error\":", JsonString(std::string(o.status.message())),
                        "}");
  }
  std::string detections;
  for (size_t i = 0; i < o.result.detections.size(); ++i) {
    absl::StrAppend(&detections, i > 0 ? "," : "", DetectionJson(o.result.detections[i]));
  }
  return absl::StrCat("{\"frame_id\":", o.frame_id,
                      ",\"ok\":true,\"skipped\":", o.skipped ? "true" : "false",
                      ",\"detections\":[", detections, "],\"latency_ms\":", JsonNumber(latency_ms),
                      ",\"timing_ms\":", TimingsJson(o.result.timings), "}");
}

// Frames sent and not yet answered: send time, and the picture when a video is annotated.
class Pending {
 public:
  void Add(uint64_t id, cv::Mat frame) {
    absl::MutexLock lock(&mu_);
    entries_[id] = {Clock::now(), std::move(frame)};
  }
  // Removes the entry of `id`; false when there is none.
  bool Take(uint64_t id, Clock::time_point* sent, cv::Mat* frame) {
    absl::MutexLock lock(&mu_);
    auto it = entries_.find(id);
    if (it == entries_.end()) return false;
    *sent = it->second.sent;
    *frame = std::move(it->second.frame);
    entries_.erase(it);
    return true;
  }
  void SetSent(uint64_t count) {
    absl::MutexLock lock(&mu_);
    sent_ = count;
  }
  uint64_t sent() const {
    absl::MutexLock lock(&mu_);
    return sent_;
  }

 private:
  struct Entry {
    Clock::time_point sent;
    cv::Mat frame;
  };
  mutable absl::Mutex mu_;
  std::map<uint64_t, Entry> entries_ ABSL_GUARDED_BY(mu_);
  uint64_t sent_ ABSL_GUARDED_BY(mu_) = 0;
};

// Parses the command line into `args`; an exit code when the command ends here (usage, --help).
std::optional<int> ParseStreamArgs(const std::vector<std::string>& argv, StreamArgs* args) {
  args->flags = DefaultGlobalFlags();
  std::vector<std::string> positional;
  ArgReader reader(argv);
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &args->flags) || reader.IdentifyOption(arg, &args->identify)) continue;
    if (arg == "--fps") {
      reader.DoubleValue(arg, 0.0, &args->fps);
    } else if (arg == "--max-frames") {
      reader.IntValue(arg, 1, &args->max_frames);
    } else if (arg == "--skip-stale") {
      args->skip_stale = true;
    } else if (arg == "--no-tracking") {
      args->tracking = false;
    } else if (arg == "--full-frame-every") {
      reader.IntValue(arg, 1, &args->full_frame_every);
    } else if (arg == "--full-frames") {
      reader.FullFramesValue(arg, &args->defer_full_frames);
    } else if (arg == "--annotate-video") {
      reader.Value(arg, &args->annotate_video);
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kStreamUsage;
      return kExitOk;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      positional.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kStreamUsage);
  if (positional.size() != 1) return UsageError("stream needs one VIDEO or DEVICE", kStreamUsage);
  args->source = positional[0];
  args->identify.include_inlier_pairs = !args->annotate_video.empty();
  return std::nullopt;
}

// Opens the video file or camera number `source`; false (reported) when it cannot be read.
bool OpenCapture(const std::string& source, cv::VideoCapture* capture) {
  int device = 0;
  if (absl::SimpleAtoi(source, &device) && !std::filesystem::exists(source)) {
    capture->open(device);
  } else if (!std::filesystem::exists(source)) {
    std::cerr << "iamri: stream: no such file: " << source << "\n";
    return false;
  } else {
    capture->open(source);
  }
  if (!capture->isOpened()) {
    std::cerr << "iamri: stream: cannot open " << source
              << " as a video or camera (OpenCV's videoio reads AVI, MP4, ... and /dev/videoN)\n";
    return false;
  }
  return true;
}

// Writer thread: the frames of `capture` at `fps` (0: unpaced) until the source ends,
// --max-frames or Ctrl-C.
void WriteFrames(const StreamArgs& args, double fps, Clock::time_point start,
                 cv::VideoCapture* capture, client::Stream* stream, Pending* pending) {
  const bool keep_frames = !args.annotate_video.empty();
  uint64_t id = 0;
  cv::Mat frame;
  while ((args.max_frames == 0 || id < static_cast<uint64_t>(args.max_frames)) &&
         Interrupts() == 0 && capture->read(frame) && !frame.empty()) {
    if (fps > 0.0) {
      std::this_thread::sleep_until(start + std::chrono::duration_cast<Clock::duration>(
                                                std::chrono::duration<double>(id / fps)));
    }
    pending->Add(id, keep_frames ? frame.clone() : cv::Mat());
    if (!stream->Write(id, client::Frame::Pixels(frame), args.identify).ok()) break;
    ++id;
    pending->SetSent(id);
  }
  stream->WritesDone().IgnoreError();
}

// The reading side: prints each answer, writes the annotated video, keeps the counts.
class AnswerReport {
 public:
  AnswerReport(const StreamArgs& args, double fps) : args_(args), fps_(fps) {}

  void Add(const client::FrameOutcome& outcome, double latency_ms, const cv::Mat& frame) {
    ++answered;
    if (outcome.frame_id != expected_) ++out_of_order;
    expected_ = outcome.frame_id + 1;
    if (!outcome.status.ok()) {
      ++errors;
    } else if (outcome.skipped) {
      ++skipped;
    } else {
      latency.Add(latency_ms);
    }
    Print(outcome, latency_ms);
    if (!frame.empty()) Annotate(outcome, frame);
  }

  uint64_t answered = 0, skipped = 0, errors = 0, out_of_order = 0;
  LatencyStats latency;

 private:
  void Print(const client::FrameOutcome& outcome, double latency_ms) const {
    if (args_.flags.json) {
      std::cout << OutcomeJson(outcome, latency_ms) << "\n";
    } else if (!outcome.status.ok()) {
      std::cout << absl::StrFormat("frame %d: error: %s\n", outcome.frame_id,
                                   outcome.status.message());
    } else if (outcome.skipped) {
      std::cout << absl::StrFormat("frame %d: skipped (stale)\n", outcome.frame_id);
    } else {
      std::cout << absl::StrFormat("frame %d: %s, %.1f ms\n", outcome.frame_id,
                                   DetectionsText(outcome.result.detections), latency_ms);
    }
    std::cout.flush();
  }

  void Annotate(const client::FrameOutcome& outcome, const cv::Mat& frame) {
    if (annotate_failed_) return;
    const cv::Mat picture =
        outcome.status.ok() ? AnnotateFrame(frame, outcome.result.detections, args_.identify.camera)
                            : frame;
    if (!video_.isOpened()) {
      video_.open(args_.annotate_video, kAnnotateFourcc, fps_ > 0.0 ? fps_ : kFallbackFps,
                  picture.size());
      if (!video_.isOpened()) {
        std::cerr << "iamri: stream: cannot write " << args_.annotate_video << "\n";
        annotate_failed_ = true;
        return;
      }
    }
    video_.write(picture);
  }

  const StreamArgs& args_;
  const double fps_;
  uint64_t expected_ = 0;
  cv::VideoWriter video_;
  bool annotate_failed_ = false;
};

// Connects, checks the server's health and opens the stream; null (reported, the exit code in
// `exit_code`) on failure.
std::unique_ptr<client::Stream> OpenServerStream(const StreamArgs& args,
                                                 std::unique_ptr<client::Client>* client,
                                                 int* exit_code) {
  *exit_code = kExitFailed;
  *client = ConnectOrReport(args.flags, std::cerr);
  if (*client == nullptr) return nullptr;
  if (absl::StatusOr<client::ServingStatus> health = (*client)->Health(); !health.ok()) {
    std::cerr << "iamri: stream: " << Explain(health.status(), args.flags.server) << "\n";
    *exit_code = ExitCodeFor(health.status());
    return nullptr;
  }
  client::StreamOptions options;
  options.skip_stale = args.skip_stale;
  options.tracking = args.tracking;
  options.full_frame_every = args.full_frame_every;
  options.defer_full_frames = args.defer_full_frames;
  if (args.flags.deadline_given) options.deadline = args.flags.deadline;
  absl::StatusOr<std::unique_ptr<client::Stream>> stream = (*client)->OpenStream(options);
  if (!stream.ok()) {
    std::cerr << "iamri: stream: " << Explain(stream.status(), args.flags.server) << "\n";
    return nullptr;
  }
  return *std::move(stream);
}

// The summary on stderr; true when every frame sent was answered in order without error.
bool ReportSummary(const StreamArgs& args, const AnswerReport& report, uint64_t sent,
                   double elapsed_s, const absl::Status& finished) {
  const uint64_t identified = report.answered - report.skipped - report.errors;
  std::cerr << absl::StrFormat(
      "stream: %d frames sent, %d answered (%d identified, %d skipped, %d errors) in %.1f s, "
      "%.1f frames/s\n  latency (send to answer): %s\n",
      sent, report.answered, identified, report.skipped, report.errors, elapsed_s,
      elapsed_s > 0.0 ? identified / elapsed_s : 0.0, report.latency.Summary());
  if (report.out_of_order > 0) {
    std::cerr << "  " << report.out_of_order << " answer(s) out of order\n";
  }
  if (!finished.ok()) {
    std::cerr << "iamri: stream: " << Explain(finished, args.flags.server) << "\n";
  }
  return finished.ok() && report.errors == 0 && report.answered == sent &&
         report.out_of_order == 0 && Interrupts() == 0;
}

}  // namespace

int RunStream(const std::vector<std::string>& argv) {
  StreamArgs args;
  if (std::optional<int> exit_code = ParseStreamArgs(argv, &args)) return *exit_code;
  cv::VideoCapture capture;
  if (!OpenCapture(args.source, &capture)) return kExitFailed;
  const double source_fps = capture.get(cv::CAP_PROP_FPS);
  const double fps = args.fps >= 0.0 ? args.fps : (source_fps > 0.0 ? source_fps : kFallbackFps);
  std::unique_ptr<client::Client> client;
  int exit_code = kExitFailed;
  std::unique_ptr<client::Stream> stream = OpenServerStream(args, &client, &exit_code);
  if (stream == nullptr) return exit_code;

  InstallInterruptHandler();
  Pending pending;
  const Clock::time_point start = Clock::now();
  std::thread writer(WriteFrames, std::cref(args), fps, start, &capture, stream.get(), &pending);
  AnswerReport report(args, fps);
  while (std::optional<client::FrameOutcome> outcome = stream->Read()) {
    Clock::time_point sent;
    cv::Mat frame;
    if (pending.Take(outcome->frame_id, &sent, &frame)) {
      report.Add(*outcome, MillisecondsSince(sent), frame);
    }
  }
  writer.join();
  const absl::Status finished = stream->Finish();
  RestoreInterruptHandler();
  const bool ok =
      ReportSummary(args, report, pending.sent(), MillisecondsSince(start) / 1000.0, finished);
  return ok ? kExitOk : kExitFailed;
}

}  // namespace iamri::cli
