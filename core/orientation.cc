#include "core/orientation.h"

#include <array>
#include <cmath>
#include <cstdint>
#include <opencv2/core/hal/intrin.hpp>

namespace iamri {
namespace {

constexpr double kRadiansToDegrees = 180.0 / 3.14159265358979323846;
constexpr double kFullTurnDegrees = 360.0;

}  // namespace

std::vector<int> CircularPatchExtents(int radius) {
  // The disc u^2 + v^2 <= r^2 + r, i.e. the pixels whose centres lie within about r + 1/2 of
  // the centre; the condition is symmetric in u and v, so the set is closed under 90-degree
  // rotations and transposition.
  std::vector<int> extents(radius + 1);
  const int limit = radius * radius + radius;
  for (int v = 0; v <= radius; ++v) {
    int u = 0;
    while ((u + 1) * (u + 1) + v * v <= limit) ++u;
    extents[v] = u;
  }
  return extents;
}

namespace {

// First moments of the circular patch around (x, y): m10 = sum of u * I(u, v), m01 = sum of
// v * I(u, v) (integer sums, so every way of adding them gives the same result).
struct Moments {
  long m10 = 0;
  long m01 = 0;
};

Moments ScalarMoments(const cv::Mat& image, int x, int y, const std::vector<int>& extents) {
  const int radius = static_cast<int>(extents.size()) - 1;
  Moments m;
  for (int v = -radius; v <= radius; ++v) {
    const uint8_t* row = image.ptr<uint8_t>(y + v) + x;
    const int extent = extents[v < 0 ? -v : v];
    long row_sum = 0;
    for (int u = -extent; u <= extent; ++u) {
      row_sum += row[u];
      m.m10 += static_cast<long>(u) * row[u];
    }
    m.m01 += static_cast<long>(v) * row_sum;
  }
  return m;
}

#if CV_SIMD128
// The vector form reads each patch row as two blocks of 16 pixels that both lie inside the
// row's [-radius, radius] (so no byte outside the patch is read): the left block holds
// u = -radius .. 15 - radius and counts u <= 0, the right block u = radius - 15 .. radius and
// counts u >= 1; together they cover 2 * radius + 1 <= 32 pixels once each.
constexpr int kBlock = 16;
constexpr int kMinVectorRadius = (kBlock + 1) / 2;
constexpr int kMaxVectorRadius = kBlock - 1;

Moments VectorMoments(const cv::Mat& image, int x, int y, const std::vector<int>& extents) {
  const int radius = static_cast<int>(extents.size()) - 1;
  // u of each lane: left block lanes 0-15, right block lanes 16-31.
  std::array<int16_t, 2 * kBlock> lane_u;
  for (int i = 0; i < kBlock; ++i) {
    lane_u[i] = static_cast<int16_t>(i - radius);
    lane_u[kBlock + i] = static_cast<int16_t>(radius - (kBlock - 1) + i);
  }
  cv::v_int16x8 u[4];
  cv::v_int16x8 counted[4];  // All ones where the block counts the lane's u.
  for (int k = 0; k < 4; ++k) {
    u[k] = cv::v_load(lane_u.data() + 8 * k);
    counted[k] = k < 2 ? (u[k] <= cv::v_setzero_s16()) : (u[k] >= cv::v_setall_s16(1));
  }
  cv::v_int32x4 m10 = cv::v_setzero_s32();
  cv::v_int32x4 m01 = cv::v_setzero_s32();
  for (int v = -radius; v <= radius; ++v) {
    const uint8_t* row = image.ptr<uint8_t>(y + v) + x;
    const int16_t extent = static_cast<int16_t>(extents[v < 0 ? -v : v]);
    cv::v_uint16x8 px[4];
    cv::v_expand(cv::v_load(row - radius), px[0], px[1]);
    cv::v_expand(cv::v_load(row + radius - (kBlock - 1)), px[2], px[3]);
    const cv::v_int16x8 low = cv::v_setall_s16(static_cast<int16_t>(-extent));
    const cv::v_int16x8 high = cv::v_setall_s16(extent);
    const cv::v_int16x8 row_v = cv::v_setall_s16(static_cast<int16_t>(v));
    for (int k = 0; k < 4; ++k) {
      const cv::v_int16x8 inside = counted[k] & (u[k] >= low) & (u[k] <= high);
      const cv::v_int16x8 pixels = cv::v_reinterpret_as_s16(px[k]);
      m10 += cv::v_dotprod(pixels, u[k] & inside);
      m01 += cv::v_dotprod(pixels, row_v & inside);
    }
  }
  return Moments{cv::v_reduce_sum(m10), cv::v_reduce_sum(m01)};
}
#endif

}  // namespace

float IntensityCentroidAngle(const cv::Mat& image, int x, int y, const std::vector<int>& extents) {
  const int radius = static_cast<int>(extents.size()) - 1;
  Moments m;
#if CV_SIMD128
  if (radius >= kMinVectorRadius && radius <= kMaxVectorRadius) {
    m = VectorMoments(image, x, y, extents);
  } else {
    m = ScalarMoments(image, x, y, extents);
  }
#else
  m = ScalarMoments(image, x, y, extents);
#endif
  const long m10 = m.m10;
  const long m01 = m.m01;
  double angle = std::atan2(static_cast<double>(m01), static_cast<double>(m10)) * kRadiansToDegrees;
  if (angle < 0.0) angle += kFullTurnDegrees;
  if (angle >= kFullTurnDegrees) angle -= kFullTurnDegrees;
  return static_cast<float>(angle);
}

}  // namespace iamri
