#include "core/identifier.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <opencv2/imgproc.hpp>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/cv_guard.h"
#include "core/instances.h"
#include "core/outline.h"
#include "core/parallel.h"
#include "core/status_macros.h"
#include "core/template_id.h"
#include "core/timing.h"

namespace iamri {
namespace {

// Features extracted per frame (see IdentifierOptions::frame).
constexpr int kFrameFeatures = 2000;
// Fine features per frame (ExtractorOptions::fine_features): far modules.
constexpr int kFrameFineFeatures = 1000;
// The template pyramid (see IdentifierOptions::templates): at most this many levels, ended
// earlier by the pyramid's minimum level side; its base at most this long side, small
// templates enlarged towards the other bound; and its feature budget.
constexpr int kTemplateLevels = 24;
constexpr int kTemplateMaxBaseSidePx = 1024;
constexpr int kTemplateUpsampleBelowPx = 512;
constexpr int kTemplateFeatures = 2000;
// Estimates rejected as duplicates still consume an attempt; this many extra attempts beyond
// max_instances are allowed per template and frame.
constexpr int kExtraInstanceAttempts = 2;
// A candidate region holds one instance: one frame candidate per template feature.
constexpr int kRegionCandidatesPerFeature = 1;
// An outline vertex may lie this far (px) outside the template image.
constexpr double kOutlineTolerancePx = 0.5;
// Vertices of an outline at most: each detection maps it and tests points against it, so its
// length multiplies the cost of every identification (32 make a smooth circle).
constexpr size_t kMaxOutlinePoints = 32;
// A detection that saw less than kPartialView of its face (a part hidden or out of the frame)
// predicts the rest of its outline from the part seen: its inliers must span at least
// kMinInlierSpread of the face's area (their convex hull, template pixels). A model fitted to
// one small patch (a label alike on another module's plate) and verified on it and on plain
// coat is no such prediction.
// And the model ECC aligned on the part seen must still carry at least kMinInlierAgreement of
// the inliers it was fitted from (within ransac.inlier_threshold_px): a model straddling two
// modules, or a module and its background, aligns on one part and leaves the rest.
constexpr double kPartialView = 0.7;
constexpr double kMinInlierSpread = 0.1;
constexpr double kMinInlierAgreement = 0.5;
// The template views (core/template_views.h) give at most one instance, a steep face, from
// at most this many of their estimates (most inliers first) verified: each costs an ECC pass,
// and a frame without the module gives every view a chance of a chance fit.
constexpr size_t kViewEstimatesConfirmed = 2;
// Names of IdentifierOptions::Preset.
constexpr absl::string_view kDefaultPreset = "default";
constexpr absl::string_view kPaperPreset = "paper";
// The paper preset's matching floor (bits): the customary lower bound of the "twice the
// minimum distance" rule; 256-bit descriptors, so no cap.
constexpr int kPaperDistanceFloor = 30;
// t1 and t2 of §2.2.
constexpr double kPaperBrightThreshold = 120.0;
constexpr double kPaperDarkThreshold = 100.0;

// The best kMaxExplainedCandidates of `rejected`: most inliers, then most matches, first.
std::vector<RejectedCandidate> BestRejected(std::vector<RejectedCandidate> rejected) {
  std::stable_sort(rejected.begin(), rejected.end(),
                   [](const RejectedCandidate& a, const RejectedCandidate& b) {
                     return a.inliers != b.inliers ? a.inliers > b.inliers
                                                   : a.matches > b.matches;
                   });
  if (rejected.size() > static_cast<size_t>(kMaxExplainedCandidates)) {
    rejected.resize(kMaxExplainedCandidates);
  }
  return rejected;
}

// The area of the convex hull of the template points of `correspondences` at `indices` over
// the area of `outline` (template pixels).
double InlierSpread(absl::Span<const Correspondence> correspondences,
                    absl::Span<const int> indices, absl::Span<const cv::Point2d> outline) {
  std::vector<cv::Point2f> points;
  for (int i : indices) points.push_back(correspondences[i].template_pt);
  if (points.size() < 3) return 0.0;
  std::vector<cv::Point2f> hull;
  cv::convexHull(points, hull);
  const double face = std::abs(SignedArea(outline));
  return face > 0.0 ? cv::contourArea(hull) / face : 0.0;
}

// The share of the correspondences at `indices` that `homography` maps within `threshold_px`
// of their frame points.
double InlierAgreement(absl::Span<const Correspondence> correspondences,
                       absl::Span<const int> indices, const cv::Matx33d& homography,
                       double threshold_px) {
  if (indices.empty()) return 0.0;
  int agreeing = 0;
  for (int i : indices) {
    const Correspondence& c = correspondences[i];
    const cv::Point2d p = MapPoints(homography, {cv::Point2d(c.template_pt.x, c.template_pt.y)})
                              .front();
    agreeing += std::hypot(p.x - c.frame_pt.x, p.y - c.frame_pt.y) <= threshold_px;
  }
  return static_cast<double>(agreeing) / indices.size();
}

// How many of `correspondences` land inside `outline` (frame pixels).
int CountInside(absl::Span<const Correspondence> correspondences,
                absl::Span<const cv::Point2d> outline) {
  int inside = 0;
  for (const Correspondence& c : correspondences) {
    inside += ConvexContains(outline, cv::Point2d(c.frame_pt.x, c.frame_pt.y));
  }
  return inside;
}

// What the reasons of a duplicate say: the weaker of two instances that coincide.
constexpr absl::string_view kDuplicateReason = "an instance found already";
constexpr absl::string_view kReplacedReason =
    "an instance replaced by a stronger one found later (more inliers)";

// Whether the second look estimates `candidate`: its predicted centre lies in no instance found
// already, and it is worth looking at (WorthLookingAt).
bool ToEstimate(const std::vector<Detection>& found, const CandidateRegion& candidate,
                const IdentifierOptions& options) {
  return !IsDuplicate(found, {}, candidate.module_center, /*inliers=*/0, options.duplicate_iou) &&
         WorthLookingAt(candidate, options.second_look);
}

// Removes from `remaining` the correspondences at `indices` and those landing inside `outline`
// (frame pixels; may be empty).
void SetAside(absl::Span<const int> indices, absl::Span<const cv::Point2d> outline,
              std::vector<Correspondence>* remaining) {
  std::vector<bool> used(remaining->size(), false);
  for (int i : indices) used[i] = true;
  std::vector<Correspondence> rest;
  rest.reserve(remaining->size());
  for (size_t i = 0; i < remaining->size(); ++i) {
    const cv::Point2d p((*remaining)[i].frame_pt.x, (*remaining)[i].frame_pt.y);
    if (!used[i] && (outline.size() < 3 || !ConvexContains(outline, p))) {
      rest.push_back((*remaining)[i]);
    }
  }
  *remaining = std::move(rest);
}

// Extracts `frame`'s features and identifies them with `identify`; the extraction's stage
// timings are added to the result's and total_ms covers both.
absl::StatusOr<IdentifyResult> ExtractAndIdentify(
    const FeatureExtractor& extractor, const cv::Mat& frame, const IdentifyOptions& options,
    const std::function<absl::StatusOr<IdentifyResult>(const Features&)>& identify) {
  const Clock::time_point begin = Clock::now();
  absl::StatusOr<Extraction> extraction =
      extractor.Extract(frame, options.should_continue, options.parallel_for);
  if (!extraction.ok()) return extraction.status();
  absl::StatusOr<IdentifyResult> result = identify(extraction->features);
  if (!result.ok()) return result.status();
  StageTimings extraction_timings = extraction->timings;
  extraction_timings.total_ms = 0.0;
  result->timings.Add(extraction_timings);
  result->timings.total_ms = MillisecondsSince(begin);
  return result;
}

IdentifierOptions PaperOptions() {
  IdentifierOptions options;
  options.frame = ExtractorOptions();
  options.templates = ExtractorOptions();
  for (ExtractorOptions* extraction : {&options.frame, &options.templates}) {
    extraction->enhancement.bright_threshold = kPaperBrightThreshold;
    extraction->enhancement.dark_threshold = kPaperDarkThreshold;
  }
  options.matching.distance_floor = kPaperDistanceFloor;
  options.matching.max_distance = kDescriptorBits + 1;
  options.refinement.enabled = false;
  options.second_look.enabled = false;
  options.template_views.enabled = false;
  options.max_instances = 1;
  return options;
}

}  // namespace

ExtractorOptions IdentifierOptions::DefaultFrameExtraction() {
  ExtractorOptions options;
  options.num_features = kFrameFeatures;
  options.fine_features = kFrameFineFeatures;
  return options;
}

ExtractorOptions IdentifierOptions::DefaultTemplateExtraction() {
  ExtractorOptions options;
  options.num_features = kTemplateFeatures;
  options.pyramid.num_levels_override = kTemplateLevels;
  options.pyramid.max_levels = kTemplateLevels;
  options.pyramid.max_base_side_px = kTemplateMaxBaseSidePx;
  options.pyramid.upsample_below_px = kTemplateUpsampleBelowPx;
  return options;
}

absl::StatusOr<IdentifierOptions> IdentifierOptions::Preset(absl::string_view name) {
  if (name == kDefaultPreset) return IdentifierOptions();
  if (name == kPaperPreset) return PaperOptions();
  return absl::InvalidArgumentError(absl::StrCat("unknown preset '", name, "'; use one of: ",
                                                 absl::StrJoin(PresetNames(), ", ")));
}

std::vector<std::string> IdentifierOptions::PresetNames() {
  return {std::string(kDefaultPreset), std::string(kPaperPreset)};
}

absl::Status IdentifierOptions::Validate() const {
  for (const absl::Status& status : {frame.Validate(), templates.Validate(), matching.Validate(),
                                     ransac.Validate(), refinement.Validate(),
                                     template_views.Validate(),
                                     second_look.Validate(), index.Validate(),
                                     pose.Validate(), lens.Validate(), module_pose.Validate()}) {
    if (!status.ok()) return status;
  }
  if (max_instances < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_instances must be >= 1, got ", max_instances));
  }
  if (!(duplicate_iou >= 0.0 && duplicate_iou <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("duplicate_iou must be in [0, 1], got ", duplicate_iou));
  }
  if (min_template_features < ransac.min_inliers) {
    return absl::InvalidArgumentError(absl::StrCat("min_template_features (", min_template_features,
                                                   ") must be >= ransac.min_inliers (",
                                                   ransac.min_inliers, ")"));
  }
  if (unverified_min_inliers != 0 && unverified_min_inliers < ransac.min_inliers) {
    return absl::InvalidArgumentError(absl::StrCat("unverified_min_inliers (",
                                                   unverified_min_inliers,
                                                   ") must be 0 or >= ransac.min_inliers (",
                                                   ransac.min_inliers, ")"));
  }
  if (!(score_inlier_scale > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("score_inlier_scale must be > 0, got ", score_inlier_scale));
  }
  if (frame.descriptor.patch_size != templates.descriptor.patch_size) {
    return absl::InvalidArgumentError(
        "frame and template descriptors must use the same patch size");
  }
  return absl::OkStatus();
}

Identifier::Identifier(const IdentifierOptions& options, FeatureExtractor frame_extractor,
                       FeatureExtractor template_extractor, FeatureExtractor region_extractor,
                       FeatureExtractor view_extractor)
    : options_(options),
      frame_extractor_(std::move(frame_extractor)),
      template_extractor_(std::move(template_extractor)),
      region_extractor_(std::move(region_extractor)),
      view_extractor_(std::move(view_extractor)),
      lenses_(std::make_shared<LensCache>(options.lens)) {}

absl::StatusOr<Identifier> Identifier::Create(const IdentifierOptions& options) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  absl::StatusOr<FeatureExtractor> frame = FeatureExtractor::Create(options.frame);
  if (!frame.ok()) return frame.status();
  absl::StatusOr<FeatureExtractor> templates = FeatureExtractor::Create(options.templates);
  if (!templates.ok()) return templates.status();
  absl::StatusOr<FeatureExtractor> regions =
      FeatureExtractor::Create(options.second_look.extraction);
  if (!regions.ok()) return regions.status();
  ExtractorOptions view_options = options.templates;
  view_options.num_features = options.template_views.features_per_view;
  view_options.pyramid.max_base_side_px = options.template_views.max_view_side_px;
  absl::StatusOr<FeatureExtractor> views = FeatureExtractor::Create(view_options);
  if (!views.ok()) return views.status();
  return Identifier(options, std::move(*frame), std::move(*templates), std::move(*regions),
                    std::move(*views));
}

