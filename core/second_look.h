// Stage 7c (beyond the paper): a second, closer look at candidate regions of the frame.
//
// Why: the frame's feature budget is spread uniformly (§2.2), so a module far away (64-165 px
// wide in an 848 x 800 frame) holds only a handful of frame features, and at that size its
// texture is finer than the 31-pixel descriptor patch can resolve on level 0. Raising the whole
// frame's budget or enlarging the whole frame would multiply the cost of every frame. Instead,
// the few correspondences that do land on such a module still agree on where its centre is
// (the spatial-consistency vote of the improved RANSAC): each such cluster is a candidate, and
// only its neighbourhood is looked at again, enlarged (at most max_upsampling x) so that the
// module spans about target_diameter_px, with a dense feature budget of its own. The same look
// recovers instances that lost the competition for matches to a larger one in the frame.
#ifndef IAMRI_CORE_SECOND_LOOK_H_
#define IAMRI_CORE_SECOND_LOOK_H_

#include <opencv2/core.hpp>
#include <memory>
#include <optional>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/extractor.h"
#include "core/robust_homography.h"
#include "core/types.h"

namespace iamri {

struct SecondLookOptions {
  bool enabled = true;
  // A candidate is a cluster of at least this many correspondences that agree on one
  // similarity transform (see below): random matches rarely do, true ones on a far module do.
  // Distinct frame and template points count (DistinctSupporters). With the regions below,
  // 3 instead of 4 found 512 instead of 504 of the 597 modules of the envelope sets and two more
  // seeds of them, with no false detection there, among 100 other templates (crowd) or on the
  // Light / Scale / Blur frames, for 10 % more time per frame (96 vs 87 ms).
  int min_votes = 3;
  // The vote of a correspondence: the module's centre, scale and rotation under the similarity
  // of its own keypoints; binned in octaves of scale, degrees of rotation and fractions of the
  // module diameter (at the scale bin) of position; a cluster is the peak bin with its
  // neighbours in every dimension.
  double scale_bin_octaves = 1.0;
  double rotation_bin_degrees = 30.0;
  double position_bin_fraction = 0.25;
  // Votes for modules larger than this (diameter, frame pixels) are not counted: such a
  // module holds enough of the frame's own features for the first look.
  double max_module_diameter_px = 420.0;
  // Bins examined for the peak (most votes in their neighbourhood first), and the tolerance,
  // as a fraction of the predicted module diameter, within which the votes of a true cluster
  // agree on one similarity transform.
  int examined_bins = 8;
  double agreement_fraction = 0.1;
  // Candidates looked at per template and frame, strongest cluster first. Most regions looked
  // at give nothing (see target_diameter_px), and they are most of the second look's cost; yet
  // the candidates that do give a detection are hard to tell apart beforehand: their cluster's
  // support and score overlap the chance clusters', and some come only after two or three that
  // gave nothing. Measured with bench/harness (default column) on the envelope sets and five
  // more seeds of them (1194 modules, 1025 found): stopping after three candidates in a row
  // that gave nothing found 1022 for 12 % less time per frame; on the first three seeds (597
  // modules, 512 found), stopping after two found 507 for 25 % less time, and with that stop
  // 6 candidates instead of 4 found no more; ranking candidates by support instead of score
  // found 1022 of the 1194 at equal time.
  int max_candidates = 4;
  // A candidate whose module is predicted wider than large_module_px (frame pixels) is looked
  // at only when its cluster scores at least large_module_min_score (CandidateRegion::score);
  // otherwise it is passed over (it still counts as one of max_candidates). Such a module
  // holds many of the frame's features, so where one is in view its cluster stands far above
  // chance; a weak cluster that predicts one is chance. Traced with bench/harness (default
  // column) on the envelope sets and five more seeds of them (11 490 candidates looked at, 374
  // gave a detection): predicted wider than 240 px with a score below 8 were 2 811 candidates,
  // 22 % of the region pixels looked at, of which 1 gave a detection.
  double large_module_px = 240.0;
  double large_module_min_score = 8.0;
  // The region is a square around the predicted centre, this many predicted module diameters
  // wide (any rotation of the module fits in one diameter; the rest is margin for errors of the
  // predicted scale).
  double region_diameters = 1.8;
  // The region is resized so that the predicted module diameter spans about this many pixels,
  // enlarging at most max_upsampling x (beyond that there is no detail to gain), except that
  // a module predicted at most small_module_px across is always enlarged max_upsampling x: a
  // far module's predicted diameter is often too large (its few matches come from coarse
  // template levels), and it needs every pixel of detail (EnvelopeTest, 64 px wide).
  // Most candidates are chance clusters (1 in 25 gave a detection on the envelope sets), so
  // the region's size is most of the second look's cost. Measured with bench/harness (default
  // column) over the envelope sets and two more seeds of them (make_datasets --envelope_seed),
  // 597 modules, at min_votes 4, target / small: 320 / - (before) found 500 at 116 ms per
  // frame, 256 / - 501 at 99 ms, 192 / - 508 at 88 ms, 192 / 128 507, 192 / 160 504 at 88 ms,
  // 160 / - 502, 128 / - 492; none made a false detection.
  double target_diameter_px = 192.0;
  double max_upsampling = 2.0;
  double small_module_px = 160.0;
  // ... and shrunk further when the resized region would exceed this many pixels (time).
  int max_region_pixels = 360000;
  // Only template features of levels where the module's diameter is within this factor of
  // its predicted diameter in the resized region are matched there.
  double level_tolerance = 2.0;
  // Extraction inside the region: a dense budget of its own.
  ExtractorOptions extraction = DefaultRegionExtraction();

