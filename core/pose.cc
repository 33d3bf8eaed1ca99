#include "core/pose.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/cv_guard.h"
#include "core/outline.h"
#include "core/template.h"

namespace iamri {
namespace {

// Planar PnP needs at least this many points (IPPE's minimum).
constexpr size_t kMinPoints = 4;

// One candidate: a refined IPPE solution, its RMS reprojection error on the points it was fitted
// to and on the measured points.
struct Solution {
  cv::Mat rvec;
  cv::Mat tvec;
  double fit_rms = 0.0;
  double rms = 0.0;
};

Pose ToPose(const Solution& s) {
  const RigidTransform motion = FromRodrigues(s.rvec, s.tvec);
  Pose pose;
  pose.rotation = motion.rotation;
  pose.translation_mm = motion.translation_mm;
  pose.reprojection_px = s.rms;  // On the measured points.
  return pose;
}

}  // namespace

double RotationAngleDeg(const cv::Matx33d& a, const cv::Matx33d& b) {
  const double c = std::clamp((cv::trace(a.t() * b) - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / CV_PI;
}

RigidTransform FromRodrigues(const cv::Mat& rvec, const cv::Mat& tvec) {
  RigidTransform transform;
  cv::Mat rotation;
  cv::Rodrigues(rvec, rotation);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) transform.rotation(r, c) = rotation.at<double>(r, c);
    transform.translation_mm[r] = tvec.at<double>(r);
  }
  return transform;
}

double RmsReprojectionPx(absl::Span<const cv::Point3d> object, absl::Span<const cv::Point2d> image,
                         const cv::Matx33d& k, const std::vector<double>& distortion,
                         const cv::Mat& rvec, const cv::Mat& tvec) {
  std::vector<cv::Point2d> projected;
  cv::projectPoints(std::vector<cv::Point3d>(object.begin(), object.end()), rvec, tvec, k,
                    distortion, projected);
  double sum = 0.0;
  for (size_t i = 0; i < image.size(); ++i) {
    const cv::Point2d d = projected[i] - image[i];
    sum += d.dot(d);
  }
  return std::sqrt(sum / static_cast<double>(image.size()));
}

// The pose is fitted to the template's outline corners and its inliers' template points where
// the detection's homography puts them: that homography was refined on every pixel of the face
// (photometric refinement), which places the face more exactly than the inliers' own frame
// positions do (feature positions from coarse pyramid levels are off by a pixel or two). The
// inliers as found in the frame are the measurements the reprojection error and the ambiguity
// are judged on (the outline where there are no inliers).
PoseCorrespondences PosePoints(const Detection& detection, const Template& t) {
  std::vector<cv::Point2d> template_points = t.outline;
  for (const auto& [template_pt, frame_pt] : detection.inlier_pairs) {
    template_points.emplace_back(template_pt.x, template_pt.y);
  }
  return PosePointsAt(detection, t, template_points);
}

PoseCorrespondences PosePointsAt(const Detection& detection, const Template& t,
                                 absl::Span<const cv::Point2d> template_points) {
  PoseCorrespondences c;
  for (const auto& [template_pt, frame_pt] : detection.inlier_pairs) {
    c.measured_object.push_back(ModulePoint(cv::Point2d(template_pt.x, template_pt.y),
                                            t.image_size, *t.physical_size));
    c.measured_image.emplace_back(frame_pt.x, frame_pt.y);
  }
  for (const cv::Point2d& p : template_points) {
    c.fit_object.push_back(ModulePoint(p, t.image_size, *t.physical_size));
  }
  c.fit_image = MapPoints(detection.homography, template_points);
  if (c.measured_object.empty()) {
    c.measured_object = c.fit_object;
    c.measured_image = c.fit_image;
  }
  return c;
}

absl::Status PoseOptions::Validate() const {
  if (!(ambiguity_ratio >= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pose.ambiguity_ratio must be >= 1, got ", ambiguity_ratio));
  }
  if (!(same_solution_deg >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pose.same_solution_deg must be >= 0, got ", same_solution_deg));
  }
  if (refine_iterations < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("pose.refine_iterations must be >= 0, got ", refine_iterations));
  }
  return absl::OkStatus();
}

absl::Status ValidatePhysicalSize(const PhysicalSize& size) {
  // Largest side of a module face: 10 m (modules are well below 1 m). NaN fails too.
  constexpr double kMaxSideMm = 10'000.0;
  const auto in_range = [](double mm) { return mm > 0.0 && mm <= kMaxSideMm; };
  if (!in_range(size.width_mm) || !in_range(size.height_mm)) {
    return absl::InvalidArgumentError(
        absl::StrFormat("physical size must be in (0, %g] mm per side, got %g x %g mm",
                        kMaxSideMm, size.width_mm, size.height_mm));
  }
  return absl::OkStatus();
}

cv::Point3d ModulePoint(const cv::Point2d& p, cv::Size template_size, const PhysicalSize& size) {
  const double sx = size.width_mm / template_size.width;
  const double sy = size.height_mm / template_size.height;
  return {(p.x - (template_size.width - 1) / 2.0) * sx,
          (p.y - (template_size.height - 1) / 2.0) * sy, 0.0};
}

absl::StatusOr<std::vector<cv::Point2d>> ProjectModulePoints(const CameraIntrinsics& camera,
                                                             const Pose& pose,
                                                             absl::Span<const cv::Point3d> points) {
  return internal::GuardOpenCv(
      "pose projection", [&]() -> absl::StatusOr<std::vector<cv::Point2d>> {
        std::vector<cv::Point2d> projected;
        if (points.empty()) return projected;
        std::vector<cv::Point3d> in_camera;
        in_camera.reserve(points.size());
        for (const cv::Point3d& p : points) {
          in_camera.push_back(cv::Point3d(pose.rotation * cv::Vec3d(p) + pose.translation_mm));
        }
        return ProjectCameraPoints(camera, in_camera);
      });
}

absl::StatusOr<PoseEstimator> PoseEstimator::Create(const PoseOptions& options,
                                                    const CameraIntrinsics& camera) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  if (absl::Status status = ValidateCameraIntrinsics(camera); !status.ok()) return status;
  if (camera.lens != LensModel::kPinhole) {
    // solvePnP knows the pinhole's distortion only; the identifier fits a fisheye camera's
    // poses on the rectified image's pinhole (core/lens.h).
    return absl::InvalidArgumentError("poses are fitted on a pinhole camera's frames");
  }
  return PoseEstimator(options, camera);
}

absl::StatusOr<Pose> PoseEstimator::Estimate(const Detection& detection, const Template& t) const {
  if (!t.physical_size) {
    return absl::InvalidArgumentError(
        absl::StrCat("template ", t.id, " has no physical size: no pose"));
  }
  PoseCorrespondences points = PosePoints(detection, t);
  if (points.fit_object.size() < kMinPoints) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "a pose needs at least %d points, the detection has %d", kMinPoints,
        points.fit_object.size()));
  }
  const cv::Matx33d k = CameraMatrix(camera_);
  const std::vector<double>& distortion = camera_.distortion;
  return internal::GuardOpenCv("pose", [&]() -> absl::StatusOr<Pose> {
    std::vector<cv::Mat> rvecs, tvecs;
    const int found = cv::solvePnPGeneric(points.fit_object, points.fit_image, k, distortion,
                                          rvecs, tvecs, false, cv::SOLVEPNP_IPPE);
    if (found == 0) return absl::InternalError("planar PnP found no pose");
    const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS,
                                    options_.refine_iterations, 1e-10);
    std::vector<Solution> solutions;
    for (int i = 0; i < found; ++i) {
      Solution s{rvecs[i], tvecs[i], 0.0, 0.0};
      if (options_.refine_iterations > 0) {
        cv::solvePnPRefineLM(points.fit_object, points.fit_image, k, distortion, s.rvec, s.tvec,
                             criteria);
      }
      s.fit_rms =
          RmsReprojectionPx(points.fit_object, points.fit_image, k, distortion, s.rvec, s.tvec);
      s.rms = RmsReprojectionPx(points.measured_object, points.measured_image, k, distortion,
                                s.rvec, s.tvec);
      solutions.push_back(std::move(s));
    }
    std::sort(solutions.begin(), solutions.end(),
              [](const Solution& a, const Solution& b) { return a.fit_rms < b.fit_rms; });
    Pose pose = ToPose(solutions.front());
    // Refined from the other IPPE start, the second solution may have joined the first: then
    // the points single out one pose.
    if (solutions.size() > 1) {
      const Pose other = ToPose(solutions[1]);
      pose.ambiguous =
          RotationAngleDeg(pose.rotation, other.rotation) > options_.same_solution_deg &&
          other.reprojection_px < options_.ambiguity_ratio * pose.reprojection_px;
    }
    return pose;
  });
}

void PoseEstimator::AddPoses(absl::Span<const Template* const> templates,
                             bool keep_inlier_pairs, std::vector<Detection>* detections) const {
  for (Detection& d : *detections) {
    const auto it = std::find_if(templates.begin(), templates.end(), [&](const Template* t) {
      return t->id == d.template_id;
    });
    if (it == templates.end() || !(*it)->physical_size) continue;
    absl::StatusOr<Pose> pose = Estimate(d, **it);
    if (pose.ok()) d.pose = *std::move(pose);
  }
  if (!keep_inlier_pairs) {
    for (Detection& d : *detections) d.inlier_pairs.clear();
  }
}

}  // namespace iamri
