// Stage 8 (§2.3): the template outline mapped by the homography and its centroid (eqs. 11-12).
#ifndef IAMRI_CORE_OUTLINE_H_
#define IAMRI_CORE_OUTLINE_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/types/span.h"

namespace iamri {

// The corners of a w x h template: (0,0), (w,0), (w,h), (0,h), image coordinates.
std::vector<cv::Point2d> RectangleOutline(cv::Size size);

// Maps points through a homography (x' = (h11 x + h12 y + h13) / (h31 x + h32 y + h33), ...).
std::vector<cv::Point2d> MapPoints(const cv::Matx33d& homography,
                                   absl::Span<const cv::Point2d> points);

// Signed area (shoelace), positive for counter-clockwise in a y-up frame.
double SignedArea(absl::Span<const cv::Point2d> polygon);

// Centroid of a simple polygon. For a quadrilateral it is exactly eqs. (11)-(12): the
// 1/(6A) shoelace sums, which the paper writes expanded with the 3 in the denominator.
cv::Point2d PolygonCentroid(absl::Span<const cv::Point2d> polygon);

// Largest distance between two vertices (the diagonal of a quadrilateral outline), pixels.
double PolygonDiameter(absl::Span<const cv::Point2d> polygon);

// Square root of the area magnification of `homography` at `point`: how many output pixels one
// input pixel spans along a side, locally.
double LocalScale(const cv::Matx33d& homography, const cv::Point2d& point);

// True for a simple (non-self-intersecting) strictly convex polygon of >= 3 vertices.
bool IsConvexPolygon(absl::Span<const cv::Point2d> polygon);

// The intersection of two convex polygons (either winding), counter-clockwise in a y-up frame;
// empty when they do not overlap.
std::vector<cv::Point2d> ConvexIntersection(absl::Span<const cv::Point2d> a,
                                            absl::Span<const cv::Point2d> b);

// Area of the intersection of two convex polygons (either winding), pixels squared.
double ConvexIntersectionArea(absl::Span<const cv::Point2d> a, absl::Span<const cv::Point2d> b);

// The share of the convex polygon's area inside a frame of `frame` pixels (its pixel-centre
// rectangle (0,0)-(w,h), as RectangleOutline); 0 for a degenerate polygon.
double InFrameFraction(absl::Span<const cv::Point2d> polygon, cv::Size frame);

// Area of the intersection of two convex polygons divided by the area of their union.
double ConvexIoU(absl::Span<const cv::Point2d> a, absl::Span<const cv::Point2d> b);

// True when `point` lies inside the convex polygon (either winding).
bool ConvexContains(absl::Span<const cv::Point2d> polygon, const cv::Point2d& point);

}  // namespace iamri

#endif  // IAMRI_CORE_OUTLINE_H_
