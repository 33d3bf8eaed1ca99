#include "core/extractor.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"
#include "core/orientation.h"
#include "core/parallel.h"
#include "core/status_macros.h"
#include "core/timing.h"

namespace iamri {
namespace {

// Level pixel centres map to image pixel centres: x_image = (x_level + 1/2) s - 1/2.
cv::Point2f LevelToImage(const cv::Point2f& p, double scale) {
  const float s = static_cast<float>(scale);
  return {(p.x + 0.5f) * s - 0.5f, (p.y + 0.5f) * s - 0.5f};
}

cv::Rect ToPixelRect(const cv::Rect2f& r) {
  const int x0 = static_cast<int>(std::floor(r.x));
  const int y0 = static_cast<int>(std::floor(r.y));
  const int x1 = static_cast<int>(std::ceil(r.x + r.width));
  const int y1 = static_cast<int>(std::ceil(r.y + r.height));
  return {x0, y0, x1 - x0, y1 - y0};
}

// SubtreeCapacity saturates at this depth difference (4^8 corners).
constexpr int kMaxCapacityDepth = 8;

int PerCellTarget(int budget, int cells) {
  return cells > 0 ? std::max(1, (budget + cells - 1) / cells) : 1;
}

// Capacity of a quadtree leaf at `depth` if it were split down to the maximum depth.
int SubtreeCapacity(int depth, const QuadtreeOptions& options) {
  return 1 << (2 * std::clamp(options.max_depth - depth, 0, kMaxCapacityDepth));
}

// §2.2 on one level: every sparse leaf of `tree` (see EnhancementOptions) in a bright or dark
// region is enhanced and searched again; when that finds more corners than the leaf had, its
// corners are replaced by the enhanced node's (at most what the leaf could hold if split to
// the maximum depth). The enhanced pixels of those nodes are written into `*enhanced_level`
// (a copy of the level, made at the first such node) so that the corners are oriented and
// described on them.
absl::Status EnhanceSparseNodes(const cv::Mat& level, const cv::Rect& inner, int target,
                                int budget, const QuadtreeResult& tree,
                                const ExtractorOptions& options,
                                std::vector<std::vector<LevelCorner>>* leaf_corners, int* total,
                                cv::Mat* enhanced_level, LevelStats* stats) {
  const AdaptiveFastOptions& fast_options = options.fast;
  const EnhancementOptions& enhancement = options.enhancement;
  // The largest sparse nodes lack the most features: first.
  std::vector<int> sparse;
  for (int i = 0; i < static_cast<int>(tree.leaves.size()); ++i) {
    const QuadtreeLeaf& leaf = tree.leaves[i];
    if (leaf.depth < options.quadtree.max_depth &&
        leaf.candidates <= enhancement.max_sparse_corners) {
      sparse.push_back(i);
    }
  }
  std::stable_sort(sparse.begin(), sparse.end(), [&tree](int a, int b) {
    return tree.leaves[a].region.area() > tree.leaves[b].region.area();
  });
  for (int leaf_index : sparse) {
    if (enhancement.only_under_budget && *total >= budget) break;
    const QuadtreeLeaf& leaf = tree.leaves[leaf_index];
    const cv::Rect node = ToPixelRect(leaf.region) & inner;
    NodeBrightness brightness = NodeBrightness::kNormal;
    cv::Rect patch_region;
    absl::StatusOr<cv::Mat> patch = EnhanceNode(level, node, fast_options.border_px, enhancement,
                                                &brightness, &patch_region);
    if (!patch.ok()) return patch.status();
    if (patch->empty()) continue;
    ++stats->enhanced_nodes;
    const cv::Rect local_node(node.x - patch_region.x, node.y - patch_region.y, node.width,
                              node.height);
    // The node lies inside the level border and the patch extends it by the border on every
    // side that is not the level edge, so the segment test may run on the whole node.
    AdaptiveFastOptions patch_options = fast_options;
    patch_options.border_px = 0;
    absl::StatusOr<FastResult> again =
        DetectAdaptiveFast(*patch, local_node, target, patch_options);
    if (!again.ok()) return again.status();
    std::vector<LevelCorner>& corners = (*leaf_corners)[leaf_index];
    if (static_cast<int>(again->corners.size()) <= static_cast<int>(corners.size())) continue;
    QuadtreeOptions subtree = options.quadtree;
    subtree.max_depth = std::max(0, options.quadtree.max_depth - leaf.depth);
    int room = SubtreeCapacity(leaf.depth, options.quadtree);
    if (enhancement.only_under_budget) {
      room = std::min(room, budget - *total + static_cast<int>(corners.size()));
    }
    const QuadtreeResult refined =
        DistributeQuadtree(again->corners, cv::Rect2f(local_node), room, subtree);
    if (refined.kept.size() <= corners.size()) continue;
    *total -= static_cast<int>(corners.size());
    corners.clear();
    const cv::Point2f offset(static_cast<float>(patch_region.x),
                             static_cast<float>(patch_region.y));
    for (int k : refined.kept) {
      LevelCorner corner = again->corners[k];
      corner.pt += offset;
      corner.enhanced = true;
      corners.push_back(corner);
    }
    *total += static_cast<int>(refined.kept.size());
    if (enhanced_level->empty()) *enhanced_level = level.clone();
    (*patch)(local_node).copyTo((*enhanced_level)(node));
  }
  return absl::OkStatus();
}

// Adaptive FAST, quadtree and enhancement of one pyramid level: the features kept, in level
// coordinates (angle not yet set). `*enhanced_level` receives the level with its enhanced
// nodes' pixels, or stays empty when no node was enhanced.
absl::StatusOr<std::vector<LevelCorner>> DetectOnLevel(const cv::Mat& level, int budget,
                                                       const ExtractorOptions& options,
                                                       cv::Mat* enhanced_level, LevelStats* stats,
                                                       StageTimings* timings,
                                                       std::vector<LevelCorner>* all_corners) {
  const AdaptiveFastOptions& fast_options = options.fast;
  const cv::Rect inner(fast_options.border_px, fast_options.border_px,
                       level.cols - 2 * fast_options.border_px,
                       level.rows - 2 * fast_options.border_px);
  std::vector<LevelCorner> kept;
  if (inner.width <= 0 || inner.height <= 0 || budget <= 0) return kept;
  const int target =
      PerCellTarget(budget, static_cast<int>(GridCells(inner, fast_options.cell_size).size()));

  Clock::time_point start = Clock::now();
  absl::StatusOr<FastResult> fast = DetectAdaptiveFast(level, inner, target, fast_options);
  if (!fast.ok()) return fast.status();
  timings->fast_ms += MillisecondsSince(start);
  stats->corners = static_cast<int>(fast->corners.size());

  start = Clock::now();
  const QuadtreeResult tree =
      DistributeQuadtree(fast->corners, cv::Rect2f(inner), budget, options.quadtree);
  timings->quadtree_ms += MillisecondsSince(start);

  // Per leaf, the corners it contributes; enhancement may replace a sparse leaf's corner.
  std::vector<std::vector<LevelCorner>> leaf_corners(tree.leaves.size());
  int total = 0;
  for (size_t i = 0; i < tree.leaves.size(); ++i) {
    if (tree.leaves[i].kept >= 0) {
      leaf_corners[i].push_back(fast->corners[tree.leaves[i].kept]);
      ++total;
    }
  }
  if (options.enhancement.enabled) {
    start = Clock::now();
    if (absl::Status status = EnhanceSparseNodes(level, inner, target, budget, tree, options,
                                                 &leaf_corners, &total, enhanced_level, stats);
        !status.ok()) {
      return status;
    }
    timings->enhancement_ms += MillisecondsSince(start);
  }
  for (auto& corners : leaf_corners) {
    for (LevelCorner& c : corners) kept.push_back(c);
  }
  stats->kept = static_cast<int>(kept.size());
  if (all_corners != nullptr) *all_corners = std::move(fast->corners);
  return kept;
}

// The keypoints of one pyramid level, and the enhanced pixels they were found on.
struct LevelKeypoints {
  std::vector<cv::KeyPoint> keypoints;
  std::vector<bool> on_enhanced;  // Per keypoint (EnhancedPixels::keypoints).
  cv::Mat enhanced_level;         // EnhancedPixels::levels.
};

// One level's keypoints (adaptive FAST, quadtree, enhancement, orientation), in image
// coordinates; `stats`, `timings` and `all_corners` (may be null) as in DetectOnLevel.
absl::StatusOr<LevelKeypoints> DetectLevelKeypoints(const Pyramid& pyramid, int k, int budget,
                                                    const ExtractorOptions& options,
                                                    const std::vector<int>& extents,
                                                    LevelStats* stats, StageTimings* timings,
                                                    std::vector<LevelCorner>* all_corners) {
  LevelKeypoints level;
  IAMRI_ASSIGN_OR_RETURN(const std::vector<LevelCorner> corners,
                         DetectOnLevel(pyramid.levels[k], budget, options,
                                       &level.enhanced_level, stats, timings, all_corners));
  const Clock::time_point start = Clock::now();
  const double scale = pyramid.scales[k];
  level.keypoints.reserve(corners.size());
  level.on_enhanced.reserve(corners.size());
  for (const LevelCorner& c : corners) {
    const int x = static_cast<int>(c.pt.x);
    const int y = static_cast<int>(c.pt.y);
    cv::KeyPoint kp;
    kp.pt = LevelToImage(c.pt, scale);
    kp.angle = IntensityCentroidAngle(c.enhanced ? level.enhanced_level : pyramid.levels[k], x, y,
                                      extents);
    kp.response = c.harris;
    kp.octave = k;
    kp.size = static_cast<float>(options.descriptor.patch_size * scale);
    level.keypoints.push_back(kp);
    level.on_enhanced.push_back(c.enhanced);
  }
  timings->fast_ms += MillisecondsSince(start);
  return level;
}

// Appends keypoints and their descriptor rows (one to one) to `features`.
void AppendFeatures(const std::vector<cv::KeyPoint>& keypoints, const cv::Mat& descriptors,
                    Features* features) {
  features->keypoints.insert(features->keypoints.end(), keypoints.begin(), keypoints.end());
  if (descriptors.empty()) return;
  if (features->descriptors.empty()) {
    features->descriptors = descriptors;
  } else {
    cv::vconcat(features->descriptors, descriptors, features->descriptors);
  }
}

// rBRIEF descriptors of `keypoints`: those found on enhanced pixels (§2.2) are described on
// them, the others on the pyramid. Fills features->keypoints and ->descriptors.
absl::Status DescribeKeypoints(const Pyramid& pyramid, const EnhancedPixels& enhanced,
                               const DescriptorOptions& options,
                               std::vector<cv::KeyPoint> keypoints, Features* features) {
  std::vector<cv::KeyPoint> plain;
  std::vector<cv::KeyPoint> on_enhanced;
  for (size_t i = 0; i < keypoints.size(); ++i) {
    (enhanced.keypoints[i] ? on_enhanced : plain).push_back(keypoints[i]);
  }
  if (absl::Status status =
          ComputeDescriptors(pyramid, options, &plain, &features->descriptors);
      !status.ok() || on_enhanced.empty()) {
    features->keypoints = std::move(plain);
    return status;
  }
  Pyramid enhanced_pyramid = pyramid;
  for (size_t k = 0; k < enhanced.levels.size(); ++k) {
    if (!enhanced.levels[k].empty()) enhanced_pyramid.levels[k] = enhanced.levels[k];
  }
  cv::Mat enhanced_descriptors;
  if (absl::Status status =
          ComputeDescriptors(enhanced_pyramid, options, &on_enhanced, &enhanced_descriptors);
      !status.ok()) {
    return status;
  }
  features->keypoints = std::move(plain);
  return internal::GuardOpenCv("descriptors", [&]() {
    AppendFeatures(on_enhanced, enhanced_descriptors, features);
    return absl::OkStatus();
  });
}

// Upsampling of the fine features (see ExtractorOptions::fine_features) and their octave.
constexpr double kFineUpsampling = 2.0;
constexpr int kFineOctave = -1;

// The fine features of ExtractorOptions::fine_features, appended to `features`.
absl::Status AppendFineFeatures(const Pyramid& pyramid, const std::vector<LevelCorner>& corners,
                             const ExtractorOptions& options, Features* features) {
  if (corners.empty()) return absl::OkStatus();
  return internal::GuardOpenCv("fine features", [&]() -> absl::Status {
    const cv::Mat& level0 = pyramid.levels[0];
    const int border = options.fast.border_px;
    const cv::Rect2f inner(border, border, level0.cols - 2 * border, level0.rows - 2 * border);
    QuadtreeOptions deeper = options.quadtree;
    ++deeper.max_depth;
    const QuadtreeResult tree =
        DistributeQuadtree(corners, inner, options.fine_features, deeper);
    Pyramid fine;
    cv::resize(level0, fine.levels.emplace_back(), cv::Size(), kFineUpsampling, kFineUpsampling,
               cv::INTER_LINEAR);
    fine.scales.push_back(pyramid.scales[0] / kFineUpsampling);
    const std::vector<int> extents = CircularPatchExtents(options.fast.orientation_radius);
    std::vector<cv::KeyPoint> keypoints;
    keypoints.reserve(tree.kept.size());
    for (int i : tree.kept) {
      const cv::Point2f up = LevelToImage(corners[i].pt, kFineUpsampling);
      cv::KeyPoint kp;
      kp.pt = LevelToImage(corners[i].pt, pyramid.scales[0]);
      kp.angle = IntensityCentroidAngle(fine.levels[0], static_cast<int>(std::lround(up.x)),
                                        static_cast<int>(std::lround(up.y)), extents);
      kp.response = corners[i].harris;
      kp.octave = 0;
      kp.size = static_cast<float>(options.descriptor.patch_size * fine.scales[0]);
      keypoints.push_back(kp);
    }
    cv::Mat descriptors;
    if (absl::Status status =
            ComputeDescriptors(fine, options.descriptor, &keypoints, &descriptors);
        !status.ok()) {
      return status;
    }
    for (cv::KeyPoint& kp : keypoints) kp.octave = kFineOctave;
    AppendFeatures(keypoints, descriptors, features);
    return absl::OkStatus();
  });
}

}  // namespace

absl::Status ExtractorOptions::Validate() const {
  if (fine_features < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("extractor.fine_features must be >= 0, got ", fine_features));
  }
  if (num_features < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("extractor.num_features must be >= 1, got ", num_features));
  }
  for (const absl::Status& status : {pyramid.Validate(), fast.Validate(), quadtree.Validate(),
                                     enhancement.Validate(), descriptor.Validate()}) {
    if (!status.ok()) return status;
  }
  if (fast.border_px < descriptor.patch_size / 2 + 1) {
    return absl::InvalidArgumentError(absl::StrCat("fast.border_px (", fast.border_px,
                                                   ") must fit half the descriptor patch (",
                                                   descriptor.patch_size / 2 + 1, ")"));
  }
  if (pyramid.min_level_side_px <= 2 * fast.border_px) {
    return absl::InvalidArgumentError(
        absl::StrCat("pyramid.min_level_side_px (", pyramid.min_level_side_px,
                     ") must exceed twice fast.border_px (", fast.border_px, ")"));
  }
  return absl::OkStatus();
}

