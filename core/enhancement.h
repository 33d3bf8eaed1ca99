// Stage 4 (§2.2): illumination-adaptive enhancement of sparse quadtree nodes: adaptive gamma
// (eqs. 5-9) on bright nodes, CLAHE on dark nodes.
#ifndef IAMRI_CORE_ENHANCEMENT_H_
#define IAMRI_CORE_ENHANCEMENT_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace iamri {

struct EnhancementOptions {
  bool enabled = true;
  // Which quadtree leaves are sparse nodes (§2.2): leaves that stopped splitting before the
  // maximum depth while holding at most this many corners (too few to split), whatever the
  // level's budget. With only_under_budget they are enhanced only while the level is short
  // of its feature budget (this project's first reading, kept for the ablation).
  int max_sparse_corners = 1;
  bool only_under_budget = false;
  // Avg > bright_threshold is a bright node, Avg < dark_threshold a dark node. The paper's t1
  // and t2 (§2.2) are 120 and 100, which call nearly every node bright or dark (the "paper"
  // preset keeps them); our defaults enhance only nodes that are really badly lit: measured
  // in docs/results.md (illumination ablation).
  double bright_threshold = 170.0;
  double dark_threshold = 70.0;
  // Pixel-selection pattern of eq. (4) (the paper's Fig. 7 is not reproduced): samples evenly
  // spaced along the node's two diagonals, its horizontal and its vertical centre line; each
  // sample is the mean of the 3x3 pixels around it.
  int samples_per_line = 16;
  // CLAHE of dark nodes (§2.2, ref. 32): clip limit and tiles per node side.
  double clahe_clip_limit = 3.0;
  int clahe_tiles = 2;
  // Nodes smaller than this (either side, level pixels) are not enhanced: they cannot hold a
  // detection cell plus the descriptor border.
  int min_node_side_px = 24;

  absl::Status Validate() const;
};

enum class NodeBrightness { kNormal, kBright, kDark };

// The node locations of eq. (4)'s pattern: 4 * samples_per_line points inside `node`.
std::vector<cv::Point> BrightnessSamplePoints(const cv::Rect& node, int samples_per_line);

// Avg of eq. (4) over the pattern above, gray levels. `image` is CV_8UC1.
double NodeAverageBrightness(const cv::Mat& image, const cv::Rect& node, int samples_per_line);

NodeBrightness ClassifyBrightness(double average, const EnhancementOptions& options);

// The adaptive gamma curve with weighting distribution, eqs. (5)-(9), read as
//   P(s)   = n_s / E                             histogram of the patch (eq. 9)
//   Pw(s)  = (P(s) - Pmin) / (Pmax - Pmin)       (eq. 7)
//   gamma(s) = 1 - sum_{k<=s} Pw(k) / sum_k Pw(k) (eqs. 6, 8; the sum is cumulative: as printed
//                                                 the full sum would make gamma == 0)
//   G(s)   = smax * (s / smax)^gamma(s)          (eq. 5)
// Returns the 256-entry lookup table G. A flat histogram (Pmax == Pmin) yields the identity.
std::vector<unsigned char> AdaptiveGammaTable(const cv::Mat& patch);

// Darkens a bright patch: G brightens (gamma(s) <= 1), while §2.2 asks a bright node's
// luminance to go down, so the curve is applied to the inverted patch (255 - s) and the result
// inverted back. The patch's own histogram (of the inverted values) drives the curve.
cv::Mat DarkenBrightPatch(const cv::Mat& patch);

// Brightens and raises the local contrast of a dark patch with CLAHE.
cv::Mat EnhanceDarkPatch(const cv::Mat& patch, const EnhancementOptions& options);

// Classifies `node` of `image` by eq. (4) and returns the enhanced copy of `node` grown by
// `margin` pixels on each side (clipped to the image; `*enhanced_region` receives that
// rectangle in image coordinates), or an empty Mat for a normal or too small node. The margin
// lets a later segment test run right up to the node's edge on continuous enhanced pixels.
// Thread-safe.
absl::StatusOr<cv::Mat> EnhanceNode(const cv::Mat& image, const cv::Rect& node, int margin,
                                    const EnhancementOptions& options, NodeBrightness* brightness,
                                    cv::Rect* enhanced_region);

}  // namespace iamri

#endif  // IAMRI_CORE_ENHANCEMENT_H_