absl::StatusOr<Template> Identifier::PrepareTemplate(const std::string& id, const cv::Mat& image,
                                                     std::vector<cv::Point2d> outline) const {
  if (absl::Status status = ValidateTemplateId(id); !status.ok()) return status;
  if (image.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("template '", id, "': the image is empty"));
  }
  if (outline.empty()) {
    outline = RectangleOutline(image.size());
  } else {
    if (outline.size() > kMaxOutlinePoints) {
      return absl::InvalidArgumentError(absl::StrCat("template '", id, "': the outline has ",
                                                     outline.size(), " points; at most ",
                                                     kMaxOutlinePoints));
    }
    if (!IsConvexPolygon(outline)) {
      return absl::InvalidArgumentError(
          absl::StrCat("template '", id,
                       "': the outline must be a convex, non-self-intersecting polygon of "
                       "at least 3 points; got ",
                       outline.size(), " points"));
    }
    for (const cv::Point2d& p : outline) {
      const bool inside = p.x >= -kOutlineTolerancePx && p.y >= -kOutlineTolerancePx &&
                          p.x <= image.cols + kOutlineTolerancePx &&
                          p.y <= image.rows + kOutlineTolerancePx;  // NaN: false.
      if (!inside) {
        return absl::InvalidArgumentError(absl::StrCat("template '", id, "': outline point (", p.x,
                                                       ", ", p.y, ") lies outside the ", image.cols,
                                                       "x", image.rows, " image"));
      }
    }
  }
  absl::StatusOr<Extraction> extraction = template_extractor_.Extract(image);
  if (!extraction.ok()) {
    return absl::Status(extraction.status().code(),
                        absl::StrCat("template '", id, "': ", extraction.status().message()));
  }
  Template prepared;
  prepared.id = id;
  prepared.image_size = image.size();
  prepared.outline = std::move(outline);
  // The refinement reads only levels of at most max_template_pixels (and coarser ones): the
  // finer levels are not kept (memory: at most ~200 kB of pyramid per template whatever its
  // resolution).
  if (options_.refinement.enabled) {
    Pyramid& pyramid = extraction->pyramid;
    size_t first = 0;
    while (first + 1 < pyramid.levels.size() &&
           pyramid.levels[first].total() >
               static_cast<size_t>(options_.refinement.max_template_pixels)) {
      ++first;
    }
    prepared.pyramid.levels.assign(pyramid.levels.begin() + first, pyramid.levels.end());
    prepared.pyramid.scales.assign(pyramid.scales.begin() + first, pyramid.scales.end());
  }
  // Only features on the module itself (inside its outline) describe it.
  const Features& all = extraction->features;
  std::vector<int> inside;
  for (int i = 0; i < static_cast<int>(all.keypoints.size()); ++i) {
    const cv::Point2d p(all.keypoints[i].pt.x, all.keypoints[i].pt.y);
    if (ConvexContains(prepared.outline, p)) inside.push_back(i);
  }
  if (static_cast<int>(inside.size()) < options_.min_template_features) {
    return absl::FailedPreconditionError(absl::StrCat(
        "template '", id, "' has too little texture to identify: ", inside.size(),
        " features inside its outline, at least ", options_.min_template_features, " needed"));
  }
  prepared.features = SelectFeatures(all, inside);
  IAMRI_RETURN_IF_ERROR(AddViewFeatures(image, &prepared));
  return prepared;
}

