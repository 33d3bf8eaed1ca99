// Pose: where a detected module is in space (rotation and translation in millimetres), from its
// detection in a frame of a known camera and the physical size of its template's face. Planar
// PnP on the detection's inlier correspondences and outline corners: both IPPE solutions
// (cv::solvePnPGeneric, SOLVEPNP_IPPE), each refined by Levenberg-Marquardt
// (cv::solvePnPRefineLM) on the same points; the one with the lower RMS reprojection error is
// the pose, and the pose is ambiguous when the other explains the points about as well (a
// far or nearly fronto-parallel module, whose tilt sign the image hardly shows).
//
// Module frame (types.h, Pose): origin at the centre of the template image, x along its columns,
// y along its rows, millimetres; the template's pixels tile the face edge to edge, so template
// pixel (x, y) lies at ((x - (w - 1) / 2) * W / w, (y - (h - 1) / 2) * H / h, 0) for a w x h
// template of a W x H mm face.
//
// Thread-safety: a PoseEstimator is immutable; its methods may be called from any thread.
#ifndef IAMRI_CORE_POSE_H_
#define IAMRI_CORE_POSE_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/lens.h"
#include "core/types.h"

namespace iamri {

struct Template;  // core/template.h

struct PoseOptions {
  // The pose is ambiguous when the second IPPE solution, after refinement, is a different pose
  // (rotated by more than same_solution_deg from the chosen one) whose RMS reprojection error
  // is below ambiguity_ratio times the chosen one's.
  double ambiguity_ratio = 1.5;
  double same_solution_deg = 1.0;
  // Levenberg-Marquardt iterations of the refinement of each solution.
  int refine_iterations = 20;

  absl::Status Validate() const;
};

// InvalidArgument unless both sides are finite and > 0 mm.
absl::Status ValidatePhysicalSize(const PhysicalSize& size);

// The module-frame point (millimetres, z = 0) of template pixel `p` (see the header comment).
cv::Point3d ModulePoint(const cv::Point2d& p, cv::Size template_size, const PhysicalSize& size);

// Angle of the rotation from `a` to `b`, degrees.
double RotationAngleDeg(const cv::Matx33d& a, const cv::Matx33d& b);

// The rigid motion of OpenCV's calib3d (a Rodrigues rotation vector and a translation, 3 x 1
// doubles, as cv::solvePnPGeneric returns them).
RigidTransform FromRodrigues(const cv::Mat& rvec, const cv::Mat& tvec);

// RMS reprojection error (pixels) of `object` -> `image` (same length, at least one) under the
// calib3d motion (rvec, tvec) seen by the pinhole camera matrix `k` with its `distortion`.
double RmsReprojectionPx(absl::Span<const cv::Point3d> object, absl::Span<const cv::Point2d> image,
                         const cv::Matx33d& k, const std::vector<double>& distortion,
                         const cv::Mat& rvec, const cv::Mat& tvec);

// Frame pixels of module-frame points (millimetres) seen by `camera` in `pose`, through its
// lens (e.g. to draw the module's axes). Internal when OpenCV refuses the input.
absl::StatusOr<std::vector<cv::Point2d>> ProjectModulePoints(const CameraIntrinsics& camera,
                                                             const Pose& pose,
                                                             absl::Span<const cv::Point3d> points);

// What a face's pose is fitted to and judged on (PoseEstimator::Estimate): the template's
// outline corners and its inliers' template points in the face frame (millimetres, z = 0) with
// where the detection's homography puts them (fit), and the inliers with their frame pixels as
// found (measured; the fitted ones where there are no inliers).
struct PoseCorrespondences {
  std::vector<cv::Point3d> fit_object;
  std::vector<cv::Point2d> fit_image;
  std::vector<cv::Point3d> measured_object;
  std::vector<cv::Point2d> measured_image;
};

// The correspondences of `detection` of template `t`, whose physical_size must be set.
PoseCorrespondences PosePoints(const Detection& detection, const Template& t);

// The same with `template_points` (template pixels) as the points fitted, where the detection's
// homography puts them; measured as in PosePoints (the inliers as found, or the fitted points).
PoseCorrespondences PosePointsAt(const Detection& detection, const Template& t,
                                 absl::Span<const cv::Point2d> template_points);

class PoseEstimator {
 public:
  // InvalidArgument for bad options or intrinsics, or a fisheye camera (Identifier fits those
  // on the rectified image, core/lens.h).
  static absl::StatusOr<PoseEstimator> Create(const PoseOptions& options,
                                              const CameraIntrinsics& camera);

  const CameraIntrinsics& camera() const { return camera_; }

  // The pose of `detection` of template `t` (whose physical_size must be set), fitted to the
  // detection's inlier_pairs and its outline (template outline -> detection.outline).
  // InvalidArgument without a physical size or with fewer than 4 points; Internal when OpenCV
  // finds no solution.
  absl::StatusOr<Pose> Estimate(const Detection& detection, const Template& t) const;

  // Sets the pose of every detection whose template (found by id among `templates`) has a
  // physical size; a detection whose pose cannot be estimated keeps none. Clears the inlier
  // pairs afterwards unless `keep_inlier_pairs`.
  void AddPoses(absl::Span<const Template* const> templates, bool keep_inlier_pairs,
                std::vector<Detection>* detections) const;

 private:
  PoseEstimator(const PoseOptions& options, const CameraIntrinsics& camera)
      : options_(options), camera_(camera) {}

  PoseOptions options_;
  CameraIntrinsics camera_;
};

}  // namespace iamri

#endif  // IAMRI_CORE_POSE_H_
