// Stage 7 (§2.3): the improved RANSAC: direction filtering, spatial-consistency filtering, a
// homography RANSAC of at most 10 iterations on the filtered set (eq. 10, h33 = 1), re-scoring
// of all matches and refinement on all inliers, with degenerate models rejected.
#ifndef IAMRI_CORE_ROBUST_HOMOGRAPHY_H_
#define IAMRI_CORE_ROBUST_HOMOGRAPHY_H_

#include <cmath>
#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/types.h"

namespace iamri {

// One putative correspondence: template pixel -> frame pixel, with the orientations (degrees)
// and patch diameters (image pixels, cv::KeyPoint::size) of both keypoints and the descriptor
// distance.
struct Correspondence {
  cv::Point2f template_pt;
  cv::Point2f frame_pt;
  float template_angle = 0.0f;
  float frame_angle = 0.0f;
  int distance = 0;
  float template_size = 1.0f;
  float frame_size = 1.0f;
};

// The correspondences of `matches` between two keypoint sets.
std::vector<Correspondence> MakeCorrespondences(const std::vector<cv::KeyPoint>& template_keypoints,
                                                const std::vector<cv::KeyPoint>& frame_keypoints,
                                                absl::Span<const Match> matches);

struct RobustHomographyOptions {
  // Direction filter: the rotation difference (frame - template angle) of the matches of a
  // planar module is nearly the same for all of them; it is histogrammed in this many bins
  // (12 degrees each) and the peak bin with its two neighbours is kept.
  int direction_bins = 30;
  // Spatial-consistency filter: every match, with the dominant rotation and its own scale
  // (frame / template patch size), predicts where the template's outline centroid lies in the
  // frame; true matches agree, so the predictions are voted into square bins of this fraction
  // of the predicted outline diagonal (never below `min_vote_bin_px`), and the matches in the
  // 3 x 3 bins around the peak are kept.
  double vote_bin_fraction = 0.25;
  double min_vote_bin_px = 8.0;
  // Sampling order: the similarity implied by one match that most others agree with (within
  // this fraction of the predicted outline diagonal) seeds an affine least-squares fit; the
  // RANSAC samples are drawn progressively from the matches closest to that affine map.
  double agreement_tolerance_fraction = 0.08;
  // Maximum RANSAC iterations on the filtered set (§2.3: 10).
  int max_iterations = 10;
  // Reprojection error, frame pixels, under which a correspondence is an inlier. 5 px admits
  // the corner shift of FAST under blur (sigma 2) and at coarse pyramid levels, whose pixels
  // are up to T^7 = 3.6 image pixels wide; the refinement on all inliers averages it out.
  double inlier_threshold_px = 5.0;
  // Rounds of "re-score every correspondence, refit on all inliers".
  int refine_rounds = 3;
  // A model needs this many inliers to be reported.
  int min_inliers = 10;
  // Degeneracy checks on the template outline mapped into the frame: minimal area (frame px^2),
  // the outline must stay convex and simple, and the scale change of any side is bounded.
  // The scale bound admits a 1500 px template seen 64 px wide (1 / 23) and a 200 px one
  // filling a frame (x 4).
  double min_area_px2 = 100.0;
  double max_side_scale = 50.0;
  // Seed of the sampler; equal inputs and seeds give equal results.
  uint64_t seed = 0x1a3d5c7e9b2f4d6bULL;

