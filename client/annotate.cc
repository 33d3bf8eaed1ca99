#include "client/annotate.h"

#include <cmath>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "core/outline.h"
#include "core/pose.h"

namespace iamri::cli {
namespace {

const cv::Scalar kOutlineColor(0, 220, 0);
const cv::Scalar kCenterColor(0, 0, 255);
const cv::Scalar kInlierColor(0, 220, 255);
const cv::Scalar kTextColor(255, 255, 255);
const cv::Scalar kFeatureColor(0, 200, 0);
// Rejected candidates (IdentifyOptions::explain): orange, dashed.
const cv::Scalar kRejectedColor(0, 140, 255);
constexpr double kDashPx = 8.0;
constexpr int kOutlineThickness = 2;
constexpr int kCenterMarkerPx = 16;
constexpr int kInlierRadiusPx = 2;
constexpr double kFontScale = 0.6;
constexpr int kTextOffsetPx = 8;

const cv::Scalar kAxisColors[] = {{0, 0, 255}, {0, 220, 0}, {255, 80, 0}};  // x, y, z (BGR).
// Axis length as a fraction of the face's diagonal.
constexpr double kAxisFraction = 1.0 / 3.0;

cv::Point Rounded(const cv::Point2d& p) { return {cvRound(p.x), cvRound(p.y)}; }

// The module's axes at its origin. The face's size is not known here: its diagonal in
// millimetres is the outline's diagonal in pixels scaled by depth / focal length.
void DrawAxes(const Detection& d, const CameraIntrinsics& camera, cv::Mat* canvas) {
  const Pose& pose = *d.pose;
  const double length = kAxisFraction * PolygonDiameter(d.outline) * pose.translation_mm[2] /
                        (0.5 * (camera.fx + camera.fy));
  const cv::Point3d points[] = {{0, 0, 0}, {length, 0, 0}, {0, length, 0}, {0, 0, length}};
  absl::StatusOr<std::vector<cv::Point2d>> image = ProjectModulePoints(camera, pose, points);
  if (!image.ok() || image->size() != 4) return;
  for (int axis = 0; axis < 3; ++axis) {
    cv::arrowedLine(*canvas, Rounded((*image)[0]), Rounded((*image)[axis + 1]), kAxisColors[axis],
                    kOutlineThickness, cv::LINE_AA, 0, 0.15);
  }
}

}  // namespace

namespace {

// `polygon` drawn closed with dashes of kDashPx, kDashPx apart.
void DrawDashed(const std::vector<cv::Point2d>& polygon, const cv::Scalar& color, cv::Mat* canvas) {
  for (size_t i = 0; i < polygon.size(); ++i) {
    const cv::Point2d a = polygon[i];
    const cv::Point2d b = polygon[(i + 1) % polygon.size()];
    const double length = cv::norm(b - a);
    for (double s = 0.0; s < length; s += 2.0 * kDashPx) {
      const double e = std::min(length, s + kDashPx);
      cv::line(*canvas, Rounded(a + (b - a) * (s / length)), Rounded(a + (b - a) * (e / length)),
               color, kOutlineThickness, cv::LINE_AA);
    }
  }
}

}  // namespace

cv::Mat AnnotateFrame(const cv::Mat& frame, const std::vector<Detection>& detections,
                      const std::optional<CameraIntrinsics>& camera,
                      const std::vector<TemplateExplanation>& explanations) {
  cv::Mat canvas;
  if (frame.channels() == 1) {
    cv::cvtColor(frame, canvas, cv::COLOR_GRAY2BGR);
  } else if (frame.channels() == 4) {
    cv::cvtColor(frame, canvas, cv::COLOR_BGRA2BGR);
  } else {
    canvas = frame.clone();
  }
  for (const Detection& d : detections) {
    for (const auto& pair : d.inlier_pairs) {
      cv::circle(canvas, cv::Point(cvRound(pair.second.x), cvRound(pair.second.y)), kInlierRadiusPx,
                 kInlierColor, cv::FILLED, cv::LINE_AA);
    }
    std::vector<cv::Point> polygon;
    for (const cv::Point2d& p : d.outline) polygon.push_back(Rounded(p));
    cv::polylines(canvas, polygon, true, kOutlineColor, kOutlineThickness, cv::LINE_AA);
    cv::drawMarker(canvas, Rounded(d.center), kCenterColor, cv::MARKER_CROSS, kCenterMarkerPx,
                   kOutlineThickness, cv::LINE_AA);
    cv::putText(canvas, d.template_id, Rounded(d.center) + cv::Point(kTextOffsetPx, -kTextOffsetPx),
                cv::FONT_HERSHEY_SIMPLEX, kFontScale, kTextColor, 1, cv::LINE_AA);
    if (camera && d.pose) DrawAxes(d, *camera, &canvas);
  }
  for (const TemplateExplanation& e : explanations) {
    for (const RejectedCandidate& c : e.rejected) {
      if (c.outline.size() < 3) continue;
      DrawDashed(c.outline, kRejectedColor, &canvas);
      cv::putText(canvas, absl::StrCat(e.template_id, ": ", RejectionStageName(c.stage)),
                  Rounded(c.center) + cv::Point(kTextOffsetPx, kTextOffsetPx),
                  cv::FONT_HERSHEY_SIMPLEX, kFontScale, kRejectedColor, 1, cv::LINE_AA);
    }
  }
  return canvas;
}

cv::Mat DrawTemplateFeatures(const cv::Mat& gray, const std::vector<cv::KeyPoint>& keypoints) {
  cv::Mat canvas;
  cv::cvtColor(gray, canvas, gray.channels() == 1 ? cv::COLOR_GRAY2BGR : cv::COLOR_BGRA2BGR);
  for (const cv::KeyPoint& kp : keypoints) {
    const double radius = kp.size / 2.0;
    const double angle = kp.angle * CV_PI / 180.0;
    const cv::Point2d center(kp.pt.x, kp.pt.y);
    const cv::Point2d tip = center + radius * cv::Point2d(std::cos(angle), std::sin(angle));
    cv::circle(canvas, Rounded(center), cvRound(radius), kFeatureColor, 1, cv::LINE_AA);
    cv::line(canvas, Rounded(center), Rounded(tip), kFeatureColor, 1, cv::LINE_AA);
  }
  return canvas;
}

std::string AnnotationPath(const std::string& directory, const std::string& frame_path, int index) {
  const std::filesystem::path name = std::filesystem::path(frame_path).stem();
  return (std::filesystem::path(directory) / absl::StrCat(index, "-", name.string(), ".png"))
      .string();
}

absl::Status WritePng(const std::string& path, const cv::Mat& image) {
  std::error_code error;
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (!parent.empty()) std::filesystem::create_directories(parent, error);
  if (error) {
    return absl::UnavailableError(
        absl::StrCat("cannot create folder ", parent.string(), ": ", error.message()));
  }
  try {
    if (!cv::imwrite(path, image)) {
      return absl::UnavailableError(absl::StrCat("cannot write ", path));
    }
  } catch (const cv::Exception& e) {
    return absl::UnavailableError(absl::StrCat("cannot write ", path, ": ", e.what()));
  }
  return absl::OkStatus();
}

}  // namespace iamri::cli
