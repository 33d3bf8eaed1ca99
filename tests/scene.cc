#include "tests/scene.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/outline.h"

namespace iamri::testing {
namespace {

constexpr double kPi = 3.14159265358979323846;
// Gaussian sigma, in source pixels, of the anti-aliasing filter per unit of sqrt(d^2 - 1) for
// a shrink by d: half a pixel of the target grid.
constexpr double kAntiAliasSigmaPerShrink = 0.5;

}  // namespace

cv::Mat LoadPhoto(const std::string& name) {
  const std::string path = std::string(IAMRI_DATA_DIR) + "/" + name;
  cv::Mat image = cv::imread(path, cv::IMREAD_GRAYSCALE);
  EXPECT_FALSE(image.empty()) << "cannot read " << path
                              << ": run scripts/fetch-data.sh to fetch the photographs";
  return image;
}

cv::Matx33d PlaceTemplate(cv::Size template_size, double scale, double degrees, double tilt,
                          cv::Point2d center) {
  const double w = template_size.width;
  const double h = template_size.height;
  // Centre the template at the origin, normalised to unit half-width for the tilt.
  const cv::Matx33d to_origin(1, 0, -w / 2, 0, 1, -h / 2, 0, 0, 1);
  const cv::Matx33d tilt_map(1, 0, 0, 0, 1, 0, tilt / (w / 2), 0, 1);
  const double a = degrees * kPi / 180.0;
  const cv::Matx33d rotate_scale(scale * std::cos(a), -scale * std::sin(a), 0, scale * std::sin(a),
                                 scale * std::cos(a), 0, 0, 0, 1);
  const cv::Matx33d to_center(1, 0, center.x, 0, 1, center.y, 0, 0, 1);
  cv::Matx33d hm = to_center * rotate_scale * tilt_map * to_origin;
  return hm * (1.0 / hm(2, 2));
}

cv::Mat ComposeScene(const cv::Mat& background, const cv::Mat& object,
                     const std::vector<cv::Matx33d>& placements) {
  cv::Mat frame;
  cv::resize(background, frame, kFrameSize, 0, 0, cv::INTER_AREA);
  const cv::Mat mask(object.size(), CV_8U, cv::Scalar(255));
  for (const cv::Matx33d& h : placements) {
    // A camera's optics low-pass the image before it is sampled; a bilinear warp that shrinks
    // does not, and would alias. Pre-blur the object for the shrink at its centre.
    const double shrink =
        1.0 / std::max(LocalScale(h, cv::Point2d(object.cols / 2.0, object.rows / 2.0)), 1e-6);
    cv::Mat source = object;
    if (shrink > 1.0) {
      const double sigma = kAntiAliasSigmaPerShrink * std::sqrt(shrink * shrink - 1.0);
      cv::GaussianBlur(object, source, cv::Size(), sigma);
    }
    cv::Mat warped;
    cv::Mat warped_mask;
    cv::warpPerspective(source, warped, cv::Mat(h), kFrameSize, cv::INTER_LINEAR);
    cv::warpPerspective(mask, warped_mask, cv::Mat(h), kFrameSize, cv::INTER_NEAREST);
    warped.copyTo(frame, warped_mask);
  }
  return frame;
}

cv::Mat ApplyLightField(const cv::Mat& frame, double dark_gain, double bright_gain) {
  cv::Mat1f gain(frame.size());
  const cv::Point2d spot(frame.cols * 0.75, frame.rows * 0.3);
  const double spot_radius = frame.cols * 0.2;
  for (int y = 0; y < frame.rows; ++y) {
    for (int x = 0; x < frame.cols; ++x) {
      const double t = static_cast<double>(x) / (frame.cols - 1);
      const double d2 = (x - spot.x) * (x - spot.x) + (y - spot.y) * (y - spot.y);
      gain(y, x) = static_cast<float>(dark_gain + (bright_gain - dark_gain) * t +
                                      0.6 * std::exp(-d2 / (2 * spot_radius * spot_radius)));
    }
  }
  cv::Mat1f lit;
  frame.convertTo(lit, CV_32F);
  lit = lit.mul(gain);
  cv::Mat out;
  lit.convertTo(out, CV_8U);  // Saturates: over-exposed parts clip at 255.
  return out;
}

cv::Mat BlurAndNoise(const cv::Mat& frame, double blur_sigma, double noise_sigma, uint64_t seed) {
  cv::Mat blurred;
  if (blur_sigma > 0) {
    cv::GaussianBlur(frame, blurred, cv::Size(), blur_sigma);
  } else {
    blurred = frame.clone();
  }
  if (noise_sigma <= 0) return blurred;
  cv::RNG rng(seed);
  cv::Mat1f noise(frame.size());
  rng.fill(noise, cv::RNG::NORMAL, 0.0, noise_sigma);
  cv::Mat1f sum;
  blurred.convertTo(sum, CV_32F);
  sum += noise;
  cv::Mat out;
  sum.convertTo(out, CV_8U);
  return out;
}

cv::Mat MotionBlur(const cv::Mat& frame, int length_px, double degrees) {
  cv::Mat1f kernel(length_px, length_px, 0.0f);
  const double c = (length_px - 1) / 2.0;
  const double a = degrees * kPi / 180.0;
  // Dense samples along the segment, each splatted onto its nearest kernel cell.
  const int samples = 8 * length_px;
  for (int i = 0; i < samples; ++i) {
    const double t = (static_cast<double>(i) / (samples - 1) - 0.5) * (length_px - 1);
    kernel(static_cast<int>(std::lround(c + t * std::sin(a))),
           static_cast<int>(std::lround(c + t * std::cos(a)))) += 1.0f;
  }
  kernel /= cv::sum(kernel)[0];
  cv::Mat out;
  cv::filter2D(frame, out, -1, kernel, cv::Point(-1, -1), 0, cv::BORDER_REFLECT_101);
  return out;
}

std::vector<cv::Point2d> TrueOutline(cv::Size template_size, const cv::Matx33d& h) {
  return MapPoints(h, RectangleOutline(template_size));
}

cv::Point2d TrueCenter(cv::Size template_size, const cv::Matx33d& h) {
  return PolygonCentroid(TrueOutline(template_size, h));
}

cv::Matx33d RotationXYZ(double tilt_x_deg, double tilt_y_deg, double roll_deg) {
  const double ax = tilt_x_deg * CV_PI / 180.0, ay = tilt_y_deg * CV_PI / 180.0,
               az = roll_deg * CV_PI / 180.0;
  const cv::Matx33d rx(1, 0, 0, 0, std::cos(ax), -std::sin(ax), 0, std::sin(ax), std::cos(ax));
  const cv::Matx33d ry(std::cos(ay), 0, std::sin(ay), 0, 1, 0, -std::sin(ay), 0, std::cos(ay));
  const cv::Matx33d rz(std::cos(az), -std::sin(az), 0, std::sin(az), std::cos(az), 0, 0, 0, 1);
  return rz * ry * rx;
}

cv::Matx33d PoseHomography(const cv::Matx33d& camera, const cv::Matx33d& rotation,
                           const cv::Vec3d& translation_mm, cv::Size template_size,
                           cv::Size2d face_mm) {
  const double sx = face_mm.width / template_size.width;
  const double sy = face_mm.height / template_size.height;
  // Template pixel (x, y) -> face point ((x - (w - 1) / 2) sx, (y - (h - 1) / 2) sy).
  const cv::Matx33d to_face(sx, 0, -(template_size.width - 1) / 2.0 * sx, 0, sy,
                            -(template_size.height - 1) / 2.0 * sy, 0, 0, 1);
  const cv::Matx33d plane(rotation(0, 0), rotation(0, 1), translation_mm[0], rotation(1, 0),
                          rotation(1, 1), translation_mm[1], rotation(2, 0), rotation(2, 1),
                          translation_mm[2]);
  const cv::Matx33d h = camera * plane * to_face;
  return h * (1.0 / h(2, 2));
}

}  // namespace iamri::testing
