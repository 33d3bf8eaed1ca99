#include "client/offline_identify.h"

#include <chrono>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/annotate.h"
#include "client/json.h"
#include "core/heap.h"
#include "core/identifier.h"
#include "core/timing.h"

namespace iamri::cli {

cv::Mat ReadImage(const std::string& path, int flags) {
  try {
    return cv::imread(path, flags);
  } catch (const cv::Exception&) {
    return cv::Mat();
  }
}

std::string DescribeUnreadable(const std::string& path) {
  std::error_code error;
  if (!std::filesystem::exists(path, error)) return absl::StrCat("no such file: ", path);
  return absl::StrCat("cannot decode ", path, " as an image");
}

std::string HumanSummary(const std::string& frame, const IdentifyResult& result) {
  std::string line = absl::StrFormat("%s: %d detection(s) in %.1f ms", frame,
                                     result.detections.size(), result.timings.total_ms);
  for (const Detection& d : result.detections) {
    absl::StrAppendFormat(&line, "\n  %s at (%.1f, %.1f): %d/%d inliers, score %.2f", d.template_id,
                          d.center.x, d.center.y, d.inliers, d.matches, d.score);
    if (d.pose) {
      const cv::Vec3d& t = d.pose->translation_mm;
      absl::StrAppendFormat(&line, ", at (%.1f, %.1f, %.1f) mm%s", t[0], t[1], t[2],
                            d.pose->ambiguous ? " (tilt ambiguous)" : "");
    }
  }
  return line;
}

int RunOfflineIdentify(const OfflineIdentifyArgs& args, std::ostream& out, std::ostream& err) {
  // Threads: frames are identified one at a time on this thread and no worker pool competes for
  // the cores, so OpenCV deliberately keeps its default thread pool (one thread per core) for
  // the calls that use it. The server, which runs one worker per core, sets it to 1 instead
  // (server/server.cc, Server::Start). Frames are identified one after another in this process:
  // their freed buffers stay in the heap (core/heap.h).
  KeepFreedMemory();
  absl::StatusOr<IdentifierOptions> preset = IdentifierOptions::Preset(args.preset);
  if (!preset.ok()) {
    err << "iamri: " << preset.status().message() << "\n";
    return 1;
  }
  absl::StatusOr<Identifier> identifier = Identifier::Create(*preset);
  if (!identifier.ok()) {
    err << "iamri: " << identifier.status().message() << "\n";
    return 1;
  }
  const cv::Mat template_image = ReadImage(args.template_path, cv::IMREAD_GRAYSCALE);
  if (template_image.empty()) {
    err << "iamri: template: " << DescribeUnreadable(args.template_path) << "\n";
    return 1;
  }
  const std::string id = args.template_id.empty()
                             ? std::filesystem::path(args.template_path).stem().string()
                             : args.template_id;
  absl::StatusOr<Template> prepared = identifier->PrepareTemplate(id, template_image);
  if (!prepared.ok()) {
    err << "iamri: template " << args.template_path << ": " << prepared.status().message() << "\n";
    return 1;
  }
  prepared->physical_size = args.size;
  IdentifyOptions options;
  options.max_instances = args.max_instances;
  options.include_inlier_pairs = !args.annotate_dir.empty();
  options.camera = args.camera;
  const Template* templates[] = {&*prepared};

  int failures = 0;
  for (int index = 0; index < static_cast<int>(args.frames.size()); ++index) {
    const std::string& path = args.frames[index];
    const Clock::time_point start = Clock::now();
    const cv::Mat frame = ReadImage(path, cv::IMREAD_COLOR);
    const double decode_ms =
        MillisecondsSince(start);
    absl::StatusOr<IdentifyResult> result =
        frame.empty() ? absl::InvalidArgumentError(DescribeUnreadable(path))
                      : identifier->Identify(frame, templates, options);
    if (!result.ok()) {
      ++failures;
      const std::string message(result.status().message());
      if (args.json) {
        out << FrameErrorJson(path, message) << "\n";
      } else {
        out << path << ": error: " << message << "\n";
      }
      continue;
    }
    result->timings.decode_ms = decode_ms;
    result->timings.total_ms += decode_ms;
    out << (args.json ? FrameResultJson(path, *result) : HumanSummary(path, *result)) << "\n";
    if (!args.annotate_dir.empty()) {
      const absl::Status written = WritePng(AnnotationPath(args.annotate_dir, path, index),
                                            AnnotateFrame(frame, result->detections, args.camera));
      if (!written.ok()) {
        ++failures;
        err << "iamri: " << written.message() << "\n";
      }
    }
    out.flush();
  }
  return failures == 0 ? 0 : 1;
}

}  // namespace iamri::cli
