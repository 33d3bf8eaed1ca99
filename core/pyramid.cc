#include "core/pyramid.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"

namespace iamri {
namespace {

// The eq. (2) constant subtracted from log2(min(M, N)).
constexpr int kEq2Offset = 3;

}  // namespace

absl::Status PyramidOptions::Validate() const {
  if (!(scale_factor > 1.0 && scale_factor <= 2.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.scale_factor must be in (1, 2], got ", scale_factor));
  }
  if (!(frame_rate_hz > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.frame_rate_hz must be > 0, got ", frame_rate_hz));
  }
  if (!(mu >= 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat("pyramid.mu must be >= 0, got ", mu));
  }
  if (min_levels < 1 || max_levels < min_levels) {
    return absl::InvalidArgumentError(absl::StrCat("pyramid levels must satisfy 1 <= min_levels (",
                                                   min_levels, ") <= max_levels (", max_levels,
                                                   ")"));
  }
  if (num_levels_override < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.num_levels_override must be >= 0, got ", num_levels_override));
  }
  if (min_level_side_px < 8) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.min_level_side_px must be >= 8, got ", min_level_side_px));
  }
  if (!(blur_sigma >= 0.0 && blur_sigma <= 10.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.blur_sigma must be in [0, 10], got ", blur_sigma));
  }
  if (max_base_side_px < 0 || upsample_below_px < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "pyramid.max_base_side_px and upsample_below_px must be >= 0, got ", max_base_side_px,
        " and ", upsample_below_px));
  }
  if (max_base_side_px > 0 && upsample_below_px > max_base_side_px) {
    return absl::InvalidArgumentError(absl::StrCat("pyramid.upsample_below_px (", upsample_below_px,
                                                   ") must not exceed max_base_side_px (",
                                                   max_base_side_px, ")"));
  }
  if (!(max_upsampling >= 1.0 && max_upsampling <= 4.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.max_upsampling must be in [1, 4], got ", max_upsampling));
  }
  return absl::OkStatus();
}

double PyramidBaseScale(cv::Size image_size, const PyramidOptions& options) {
  const int longer = std::max(image_size.width, image_size.height);
  if (options.max_base_side_px > 0 && longer > options.max_base_side_px) {
    return static_cast<double>(longer) / options.max_base_side_px;
  }
  if (options.upsample_below_px > 0 && longer < options.upsample_below_px) {
    return std::max(1.0 / options.max_upsampling,
                    static_cast<double>(longer) / options.upsample_below_px);
  }
  return 1.0;
}

int NumPyramidLevels(cv::Size image_size, const PyramidOptions& options) {
  int levels = options.num_levels_override;
  if (levels == 0) {
    const int shorter = std::max(1, std::min(image_size.width, image_size.height));
    levels = static_cast<int>(std::floor(std::log2(static_cast<double>(shorter)))) -
             static_cast<int>(std::floor(options.mu / options.frame_rate_hz)) - kEq2Offset;
  }
  return std::clamp(levels, options.min_levels, options.max_levels);
}

absl::StatusOr<Pyramid> BuildPyramid(const cv::Mat& gray, const PyramidOptions& options) {
  if (gray.empty()) return absl::InvalidArgumentError("pyramid: the image is empty");
  if (gray.type() != CV_8UC1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "pyramid: expected an 8-bit single-channel image, got OpenCV type ", gray.type()));
  }
  if (std::min(gray.cols, gray.rows) < options.min_level_side_px) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid: the image is ", gray.cols, "x", gray.rows,
                     " pixels; the shorter side must be at least ", options.min_level_side_px));
  }
  return internal::GuardOpenCv("pyramid", [&]() -> absl::StatusOr<Pyramid> {
    const int wanted = NumPyramidLevels(gray.size(), options);
    const double base_scale = PyramidBaseScale(gray.size(), options);
    Pyramid pyramid;
    // Never written in place: `gray` is the caller's image.
    cv::Mat resized = gray;
    if (base_scale != 1.0) {
      const cv::Size size(static_cast<int>(std::lround(gray.cols / base_scale)),
                          static_cast<int>(std::lround(gray.rows / base_scale)));
      cv::resize(gray, resized, size, 0, 0, base_scale > 1.0 ? cv::INTER_AREA : cv::INTER_CUBIC);
    }
    cv::Mat base;
    if (options.blur_sigma > 0.0) {
      cv::GaussianBlur(resized, base, cv::Size(), options.blur_sigma, options.blur_sigma,
                       cv::BORDER_REFLECT_101);
    } else {
      base = resized.clone();
    }
    pyramid.levels.push_back(base);
    pyramid.scales.push_back(base_scale);
    for (int k = 1; k < wanted; ++k) {
      const double scale = base_scale * std::pow(options.scale_factor, k);
      const cv::Size size(static_cast<int>(std::lround(gray.cols / scale)),
                          static_cast<int>(std::lround(gray.rows / scale)));
      if (std::min(size.width, size.height) < options.min_level_side_px) break;
      cv::Mat level;
      cv::resize(pyramid.levels.back(), level, size, 0, 0, cv::INTER_LINEAR);
      pyramid.levels.push_back(level);
      pyramid.scales.push_back(scale);
    }
    return pyramid;
  });
}

}  // namespace iamri
