// Lens: the camera's lens between the scene and the frame's pixels (issue 34), as a stage of
// its own. A homography maps a flat face to the frame only through a pinhole; a lens bends the
// face's straight edges (OpenCV's radial-tangential distortion a little, the T265's equidistant
// fisheye a lot), so that no homography in raw pixels describes a module near the edge of a
// fisheye frame. With a lens the identifier therefore works in the rectified image: the frame's
// keypoints are undistorted (cv::undistortPoints, cv::fisheye::undistortPoints) before the
// robust fit, the verification and the second look read the frame resampled into it (a
// rectification map made once per camera, cv::remap), and the pose is fitted to rectified
// points. The rectified image is the pinhole camera of the same fx, fy, cx, cy; its canvas
// reaches beyond the frame's rectangle (a fisheye frame's corners lie far outside it), so canvas
// pixels are rectified pixels shifted by canvas_offset(). What a detection reports goes back to
// the frame (ToFrame): the homography into the rectified image, the outline (densely sampled:
// the lens bends its edges), centre and inlier points in raw frame pixels.
//
// Without a lens (HasLens false: a pinhole with no or all-zero distortion) none of this runs.
//
// Thread-safety: a Lens is immutable; its methods may be called from any thread.
#ifndef IAMRI_CORE_LENS_H_
#define IAMRI_CORE_LENS_H_

#include <deque>
#include <memory>
#include <opencv2/core.hpp>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/types/span.h"
#include "core/types.h"

namespace iamri {

struct LensOptions {
  // The canvas covers the frame's pixels seen at most this far from the optical axis: a
  // pinhole image grows as tan(angle), so a fisheye's whole field (the T265 sees about 80
  // degrees off axis) cannot be rectified; 70 degrees keeps the canvas of an 848 x 800 T265
  // frame near 1600 x 1600 px (about 2.5 Mpx to resample per frame).
  double max_field_angle_deg = 70.0;
  // The reported outline samples each edge of the template's outline at most this many
  // rectified pixels apart before bending it into the frame.
  double outline_step_px = 6.0;
  // A keypoint is kept when the lens model maps its undistorted position back within this
  // distance (frame pixels) of where it was found: past the fisheye model's valid field the
  // inversion does not converge.
  double max_round_trip_px = 0.5;

  absl::Status Validate() const;
};

// InvalidArgument unless fx, fy > 0, cx, cy finite and the lens's count of finite distortion
// values (pinhole: 0, 4, 5 or 8; fisheye: 4).
absl::Status ValidateCameraIntrinsics(const CameraIntrinsics& camera);

// The 3 x 3 camera matrix of `camera`, as OpenCV's calib3d takes it.
cv::Matx33d CameraMatrix(const CameraIntrinsics& camera);

// Whether `camera` bends the image: a fisheye, or a pinhole with a non-zero coefficient.
bool HasLens(const CameraIntrinsics& camera);

// Frame pixels of camera-frame points (millimetres, z > 0) through `camera`'s lens.
std::vector<cv::Point2d> ProjectCameraPoints(const CameraIntrinsics& camera,
                                             absl::Span<const cv::Point3d> points);

class Lens {
 public:
  // The lens of `camera` for frames of `frame_size`. InvalidArgument for bad intrinsics,
  // options or size, or a camera without a lens (HasLens).
  static absl::StatusOr<Lens> Create(const CameraIntrinsics& camera, cv::Size frame_size,
                                     const LensOptions& options = {});

  const CameraIntrinsics& camera() const { return camera_; }
  cv::Size frame_size() const { return frame_size_; }
  // The rectified canvas: its size, where rectified pixel (0, 0) lies on it, and the pinhole
  // camera (no distortion) whose frame it is.
  cv::Size canvas_size() const { return canvas_size_; }
  cv::Point2d canvas_offset() const { return canvas_offset_; }
  const CameraIntrinsics& canvas_camera() const { return canvas_camera_; }

  // Canvas pixels of raw frame pixels; `valid` (same length) says which points lie in the
  // rectified field (on the canvas, the inversion converged).
  std::vector<cv::Point2f> Undistort(absl::Span<const cv::Point2f> frame_points,
                                     std::vector<bool>* valid) const;
  // Raw frame pixels of canvas pixels.
  std::vector<cv::Point2d> Distort(absl::Span<const cv::Point2d> canvas_points) const;
  // The 8-bit gray `frame` (of frame_size()) resampled onto the canvas (bilinear; black where
  // the frame has no pixel).
  cv::Mat Rectify(const cv::Mat& frame) const;
  // Features of the frame on the canvas: the keypoints in the rectified field, moved to their
  // canvas positions (size and angle kept), their descriptors, and the image rectified when
  // there is one.
  Features RectifyFeatures(const Features& frame_features) const;

  // A detection of a template with outline `template_outline` found on the canvas, as it is
  // reported in the frame: homography into the rectified image, outline bent by the lens
  // (each edge sampled every outline_step_px), centre (the canvas outline's centroid's frame
  // pixel) and inlier frame points in raw frame pixels. The pose is kept.
  void ToFrame(absl::Span<const cv::Point2d> template_outline, Detection* detection) const;
  // The inverse: a reported detection back on the canvas (outline: the template outline
  // mapped by its canvas homography).
  void ToCanvas(absl::Span<const cv::Point2d> template_outline, Detection* detection) const;

 private:
  Lens() = default;

  CameraIntrinsics camera_;
  LensOptions options_;
  cv::Size frame_size_;
  cv::Size canvas_size_;
  cv::Point2d canvas_offset_;
  CameraIntrinsics canvas_camera_;
  // cv::remap's maps from the canvas into the frame (fixed point), shared between copies.
  std::shared_ptr<const cv::Mat> map_xy_;
  std::shared_ptr<const cv::Mat> map_fraction_;
};

// The lenses of the last few cameras and frame sizes asked for, made once and shared (making
// a rectification map takes tens of milliseconds; a stream gives the same camera every frame).
// Thread-safe.
class LensCache {
 public:
  explicit LensCache(const LensOptions& options) : options_(options) {}

  // The lens of `camera` for frames of `frame_size` (Lens::Create's errors).
  absl::StatusOr<std::shared_ptr<const Lens>> Get(const CameraIntrinsics& camera,
                                                  cv::Size frame_size);

 private:
  const LensOptions options_;
  absl::Mutex mutex_;
  // Most recently asked for first.
  std::deque<std::shared_ptr<const Lens>> lenses_ ABSL_GUARDED_BY(mutex_);
};

}  // namespace iamri

#endif  // IAMRI_CORE_LENS_H_
