#include "core/lens.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/cv_guard.h"
#include "core/extractor.h"
#include "core/outline.h"
#include "core/status_macros.h"

namespace iamri {
namespace {

// The canvas is found by projecting a grid of this many normalised points per side over the
// field (LensOptions::max_field_angle_deg) and keeping those that land in the frame.
constexpr int kFieldGridSide = 201;
// Iterations and tolerance of the point undistortion (both OpenCV models invert numerically).
constexpr int kUndistortIterations = 30;
constexpr double kUndistortEpsilon = 1e-9;
// A field point counts when it comes back within this many rectified pixels.
constexpr double kFieldRoundTripPx = 0.5;
// Lenses a LensCache keeps (cameras of one caller's streams).
constexpr size_t kCachedLenses = 4;
// The reported outline's samples per template edge at most.
constexpr int kMaxSamplesPerEdge = 64;

bool Finite(double v) { return std::isfinite(v); }

cv::Matx33d Translation(const cv::Point2d& t) {
  return cv::Matx33d(1.0, 0.0, t.x, 0.0, 1.0, t.y, 0.0, 0.0, 1.0);
}

cv::Matx33d Normalized(const cv::Matx33d& h) { return h * (1.0 / h(2, 2)); }

// Normalised image points (x, y, 1) of the camera's rectified pixels through `camera`.
std::vector<cv::Point2d> ProjectNormalized(const CameraIntrinsics& camera,
                                           absl::Span<const cv::Point2d> normalized) {
  std::vector<cv::Point3d> rays;
  rays.reserve(normalized.size());
  for (const cv::Point2d& p : normalized) rays.emplace_back(p.x, p.y, 1.0);
  return ProjectCameraPoints(camera, rays);
}

// Undistorted pixels of `camera` (the camera matrix `rectified`) of raw frame pixels.
std::vector<cv::Point2d> UndistortPixels(const CameraIntrinsics& camera,
                                         const cv::Matx33d& rectified,
                                         absl::Span<const cv::Point2d> frame_points) {
  std::vector<cv::Point2d> out;
  if (frame_points.empty()) return out;
  const std::vector<cv::Point2d> in(frame_points.begin(), frame_points.end());
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS,
                                  kUndistortIterations, kUndistortEpsilon);
  if (camera.lens == LensModel::kFisheye) {
    cv::fisheye::undistortPoints(in, out, CameraMatrix(camera), camera.distortion, cv::noArray(),
                                 rectified, criteria);
  } else {
    cv::undistortPoints(in, out, CameraMatrix(camera), camera.distortion, cv::noArray(), rectified,
                        criteria);
  }
  return out;
}

}  // namespace

absl::Status LensOptions::Validate() const {
  if (!(max_field_angle_deg > 0.0 && max_field_angle_deg < 89.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("lens.max_field_angle_deg must be in (0, 89), got ", max_field_angle_deg));
  }
  if (!(outline_step_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("lens.outline_step_px must be > 0, got ", outline_step_px));
  }
  if (!(max_round_trip_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("lens.max_round_trip_px must be > 0, got ", max_round_trip_px));
  }
  return absl::OkStatus();
}

absl::Status ValidateCameraIntrinsics(const CameraIntrinsics& camera) {
  if (!(Finite(camera.fx) && camera.fx > 0.0 && Finite(camera.fy) && camera.fy > 0.0)) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "camera focal lengths must be finite and > 0 px, got fx %g, fy %g", camera.fx, camera.fy));
  }
  if (!(Finite(camera.cx) && Finite(camera.cy))) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "camera principal point must be finite, got (%g, %g)", camera.cx, camera.cy));
  }
  const size_t n = camera.distortion.size();
  if (camera.lens == LensModel::kFisheye) {
    if (n != 4) {
      return absl::InvalidArgumentError(
          absl::StrFormat("a fisheye camera takes 4 distortion values (k1,k2,k3,k4), got %d", n));
    }
  } else if (n != 0 && n != 4 && n != 5 && n != 8) {
    return absl::InvalidArgumentError(
        absl::StrFormat("camera distortion takes 0, 4 (k1,k2,p1,p2), 5 (k1,k2,p1,p2,k3) or 8 "
                        "(k1,k2,p1,p2,k3,k4,k5,k6) values, got %d",
                        n));
  }
  if (!std::all_of(camera.distortion.begin(), camera.distortion.end(), Finite)) {
    return absl::InvalidArgumentError("camera distortion values must be finite");
  }
  return absl::OkStatus();
}

