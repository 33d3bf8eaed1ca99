// The IAMRI feature extractor (§2.1-2.3): pyramid, adaptive-threshold oriented FAST, quadtree
// distribution with illumination-adaptive enhancement of sparse nodes, and rBRIEF descriptors.
#ifndef IAMRI_CORE_EXTRACTOR_H_
#define IAMRI_CORE_EXTRACTOR_H_

#include <memory>
#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/adaptive_fast.h"
#include "core/descriptor.h"
#include "core/enhancement.h"
#include "core/pyramid.h"
#include "core/quadtree.h"
#include "core/types.h"

namespace iamri {

struct ExtractorOptions {
  // Total number of features over all levels (the paper extracts 1000, §3.1). Level k gets
  // the geometric share n_k = N (1 - 1/T) / (1 - 1/T^K) / T^k.
  int num_features = 1000;
  // Beyond the paper: this many further features from level 0's corners, distributed by a
  // quadtree one level deeper, oriented and described at twice level 0's resolution (octave
  // -1). A module 64-100 px wide leaves too little room for a 31-pixel patch on level 0; at
  // twice the resolution its corners meet the template levels where it is 130-200 px wide.
  // 0 disables them.
  int fine_features = 0;
  PyramidOptions pyramid;
  AdaptiveFastOptions fast;
  QuadtreeOptions quadtree;
  EnhancementOptions enhancement;
  DescriptorOptions descriptor;

  absl::Status Validate() const;
};

// Per-level statistics of one extraction, for diagnostics and benchmarks.
struct LevelStats {
  int corners = 0;         // Corners found by adaptive FAST (after non-maximum suppression).
  int kept = 0;            // Features kept by the quadtree (including enhancement).
  int enhanced_nodes = 0;  // Sparse nodes that were enhanced.
};

// The pixels enhanced by §2.2 in one extraction, and which keypoints were found on them.
struct EnhancedPixels {
  std::vector<cv::Mat> levels;  // Per pyramid level: the level with its enhanced nodes, or empty.
  std::vector<bool> keypoints;  // Per keypoint returned: found (and to be described) on them.
};

struct Extraction {
  Features features;
  Pyramid pyramid;  // The pyramid the features were found on.
  std::vector<LevelStats> levels;
  StageTimings timings;
};

// Immutable after Create(); Extract() is thread-safe.
class FeatureExtractor {
 public:
  static absl::StatusOr<FeatureExtractor> Create(const ExtractorOptions& options);

  const ExtractorOptions& options() const { return options_; }

  // Extracts features of an 8-bit gray or BGR image. Errors: InvalidArgument for empty,
  // non-8-bit or too small images. OpenCV failures become Internal statuses. `should_continue`
  // is asked between the stages and the pyramid levels; its non-OK answer is returned.
  // `parallel_for` (may be empty) runs the pyramid levels' detection as tasks, then the
  // keypoints' descriptors beside the fine features; the features are the same, in the same
  // order, as without it.
  absl::StatusOr<Extraction> Extract(const cv::Mat& image,
                                     const ContinueCheck& should_continue = {},
                                     const ParallelFor& parallel_for = {}) const;

  // Keypoints only (no descriptors), in image coordinates, from a prebuilt pyramid; used by the
  // benchmark to swap extractors while sharing the descriptor, matching and RANSAC stages.
  // `stats` (resized to one entry per level) and `timings` (added to) must not be null;
  // `enhanced` (optional) receives the enhanced pixels and which keypoints lie on them.
  // `level0_corners` (optional) receives every corner adaptive FAST found on level 0.
  // `should_continue` is asked before each level. `parallel_for` (may be empty) runs each
  // level as a task; the keypoints are the same, in the same order, as without it.
  absl::StatusOr<std::vector<cv::KeyPoint>> DetectKeypoints(
      const Pyramid& pyramid, std::vector<LevelStats>* stats, StageTimings* timings,
      EnhancedPixels* enhanced = nullptr, std::vector<LevelCorner>* level0_corners = nullptr,
      const ContinueCheck& should_continue = {}, const ParallelFor& parallel_for = {}) const;

  // The per-level feature budget n_k described above; sums to num_features.
  static std::vector<int> LevelBudgets(int num_features, int num_levels, double scale_factor);

 private:
  explicit FeatureExtractor(const ExtractorOptions& options) : options_(options) {}

  ExtractorOptions options_;
};

// Converts an 8-bit gray or BGR/BGRA image to CV_8UC1; InvalidArgument otherwise.
absl::StatusOr<cv::Mat> ToGray8(const cv::Mat& image);

// The keypoints and descriptor rows of `features` at `indices`, in that order (the image size
// kept, the image not).
Features SelectFeatures(const Features& features, const std::vector<int>& indices);

}  // namespace iamri

#endif  // IAMRI_CORE_EXTRACTOR_H_
