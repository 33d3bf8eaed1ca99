// `iamri identify --template T.png ... FRAME...`: the library in-process, no server.
#ifndef IAMRI_CLIENT_OFFLINE_IDENTIFY_H_
#define IAMRI_CLIENT_OFFLINE_IDENTIFY_H_

#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "core/identifier.h"

namespace iamri::cli {

struct OfflineIdentifyArgs {
  // One of the two: a template image, or a module file (client/module_file.h) whose faces are
  // registered in-process as templates (FaceTemplateId) with their sizes.
  std::string template_path;
  std::string module_path;
  // Id reported in the detections; the template file's stem when empty.
  std::string template_id;
  int max_instances = 0;  // 0: the identifier's default.
  bool explain = false;   // IdentifyOptions::explain.
  std::string preset = "default";  // IdentifierOptions::Preset.
  bool json = false;
  std::string annotate_dir;  // Empty: no pictures.
  // Both known: detections get a pose.
  std::optional<PhysicalSize> size;
  std::optional<CameraIntrinsics> camera;
  // With a module and a camera: module detections get observer_pose and guidance.
  std::optional<RigidTransform> camera_mount;
  std::vector<std::string> frames;
};

// Identifies every frame in input order, printing one line per frame to `out` (JSON Lines
// with --json, a human summary otherwise) and problems to `err`. Returns the exit code:
// 0 when every frame was identified, 1 when the template or some frame failed.
// "no such file: PATH" or "cannot decode PATH as an image".
std::string DescribeUnreadable(const std::string& path);

// The human summary of one identified frame: a line, then one indented line per detection.
std::string HumanSummary(const std::string& frame, const IdentifyResult& result);

int RunOfflineIdentify(const OfflineIdentifyArgs& args, std::ostream& out, std::ostream& err);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_OFFLINE_IDENTIFY_H_