cv::Matx33d CameraMatrix(const CameraIntrinsics& camera) {
  return cv::Matx33d(camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0);
}

bool HasLens(const CameraIntrinsics& camera) {
  return camera.lens == LensModel::kFisheye ||
         std::any_of(camera.distortion.begin(), camera.distortion.end(),
                     [](double k) { return k != 0.0; });
}

std::vector<cv::Point2d> ProjectCameraPoints(const CameraIntrinsics& camera,
                                             absl::Span<const cv::Point3d> points) {
  std::vector<cv::Point2d> projected;
  if (points.empty()) return projected;
  const std::vector<cv::Point3d> object(points.begin(), points.end());
  const cv::Vec3d zero(0.0, 0.0, 0.0);
  if (camera.lens == LensModel::kFisheye) {
    cv::fisheye::projectPoints(object, projected, zero, zero, CameraMatrix(camera),
                               camera.distortion);
  } else {
    cv::projectPoints(object, zero, zero, CameraMatrix(camera), camera.distortion, projected);
  }
  return projected;
}

absl::StatusOr<Lens> Lens::Create(const CameraIntrinsics& camera, cv::Size frame_size,
                                  const LensOptions& options) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  IAMRI_RETURN_IF_ERROR(ValidateCameraIntrinsics(camera));
  if (!HasLens(camera)) return absl::InvalidArgumentError("the camera has no lens to model");
  if (frame_size.width <= 0 || frame_size.height <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("lens: bad frame size ", frame_size.width, " x ", frame_size.height));
  }
  return internal::GuardOpenCv("lens", [&]() -> absl::StatusOr<Lens> {
    Lens lens;
    lens.camera_ = camera;
    lens.options_ = options;
    lens.frame_size_ = frame_size;
    // The field: normalised points within the angle whose frame pixels lie in the frame and
    // come back where they started (past a polynomial's fold they do not).
    const double reach = std::tan(options.max_field_angle_deg * CV_PI / 180.0);
    std::vector<cv::Point2d> grid;
    for (int row = 0; row < kFieldGridSide; ++row) {
      for (int col = 0; col < kFieldGridSide; ++col) {
        const cv::Point2d p(reach * (2.0 * col / (kFieldGridSide - 1) - 1.0),
                            reach * (2.0 * row / (kFieldGridSide - 1) - 1.0));
        if (p.dot(p) <= reach * reach) grid.push_back(p);
      }
    }
    const std::vector<cv::Point2d> in_frame = ProjectNormalized(camera, grid);
    const cv::Matx33d k = CameraMatrix(camera);
    const std::vector<cv::Point2d> back = UndistortPixels(camera, k, in_frame);
    double min_x = camera.cx, max_x = camera.cx, min_y = camera.cy, max_y = camera.cy;
    const cv::Rect2d frame_rect(0.0, 0.0, frame_size.width - 1.0, frame_size.height - 1.0);
    for (size_t i = 0; i < grid.size(); ++i) {
      const cv::Point2d rectified(camera.fx * grid[i].x + camera.cx,
                                  camera.fy * grid[i].y + camera.cy);
      if (!frame_rect.contains(in_frame[i]) || cv::norm(back[i] - rectified) > kFieldRoundTripPx)
        continue;
      min_x = std::min(min_x, rectified.x);
      max_x = std::max(max_x, rectified.x);
      min_y = std::min(min_y, rectified.y);
      max_y = std::max(max_y, rectified.y);
    }
    // One grid step of margin on every side.
    const double step_x = 2.0 * reach * camera.fx / (kFieldGridSide - 1);
    const double step_y = 2.0 * reach * camera.fy / (kFieldGridSide - 1);
    lens.canvas_offset_ = cv::Point2d(std::ceil(step_x - min_x), std::ceil(step_y - min_y));
    lens.canvas_size_ =
        cv::Size(static_cast<int>(std::ceil(max_x + step_x + lens.canvas_offset_.x)) + 1,
                 static_cast<int>(std::ceil(max_y + step_y + lens.canvas_offset_.y)) + 1);
    lens.canvas_camera_ = camera;
    lens.canvas_camera_.lens = LensModel::kPinhole;
    lens.canvas_camera_.distortion.clear();
    lens.canvas_camera_.cx += lens.canvas_offset_.x;
    lens.canvas_camera_.cy += lens.canvas_offset_.y;
    cv::Mat map_xy, map_fraction;
    const cv::Matx33d canvas_k = CameraMatrix(lens.canvas_camera_);
    if (camera.lens == LensModel::kFisheye) {
      cv::fisheye::initUndistortRectifyMap(k, camera.distortion, cv::Matx33d::eye(), canvas_k,
                                           lens.canvas_size_, CV_16SC2, map_xy, map_fraction);
    } else {
      cv::initUndistortRectifyMap(k, camera.distortion, cv::Matx33d::eye(), canvas_k,
                                  lens.canvas_size_, CV_16SC2, map_xy, map_fraction);
    }
    lens.map_xy_ = std::make_shared<const cv::Mat>(std::move(map_xy));
    lens.map_fraction_ = std::make_shared<const cv::Mat>(std::move(map_fraction));
    return lens;
  });
}