  absl::Status Validate() const;
};

struct HomographyEstimate {
  cv::Matx33d homography = cv::Matx33d::eye();  // Template -> frame, h33 = 1.
  std::vector<int> inliers;                     // Indices into the correspondences.
};

// What EstimateHomography's NotFound came of (IdentifyOptions::explain).
struct RejectedFit {
  // No sampled model, or the refined one, mapped the outline plausibly (IsPlausibleHomography);
  // else too few correspondences survived the filters or too few inliers the refit.
  bool outline_implausible = false;
  int filtered = 0;  // Correspondences that survived the direction and spatial filters.
  std::optional<cv::Matx33d> homography;  // The refined model, when there was one.
  int inliers = 0;                        // Its inliers.
};

// Estimates the template -> frame homography. `outline` (template pixels, >= 3 points) is used
// to reject degenerate models. NotFound when no model with min_inliers survives; `rejected`
// (optional) then says why.
absl::StatusOr<HomographyEstimate> EstimateHomography(
    absl::Span<const Correspondence> correspondences, absl::Span<const cv::Point2d> outline,
    const RobustHomographyOptions& options, RejectedFit* rejected = nullptr);

// Direction filter alone: indices of the correspondences in the peak rotation bin and its two
// neighbours; `dominant_degrees` (optional) receives their circular mean rotation.
std::vector<int> DirectionFilter(absl::Span<const Correspondence> correspondences,
                                 absl::Span<const int> indices, int bins, double* dominant_degrees);

// Where `c`, under a similarity of its own scale (frame / template patch size) and the given
// rotation, puts the template point `reference` in the frame.
cv::Point2d PredictedReference(const Correspondence& c, double rotation_degrees,
                               const cv::Point2d& reference);

// Frame / template patch size of `c`: its scale under the similarity above.
double CorrespondenceScale(const Correspondence& c);

// Frame minus template keypoint angle of `c`, degrees in [0, 360): its rotation.
double CorrespondenceRotation(const Correspondence& c);

// The similarity of `seed` (its own scale, the given rotation), which predicts where the frame
// points of other correspondences lie; made once for the many compared with one seed (the
// rotation's cosine and sine computed once).
class SeedSimilarity {
 public:
  SeedSimilarity(const Correspondence& seed, double rotation_degrees);

  // Distance (frame pixels) from `other`'s frame point to where the similarity maps `other`'s
  // template point.
  double Residual(const Correspondence& other) const {
    const cv::Point2d o = Offset(other);
    return std::hypot(o.x, o.y);
  }

  // Residual(other) < tolerance, exactly: the squared offset decides
  // unless it lies within rounding of tolerance^2, where the square root is taken as there.
  bool Within(const Correspondence& other, double tolerance) const {
    const cv::Point2d o = Offset(other);
    const double squared = o.x * o.x + o.y * o.y;
    const double bound = tolerance * tolerance;
    if (std::abs(squared - bound) > kRoundingMargin * bound) return squared < bound;
    return std::hypot(o.x, o.y) < tolerance;
  }

 private:
  // `other`'s frame point minus where the similarity maps its template point.
  cv::Point2d Offset(const Correspondence& other) const {
    const double dx = other.template_pt.x - seed_.template_pt.x;
    const double dy = other.template_pt.y - seed_.template_pt.y;
    const double px = seed_.frame_pt.x + scale_ * (cos_ * dx - sin_ * dy);
    const double py = seed_.frame_pt.y + scale_ * (sin_ * dx + cos_ * dy);
    return {px - other.frame_pt.x, py - other.frame_pt.y};
  }

  // Far above the relative rounding error of the squares and of hypot (a few 1e-16).
  static constexpr double kRoundingMargin = 1e-12;
  Correspondence seed_;
  double cos_;
  double sin_;
  double scale_;
};


// The position in `indices` of the correspondence whose similarity (its own scale, the given
// rotation) the most of `indices` agree with, within tolerance_fraction x its predicted module
// diameter, and how many agree (itself included); {0, 0} when `indices` is empty.
std::pair<int, int> BestSimilaritySeed(absl::Span<const Correspondence> correspondences,
                                       absl::Span<const int> indices, double rotation_degrees,
                                       double template_diameter, double tolerance_fraction);

// Spatial-consistency filter alone (see RobustHomographyOptions), for a rotation in degrees.
std::vector<int> SpatialFilter(absl::Span<const Correspondence> correspondences,
                               absl::Span<const int> indices, double rotation_degrees,
                               absl::Span<const cv::Point2d> outline, double bin_fraction,
                               double min_bin_px);

// Homography through four or more point pairs (normalised DLT, least squares), h33 = 1.
// Returns false when the points are degenerate.
bool FitHomography(absl::Span<const cv::Point2d> from, absl::Span<const cv::Point2d> to,
                   cv::Matx33d* homography);

// True when `homography` maps `outline` to a simple convex polygon of at least min_area_px2,
// with every point in front of the camera (positive projective depth) and bounded scale.
bool IsPlausibleHomography(const cv::Matx33d& homography, absl::Span<const cv::Point2d> outline,
                           double min_area_px2, double max_side_scale);

}  // namespace iamri

#endif  // IAMRI_CORE_ROBUST_HOMOGRAPHY_H_
