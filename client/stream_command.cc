// `iamri stream`: a video file or camera through IdentifyStream at the source rate.
#include <chrono>
#include <filesystem>
#include <iostream>
#include <map>
#include <opencv2/videoio.hpp>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "client/annotate.h"
#include "client/cli_common.h"
#include "client/commands.h"
#include "client/json.h"

namespace iamri::cli {
namespace {

using Clock = std::chrono::steady_clock;

constexpr char kStreamUsage[] =
    "usage: iamri stream [--server HOST:PORT] [--fps F] [--max-frames N] [--skip-stale]\n"
    "                    [--annotate-video OUT.avi] [--template-id ID ...] [--max-instances N]\n"
    "                    [--camera fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]] [--json] VIDEO|DEVICE\n"
    "  Sends the frames of a video file (or camera number DEVICE) over IdentifyStream at the\n"
    "  source's frame rate (or --fps F; 0 sends as fast as the server takes them) and prints\n"
    "  one line per frame and a summary.\n";

// Frame rate used when the source does not report one (many cameras), frames per second.
constexpr double kFallbackFps = 30.0;
// Codec of --annotate-video (Motion JPEG, readable by every OpenCV build and most players).
const int kAnnotateFourcc = cv::VideoWriter::fourcc('M', 'J', 'P', 'G');

struct StreamArgs {
  GlobalFlags flags;
  double fps = -1.0;   // < 0: the source's rate; 0: unpaced.
  int max_frames = 0;  // 0: the whole source.
  bool skip_stale = false;
  std::string annotate_video;  // Empty: none.
  client::IdentifyOptions identify;
  std::string source;
};

std::string DetectionsText(const std::vector<Detection>& detections) {
  if (detections.empty()) return "nothing";
  std::string out;
  for (size_t i = 0; i < detections.size(); ++i) {
    const Detection& d = detections[i];
    absl::StrAppendFormat(&out, "%s%s at (%.1f, %.1f) score %.2f", i > 0 ? ", " : "", d.template_id,
                          d.center.x, d.center.y, d.score);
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
                      ",\"timing_ms\":", TimingsJson(ToCoreResult(o.result).timings), "}");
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

}  // namespace

int RunStream(const std::vector<std::string>& argv) {
  StreamArgs args;
  args.flags = DefaultGlobalFlags();
  std::vector<std::string> positional;
  ArgReader reader(argv);
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &args.flags) || reader.IdentifyOption(arg, &args.identify)) continue;
    if (arg == "--fps") {
      reader.DoubleValue(arg, 0.0, &args.fps);
    } else if (arg == "--max-frames") {
      reader.IntValue(arg, 1, &args.max_frames);
    } else if (arg == "--skip-stale") {
      args.skip_stale = true;
    } else if (arg == "--annotate-video") {
      reader.Value(arg, &args.annotate_video);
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
  args.source = positional[0];
  args.identify.include_matches = !args.annotate_video.empty();

  cv::VideoCapture capture;
  int device = 0;
  if (absl::SimpleAtoi(args.source, &device) && !std::filesystem::exists(args.source)) {
    capture.open(device);
  } else if (!std::filesystem::exists(args.source)) {
    std::cerr << "iamri: stream: no such file: " << args.source << "\n";
    return kExitFailed;
  } else {
    capture.open(args.source);
  }
  if (!capture.isOpened()) {
    std::cerr << "iamri: stream: cannot open " << args.source
              << " as a video or camera (OpenCV's videoio reads AVI, MP4, ... and /dev/videoN)\n";
    return kExitFailed;
  }
  const double source_fps = capture.get(cv::CAP_PROP_FPS);
  const double fps = args.fps >= 0.0 ? args.fps : (source_fps > 0.0 ? source_fps : kFallbackFps);

  std::unique_ptr<client::Client> client = ConnectOrReport(args.flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  if (absl::StatusOr<client::ServingStatus> health = client->Health(); !health.ok()) {
    std::cerr << "iamri: stream: " << Explain(health.status(), args.flags.server) << "\n";
    return kExitFailed;
  }
  client::StreamOptions options;
  options.skip_stale = args.skip_stale;
  if (args.flags.deadline_given) options.deadline = args.flags.deadline;
  absl::StatusOr<std::unique_ptr<client::Stream>> stream = client->OpenStream(options);
  if (!stream.ok()) {
    std::cerr << "iamri: stream: " << Explain(stream.status(), args.flags.server) << "\n";
    return kExitFailed;
  }

  InstallInterruptHandler();
  Pending pending;
  const Clock::time_point start = Clock::now();
  std::thread writer([&] {
    const bool keep_frames = !args.annotate_video.empty();
    uint64_t id = 0;
    cv::Mat frame;
    while ((args.max_frames == 0 || id < static_cast<uint64_t>(args.max_frames)) &&
           Interrupts() == 0 && capture.read(frame) && !frame.empty()) {
      if (fps > 0.0) {
        std::this_thread::sleep_until(start + std::chrono::duration_cast<Clock::duration>(
                                                  std::chrono::duration<double>(id / fps)));
      }
      pending.Add(id, keep_frames ? frame.clone() : cv::Mat());
      if (!(*stream)->Write(id, client::Frame::Pixels(frame), args.identify).ok()) break;
      ++id;
      pending.SetSent(id);
    }
    (*stream)->WritesDone().IgnoreError();
  });

  cv::VideoWriter video;
  LatencyStats latency;
  uint64_t answered = 0, skipped = 0, errors = 0, out_of_order = 0, expected = 0;
  while (std::optional<client::FrameOutcome> outcome = (*stream)->Read()) {
    Clock::time_point sent;
    cv::Mat frame;
    if (!pending.Take(outcome->frame_id, &sent, &frame)) continue;
    const double latency_ms =
        std::chrono::duration<double, std::milli>(Clock::now() - sent).count();
    ++answered;
    if (outcome->frame_id != expected) ++out_of_order;
    expected = outcome->frame_id + 1;
    if (!outcome->status.ok()) {
      ++errors;
    } else if (outcome->skipped) {
      ++skipped;
    } else {
      latency.Add(latency_ms);
    }
    if (args.flags.json) {
      std::cout << OutcomeJson(*outcome, latency_ms) << "\n";
    } else if (!outcome->status.ok()) {
      std::cout << absl::StrFormat("frame %d: error: %s\n", outcome->frame_id,
                                   outcome->status.message());
    } else if (outcome->skipped) {
      std::cout << absl::StrFormat("frame %d: skipped (stale)\n", outcome->frame_id);
    } else {
      std::cout << absl::StrFormat("frame %d: %s, %.1f ms\n", outcome->frame_id,
                                   DetectionsText(outcome->result.detections), latency_ms);
    }
    std::cout.flush();
    if (!frame.empty()) {
      const cv::Mat picture =
          outcome->status.ok() ? AnnotateFrame(frame, outcome->result.detections, args.identify.camera)
                              : frame;
      if (!video.isOpened()) {
        video.open(args.annotate_video, kAnnotateFourcc, fps > 0.0 ? fps : kFallbackFps,
                   picture.size());
        if (!video.isOpened()) {
          std::cerr << "iamri: stream: cannot write " << args.annotate_video << "\n";
          args.annotate_video.clear();
        }
      }
      if (video.isOpened()) video.write(picture);
    }
  }
  writer.join();
  const absl::Status finished = (*stream)->Finish();
  RestoreInterruptHandler();
  const double elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
  const uint64_t sent = pending.sent();
  std::cerr << absl::StrFormat(
      "stream: %d frames sent, %d answered (%d identified, %d skipped, %d errors) in %.1f s, "
      "%.1f frames/s\n  latency (send to answer): %s\n",
      sent, answered, answered - skipped - errors, skipped, errors, elapsed_s,
      elapsed_s > 0.0 ? (answered - skipped - errors) / elapsed_s : 0.0, latency.Summary());
  if (out_of_order > 0) std::cerr << "  " << out_of_order << " answer(s) out of order\n";
  if (!finished.ok()) {
    std::cerr << "iamri: stream: " << Explain(finished, args.flags.server) << "\n";
  }
  const bool ok =
      finished.ok() && errors == 0 && answered == sent && out_of_order == 0 && Interrupts() == 0;
  return ok ? kExitOk : kExitFailed;
}

}  // namespace iamri::cli
