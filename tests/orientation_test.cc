#include "core/orientation.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace iamri {
namespace {

double AngleGap(double a, double b) {
  const double d = std::fmod(std::abs(a - b), 360.0);
  return std::min(d, 360.0 - d);
}

// A patch whose brightness grows along the direction `degrees` (x right, y down).
cv::Mat Ramp(double degrees) {
  cv::Mat image(61, 61, CV_8U);
  const double a = degrees * 3.14159265358979323846 / 180.0;
  for (int y = 0; y < image.rows; ++y) {
    for (int x = 0; x < image.cols; ++x) {
      const double t = (x - 30) * std::cos(a) + (y - 30) * std::sin(a);
      image.at<uint8_t>(y, x) = cv::saturate_cast<uint8_t>(128 + 3.5 * t);
    }
  }
  return image;
}

TEST(OrientationTest, PointsTowardsTheBrightSide) {
  const std::vector<int> extents = CircularPatchExtents(15);
  for (double degrees : {0.0, 30.0, 90.0, 135.0, 200.0, 270.0, 333.0}) {
    EXPECT_LT(AngleGap(IntensityCentroidAngle(Ramp(degrees), 30, 30, extents), degrees), 2.0)
        << degrees;
  }
}

TEST(OrientationTest, FollowsARotatedPatch) {
  cv::RNG rng(5);
  cv::Mat small(8, 8, CV_8U);
  rng.fill(small, cv::RNG::UNIFORM, 0, 256);
  cv::Mat image;
  cv::resize(small, image, cv::Size(61, 61), 0, 0, cv::INTER_CUBIC);
  const std::vector<int> extents = CircularPatchExtents(15);
  const float angle = IntensityCentroidAngle(image, 30, 30, extents);
  cv::Mat rotated;
  cv::rotate(image, rotated, cv::ROTATE_90_CLOCKWISE);  // +90 degrees with y pointing down.
  EXPECT_LT(AngleGap(IntensityCentroidAngle(rotated, 30, 30, extents), angle + 90.0), 1e-3);
}

// The angle from the moments summed pixel by pixel over the disc, as the paper defines them.
float ReferenceAngle(const cv::Mat& image, int x, int y, const std::vector<int>& extents) {
  const int radius = static_cast<int>(extents.size()) - 1;
  long m10 = 0;
  long m01 = 0;
  for (int v = -radius; v <= radius; ++v) {
    for (int u = -extents[std::abs(v)]; u <= extents[std::abs(v)]; ++u) {
      m10 += u * image.at<uint8_t>(y + v, x + u);
      m01 += v * image.at<uint8_t>(y + v, x + u);
    }
  }
  double angle = std::atan2(static_cast<double>(m01), static_cast<double>(m10)) * 180.0 /
                 3.14159265358979323846;
  if (angle < 0.0) angle += 360.0;
  if (angle >= 360.0) angle -= 360.0;
  return static_cast<float>(angle);
}

// Every radius (the vector path covers 8-15, the scalar one the rest), on random pixels, with
// patches that touch the image's edges (a read outside the patch would show under ASan).
TEST(OrientationTest, SameAngleAsThePixelByPixelMoments) {
  cv::RNG rng(7);
  for (int radius = 3; radius <= 20; ++radius) {
    const std::vector<int> extents = CircularPatchExtents(radius);
    cv::Mat image(2 * radius + 9, 2 * radius + 13, CV_8U);
    rng.fill(image, cv::RNG::UNIFORM, 0, 256);
    for (int y = radius; y < image.rows - radius; ++y) {
      for (int x = radius; x < image.cols - radius; ++x) {
        ASSERT_EQ(IntensityCentroidAngle(image, x, y, extents),
                  ReferenceAngle(image, x, y, extents))
            << "radius " << radius << " at " << x << "," << y;
      }
    }
  }
}

TEST(CircularPatchExtentsTest, SymmetricDisc) {
  const std::vector<int> extents = CircularPatchExtents(15);
  ASSERT_EQ(extents.size(), 16u);
  EXPECT_EQ(extents[0], 15);
  EXPECT_EQ(extents[15], 3);
  for (int v = 0; v <= 15; ++v) {
    for (int u = 0; u <= 15; ++u) {
      // (u, v) in the patch exactly when (v, u) is.
      EXPECT_EQ(u <= extents[v], v <= extents[u]) << u << "," << v;
    }
  }
}

}  // namespace
}  // namespace iamri
