// Stage 7b (beyond the paper): photometric refinement of the homography. The improved RANSAC
// fits corner positions, whose localisation error (quantised to the pixels of coarse pyramid
// levels, shifted by blur) limits the centre accuracy; aligning the template's pixels with the
// frame's by maximising their enhanced correlation coefficient (ECC, invariant to gain and
// offset of the light) removes most of that error. Inverse-compositional ECC (Evangelidis and
// Psarakis, 2008; Baker and Matthews, 2004): the template's Jacobian and Hessian once per level,
// one warp of the frame region per iteration.
#ifndef IAMRI_CORE_PHOTOMETRIC_REFINEMENT_H_
#define IAMRI_CORE_PHOTOMETRIC_REFINEMENT_H_

#include <memory>
#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/pyramid.h"

namespace iamri {

struct RefinementOptions {
  bool enabled = true;
  // ECC iterations and convergence threshold (change of the warp parameters).
  int max_iterations = 20;
  double epsilon = 1e-4;
  // Gaussian pre-filter of both images inside ECC (pixels, odd): tolerates blur and noise.
  int gauss_filter_size = 5;
  // Both images are high-passed (minus a blur of the variance of a Gaussian of this sigma,
  // pixels, taken at a quarter of the resolution) against light gradients; the frame is
  // cropped to the module's box grown by this margin (pixels).
  double high_pass_sigma_px = 8.0;
  int crop_margin_px = 16;
  // The template level used has at most this many pixels (speed), and is not finer than the
  // module's scale in the frame (detail the frame does not have). 60000 (about 290 x 200): a
  // coarser level leaves a module that fills the frame several frame pixels off (Oxford wall,
  // 30-60 degrees of viewpoint: 8-16 px at 30000).
  int max_template_pixels = 60000;
  // ECC leaves out a band of this many template-level pixels inside the outline (at most a
  // sixth of the level's smaller side): there the high-pass filter mixes the frame's background
  // into the module and the template's mirrored border into the template. 10 (about the
  // high-pass sigma): on the tracking sequence (bench/tracking.cc, every frame identified whole)
  // the median centre error was 0.48 px without the band, 0.28 / 0.23 / 0.16 / 0.20 px with
  // 3 / 8 / 10 / 14 px (with a full-resolution Gaussian high-pass; 0.175 px at 10 with today's).
  int border_px = 10;
  // A first ECC pass this many template levels coarser widens the basin of convergence.
  int coarse_levels = 2;
  // The refined model is kept only when the correlation reaches this value and no corner of
  // the outline's part inside the frame moves more than this fraction of the outline's
  // diagonal. An ECC pass that is far
  // below min_correlation after a few iterations, and not rising fast enough to reach it, stops
  // there (core/photometric_refinement.cc, kUpdatesBeforeGivingUp).
  double min_correlation = 0.6;
  // A detection whose refinement fails (ECC diverges, correlation or corner shift out of
  // bounds) is dropped as unverified. On our test scenes every true detection refined to a
  // correlation of at least 0.76 and every false one failed.
  bool drop_unverified = true;
  double max_corner_shift_fraction = 0.15;

  // The visible part (issue 34): a module partly hidden by another object, or cut by the
  // frame's edge, is verified on the part of its face that is seen. Pixels outside the frame
  // never count (the ECC runs on those inside). The face (the template level inside the
  // outline) is divided into cells of about 1 / occlusion_grid of its side; after ECC a cell
  // agrees when its normalised disagreement sum (t - f)^2 / (sum t^2 + sum f^2 + n * 0.5), of
  // the high-passed template and frame values each scaled to unit variance over the part in
  // use, is at most max_cell_disagreement (about 0.2-0.3 for a cell that matches, 0.7-0.8 for
  // one another object covers, whether that object is textured or flat; flat against flat
  // agrees). `visible_fraction` is the share of the face's pixels in agreeing cells inside the
  // frame. When the whole face fails min_correlation, ECC runs again on the agreeing cells only
  // (occlusion_rounds times, the cells judged again after each) and the model is kept when that
  // part reaches min_correlation, is at least min_visible_fraction of the face and holds at
  // least min_visible_texture of the texture (high-passed energy) of the face in the frame:
  // a false estimate agrees, if at all, in flat cells or a few scattered ones. And what hides
  // part of a face (another object, the frame's edge) reaches the face's edge: disagreeing
  // cells that no path of disagreeing cells links to it may hold at most
  // max_enclosed_disagreement of the texture (else a face alike but for its logo or label,
  // another module's, would pass as this one with its logo hidden).
  // A face that reaches min_correlation as a whole but is judged seen on less than
  // realign_below_visible_fraction of it (a part hidden by another object) is aligned again
  // the same way, on its agreeing cells from the estimate the refinement started from, and
  // that model is kept when its part reaches min_correlation: ECC over the whole face is
  // pulled by the hidden part's pixels, and the outline predicted for the hidden part swings
  // with it (env_occluded: ECC started at the true model drifted up to 7 px at the centre).
  // Faces seen on more than this (steep or blurred ones, where cells disagree for other
  // reasons) keep the whole face's model.
  bool judge_visible_part = true;
  double realign_below_visible_fraction = 0.7;
  int occlusion_grid = 12;
  double max_cell_disagreement = 0.5;
  int occlusion_rounds = 2;
  double min_visible_fraction = 0.3;
  double min_visible_texture = 0.3;
  double max_enclosed_disagreement = 0.1;

  absl::Status Validate() const;
};

struct Refinement {
  cv::Matx33d homography;    // Template -> frame pixels, h33 = 1.
  double correlation = 0.0;  // Final ECC value of the high-passed images, in [-1, 1].
  // The share of the face seen and agreeing with the template (RefinementOptions), in [0, 1].
  double visible_fraction = 1.0;
};

// The template side of RefineHomography at the levels it was used at: the filtered template
// level inside the outline, its Jacobian and sums, which depend on the template, the outline and
// the options only. A caller that aligns one template again and again (a track, frame after
// frame) keeps one, so that they are computed once instead of on every call; the results are
// the same. An entry holds its template level (cv::Mat shares the pixels), so a template replaced
// meanwhile cannot be taken for the one kept: an entry is used only for the same pixels, outline
// and options. Copies share the entries. Not thread-safe: one per track.
class RefinementCache {
 public:
  struct Level;  // core/photometric_refinement.cc

  // The entry of template level `level`, made (and kept, the kMaxLevels most recent) when none
  // matches. A level whose pixels OpenCV did not allocate is never kept.
  std::shared_ptr<const Level> Get(const Pyramid& template_pyramid, int level,
                                   absl::Span<const cv::Point2d> outline,
                                   const RefinementOptions& options);

  // A track's module changes level as it approaches or recedes; two are in use at a time
  // (the coarse pass and the fine one).
  static constexpr size_t kMaxLevels = 4;

 private:
  std::vector<std::shared_ptr<const Level>> levels_;
};

// Refines `homography` (template -> frame pixels) by ECC between a level of the template's
// pyramid, masked to `outline`, and the gray `frame`. NotFound when ECC fails or its result is
// rejected by the checks above (the caller keeps the feature-based model). Thread-safe, given
// no cache or a cache of the calling thread's own.
absl::StatusOr<Refinement> RefineHomography(const Pyramid& template_pyramid,
                                            absl::Span<const cv::Point2d> outline,
                                            const cv::Mat& frame, const cv::Matx33d& homography,
                                            const RefinementOptions& options,
                                            RefinementCache* cache = nullptr);

}  // namespace iamri

#endif  // IAMRI_CORE_PHOTOMETRIC_REFINEMENT_H_
