// The IAMRI identifier: holds nothing but options; templates are prepared once into immutable
// `Template` values and frames are identified against any set of them.
//
// Thread-safety: an Identifier and every Template are immutable after creation; all methods
// are const and may be called from any number of threads at once.
//
// Example:
//   IdentifierOptions options;
//   absl::StatusOr<Identifier> identifier = Identifier::Create(options);
//   absl::StatusOr<Template> module = identifier->PrepareTemplate("crm-1", template_image);
//   absl::StatusOr<IdentifyResult> result = identifier->Identify(frame, {&*module}, {});
#ifndef IAMRI_CORE_IDENTIFIER_H_
#define IAMRI_CORE_IDENTIFIER_H_

#include <memory>
#include <optional>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"
#include "core/extractor.h"
#include "core/lens.h"
#include "core/matching.h"
#include "core/module_pose.h"
#include "core/photometric_refinement.h"
#include "core/pose.h"
#include "core/robust_homography.h"
#include "core/second_look.h"
#include "core/template.h"
#include "core/template_index.h"
#include "core/template_views.h"
#include "core/types.h"

namespace iamri {

struct IdentifierOptions {
  // Extraction on frames: the stages of the paper on an eq. (2) pyramid, but 2000 features
  // instead of the paper's 1000: a uniform distribution spreads the budget over the whole
  // frame, and a module seen at half size (a few percent of an 848 x 800 frame) then keeps
  // too few features (about 20 correct matches instead of 40 in our half-scale scene). Plus
  // 1000 fine features described at twice level 0's resolution (far modules, 64-100 px).
  ExtractorOptions frame = DefaultFrameExtraction();
  // Extraction on templates: the same stages and 2000 features, on a pyramid whose base is at
  // most 1024 px (templates under 512 px enlarged, by at most 2x) and whose levels go down to
  // 48 px, so that a module meets features of its own scale whether it fills the frame or is
  // 64 px wide, whatever the template's resolution (200-1500 px).
  ExtractorOptions templates = DefaultTemplateExtraction();
  // Affine-tilted views of each template, synthesised at registration, matched and fitted
  // apart when the template's own features find it nowhere in a frame: faces tilted 50-75
  // degrees (core/template_views.h).
  TemplateViewsOptions template_views;
  MatchingOptions matching;
  RobustHomographyOptions ransac;
  RefinementOptions refinement;
  // A closer look at regions where a few correspondences agree on a module that the frame's
  // own features could not confirm: far modules and further instances (core/second_look.h).
  SecondLookOptions second_look;
  // The index over many templates' descriptors that picks the templates a frame may hold
  // (core/template_index.h); used by BuildIndex and the Identify calls given an index.
  TemplateIndexOptions index;
  // Poses of detections when IdentifyOptions::camera is given (core/pose.h).
  PoseOptions pose;
  // The rectified image of a camera with a lens (core/lens.h).
  LensOptions lens;
  // Module poses of IdentifyOptions::modules, fitted to all faces seen (core/module_pose.h).
  ModulePoseOptions module_pose;
  // Upper bound of instances of one template reported per frame (modules are identical).
  int max_instances = 4;
  // Two instances coincide when their outlines overlap by more than this intersection-over-
  // union, or the centre of one lies inside the other's outline; the one with fewer inliers
  // (the later one when as many) is a duplicate, and dropped (core/instances.h).
  double duplicate_iou = 0.2;
  // A detection that the photometric refinement cannot verify is dropped
  // (refinement.drop_unverified), unless this is > 0 and it has at least this many inliers:
  // then it is reported with its feature-based homography. 0 (none kept): on the envelope sets
  // (bench/harness) no module was found through that exception at 30, while every false
  // detection was: with 100 other modules' templates registered (the harness's crowd) 16
  // false detections of 31-66 inliers, none without it, and the same modules found.
  int unverified_min_inliers = 0;
  // Templates with fewer features than this are refused (FailedPrecondition): too little
  // texture to identify.
  int min_template_features = 20;
  // score = inlier_ratio * (1 - exp(-inliers / score_inlier_scale)), in [0, 1).
  double score_inlier_scale = 20.0;

  static ExtractorOptions DefaultFrameExtraction();
  static ExtractorOptions DefaultTemplateExtraction();

  // Named configurations:
  //   "default"  these defaults: the most accurate configuration within the speed budget;
  //   "paper"    the paper as published (§2-3): 1000 frame features on the eq. (2) pyramid,
  //              templates extracted the same way, the §2.3 matching rule (below twice the
  //              minimum distance, with the customary floor of 30 bits against a zero
  //              minimum), the improved RANSAC, no photometric refinement, no second look,
  //              no template views, one instance.
  // InvalidArgument for any other name.
  static absl::StatusOr<IdentifierOptions> Preset(absl::string_view name);
  static std::vector<std::string> PresetNames();