absl::StatusOr<cv::Mat> ToGray8(const cv::Mat& image) {
  if (image.empty()) return absl::InvalidArgumentError("the image is empty");
  if (image.depth() != CV_8U) {
    return absl::InvalidArgumentError(
        absl::StrCat("the image must have 8 bits per channel; got OpenCV depth ", image.depth(),
                     " (", image.cols, "x", image.rows, ", ", image.channels(), " channels)"));
  }
  return internal::GuardOpenCv("gray conversion", [&]() -> absl::StatusOr<cv::Mat> {
    cv::Mat gray;
    switch (image.channels()) {
      case 1:
        return image;
      case 3:
        cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
        return gray;
      case 4:
        cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
        return gray;
      default:
        return absl::InvalidArgumentError(absl::StrCat("the image must be gray, BGR or BGRA; got ",
                                                       image.channels(), " channels"));
    }
  });
}

std::vector<int> FeatureExtractor::LevelBudgets(int num_features, int num_levels,
                                                double scale_factor) {
  std::vector<int> budgets(std::max(0, num_levels), 0);
  if (num_levels <= 0) return budgets;
  const double ratio = 1.0 / scale_factor;
  const double first = num_features * (1.0 - ratio) / (1.0 - std::pow(ratio, num_levels));
  int assigned = 0;
  for (int k = 0; k + 1 < num_levels; ++k) {
    budgets[k] = static_cast<int>(std::lround(first * std::pow(ratio, k)));
    assigned += budgets[k];
  }
  budgets[num_levels - 1] = std::max(0, num_features - assigned);
  return budgets;
}