std::vector<cv::Point2f> Lens::Undistort(absl::Span<const cv::Point2f> frame_points,
                                         std::vector<bool>* valid) const {
  std::vector<cv::Point2d> in;
  in.reserve(frame_points.size());
  for (const cv::Point2f& p : frame_points) in.emplace_back(p.x, p.y);
  const std::vector<cv::Point2d> on_canvas =
      UndistortPixels(camera_, CameraMatrix(canvas_camera_), in);
  const std::vector<cv::Point2d> again = Distort(on_canvas);
  const cv::Rect2d canvas(0.0, 0.0, canvas_size_.width - 1.0, canvas_size_.height - 1.0);
  std::vector<cv::Point2f> out;
  out.reserve(in.size());
  valid->assign(in.size(), false);
  for (size_t i = 0; i < in.size(); ++i) {
    out.emplace_back(static_cast<float>(on_canvas[i].x), static_cast<float>(on_canvas[i].y));
    (*valid)[i] =
        canvas.contains(on_canvas[i]) && cv::norm(again[i] - in[i]) <= options_.max_round_trip_px;
  }
  return out;
}

std::vector<cv::Point2d> Lens::Distort(absl::Span<const cv::Point2d> canvas_points) const {
  std::vector<cv::Point2d> normalized;
  normalized.reserve(canvas_points.size());
  for (const cv::Point2d& p : canvas_points) {
    normalized.emplace_back((p.x - canvas_camera_.cx) / canvas_camera_.fx,
                            (p.y - canvas_camera_.cy) / canvas_camera_.fy);
  }
  return ProjectNormalized(camera_, normalized);
}

cv::Mat Lens::Rectify(const cv::Mat& frame) const {
  cv::Mat rectified;
  cv::remap(frame, rectified, *map_xy_, *map_fraction_, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar(0));
  return rectified;
}

