#include "client/offline_identify.h"

#include <chrono>
#include <filesystem>
#include <memory>
#include <opencv2/imgcodecs.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/annotate.h"
#include "client/cli_common.h"
#include "client/json.h"
#include "client/module_file.h"
#include "core/heap.h"
#include "core/identifier.h"
#include "core/timing.h"

namespace iamri::cli {

std::string DescribeUnreadable(const std::string& path) {
  std::error_code error;
  if (!std::filesystem::exists(path, error)) return absl::StrCat("no such file: ", path);
  return absl::StrCat("cannot decode ", path, " as an image");
}

namespace {

// ", at (x, y, z) mm[ (tilt ambiguous)]".
std::string PoseText(const Pose& pose) {
  const cv::Vec3d& t = pose.translation_mm;
  return absl::StrFormat(", at (%.1f, %.1f, %.1f) mm%s", t[0], t[1], t[2],
                         pose.ambiguous ? " (tilt ambiguous)" : "");
}

void AppendDetection(const Detection& d, std::string* line) {
  absl::StrAppendFormat(line, "\n  %s at (%.1f, %.1f): %d/%d inliers, score %.2f", d.template_id,
                        d.center.x, d.center.y, d.inliers, d.matches, d.score);
  if (d.pose) absl::StrAppend(line, PoseText(*d.pose));
  if (d.visible_fraction < 1.0) {
    absl::StrAppendFormat(line, ", %.0f %% of the face seen", 100.0 * d.visible_fraction);
  }
}

// The templates of the module file at `path`, prepared (face ids as FaceTemplateId, sizes from
// the file), and the module.
struct PreparedModule {
  std::shared_ptr<const Module> module;
  std::vector<Template> templates;
};

absl::StatusOr<PreparedModule> PrepareModule(const Identifier& identifier,
                                             const std::string& path) {
  absl::StatusOr<ModuleFile> file = ReadModuleFile(path);
  if (!file.ok()) return file.status();
  absl::StatusOr<std::vector<cv::Mat>> images = ReadFaceImages(*file);
  if (!images.ok()) return images.status();
  PreparedModule prepared;
  for (size_t f = 0; f < file->faces.size(); ++f) {
    const ModuleFace& face = file->module.faces[f];
    absl::StatusOr<Template> t = identifier.PrepareTemplate(face.template_id, (*images)[f]);
    if (!t.ok()) {
      return absl::Status(t.status().code(),
                          absl::StrCat("module ", file->module.id, ": face ", face.id, " (",
                                       file->faces[f].image_path, "): ", t.status().message()));
    }
    t->physical_size = file->faces[f].size;
    prepared.templates.push_back(*std::move(t));
  }
  prepared.module = std::make_shared<const Module>(std::move(file->module));
  return prepared;
}

}  // namespace

std::string HumanSummary(const std::string& frame, const IdentifyResult& result) {
  std::string line = absl::StrFormat("%s: %d detection(s)", frame, result.detections.size());
  if (!result.modules.empty())
    absl::StrAppendFormat(&line, ", %d module(s)", result.modules.size());
  absl::StrAppendFormat(&line, " in %.1f ms", result.timings.total_ms);
  for (const Detection& d : result.detections) AppendDetection(d, &line);
  for (const ModuleDetection& m : result.modules) {
    absl::StrAppendFormat(&line, "\n  module %s, faces %s", m.module_id,
                          absl::StrJoin(m.faces, ", "));
    if (m.module_pose) {
      absl::StrAppend(&line, PoseText(*m.module_pose));
      absl::StrAppendFormat(&line, ", %.2f px", m.module_pose->reprojection_px);
    }
    if (m.guidance) {
      absl::StrAppendFormat(&line,
                            "; guidance: distance %.0f mm, bearing %.2f deg, elevation %.2f deg, "
                            "yaw %.2f deg",
                            m.guidance->distance_mm, m.guidance->bearing_deg,
                            m.guidance->elevation_deg, m.guidance->yaw_deg);
    }
    for (const Detection& d : m.face_detections) AppendDetection(d, &line);
  }
  for (const TemplateExplanation& e : result.explanations) {
    for (const RejectedCandidate& c : e.rejected) {
      absl::StrAppendFormat(&line, "\n  rejected %s (%s): %s; %d/%d inliers, score %.2f",
                            e.template_id, RejectionStageName(c.stage), c.reason, c.inliers,
                            c.matches, c.score);
      if (!c.outline.empty()) {
        absl::StrAppendFormat(&line, ", at (%.1f, %.1f)", c.center.x, c.center.y);
      }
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
  IdentifyOptions options;
  std::vector<Template> prepared;
  if (!args.module_path.empty()) {
    absl::StatusOr<PreparedModule> module = PrepareModule(*identifier, args.module_path);
    if (!module.ok()) {
      err << "iamri: " << module.status().message() << "\n";
      return 1;
    }
    prepared = std::move(module->templates);
    options.modules = {module->module};
    options.camera_mount = args.camera_mount;
  } else {
    const cv::Mat template_image = ReadImage(args.template_path, cv::IMREAD_GRAYSCALE);
    if (template_image.empty()) {
      err << "iamri: template: " << DescribeUnreadable(args.template_path) << "\n";
      return 1;
    }
    const std::string id = args.template_id.empty()
                               ? std::filesystem::path(args.template_path).stem().string()
                               : args.template_id;
    absl::StatusOr<Template> t = identifier->PrepareTemplate(id, template_image);
    if (!t.ok()) {
      err << "iamri: template " << args.template_path << ": " << t.status().message() << "\n";
      return 1;
    }
    t->physical_size = args.size;
    prepared.push_back(*std::move(t));
  }
  options.max_instances = args.max_instances;
  options.include_inlier_pairs = !args.annotate_dir.empty();
  options.camera = args.camera;
  options.explain = args.explain;
  std::vector<const Template*> templates;
  for (const Template& t : prepared) templates.push_back(&t);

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
    out << (args.json ? FrameResultJson(path, *result) : HumanSummary(path, *result)) << "\n";
    if (!args.annotate_dir.empty()) {
      std::vector<Detection> drawn = result->detections;
      for (const ModuleDetection& m : result->modules) {
        drawn.insert(drawn.end(), m.face_detections.begin(), m.face_detections.end());
      }
      const absl::Status written = WritePng(AnnotationPath(args.annotate_dir, path, index),
                                            AnnotateFrame(frame, drawn, args.camera,
                                                          result->explanations));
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
