#include "core/outline.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

namespace iamri {
namespace {

constexpr double kFullTurn = 2.0 * 3.14159265358979323846;
// Tolerance of the total turning angle of a convex polygon (radians).
constexpr double kTurnTolerance = 1e-6;
// Cross products below this (px^2) count as collinear.
constexpr double kCollinear = 1e-9;

double Cross(const cv::Point2d& o, const cv::Point2d& a, const cv::Point2d& b) {
  return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
}

}  // namespace

std::vector<cv::Point2d> RectangleOutline(cv::Size size) {
  const double w = size.width;
  const double h = size.height;
  return {{0.0, 0.0}, {w, 0.0}, {w, h}, {0.0, h}};
}

std::vector<cv::Point2d> MapPoints(const cv::Matx33d& homography,
                                   absl::Span<const cv::Point2d> points) {
  std::vector<cv::Point2d> mapped;
  mapped.reserve(points.size());
  for (const cv::Point2d& p : points) {
    const cv::Vec3d q = homography * cv::Vec3d(p.x, p.y, 1.0);
    mapped.emplace_back(q[0] / q[2], q[1] / q[2]);
  }
  return mapped;
}

double SignedArea(absl::Span<const cv::Point2d> polygon) {
  const size_t n = polygon.size();
  double twice = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const cv::Point2d& a = polygon[i];
    const cv::Point2d& b = polygon[(i + 1) % n];
    twice += a.x * b.y - b.x * a.y;
  }
  return twice / 2.0;
}

cv::Point2d PolygonCentroid(absl::Span<const cv::Point2d> polygon) {
  const size_t n = polygon.size();
  double twice_area = 0.0;
  double cx = 0.0;
  double cy = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const cv::Point2d& a = polygon[i];
    const cv::Point2d& b = polygon[(i + 1) % n];
    const double cross = a.x * b.y - b.x * a.y;
    twice_area += cross;
    cx += (a.x + b.x) * cross;
    cy += (a.y + b.y) * cross;
  }
  if (std::abs(twice_area) < kCollinear) {
    // Degenerate polygon: fall back to the vertex mean.
    cv::Point2d mean(0.0, 0.0);
    for (const cv::Point2d& p : polygon) mean += p;
    return n > 0 ? mean * (1.0 / static_cast<double>(n)) : mean;
  }
  // eqs. (11)-(12): sum (x_i + x_{i+1}) (x_i y_{i+1} - x_{i+1} y_i) / (3 * 2A).
  return {cx / (3.0 * twice_area), cy / (3.0 * twice_area)};
}

double PolygonDiameter(absl::Span<const cv::Point2d> polygon) {
  double diameter = 0.0;
  for (const cv::Point2d& a : polygon) {
    for (const cv::Point2d& b : polygon)
      diameter = std::max(diameter, std::hypot(a.x - b.x, a.y - b.y));
  }
  return diameter;
}

double LocalScale(const cv::Matx33d& homography, const cv::Point2d& point) {
  const std::vector<cv::Point2d> q = MapPoints(
      homography,
      std::vector<cv::Point2d>{point, point + cv::Point2d(1, 0), point + cv::Point2d(0, 1)});
  const cv::Point2d dx = q[1] - q[0];
  const cv::Point2d dy = q[2] - q[0];
  return std::sqrt(std::abs(dx.x * dy.y - dx.y * dy.x));
}

bool IsConvexPolygon(absl::Span<const cv::Point2d> polygon) {
  const size_t n = polygon.size();
  if (n < 3) return false;
  int sign = 0;
  double turning = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const cv::Point2d& a = polygon[i];
    const cv::Point2d& b = polygon[(i + 1) % n];
    const cv::Point2d& c = polygon[(i + 2) % n];
    const double cross = Cross(a, b, c);
    if (std::abs(cross) < kCollinear || !std::isfinite(cross)) return false;
    const int s = cross > 0 ? 1 : -1;
    if (sign == 0) sign = s;
    if (s != sign) return false;
    const cv::Point2d u = b - a;
    const cv::Point2d v = c - b;
    turning += std::atan2(u.x * v.y - u.y * v.x, u.x * v.x + u.y * v.y);
  }
  // Same-sign turns that add up to more than one full turn trace a star: not simple.
  return std::abs(std::abs(turning) - kFullTurn) < kTurnTolerance * static_cast<double>(n) + 1e-3;
}

namespace {

// The intersection of `a` and `b` by OpenCV, and its area (<= 0 when none).
double IntersectConvex(absl::Span<const cv::Point2d> a, absl::Span<const cv::Point2d> b,
                       std::vector<cv::Point2f>* intersection) {
  std::vector<cv::Point2f> pa(a.begin(), a.end());
  std::vector<cv::Point2f> pb(b.begin(), b.end());
  if (SignedArea(a) < 0) std::reverse(pa.begin(), pa.end());
  if (SignedArea(b) < 0) std::reverse(pb.begin(), pb.end());
  return cv::intersectConvexConvex(pa, pb, *intersection, true);
}

}  // namespace

std::vector<cv::Point2d> ConvexIntersection(absl::Span<const cv::Point2d> a,
                                            absl::Span<const cv::Point2d> b) {
  std::vector<cv::Point2f> intersection;
  if (!(IntersectConvex(a, b, &intersection) > 0.0)) return {};
  return std::vector<cv::Point2d>(intersection.begin(), intersection.end());
}

double ConvexIntersectionArea(absl::Span<const cv::Point2d> a, absl::Span<const cv::Point2d> b) {
  std::vector<cv::Point2f> intersection;
  return std::max(0.0, IntersectConvex(a, b, &intersection));
}

double InFrameFraction(absl::Span<const cv::Point2d> polygon, cv::Size frame) {
  const double area = std::abs(SignedArea(polygon));
  return area > 0.0 ? ConvexIntersectionArea(polygon, RectangleOutline(frame)) / area : 0.0;
}

double ConvexIoU(absl::Span<const cv::Point2d> a, absl::Span<const cv::Point2d> b) {
  const double inter = ConvexIntersectionArea(a, b);
  const double uni = std::abs(SignedArea(a)) + std::abs(SignedArea(b)) - std::max(0.0, inter);
  return uni > 0.0 ? std::max(0.0, inter) / uni : 0.0;
}

bool ConvexContains(absl::Span<const cv::Point2d> polygon, const cv::Point2d& point) {
  const size_t n = polygon.size();
  if (n < 3) return false;
  int sign = 0;
  for (size_t i = 0; i < n; ++i) {
    const double cross = Cross(polygon[i], polygon[(i + 1) % n], point);
    if (cross == 0.0) continue;
    const int s = cross > 0 ? 1 : -1;
    if (sign == 0) sign = s;
    if (s != sign) return false;
  }
  return true;
}

}  // namespace iamri