absl::StatusOr<FeatureExtractor> FeatureExtractor::Create(const ExtractorOptions& options) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  return FeatureExtractor(options);
}

absl::StatusOr<std::vector<cv::KeyPoint>> FeatureExtractor::DetectKeypoints(
    const Pyramid& pyramid, std::vector<LevelStats>* stats, StageTimings* timings,
    EnhancedPixels* enhanced, std::vector<LevelCorner>* level0_corners,
    const ContinueCheck& should_continue, const ParallelFor& parallel_for) const {
  const int levels = static_cast<int>(pyramid.levels.size());
  const std::vector<int> budgets =
      LevelBudgets(options_.num_features, levels, options_.pyramid.scale_factor);
  stats->assign(levels, LevelStats());
  // Each level on its own (a task of `parallel_for`), joined in level order below.
  const std::vector<int> extents = CircularPatchExtents(options_.fast.orientation_radius);
  std::vector<LevelKeypoints> found(levels);
  std::vector<StageTimings> level_timings(levels);
  IAMRI_RETURN_IF_ERROR(RunTasks(parallel_for, levels, [&](int k) {
    return internal::GuardOpenCv("keypoint detection", [&]() -> absl::Status {
      IAMRI_RETURN_IF_ERROR(AskToContinue(should_continue));
      IAMRI_ASSIGN_OR_RETURN(found[k], DetectLevelKeypoints(pyramid, k, budgets[k], options_,
                                                            extents, &(*stats)[k],
                                                            &level_timings[k],
                                                            k == 0 ? level0_corners : nullptr));
      return absl::OkStatus();
    });
  }));
  std::vector<cv::KeyPoint> keypoints;
  keypoints.reserve(options_.num_features);
  if (enhanced != nullptr) *enhanced = EnhancedPixels();
  for (int k = 0; k < levels; ++k) {
    timings->Add(level_timings[k]);
    keypoints.insert(keypoints.end(), found[k].keypoints.begin(), found[k].keypoints.end());
    if (enhanced == nullptr) continue;
    enhanced->keypoints.insert(enhanced->keypoints.end(), found[k].on_enhanced.begin(),
                               found[k].on_enhanced.end());
    enhanced->levels.push_back(std::move(found[k].enhanced_level));
  }
  return keypoints;
}