absl::Status Identifier::AddViewFeatures(const cv::Mat& image, Template* t) const {
  const std::vector<TemplateView> views = TemplateViews(image.size(), options_.template_views);
  if (views.empty()) return absl::OkStatus();
  IAMRI_ASSIGN_OR_RETURN(const cv::Mat gray, ToGray8(image));
  for (const TemplateView& view : views) {
    absl::StatusOr<ViewFeatures> seen = internal::GuardOpenCv("template views", [&]() {
      return ExtractViewFeatures(view_extractor_, gray, t->outline, view);
    });
    if (!seen.ok()) {
      return absl::Status(seen.status().code(),
                          absl::StrCat("template '", t->id, "': ", seen.status().message()));
    }
    if (static_cast<int>(seen->features.keypoints.size()) >= options_.ransac.min_inliers) {
      t->views.push_back(*std::move(seen));
    }
  }
  return absl::OkStatus();
}

absl::Status Identifier::LookThroughViews(const Template& t, const Features& frame_features,
                                          bool include_inlier_pairs, StageTimings* timings,
                                          std::vector<RejectedCandidate>* rejected,
                                          std::vector<Detection>* found) const {
  struct ViewEstimate {
    HomographyEstimate estimate;  // Template -> frame.
    std::vector<Correspondence> correspondences;  // Template -> frame.
  };
  std::vector<ViewEstimate> estimates;
  for (const ViewFeatures& view : t.views) {
    Clock::time_point start = Clock::now();
    const std::vector<Match> matches =
        MatchDescriptors(view.features.descriptors, frame_features.descriptors,
                         kRegionCandidatesPerFeature, options_.matching);
    timings->matching_ms += MillisecondsSince(start);
    start = Clock::now();
    std::vector<Correspondence> correspondences =
        MakeCorrespondences(view.features.keypoints, frame_features.keypoints, matches);
    absl::StatusOr<HomographyEstimate> estimate =
        EstimateHomography(correspondences, view.outline, options_.ransac);
    timings->ransac_ms += MillisecondsSince(start);
    if (absl::IsNotFound(estimate.status())) continue;
    if (!estimate.ok()) return estimate.status();
    // Back to template pixels: the view's model after the view's affine map.
    const cv::Matx33d to_template = view.to_view.inv();
    for (Correspondence& c : correspondences) {
      const cv::Point2d p = MapPoints(to_template, {cv::Point2d(c.template_pt)}).front();
      c.template_pt = cv::Point2f(p);
    }
    cv::Matx33d homography = estimate->homography * view.to_view;
    estimate->homography = homography * (1.0 / homography(2, 2));
    estimates.push_back({*std::move(estimate), std::move(correspondences)});
  }
  std::stable_sort(estimates.begin(), estimates.end(),
                   [](const ViewEstimate& a, const ViewEstimate& b) {
                     return a.estimate.inliers.size() > b.estimate.inliers.size();
                   });
  const Clock::time_point start = Clock::now();
  for (size_t i = 0; i < estimates.size() && i < kViewEstimatesConfirmed; ++i) {
    std::optional<Detection> detection =
        Confirm(t, frame_features.image, estimates[i].estimate, estimates[i].correspondences,
                include_inlier_pairs, rejected);
    if (detection) {
      found->push_back(*std::move(detection));
      break;
    }
  }
  timings->refinement_ms += MillisecondsSince(start);
  return absl::OkStatus();
}

