// Annotated pictures: a frame with every detection's outline, centre, id and inlier matches.
#ifndef IAMRI_CLIENT_ANNOTATE_H_
#define IAMRI_CLIENT_ANNOTATE_H_

#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "core/types.h"

namespace iamri::cli {

// A BGR copy of `frame` (gray or BGR, 8-bit) with the detections drawn: outline in green,
// centre as a red cross, the template id beside it, inlier frame points as yellow dots, and,
// for a detection with a pose seen by `camera`, the module's axes from its origin (x red,
// y green, z blue; each a third of the face's diagonal long). The rejected candidates of
// `explanations` (IdentifyOptions::explain) that have a model are drawn dashed in orange, with
// the template id and the stage that rejected them.
cv::Mat AnnotateFrame(const cv::Mat& frame, const std::vector<Detection>& detections,
                      const std::optional<CameraIntrinsics>& camera = std::nullopt,
                      const std::vector<TemplateExplanation>& explanations = {});

// A BGR copy of a gray template with its features drawn: a circle of each feature's patch
// (diameter cv::KeyPoint::size) and a radius along its orientation.
cv::Mat DrawTemplateFeatures(const cv::Mat& gray, const std::vector<cv::KeyPoint>& keypoints);

// Path of the annotated picture of `frame_path` in `directory`: its file name with ".png";
// `index` disambiguates frames of the same name from different folders.
std::string AnnotationPath(const std::string& directory, const std::string& frame_path, int index);

// Writes `image` as PNG, creating `directory` when missing. Errors name the file.
absl::Status WritePng(const std::string& path, const cv::Mat& image);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_ANNOTATE_H_
