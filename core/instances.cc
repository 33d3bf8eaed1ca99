#include "core/instances.h"

#include <algorithm>
#include <utility>

#include "core/outline.h"

namespace iamri {
namespace {

bool Coincide(const Detection& d, absl::Span<const cv::Point2d> outline,
              const cv::Point2d& center, double max_iou) {
  if (ConvexContains(d.outline, center)) return true;
  return outline.size() >= 3 &&
         (ConvexContains(outline, d.center) || ConvexIoU(d.outline, outline) > max_iou);
}

}  // namespace

bool IsDuplicate(const std::vector<Detection>& accepted, absl::Span<const cv::Point2d> outline,
                 const cv::Point2d& center, int inliers, double max_iou) {
  return std::any_of(accepted.begin(), accepted.end(), [&](const Detection& d) {
    return d.inliers >= inliers && Coincide(d, outline, center, max_iou);
  });
}

bool AddInstance(Detection&& detection, double max_iou, std::vector<Detection>* found,
                 std::vector<Detection>* replaced) {
  if (IsDuplicate(*found, detection.outline, detection.center, detection.inliers, max_iou)) {
    return false;
  }
  std::vector<Detection> kept;
  kept.reserve(found->size() + 1);
  for (Detection& d : *found) {
    if (Coincide(d, detection.outline, detection.center, max_iou)) {
      if (replaced != nullptr) replaced->push_back(std::move(d));
    } else {
      kept.push_back(std::move(d));
    }
  }
  kept.push_back(std::move(detection));
  *found = std::move(kept);
  return true;
}

}  // namespace iamri