absl::StatusOr<Extraction> FeatureExtractor::Extract(const cv::Mat& image,
                                                     const ContinueCheck& should_continue,
                                                     const ParallelFor& parallel_for) const {
  const Clock::time_point begin = Clock::now();
  absl::StatusOr<cv::Mat> gray = ToGray8(image);
  if (!gray.ok()) return gray.status();
  Extraction extraction;
  extraction.features.image_size = gray->size();
  Clock::time_point start = Clock::now();
  absl::StatusOr<Pyramid> pyramid = BuildPyramid(*gray, options_.pyramid);
  if (!pyramid.ok()) return pyramid.status();
  extraction.timings.pyramid_ms = MillisecondsSince(start);

  EnhancedPixels enhanced;
  std::vector<LevelCorner> level0_corners;
  absl::StatusOr<std::vector<cv::KeyPoint>> keypoints = DetectKeypoints(
      *pyramid, &extraction.levels, &extraction.timings, &enhanced,
      options_.fine_features > 0 ? &level0_corners : nullptr, should_continue, parallel_for);
  if (!keypoints.ok()) return keypoints.status();
  if (absl::Status status = AskToContinue(should_continue); !status.ok()) return status;

  // Two independent tasks: the keypoints' descriptors, and the fine features (on their own
  // upsampled level), appended after them.
  start = Clock::now();
  Features fine;
  IAMRI_RETURN_IF_ERROR(RunTasks(parallel_for, options_.fine_features > 0 ? 2 : 1, [&](int task) {
    if (task == 1) return AppendFineFeatures(*pyramid, level0_corners, options_, &fine);
    return internal::GuardOpenCv("descriptors", [&]() {
      return DescribeKeypoints(*pyramid, enhanced, options_.descriptor, std::move(*keypoints),
                               &extraction.features);
    });
  }));
  IAMRI_RETURN_IF_ERROR(internal::GuardOpenCv("fine features", [&]() {
    AppendFeatures(fine.keypoints, fine.descriptors, &extraction.features);
    return absl::OkStatus();
  }));
  IAMRI_RETURN_IF_ERROR(AskToContinue(should_continue));
  extraction.timings.descriptor_ms = MillisecondsSince(start);
  extraction.features.image = *gray;
  extraction.pyramid = std::move(*pyramid);
  extraction.timings.total_ms = MillisecondsSince(begin);
  return extraction;
}

Features SelectFeatures(const Features& features, const std::vector<int>& indices) {
  Features subset;
  subset.image_size = features.image_size;
  subset.descriptors = cv::Mat(static_cast<int>(indices.size()), features.descriptors.cols,
                               features.descriptors.type());
  subset.keypoints.reserve(indices.size());
  for (int row = 0; row < static_cast<int>(indices.size()); ++row) {
    subset.keypoints.push_back(features.keypoints[indices[row]]);
    features.descriptors.row(indices[row]).copyTo(subset.descriptors.row(row));
  }
  return subset;
}

}  // namespace iamri
