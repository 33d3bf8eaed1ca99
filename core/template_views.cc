#include "core/template_views.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/outline.h"

namespace iamri {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kHalfTurnDeg = 180.0;
// ASIFT's anti-aliasing: sigma = kAntiAlias * sqrt(t^2 - 1) across the squash.
constexpr double kAntiAlias = 0.8;
// The smallest view side extracted (pixels): below it no patch fits.
constexpr int kMinViewSide = 48;

}  // namespace

absl::Status TemplateViewsOptions::Validate() const {
  for (double t : tilts) {
    if (!(t > 1.0 && t <= 8.0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("template_views.tilts must be in (1, 8], got ", t));
    }
  }
  if (!(azimuth_step_deg > 0.0 && azimuth_step_deg <= kHalfTurnDeg)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "template_views.azimuth_step_deg must be in (0, 180], got ", azimuth_step_deg));
  }
  if (max_view_side_px < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "template_views.max_view_side_px must be >= 1, got ", max_view_side_px));
  }
  if (features_per_view < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "template_views.features_per_view must be >= 1, got ", features_per_view));
  }
  return absl::OkStatus();
}

std::vector<TemplateView> TemplateViews(cv::Size template_size,
                                        const TemplateViewsOptions& options) {
  std::vector<TemplateView> views;
  if (!options.enabled) return views;
  const std::vector<cv::Point2d> corners = RectangleOutline(template_size);
  for (double t : options.tilts) {
    const double step = options.azimuth_step_deg / t;
    const int count = std::max(1, static_cast<int>(std::ceil(kHalfTurnDeg / step - 1e-9)));
    for (int k = 0; k < count; ++k) {
      TemplateView view;
      view.tilt = t;
      view.azimuth_deg = k * kHalfTurnDeg / count;
      const double a = view.azimuth_deg * kPi / kHalfTurnDeg;
      // Squash by 1 / t along the direction (cos a, sin a): R(a) diag(1 / t, 1) R(-a).
      const double c = std::cos(a);
      const double s = std::sin(a);
      const double k11 = c * c / t + s * s;
      const double k12 = c * s / t - c * s;
      const double k22 = s * s / t + c * c;
      cv::Matx23d affine(k11, k12, 0.0, k12, k22, 0.0);
      // Shifted so that the view of the template's rectangle starts at (0, 0).
      double min_x = 1e300, min_y = 1e300, max_x = -1e300, max_y = -1e300;
      for (const cv::Point2d& p : corners) {
        const double x = k11 * p.x + k12 * p.y;
        const double y = k12 * p.x + k22 * p.y;
        min_x = std::min(min_x, x);
        min_y = std::min(min_y, y);
        max_x = std::max(max_x, x);
        max_y = std::max(max_y, y);
      }
      affine(0, 2) = -min_x;
      affine(1, 2) = -min_y;
      view.affine = affine;
      view.size = cv::Size(static_cast<int>(std::ceil(max_x - min_x)),
                           static_cast<int>(std::ceil(max_y - min_y)));
      views.push_back(view);
    }
  }
  return views;
}

cv::Mat RenderView(const cv::Mat& image, const TemplateView& view) {
  // The Gaussian across the squash: blur a copy rotated so that the squash runs along x.
  const double sigma = kAntiAlias * std::sqrt(view.tilt * view.tilt - 1.0);
  const cv::Point2f centre(0.5f * (image.cols - 1), 0.5f * (image.rows - 1));
  const cv::Mat to_axis = cv::getRotationMatrix2D(centre, view.azimuth_deg, 1.0);
  // Large enough for any rotation of the image.
  const int side = static_cast<int>(std::ceil(std::hypot(image.cols, image.rows)));
  cv::Mat shift = to_axis.clone();
  shift.at<double>(0, 2) += 0.5 * (side - image.cols);
  shift.at<double>(1, 2) += 0.5 * (side - image.rows);
  cv::Mat rotated;
  cv::warpAffine(image, rotated, shift, cv::Size(side, side), cv::INTER_LINEAR,
                 cv::BORDER_REFLECT_101);
  cv::GaussianBlur(rotated, rotated, cv::Size(0, 0), sigma, 0.01, cv::BORDER_REFLECT_101);
  // View pixels = affine * template pixels = affine * shift^-1 * rotated pixels.
  cv::Mat back;
  cv::invertAffineTransform(shift, back);
  const cv::Matx33d back3(back.at<double>(0, 0), back.at<double>(0, 1), back.at<double>(0, 2),
                          back.at<double>(1, 0), back.at<double>(1, 1), back.at<double>(1, 2),
                          0, 0, 1);
  const cv::Matx33d affine3(view.affine(0, 0), view.affine(0, 1), view.affine(0, 2),
                            view.affine(1, 0), view.affine(1, 1), view.affine(1, 2), 0, 0, 1);
  const cv::Matx33d from_rotated = affine3 * back3;
  cv::Mat rendered;
  cv::warpAffine(rotated, rendered, cv::Mat(from_rotated.get_minor<2, 3>(0, 0)), view.size,
                 cv::INTER_LINEAR, cv::BORDER_REFLECT_101);
  return rendered;
}

absl::StatusOr<ViewFeatures> ExtractViewFeatures(const FeatureExtractor& extractor,
                                                 const cv::Mat& image,
                                                 absl::Span<const cv::Point2d> outline,
                                                 const TemplateView& view) {
  ViewFeatures kept;
  const cv::Matx23d& a = view.affine;
  kept.to_view = cv::Matx33d(a(0, 0), a(0, 1), a(0, 2), a(1, 0), a(1, 1), a(1, 2), 0, 0, 1);
  kept.outline = MapPoints(kept.to_view, outline);
  kept.features.image_size = view.size;
  if (std::min(view.size.width, view.size.height) < kMinViewSide) return kept;
  absl::StatusOr<Extraction> extraction = extractor.Extract(RenderView(image, view));
  if (!extraction.ok()) return extraction.status();
  std::vector<int> inside;
  for (int i = 0; i < static_cast<int>(extraction->features.keypoints.size()); ++i) {
    const cv::Point2f& p = extraction->features.keypoints[i].pt;
    if (ConvexContains(kept.outline, cv::Point2d(p.x, p.y))) inside.push_back(i);
  }
  kept.features = SelectFeatures(extraction->features, inside);
  return kept;
}

}  // namespace iamri
