// The frames' camera as every command line takes it (issue 34): inline with --camera, or from a
// ROS camera_info YAML file with --camera-file. One place for both, so that what describes the
// camera (its lens, and a camera's mount on its module) is parsed alike in `identify` (offline
// and against the server), `batch` and `stream`.
#ifndef IAMRI_CLIENT_CAMERA_OPTIONS_H_
#define IAMRI_CLIENT_CAMERA_OPTIONS_H_

#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "core/types.h"

namespace iamri::cli {

// `--camera`'s value: fx,fy,cx,cy with a pinhole's distortion (none, k1,k2,p1,p2[,k3] or
// k1,k2,p1,p2,k3,k4,k5,k6: 4, 8, 9 or 12 numbers), or fisheye:fx,fy,cx,cy,k1,k2,k3,k4 (the
// equidistant fisheye of cv::fisheye). InvalidArgument naming the problem.
absl::StatusOr<CameraIntrinsics> ParseCamera(const std::string& text);

// A camera calibration file: the camera, the frame size it was calibrated for and, when the
// file gives it, the camera's mount on its observer.
struct CameraFile {
  CameraIntrinsics camera;
  cv::Size image_size;
  std::optional<RigidTransform> camera_mount;
};

// Reads a ROS camera_info YAML file (image_width, image_height, camera_matrix.data (3 x 3, no
// skew), distortion_model plumb_bob | rational_polynomial | equidistant,
// distortion_coefficients.data) with, optionally, iamri's own key beside ROS's:
//   camera_mount:                  # the camera frame in the observer's frame, as --camera-mount
//     rotation: [r11, r12, r13, r21, r22, r23, r31, r32, r33]
//     translation_mm: [tx, ty, tz]
// (its rotation made exactly orthonormal). NotFound when it cannot be read; InvalidArgument
// naming the file, the line and the problem when it is malformed.
absl::StatusOr<CameraFile> ReadCameraFile(const std::string& path);

// `--camera-mount`'s value, r11,r12,r13,r21,r22,r23,r31,r32,r33,tx,ty,tz: the camera frame in
// the observer's frame (x forward, y left, z up; millimetres), its rotation made exactly
// orthonormal (core/module.h). InvalidArgument naming the problem.
absl::StatusOr<RigidTransform> ParseCameraMount(const std::string& text);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_CAMERA_OPTIONS_H_