absl::StatusOr<Extraction> Identifier::ExtractFrame(const cv::Mat& frame,
                                                    const ContinueCheck& should_continue,
                                                    const ParallelFor& parallel_for) const {
  return frame_extractor_.Extract(frame, should_continue, parallel_for);
}

absl::StatusOr<IdentifyResult> Identifier::Identify(const cv::Mat& frame,
                                                    absl::Span<const Template* const> templates,
                                                    const IdentifyOptions& identify_options) const {
  return ExtractAndIdentify(frame_extractor_, frame, identify_options,
                            [&](const Features& features) {
                              return IdentifyFeatures(features, templates, identify_options);
                            });
}

absl::StatusOr<IdentifyResult> Identifier::Identify(const cv::Mat& frame,
                                                    const TemplateIndex& index,
                                                    const IdentifyOptions& identify_options) const {
  return ExtractAndIdentify(frame_extractor_, frame, identify_options,
                            [&](const Features& features) {
                              return IdentifyFeatures(features, index, identify_options);
                            });
}

absl::StatusOr<TemplateIndex> Identifier::BuildIndex(
    std::vector<std::shared_ptr<const Template>> templates) const {
  return TemplateIndex::Build(std::move(templates), options_.index);
}

absl::StatusOr<IdentifyResult> Identifier::IdentifyFeatures(
    const Features& frame_features, const TemplateIndex& index,
    const IdentifyOptions& identify_options) const {
  const Clock::time_point begin = Clock::now();
  absl::StatusOr<std::vector<int>> candidates =
      internal::GuardOpenCv("template index", [&]() -> absl::StatusOr<std::vector<int>> {
        return index.Candidates(frame_features, options_.second_look);
      });
  if (!candidates.ok()) return candidates.status();
  const double index_ms = MillisecondsSince(begin);
  std::vector<const Template*> selected;
  selected.reserve(candidates->size());
  for (int t : *candidates) selected.push_back(index.templates()[t].get());
  absl::StatusOr<IdentifyResult> result =
      IdentifyFeatures(frame_features, selected, identify_options);
  if (!result.ok()) return result.status();
  if (identify_options.explain) {
    // The templates the index did not pick, after those it did.
    std::vector<bool> picked(index.templates().size(), false);
    for (int t : *candidates) picked[t] = true;
    for (size_t t = 0; t < picked.size(); ++t) {
      if (picked[t]) continue;
      RejectedCandidate none;
      none.reason = "the template index found too few of its features in the frame";
      result->explanations.push_back({index.templates()[t]->id, {none}});
    }
  }
  result->timings.matching_ms += index_ms;
  result->timings.total_ms = MillisecondsSince(begin);
  return result;
}

