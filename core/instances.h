// Which instances of one template a frame keeps (beyond the paper, which reports one): a model
// that coincides with an instance found already is that instance, not another. The stronger of
// the two (more inliers) is the one kept, whichever was found first: the first look fits the
// frame's features and the second look each candidate region's, so a chance fit of a few
// inliers elsewhere may come before the module's own, and a chance fit's outline can be large
// enough to hold the module's centre.
#ifndef IAMRI_CORE_INSTANCES_H_
#define IAMRI_CORE_INSTANCES_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/types/span.h"
#include "core/types.h"

namespace iamri {

// A candidate with `inliers` at `outline` (may be empty: its centre only) coincides with an
// instance of `accepted` when its centre lies inside that instance's outline, or that
// instance's centre inside its outline, or the two outlines overlap by more than `max_iou`
// (intersection over union). True when it coincides with one that has at least `inliers`
// inliers: a duplicate, not worth verifying. A candidate that coincides only with weaker
// instances replaces them (AddInstance).
bool IsDuplicate(const std::vector<Detection>& accepted, absl::Span<const cv::Point2d> outline,
                 const cv::Point2d& center, int inliers, double max_iou);

// Adds `detection` to `found` unless it is a duplicate there (IsDuplicate); the weaker
// instances it coincides with are moved to `replaced` (may be null). False when not added,
// and then `detection` is left as it was.
bool AddInstance(Detection&& detection, double max_iou, std::vector<Detection>* found,
                 std::vector<Detection>* replaced);

}  // namespace iamri

#endif  // IAMRI_CORE_INSTANCES_H_
