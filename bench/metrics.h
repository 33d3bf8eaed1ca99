// Evaluation metrics of the IAMRI paper (§3), with ground truth given as homographies.
//
// Conventions: points are image pixels, x to the right, y down (core/types.h). An image of size
// W x H covers the continuous rectangle [0, W) x [0, H); a point is inside it when
// 0 <= x < W and 0 <= y < H. Homographies map pixels of image A to pixels of image B:
// s * [x_B y_B 1]^T = H [x_A y_A 1]^T.
#ifndef IAMRI_BENCH_METRICS_H_
#define IAMRI_BENCH_METRICS_H_

#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <vector>

#include "absl/types/span.h"

namespace iamri::bench {

// ---------------------------------------------------------------------------------------------
// Uniformity (§3.1, eq. 13; the five divisions of the paper's ref. [35]).

struct UniformityOptions {
  // Centre/periphery division: the centre region is the rectangle centred in the image whose
  // sides are this fraction of the image's sides. The paper does not give it; 1/sqrt(2) makes
  // the centre and the periphery equal in area, so that, as for the four halving divisions, a
  // uniform distribution puts the same expected count in both bins.
  double center_side_fraction = 0.70710678118654752;
  // Cells per side of the square grid whose count coefficient of variation is also reported
  // (issue 3: a 4 x 4 grid).
  int grid_cells = 4;
};

// Bin order of the 10-bin distribution vector.
enum UniformityBin {
  kLeft = 0,
  kRight,
  kTop,
  kBottom,
  kAboveMainDiagonal,  // Above the diagonal from (0, 0) to (W, H): the upper-right triangle.
  kBelowMainDiagonal,  // The lower-left triangle.
  kAboveAntiDiagonal,  // Above the diagonal from (W, 0) to (0, H): the upper-left triangle.
  kBelowAntiDiagonal,  // The lower-right triangle.
  kCenter,
  kPeriphery,
  kNumUniformityBins
};

struct Uniformity {
  std::array<int, kNumUniformityBins> bins{};  // Point counts per region.
  int points = 0;                              // Points inside the image.
  // V: population variance (divided by 10) of the 10 counts, points^2.
  double variance = 0.0;
  // u = 101 * log10(V) as printed in eq. (13); smaller is more uniform. -infinity when V == 0.
  // V grows with the square of the number of points, so u compares extractors only at equal
  // feature counts.
  double u = 0.0;
  // Population standard deviation / mean of the grid_cells x grid_cells cell counts: 0 for a
  // perfectly even spread, independent of the number of points. NaN when there is no point.
  double grid_cv = 0.0;
};

// Points outside the image are ignored. Points exactly on a dividing line go to the right,
// bottom, below-diagonal or periphery side.
Uniformity ComputeUniformity(absl::Span<const cv::Point2f> points, cv::Size image_size,
                             const UniformityOptions& options = {});

// ---------------------------------------------------------------------------------------------
// Homography helpers.

// H * p dehomogenised; nullopt when the point maps to or behind the line at infinity
// (projective depth <= 0 relative to the scale of H).
std::optional<cv::Point2d> MapPoint(const cv::Matx33d& homography, const cv::Point2d& point);

bool InsideImage(const cv::Point2d& point, cv::Size size);

// ---------------------------------------------------------------------------------------------
// Feature detection precision / recall / accuracy / F1 (eqs. 14-17).
//
// Keypoints of image A are mapped by the true H into image B; "visible" A keypoints are those
// that land inside B, and the "overlap" is the part of B that is the image of A. Keypoints are
// paired one to one, closest pairs first, when their distance in B is within the tolerance.
//   TP: visible A keypoints paired with a B keypoint (the detection repeated).
//   FP: visible A keypoints without a partner (detected in A, not repeated in B).
//   FN: B keypoints inside the overlap without a partner (a feature of the scene that the
//       detection in A missed). The paper's text swaps the names FN and TN; these are the
//       usual ones: FN is wrongly excluded, TN correctly excluded.
//   TN: sites of the overlap where neither image has a keypoint: B is tiled by squares of
//       site_side_px, and a square whose centre lies in the overlap and which holds neither a
//       mapped visible A keypoint nor a B keypoint counts once.
// precision = TP / (TP + FP), recall = TP / (TP + FN), accuracy = (TP + TN) / (TP + FP + FN + TN),
// F1 = 2 P R / (P + R); each is 0 when its denominator is 0. Accuracy is dominated by TN and
// depends on the site size; precision, recall and F1 do not.
struct DetectionOptions {
  // Repeatability tolerance in B pixels (issue 3: 3 px).
  double tolerance_px = 3.0;
  // Side of the TN sites in B pixels: twice the tolerance, the diameter of the disc in which a
  // keypoint counts as repeated.
  double site_side_px = 6.0;
};

struct DetectionScore {
  int64_t tp = 0;
  int64_t fp = 0;
  int64_t fn = 0;
  int64_t tn = 0;
  double precision = 0.0;
  double recall = 0.0;
  double accuracy = 0.0;
  double f1 = 0.0;
};

DetectionScore EvaluateDetection(absl::Span<const cv::Point2f> keypoints_a, cv::Size size_a,
                                 absl::Span<const cv::Point2f> keypoints_b, cv::Size size_b,
                                 const cv::Matx33d& homography_ab,
                                 const DetectionOptions& options = {});

// Fills precision, recall, accuracy and F1 of `score` from its four counts (used to pool the
// counts of many image pairs).
void FinishDetectionScore(DetectionScore* score);

// ---------------------------------------------------------------------------------------------
// Matching precision P, recall R and F (eqs. 18-20).
//
// A correspondence (template point -> frame point) is correct when the true H maps its
// template point within the tolerance of its frame point. Of the putative correspondences,
// some are kept by the robust estimator:
//   P_T = correct kept, P_F = wrong kept, N_F = correct putative matches that were not kept.
//   P = P_T / (P_T + P_F), R = P_T / (P_T + N_F) (= correct kept / correct putative),
//   F = 2 P R / (P + R); each is 0 when its denominator is 0.
struct MatchScoreOptions {
  // Reprojection error under the true H, frame pixels, below which a match is correct
  // (issue 3: 3 px).
  double tolerance_px = 3.0;
};

struct MatchingScore {
  int64_t putative = 0;
  int64_t correct_putative = 0;
  int64_t kept = 0;
  int64_t correct_kept = 0;
  double precision = 0.0;
  double recall = 0.0;
  double f = 0.0;
};

// True when the correspondence is correct under `homography`.
bool IsCorrectMatch(const cv::Point2f& template_pt, const cv::Point2f& frame_pt,
                    const cv::Matx33d& homography, double tolerance_px);

// `kept` holds indices into the correspondences (duplicates are counted once).
MatchingScore EvaluateMatching(absl::Span<const cv::Point2f> template_pts,
                               absl::Span<const cv::Point2f> frame_pts, absl::Span<const int> kept,
                               const cv::Matx33d& homography,
                               const MatchScoreOptions& options = {});

// Fills precision, recall and F of `score` from its counts.
void FinishMatchingScore(MatchingScore* score);

// ---------------------------------------------------------------------------------------------
// Localization (§2.3, eqs. 11-12).

struct LocalizationError {
  double center_px = 0.0;       // Distance between the centroids of the true and found outline.
  double mean_corner_px = 0.0;  // Mean distance between corresponding outline vertices.
};

// Both outlines in frame pixels, the same number (>= 3) of vertices in the same order.
LocalizationError EvaluateLocalization(absl::Span<const cv::Point2d> true_outline,
                                       absl::Span<const cv::Point2d> found_outline);

// The paper's guidance bound (§3.2): the module is located when the centre error is within
// 5 px.
inline constexpr double kGuidanceBoundPx = 5.0;

// ---------------------------------------------------------------------------------------------
// Pose error (issue 12): a pose is x_camera = R x_module + t (core/types.h, Pose).

// The angle of the rotation that takes `truth` to `estimated` (of R_estimated^T R_truth),
// degrees in [0, 180].
double RotationErrorDeg(const cv::Matx33d& estimated, const cv::Matx33d& truth);

// |t_estimated - t_truth| in percent of the true distance |t_truth|.
double TranslationErrorPercent(const cv::Vec3d& estimated, const cv::Vec3d& truth);

}  // namespace iamri::bench

#endif  // IAMRI_BENCH_METRICS_H_