  absl::Status Validate() const;
};

class Identifier {
 public:
  // InvalidArgument when an option is out of range.
  static absl::StatusOr<Identifier> Create(const IdentifierOptions& options);

  const IdentifierOptions& options() const { return options_; }

  // Extracts the template's features once, and those of its views (template_views).
  // `outline` (template pixels, convex, 3 to 32 points) defaults to the image rectangle. Errors:
  // InvalidArgument (empty, non-8-bit, too small image, bad id or outline), FailedPrecondition (too
  // little texture).
  absl::StatusOr<Template> PrepareTemplate(const std::string& id, const cv::Mat& image,
                                           std::vector<cv::Point2d> outline = {}) const;

  // Identifies every template in `frame` (8-bit gray or BGR). A template that is not in the
  // frame yields no detection; that is not an error.
  absl::StatusOr<IdentifyResult> Identify(const cv::Mat& frame,
                                          absl::Span<const Template* const> templates,
                                          const IdentifyOptions& identify_options) const;

  // The same on features already extracted from a frame (to share one extraction between
  // several calls). Extraction timings are the caller's. The photometric refinement and
  // verification and the second look need `frame_features.image`; without it detections keep
  // the feature-based homography, are not verified, and no region is looked at again.
  absl::StatusOr<IdentifyResult> IdentifyFeatures(const Features& frame_features,
                                                  absl::Span<const Template* const> templates,
                                                  const IdentifyOptions& identify_options) const;

  // An index over `templates` with the index options, for the calls below; the templates
  // are kept alive by the index. InvalidArgument for a null template.
  absl::StatusOr<TemplateIndex> BuildIndex(
      std::vector<std::shared_ptr<const Template>> templates) const;

  // The same as Identify / IdentifyFeatures over every template of `index`, but only the
  // templates the index finds candidates in the frame (TemplateIndex::Candidates; all of them
  // below TemplateIndexOptions::min_templates) are
  // identified one by one; the others yield no detection. The index's time counts as matching.
  absl::StatusOr<IdentifyResult> Identify(const cv::Mat& frame, const TemplateIndex& index,
                                          const IdentifyOptions& identify_options) const;
  absl::StatusOr<IdentifyResult> IdentifyFeatures(const Features& frame_features,
                                                  const TemplateIndex& index,
                                                  const IdentifyOptions& identify_options) const;

  // The best instance of `t` in `region` of `frame` (8-bit gray or BGR), found as the second
  // look finds one (the region's own features against the template features of the levels its
  // predicted module diameter selects, the improved RANSAC) and verified as every detection is
  // (photometric refinement); nullopt when none is verified. A local search for a module whose
  // place is predicted (core/tracker.h). No pose is set.
  absl::StatusOr<std::optional<Detection>> IdentifyInRegion(const Template& t,
                                                            const cv::Mat& frame,
                                                            const CandidateRegion& region,
                                                            bool include_inlier_pairs) const;

  // The lens of `camera` for frames of `frame_size` (made once, then shared; core/lens.h);
  // null for a camera without one (HasLens). Errors: Lens::Create's.
  absl::StatusOr<std::shared_ptr<const Lens>> LensFor(const CameraIntrinsics& camera,
                                                      cv::Size frame_size) const;

  // The score of a detection with `inliers` of `matches` putative matches (see
  // IdentifierOptions::score_inlier_scale); 0 without matches.
  double Score(int inliers, int matches) const;

  // Frame extraction with the frame options; `should_continue` and `parallel_for` as in
  // IdentifyOptions.
  absl::StatusOr<Extraction> ExtractFrame(const cv::Mat& frame,
                                          const ContinueCheck& should_continue = {},
                                          const ParallelFor& parallel_for = {}) const;

 private:
  Identifier(const IdentifierOptions& options, FeatureExtractor frame_extractor,
             FeatureExtractor template_extractor, FeatureExtractor region_extractor,
             FeatureExtractor view_extractor);