absl::StatusOr<IdentifyResult> Identifier::IdentifyFeatures(
    const Features& frame_features, absl::Span<const Template* const> templates,
    const IdentifyOptions& identify_options) const {
  if (identify_options.max_instances < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_instances must be >= 0, got ", identify_options.max_instances));
  }
  if (identify_options.camera && HasLens(*identify_options.camera)) {
    IAMRI_ASSIGN_OR_RETURN(const std::shared_ptr<const Lens> lens,
                           LensFor(*identify_options.camera, frame_features.image_size));
    return IdentifyThroughLens(*lens, frame_features, templates, identify_options);
  }
  const int max_instances = identify_options.max_instances == 0
                                ? options_.max_instances
                                : std::min(identify_options.max_instances, options_.max_instances);
  std::optional<PoseEstimator> poses;
  if (identify_options.camera) {
    absl::StatusOr<PoseEstimator> estimator =
        PoseEstimator::Create(options_.pose, *identify_options.camera);
    if (!estimator.ok()) return estimator.status();
    poses.emplace(*std::move(estimator));
  }
  for (const Template* t : templates) {
    if (t == nullptr) return absl::InvalidArgumentError("identify: null template");
  }
  IAMRI_RETURN_IF_ERROR(ValidateModuleOptions(identify_options));
  const Clock::time_point begin = Clock::now();
  const int count = static_cast<int>(templates.size());
  // Each template on its own (identify_options.parallel_for's tasks): its detections and its
  // stage timings, added up in the templates' order below.
  std::vector<std::vector<Detection>> found(count);
  std::vector<StageTimings> timings(count);
  std::vector<std::vector<RejectedCandidate>> rejected(identify_options.explain ? count : 0);
  IAMRI_RETURN_IF_ERROR(RunTasks(identify_options.parallel_for, count, [&](int i) {
    return internal::GuardOpenCv("identify", [&]() -> absl::Status {
      IAMRI_RETURN_IF_ERROR(AskToContinue(identify_options.should_continue));
      // Poses are fitted to the inliers.
      IAMRI_ASSIGN_OR_RETURN(
          found[i], IdentifyTemplate(*templates[i], frame_features, max_instances,
                                     identify_options.include_inlier_pairs || poses.has_value(),
                                     identify_options.should_continue,
                                     identify_options.parallel_for, &timings[i],
                                     identify_options.explain ? &rejected[i] : nullptr));
      return absl::OkStatus();
    });
  }));
  IdentifyResult result;
  result.frame_features = static_cast<int>(frame_features.keypoints.size());
  result.identified_templates = count;
  for (int i = 0; i < count; ++i) {
    result.timings.Add(timings[i]);
    for (Detection& d : found[i]) result.detections.push_back(std::move(d));
  }
  if (identify_options.explain) {
    for (int i = 0; i < count; ++i) {
      result.explanations.push_back({templates[i]->id, BestRejected(std::move(rejected[i]))});
    }
  }
  return internal::GuardOpenCv("identify", [&]() -> absl::StatusOr<IdentifyResult> {
    // Module poses are fitted to the faces' inliers.
    if (poses) poses->AddPoses(templates, true, &result.detections);
    IAMRI_RETURN_IF_ERROR(AddModules(identify_options, options_.module_pose, options_.pose,
                                     max_instances, frame_features.image, options_.refinement,
                                     templates, &result));
    if (!identify_options.include_inlier_pairs) ClearInlierPairs(&result);
    result.timings.total_ms = MillisecondsSince(begin);
    return result;
  });
}

absl::StatusOr<std::shared_ptr<const Lens>> Identifier::LensFor(const CameraIntrinsics& camera,
                                                                cv::Size frame_size) const {
  if (!HasLens(camera)) return nullptr;
  return lenses_->Get(camera, frame_size);
}

absl::StatusOr<IdentifyResult> Identifier::IdentifyThroughLens(
    const Lens& lens, const Features& frame_features, absl::Span<const Template* const> templates,
    const IdentifyOptions& identify_options) const {
  const Clock::time_point begin = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(const Features rectified,
                         internal::GuardOpenCv("lens", [&]() -> absl::StatusOr<Features> {
                           return lens.RectifyFeatures(frame_features);
                         }));
  const double lens_ms = MillisecondsSince(begin);
  IdentifyOptions on_canvas = identify_options;
  on_canvas.camera = lens.canvas_camera();
  IAMRI_ASSIGN_OR_RETURN(IdentifyResult result,
                         IdentifyFeatures(rectified, templates, on_canvas));
  result.frame_features = static_cast<int>(frame_features.keypoints.size());
  IAMRI_RETURN_IF_ERROR(internal::GuardOpenCv("lens", [&]() -> absl::Status {
    const auto to_frame = [&](Detection& d) {
      const auto t = std::find_if(templates.begin(), templates.end(), [&](const Template* t) {
        return t->id == d.template_id;
      });
      lens.ToFrame((*t)->outline, &d);
    };
    for (Detection& d : result.detections) to_frame(d);
    // Module poses were fitted on the canvas; their faces are reported in the frame too.
    for (ModuleDetection& m : result.modules) {
      for (Detection& d : m.face_detections) to_frame(d);
    }
    // Rejected candidates' outlines (corners only) from the canvas to raw frame pixels.
    for (TemplateExplanation& e : result.explanations) {
      for (RejectedCandidate& c : e.rejected) {
        if (c.outline.empty()) continue;
        c.outline = lens.Distort(c.outline);
        c.center = lens.Distort(std::vector<cv::Point2d>{c.center}).front();
      }
    }
    return absl::OkStatus();
  }));
  result.timings.lens_ms += lens_ms;
  result.timings.total_ms = MillisecondsSince(begin);
  return result;
}