  static ExtractorOptions DefaultRegionExtraction();
  absl::Status Validate() const;
};

// A region of the frame to look at again.
struct CandidateRegion {
  cv::Rect region;           // Frame pixels, inside the frame.
  double resize = 1.0;       // Region pixels are resized by this factor before extraction.
  double module_diameter_px = 0.0;  // Predicted module diameter, frame pixels.
  cv::Point2d module_center;        // Predicted module centre, frame pixels.
  // The cluster's votes beyond what random votes would put there, in standard deviations:
  // (count - expected) / sqrt(expected + 1).
  double score = 0.0;
  std::vector<int> members;  // The correspondences of the cluster (indices into the input).
};

// The candidates among `correspondences` (template -> frame), strongest cluster first, each
// found among the correspondences that no earlier candidate took and none set aside.
// `outline` is the template outline (template pixels), `frame_size` the frame's. The votes are
// cast and counted once; taking or setting correspondences aside only takes their votes out
// of the counts, so a sequence of candidates costs little more than the first. Copyable; the
// correspondences and options must outlive every copy.
class CandidateFinder {
 public:
  CandidateFinder(absl::Span<const Correspondence> correspondences,
                  absl::Span<const cv::Point2d> outline, cv::Size frame_size,
                  const SecondLookOptions& options);
  ~CandidateFinder();
  CandidateFinder(const CandidateFinder&);
  CandidateFinder& operator=(const CandidateFinder&) = delete;

  // The strongest cluster among the correspondences left, as a candidate region whose
  // members (indices into the constructor's correspondences) are then taken; nullopt when no
  // cluster has min_votes members.
  std::optional<CandidateRegion> Next();
  // Sets aside the correspondences at `indices` (into the constructor's), and, when
  // `outline` (frame pixels, convex) has at least 3 points, those whose frame point it
  // contains. Returns how many of those left were set aside.
  int SetAside(absl::Span<const int> indices, absl::Span<const cv::Point2d> outline);

 private:
  struct Counts;
  void Remove(int correspondence);

  absl::Span<const Correspondence> correspondences_;
  cv::Size frame_size_;
  const SecondLookOptions* options_;
  double template_diameter_ = 0.0;
  std::unique_ptr<Counts> counts_;
};

// The strongest cluster among `correspondences` as a candidate region (CandidateFinder's
// first), or nullopt.
std::optional<CandidateRegion> NextCandidate(absl::Span<const Correspondence> correspondences,
                                             absl::Span<const cv::Point2d> outline,
                                             cv::Size frame_size,
                                             const SecondLookOptions& options);

// Whether `candidate` is worth looking at (see SecondLookOptions::large_module_px).
bool WorthLookingAt(const CandidateRegion& candidate, const SecondLookOptions& options);

// The region of a module predicted at `center` with `diameter` (frame pixels): a square of
// region_diameters x diameter inside the frame, resized as above; no members.
CandidateRegion RegionAround(const cv::Point2d& center, double diameter, cv::Size frame_size,
                             const SecondLookOptions& options);

// Rotation bins of the vote (360 / rotation_bin_degrees, rounded).
int RotationBins(const SecondLookOptions& options);

// Indices of the template keypoints (cv::KeyPoint::size = patch side x level scale, template
// pixels) of levels at which a template of diameter `template_diameter` (template pixels)
// appears about as large as the candidate's module does in its resized region (within
// options.level_tolerance, and the region pyramid's depth).
std::vector<int> LevelsForCandidate(const std::vector<cv::KeyPoint>& template_keypoints,
                                    double template_diameter, int patch_size,
                                    const CandidateRegion& candidate,
                                    const SecondLookOptions& options);

// Features of `candidate.region` of `frame` (8-bit gray), resized by candidate.resize and
// extracted with `extractor`, with keypoints (positions and patch sizes) mapped back to frame
// pixels. Features::image stays empty.
absl::StatusOr<Features> ExtractRegion(const FeatureExtractor& extractor, const cv::Mat& frame,
                                       const CandidateRegion& candidate);

}  // namespace iamri

#endif  // IAMRI_CORE_SECOND_LOOK_H_