  // IdentifyFeatures through the lens of identify_options.camera: on the rectified image, the
  // detections reported in the frame (Lens::ToFrame).
  absl::StatusOr<IdentifyResult> IdentifyThroughLens(const Lens& lens,
                                                     const Features& frame_features,
                                                     absl::Span<const Template* const> templates,
                                                     const IdentifyOptions& identify_options) const;
  // Sets t->views: the features of the template views of `image`.
  absl::Status AddViewFeatures(const cv::Mat& image, Template* t) const;
  // The instance of `t` its views find in the frame, when its own features found none: each
  // view's features matched and fitted in the view's geometry, the best estimates (most
  // inliers) mapped back to template pixels and confirmed until one is; added to `found`.
  absl::Status LookThroughViews(const Template& t, const Features& frame_features,
                                bool include_inlier_pairs, StageTimings* timings,
                                std::vector<RejectedCandidate>* rejected,
                                std::vector<Detection>* found) const;
  // The instances of one template in the frame, best score first.
  // `should_continue` and `parallel_for` as in IdentifyOptions.
  // `rejected` (null unless IdentifyOptions::explain) receives the candidates not reported.
  absl::StatusOr<std::vector<Detection>> IdentifyTemplate(
      const Template& t, const Features& frame_features, int max_instances,
      bool include_inlier_pairs, const ContinueCheck& should_continue,
      const ParallelFor& parallel_for, StageTimings* timings,
      std::vector<RejectedCandidate>* rejected) const;
  // Looks again at the candidate regions left among `remaining`; adds to `found`.
  absl::Status SecondLook(const Template& t, const cv::Mat& frame_image, int max_instances,
                          bool include_inlier_pairs, const ContinueCheck& should_continue,
                          const ParallelFor& parallel_for,
                          absl::Span<const Correspondence> remaining,
                          std::vector<Detection>* found,
                          std::vector<RejectedCandidate>* rejected) const;
  // A candidate of SecondLook's loop and, unless it is a duplicate of a detection, its
  // estimate (EstimateInRegion), made ahead of the loop.
  struct RegionEstimate {
    CandidateRegion candidate;
    // Empty for a duplicate (not estimated).
    std::optional<absl::StatusOr<HomographyEstimate>> estimate;
    std::vector<Correspondence> correspondences;
  };
  // The entry of `made` with an estimate whose candidate has `candidate`'s region and predicted
  // module (so that EstimateInRegion gives both the same estimate), or null.
  static const RegionEstimate* WithSameRegion(const std::vector<RegionEstimate>& made,
                                              const CandidateRegion& candidate);
  // The next `count` (at most) candidates SecondLook's loop takes from its `finder` while no
  // estimate sets correspondences aside (each one taking its members), with the estimates of
  // those that are no duplicates of `found`: taken from `made` where it has their region, the
  // others made at once as `parallel_for`'s tasks.
  std::vector<RegionEstimate> EstimateAhead(const Template& t, const cv::Mat& frame_image,
                                            CandidateFinder finder,
                                            const std::vector<Detection>& found, int count,
                                            const std::vector<RegionEstimate>& made,
                                            const ParallelFor& parallel_for) const;
  // The estimate of `t` in `candidate`'s region of `frame_image` (NotFound when none);
  // `correspondences` receives those it was fitted to.
  absl::StatusOr<HomographyEstimate> EstimateInRegion(
      const Template& t, const cv::Mat& frame_image, const CandidateRegion& candidate,
      std::vector<Correspondence>* correspondences) const;
  // Adds `detection` to `found` (core/instances.h: AddInstance), or records it in `rejected`
  // (may be null) as a duplicate when it is not added; the weaker instances it replaces are
  // recorded there too.
  void Keep(const Template& t, Detection&& detection, cv::Size frame_size,
            std::vector<Detection>* found, std::vector<RejectedCandidate>* rejected) const;
  // The detection of `estimate` (refined and verified on the frame image when there is one),
  // or nullopt when the verification rejects it (then added to `rejected`, when not null).
  // `correspondences` are those it was fitted to.
  std::optional<Detection> Confirm(const Template& t, const cv::Mat& frame_image,
                                   const HomographyEstimate& estimate,
                                   absl::Span<const Correspondence> correspondences,
                                   bool include_inlier_pairs,
                                   std::vector<RejectedCandidate>* rejected = nullptr) const;
  // A rejected candidate of `t` at `stage`, with the model `homography` (none: no outline)
  // of `inliers` of `matches`, on a frame of `frame_size`.
  RejectedCandidate Rejected(const Template& t, RejectionStage stage, absl::string_view reason,
                             const std::optional<cv::Matx33d>& homography, int matches,
                             int inliers, cv::Size frame_size) const;

  IdentifierOptions options_;
  FeatureExtractor frame_extractor_;
  FeatureExtractor template_extractor_;
  FeatureExtractor region_extractor_;
  FeatureExtractor view_extractor_;  // The template views (TemplateViewsOptions).
  // Shared by the identifier's copies.
  std::shared_ptr<LensCache> lenses_;
};

}  // namespace iamri

#endif  // IAMRI_CORE_IDENTIFIER_H_