absl::StatusOr<std::vector<Detection>> Identifier::IdentifyTemplate(
    const Template& t, const Features& frame_features, int max_instances,
    bool include_inlier_pairs, const ContinueCheck& should_continue,
    const ParallelFor& parallel_for, StageTimings* timings,
    std::vector<RejectedCandidate>* rejected) const {
  Clock::time_point start = Clock::now();
  const std::vector<Match> matches = MatchDescriptors(
      t.features.descriptors, frame_features.descriptors, max_instances, options_.matching);
  timings->matching_ms += MillisecondsSince(start);
  start = Clock::now();
  std::vector<Correspondence> remaining =
      MakeCorrespondences(t.features.keypoints, frame_features.keypoints, matches);
  std::vector<Detection> found;
  const cv::Size frame_size = frame_features.image_size;
  if (rejected != nullptr && static_cast<int>(remaining.size()) < options_.ransac.min_inliers) {
    rejected->push_back(Rejected(
        t, RejectionStage::kTooFewMatches,
        absl::StrCat(remaining.size(), " putative matches, a model needs ",
                     options_.ransac.min_inliers),
        std::nullopt, static_cast<int>(remaining.size()), 0, frame_size));
  }
  double refinement_ms = 0.0;  // Inside the first look; the rest of it is RANSAC.
  // First look: the frame's own features, one instance at a time; the correspondences of each
  // estimate (its inliers and every putative match inside its outline) are set aside.
  for (int attempt = 0; static_cast<int>(found.size()) < max_instances &&
                        attempt < max_instances + kExtraInstanceAttempts &&
                        static_cast<int>(remaining.size()) >= options_.ransac.min_inliers;
       ++attempt) {
    if (absl::Status status = AskToContinue(should_continue); !status.ok()) return status;
    RejectedFit why;
    absl::StatusOr<HomographyEstimate> estimate = EstimateHomography(
        remaining, t.outline, options_.ransac, rejected != nullptr ? &why : nullptr);
    if (absl::IsNotFound(estimate.status())) {
      if (rejected != nullptr) {
        rejected->push_back(Rejected(
            t, why.outline_implausible ? RejectionStage::kOutlineImplausible
                                       : RejectionStage::kRobustFit,
            estimate.status().message(), why.homography, static_cast<int>(remaining.size()),
            why.inliers, frame_size));
      }
      break;
    }
    if (!estimate.ok()) return estimate.status();
    const int estimate_inliers = static_cast<int>(estimate->inliers.size());
    const std::vector<cv::Point2d> estimated = MapPoints(estimate->homography, t.outline);
    if (IsDuplicate(found, estimated, PolygonCentroid(estimated), estimate_inliers,
                    options_.duplicate_iou)) {
      if (rejected != nullptr) {
        rejected->push_back(Rejected(t, RejectionStage::kDuplicate, kDuplicateReason,
                                     estimate->homography, static_cast<int>(remaining.size()),
                                     estimate_inliers, frame_size));
      }
      SetAside(estimate->inliers, estimated, &remaining);
      continue;
    }
    const Clock::time_point confirm_start = Clock::now();
    std::optional<Detection> detection =
        Confirm(t, frame_features.image, *estimate, remaining, include_inlier_pairs, rejected);
    refinement_ms += MillisecondsSince(confirm_start);
    SetAside(estimate->inliers, detection ? detection->outline : estimated, &remaining);
    if (detection) Keep(t, std::move(*detection), frame_size, &found, rejected);
  }
  timings->ransac_ms += MillisecondsSince(start) - refinement_ms;
  timings->refinement_ms += refinement_ms;
  if (options_.second_look.enabled && !frame_features.image.empty()) {
    start = Clock::now();
    if (absl::Status status =
            SecondLook(t, frame_features.image, max_instances, include_inlier_pairs,
                       should_continue, parallel_for, remaining, &found, rejected);
        !status.ok()) {
      return status;
    }
    timings->second_look_ms += MillisecondsSince(start);
  }
  if (found.empty() && !t.views.empty() && !frame_features.image.empty()) {
    IAMRI_RETURN_IF_ERROR(
        LookThroughViews(t, frame_features, include_inlier_pairs, timings, rejected, &found));
  }
  std::stable_sort(found.begin(), found.end(),
                   [](const Detection& a, const Detection& b) { return a.score > b.score; });
  return found;
}