Features Lens::RectifyFeatures(const Features& frame_features) const {
  std::vector<cv::Point2f> points;
  points.reserve(frame_features.keypoints.size());
  for (const cv::KeyPoint& k : frame_features.keypoints) points.push_back(k.pt);
  std::vector<bool> valid;
  const std::vector<cv::Point2f> moved = Undistort(points, &valid);
  std::vector<int> kept;
  for (size_t i = 0; i < valid.size(); ++i) {
    if (valid[i]) kept.push_back(static_cast<int>(i));
  }
  Features rectified = SelectFeatures(frame_features, kept);
  for (size_t row = 0; row < kept.size(); ++row) rectified.keypoints[row].pt = moved[kept[row]];
  rectified.image_size = canvas_size_;
  if (!frame_features.image.empty()) rectified.image = Rectify(frame_features.image);
  return rectified;
}

void Lens::ToFrame(absl::Span<const cv::Point2d> template_outline, Detection* detection) const {
  const cv::Matx33d on_canvas = detection->homography;
  std::vector<cv::Point2d> samples;
  const size_t n = template_outline.size();
  const std::vector<cv::Point2d> corners = MapPoints(on_canvas, template_outline);
  for (size_t i = 0; i < n; ++i) {
    const cv::Point2d& a = template_outline[i];
    const cv::Point2d& b = template_outline[(i + 1) % n];
    const double length = cv::norm(corners[(i + 1) % n] - corners[i]);
    const int pieces = std::clamp(static_cast<int>(std::ceil(length / options_.outline_step_px)), 1,
                                  kMaxSamplesPerEdge);
    for (int s = 0; s < pieces; ++s)
      samples.push_back(a + (b - a) * (static_cast<double>(s) / pieces));
  }
  detection->outline = Distort(MapPoints(on_canvas, samples));
  detection->center = Distort({PolygonCentroid(corners)}).front();
  std::vector<cv::Point2d> inliers;
  for (const auto& pair : detection->inlier_pairs) inliers.emplace_back(pair.second);
  const std::vector<cv::Point2d> frame_inliers = Distort(inliers);
  for (size_t i = 0; i < frame_inliers.size(); ++i) {
    detection->inlier_pairs[i].second = cv::Point2f(frame_inliers[i]);
  }
  detection->homography = Normalized(Translation(-canvas_offset_) * on_canvas);
}

void Lens::ToCanvas(absl::Span<const cv::Point2d> template_outline, Detection* detection) const {
  detection->homography = Normalized(Translation(canvas_offset_) * detection->homography);
  detection->outline = MapPoints(detection->homography, template_outline);
  detection->center = PolygonCentroid(detection->outline);
  std::vector<cv::Point2f> inliers;
  for (const auto& pair : detection->inlier_pairs) inliers.push_back(pair.second);
  std::vector<bool> valid;
  const std::vector<cv::Point2f> on_canvas = Undistort(inliers, &valid);
  for (size_t i = 0; i < on_canvas.size(); ++i) detection->inlier_pairs[i].second = on_canvas[i];
}

absl::StatusOr<std::shared_ptr<const Lens>> LensCache::Get(const CameraIntrinsics& camera,
                                                           cv::Size frame_size) {
  const auto same = [&](const std::shared_ptr<const Lens>& lens) {
    const CameraIntrinsics& c = lens->camera();
    return lens->frame_size() == frame_size && c.fx == camera.fx && c.fy == camera.fy &&
           c.cx == camera.cx && c.cy == camera.cy && c.lens == camera.lens &&
           c.distortion == camera.distortion;
  };
  {
    absl::MutexLock lock(&mutex_);
    const auto found = std::find_if(lenses_.begin(), lenses_.end(), same);
    if (found != lenses_.end()) {
      std::shared_ptr<const Lens> lens = *found;
      lenses_.erase(found);
      lenses_.push_front(lens);
      return lens;
    }
  }
  // Made without the lock (calls with known lenses go on meanwhile).
  IAMRI_ASSIGN_OR_RETURN(Lens made, Lens::Create(camera, frame_size, options_));
  auto lens = std::make_shared<const Lens>(std::move(made));
  absl::MutexLock lock(&mutex_);
  lenses_.push_front(lens);
  if (lenses_.size() > kCachedLenses) lenses_.pop_back();
  return lens;
}

}  // namespace iamri