absl::Status Identifier::SecondLook(const Template& t, const cv::Mat& frame_image,
                                    int max_instances, bool include_inlier_pairs,
                                    const ContinueCheck& should_continue,
                                    const ParallelFor& parallel_for,
                                    absl::Span<const Correspondence> remaining,
                                    std::vector<Detection>* found,
                                    std::vector<RejectedCandidate>* rejected) const {
  const SecondLookOptions& look = options_.second_look;
  CandidateFinder finder(remaining, t.outline, frame_image.size(), look);
  // With parallel_for, the loop's next candidates and their estimates are made ahead, at once:
  // they are its own while no estimate sets correspondences aside (the finder's next candidate
  // depends on those left alone); once one does, the rest are made ahead again (the estimates
  // of regions made already are kept).
  std::vector<RegionEstimate> ahead;
  size_t next = 0;       // The loop's next candidate in `ahead`.
  bool current = false;  // Whether `ahead` holds the loop's candidates.
  const auto set_aside = [&](absl::Span<const cv::Point2d> outline) {
    if (finder.SetAside({}, outline) > 0) current = false;
  };
  for (int c = 0; c < look.max_candidates && static_cast<int>(found->size()) < max_instances;
       ++c) {
    if (absl::Status status = AskToContinue(should_continue); !status.ok()) return status;
    if (parallel_for && !current) {
      ahead = EstimateAhead(t, frame_image, finder, *found, look.max_candidates - c, ahead,
                            parallel_for);
      next = 0;
      current = true;
    }
    const RegionEstimate* made = nullptr;
    std::optional<CandidateRegion> candidate;
    if (parallel_for) {
      if (next == ahead.size()) break;  // The finder found none there.
      made = &ahead[next++];
      candidate = made->candidate;
      finder.SetAside(candidate->members, {});
    } else {
      candidate = finder.Next();
      if (!candidate) break;
    }
    if (!ToEstimate(*found, *candidate, options_)) continue;
    std::vector<Correspondence> correspondences;
    absl::StatusOr<HomographyEstimate> estimate = absl::UnknownError("not estimated");
    if (made != nullptr && made->estimate) {
      estimate = *made->estimate;
      correspondences = made->correspondences;
    } else {
      estimate = EstimateInRegion(t, frame_image, *candidate, &correspondences);
    }
    const int matches = static_cast<int>(correspondences.size());
    if (absl::IsNotFound(estimate.status())) {
      if (rejected != nullptr) {
        rejected->push_back(Rejected(t, RejectionStage::kRobustFit,
                                     absl::StrCat("second look: ", estimate.status().message()),
                                     std::nullopt, matches, 0, frame_image.size()));
      }
      continue;
    }
    if (!estimate.ok()) return estimate.status();
    // An instance found already (its model before refinement says so) is not verified again.
    const std::vector<cv::Point2d> outline = MapPoints(estimate->homography, t.outline);
    set_aside(outline);
    const int inliers = static_cast<int>(estimate->inliers.size());
    if (IsDuplicate(*found, outline, PolygonCentroid(outline), inliers, options_.duplicate_iou)) {
      if (rejected != nullptr) {
        rejected->push_back(Rejected(t, RejectionStage::kDuplicate, kDuplicateReason,
                                     estimate->homography, matches, inliers,
                                     frame_image.size()));
      }
      continue;
    }
    std::optional<Detection> detection =
        Confirm(t, frame_image, *estimate, correspondences, include_inlier_pairs, rejected);
    if (!detection) continue;
    set_aside(detection->outline);
    Keep(t, std::move(*detection), frame_image.size(), found, rejected);
  }
  return absl::OkStatus();
}

const Identifier::RegionEstimate* Identifier::WithSameRegion(
    const std::vector<RegionEstimate>& made, const CandidateRegion& candidate) {
  for (const RegionEstimate& r : made) {
    const CandidateRegion& a = r.candidate;
    if (r.estimate && a.region == candidate.region && a.resize == candidate.resize &&
        a.module_diameter_px == candidate.module_diameter_px &&
        a.module_center == candidate.module_center) {
      return &r;
    }
  }
  return nullptr;
}

std::vector<Identifier::RegionEstimate> Identifier::EstimateAhead(
    const Template& t, const cv::Mat& frame_image, CandidateFinder finder,
    const std::vector<Detection>& found, int count, const std::vector<RegionEstimate>& made,
    const ParallelFor& parallel_for) const {
  std::vector<RegionEstimate> ahead;
  std::vector<int> estimated;  // Those not duplicates of `found` now (nor later, then).
  for (int c = 0; c < count; ++c) {
    std::optional<CandidateRegion> candidate = finder.Next();
    if (!candidate) break;
    RegionEstimate& r = ahead.emplace_back();
    if (ToEstimate(found, *candidate, options_)) {
      if (const RegionEstimate* same = WithSameRegion(made, *candidate)) {
        r = *same;
      } else {
        estimated.push_back(c);
      }
    }
    r.candidate = *std::move(candidate);
  }
  // Each task keeps its own answer (NotFound is one); none stops the others.
  RunTasks(parallel_for, static_cast<int>(estimated.size()), [&](int i) {
    RegionEstimate& r = ahead[estimated[i]];
    r.estimate = internal::GuardOpenCv("second look", [&]() {
      return EstimateInRegion(t, frame_image, r.candidate, &r.correspondences);
    });
    return absl::OkStatus();
  }).IgnoreError();
  return ahead;
}

absl::StatusOr<HomographyEstimate> Identifier::EstimateInRegion(
    const Template& t, const cv::Mat& frame_image, const CandidateRegion& candidate,
    std::vector<Correspondence>* correspondences) const {
  absl::StatusOr<Features> region = ExtractRegion(region_extractor_, frame_image, candidate);
  if (!region.ok()) return region.status();
  const Features subset = SelectFeatures(
      t.features, LevelsForCandidate(t.features.keypoints, PolygonDiameter(t.outline),
                                     options_.templates.descriptor.patch_size, candidate,
                                     options_.second_look));
  const std::vector<Match> matches = MatchDescriptors(
      subset.descriptors, region->descriptors, kRegionCandidatesPerFeature, options_.matching);
  *correspondences = MakeCorrespondences(subset.keypoints, region->keypoints, matches);
  return EstimateHomography(*correspondences, t.outline, options_.ransac);
}

absl::StatusOr<std::optional<Detection>> Identifier::IdentifyInRegion(
    const Template& t, const cv::Mat& frame, const CandidateRegion& region,
    bool include_inlier_pairs) const {
  IAMRI_ASSIGN_OR_RETURN(const cv::Mat gray, ToGray8(frame));
  return internal::GuardOpenCv(
      "identify in region", [&]() -> absl::StatusOr<std::optional<Detection>> {
        std::vector<Correspondence> correspondences;
        absl::StatusOr<HomographyEstimate> estimate =
            EstimateInRegion(t, gray, region, &correspondences);
        if (absl::IsNotFound(estimate.status())) return std::nullopt;
        if (!estimate.ok()) return estimate.status();
        return Confirm(t, gray, *estimate, correspondences, include_inlier_pairs);
      });
}

void Identifier::Keep(const Template& t, Detection&& detection, cv::Size frame_size,
                      std::vector<Detection>* found,
                      std::vector<RejectedCandidate>* rejected) const {
  std::vector<Detection> replaced;
  if (!AddInstance(std::move(detection), options_.duplicate_iou, found,
                   rejected != nullptr ? &replaced : nullptr)) {
    if (rejected != nullptr) {
      rejected->push_back(Rejected(t, RejectionStage::kDuplicate, kDuplicateReason,
                                   detection.homography, detection.matches, detection.inliers,
                                   frame_size));
    }
    return;
  }
  for (const Detection& d : replaced) {
    rejected->push_back(Rejected(t, RejectionStage::kDuplicate, kReplacedReason, d.homography,
                                 d.matches, d.inliers, frame_size));
  }
}

double Identifier::Score(int inliers, int matches) const {
  if (matches <= 0) return 0.0;
  const double ratio = static_cast<double>(inliers) / matches;
  return ratio * (1.0 - std::exp(-inliers / options_.score_inlier_scale));
}

RejectedCandidate Identifier::Rejected(const Template& t, RejectionStage stage,
                                       absl::string_view reason,
                                       const std::optional<cv::Matx33d>& homography, int matches,
                                       int inliers, cv::Size frame_size) const {
  RejectedCandidate c;
  c.stage = stage;
  c.reason = std::string(reason);
  c.matches = matches;
  c.inliers = inliers;
  c.score = Score(inliers, std::max(matches, inliers));
  if (homography) {
    c.outline = MapPoints(*homography, t.outline);
    c.center = PolygonCentroid(c.outline);
    c.visible_fraction = InFrameFraction(c.outline, frame_size);
  }
  return c;
}

std::optional<Detection> Identifier::Confirm(const Template& t, const cv::Mat& frame_image,
                                             const HomographyEstimate& estimate,
                                             absl::Span<const Correspondence> correspondences,
                                             bool include_inlier_pairs,
                                             std::vector<RejectedCandidate>* rejected) const {
  Detection detection;
  detection.template_id = t.id;
  detection.template_version = t.version;
  detection.homography = estimate.homography;
  bool verified = false;
  if (options_.refinement.enabled && !frame_image.empty()) {
    absl::StatusOr<Refinement> refined = RefineHomography(
        t.pyramid, t.outline, frame_image, estimate.homography, options_.refinement);
    if (refined.ok() && refined->visible_fraction < kPartialView) {
      if (InlierSpread(correspondences, estimate.inliers, t.outline) < kMinInlierSpread) {
        refined = absl::NotFoundError(absl::StrCat(
            "the inliers span less than ", kMinInlierSpread, " of the face, too little to "
            "predict the ", 1.0 - refined->visible_fraction, " of it not seen"));
      } else if (InlierAgreement(correspondences, estimate.inliers, refined->homography,
                                 options_.ransac.inlier_threshold_px) < kMinInlierAgreement) {
        refined = absl::NotFoundError(absl::StrCat(
            "the model aligned on the part seen keeps less than ", kMinInlierAgreement,
            " of the inliers it was fitted from"));
      }
    }
    if (refined.ok()) {
      detection.homography = refined->homography;
      detection.visible_fraction = refined->visible_fraction;
      verified = true;
    } else if (options_.refinement.drop_unverified &&
               (options_.unverified_min_inliers == 0 ||
                static_cast<int>(estimate.inliers.size()) < options_.unverified_min_inliers)) {
      if (rejected != nullptr) {
        const int inliers = static_cast<int>(estimate.inliers.size());
        rejected->push_back(Rejected(t, RejectionStage::kVerification, refined.status().message(),
                                     estimate.homography,
                                     std::max(inliers, CountInside(correspondences, MapPoints(
                                                           estimate.homography, t.outline))),
                                     inliers, frame_image.size()));
      }
      return std::nullopt;
    }
  }
  detection.outline = MapPoints(detection.homography, t.outline);
  detection.center = PolygonCentroid(detection.outline);
  if (!verified && !frame_image.empty()) {
    detection.visible_fraction = InFrameFraction(detection.outline, frame_image.size());
  }
  detection.inliers = static_cast<int>(estimate.inliers.size());
  detection.matches = std::max(CountInside(correspondences, detection.outline), detection.inliers);
  detection.score = Score(detection.inliers, detection.matches);
  if (include_inlier_pairs) {
    for (int i : estimate.inliers) {
      detection.inlier_pairs.emplace_back(correspondences[i].template_pt,
                                          correspondences[i].frame_pt);
    }
  }
  return detection;
}

}  // namespace iamri
