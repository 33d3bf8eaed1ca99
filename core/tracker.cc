#include "core/tracker.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"
#include "core/extractor.h"
#include "core/module_pose.h"
#include "core/outline.h"
#include "core/photometric_refinement.h"
#include "core/pose.h"
#include "core/robust_homography.h"
#include "core/second_look.h"
#include "core/status_macros.h"
#include "core/timing.h"

namespace iamri {
namespace {

// Lucas-Kanade stops after this many iterations or this change (pixels) per level (10: as
// accurate as 30 on bench/tracking.cc's sequence, where points converge in a few).
constexpr int kFlowIterations = 10;
constexpr double kFlowEpsilon = 0.01;
// RANSAC of the frame-to-frame homography: iterations and confidence.
constexpr int kFlowRansacIterations = 500;
constexpr double kFlowRansacConfidence = 0.995;

// `h` scaled to h33 = 1 (unchanged when h33 is 0).
cv::Matx33d Normalized(const cv::Matx33d& h) {
  return std::abs(h(2, 2)) > 0.0 ? h * (1.0 / h(2, 2)) : h;
}

// The constant-velocity prediction at `frame_number` of the template corners under the
// homographies of `history` (least-squares line per corner coordinate over the frame numbers),
// as a homography; the newest homography when the fit fails or there is one entry.
cv::Matx33d PredictHomography(const std::deque<std::pair<int64_t, cv::Matx33d>>& history,
                              cv::Size template_size, int64_t frame_number) {
  const cv::Matx33d& newest = history.back().second;
  if (history.size() < 2) return newest;
  const std::vector<cv::Point2d> corners = RectangleOutline(template_size);
  const double n = static_cast<double>(history.size());
  double mean_t = 0.0;
  for (const auto& [t, h] : history) mean_t += static_cast<double>(t) / n;
  double var_t = 0.0;
  for (const auto& [t, h] : history) var_t += (t - mean_t) * (t - mean_t);
  if (!(var_t > 0.0)) return newest;
  std::vector<cv::Point2d> predicted(corners.size());
  std::vector<cv::Point2d> mean(corners.size());
  std::vector<cv::Point2d> slope(corners.size());
  for (const auto& [t, h] : history) {
    const std::vector<cv::Point2d> mapped = MapPoints(h, corners);
    for (size_t c = 0; c < corners.size(); ++c) {
      mean[c] += mapped[c] * (1.0 / n);
      slope[c] += mapped[c] * ((t - mean_t) / var_t);
    }
  }
  for (size_t c = 0; c < corners.size(); ++c) {
    predicted[c] = mean[c] + slope[c] * (static_cast<double>(frame_number) - mean_t);
  }
  cv::Matx33d h;
  if (!FitHomography(corners, predicted, &h)) return newest;
  return h;
}

// Points worth following on the module `outline` (frame pixels) of `gray`.
std::vector<cv::Point2f> ChoosePoints(const cv::Mat& gray, absl::Span<const cv::Point2d> outline,
                                      const TrackerOptions& options) {
  std::vector<cv::Point> polygon;
  for (const cv::Point2d& p : outline) polygon.emplace_back(cvRound(p.x), cvRound(p.y));
  const cv::Rect box = cv::boundingRect(polygon) & cv::Rect(cv::Point(0, 0), gray.size());
  std::vector<cv::Point2f> points;
  if (box.width < 2 * options.flow_border_px + 2 || box.height < 2 * options.flow_border_px + 2) {
    return points;
  }
  cv::Mat mask = cv::Mat::zeros(box.size(), CV_8U);
  for (cv::Point& p : polygon) p -= box.tl();
  cv::fillConvexPoly(mask, polygon, cv::Scalar(255));
  if (options.flow_border_px > 0) {
    const int side = 2 * options.flow_border_px + 1;
    cv::erode(mask, mask, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(side, side)));
  }
  cv::goodFeaturesToTrack(gray(box), points, options.flow_points, options.flow_quality,
                          options.flow_min_distance_px, mask);
  for (cv::Point2f& p : points)
    p += cv::Point2f(static_cast<float>(box.x), static_cast<float>(box.y));
  return points;
}

// The position of the template with id `id` in `templates`, or -1.
int TemplatePosition(absl::Span<const Template* const> templates, const std::string& id) {
  for (size_t i = 0; i < templates.size(); ++i) {
    if (templates[i]->id == id) return static_cast<int>(i);
  }
  return -1;
}

}  // namespace

absl::Status TrackerOptions::Validate() const {
  if (full_frame_every < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("full_frame_every must be >= 1, got ", full_frame_every));
  }
  if (motion_history < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("motion_history must be >= 1, got ", motion_history));
  }
  if (flow_points < 4 || flow_min_inliers < 4 || flow_min_inliers > flow_points) {
    return absl::InvalidArgumentError(absl::StrCat(
        "flow_points and flow_min_inliers must be >= 4 and flow_min_inliers <= flow_points, got ",
        flow_points, " and ", flow_min_inliers));
  }
  if (!(flow_quality > 0.0 && flow_quality < 1.0) || !(flow_min_distance_px >= 0.0) ||
      flow_border_px < 0) {
    return absl::InvalidArgumentError(
        "flow_quality must be in (0, 1), flow_min_distance_px and flow_border_px >= 0");
  }
  if (flow_window_px < 5 || flow_window_px % 2 == 0 || flow_levels < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("flow_window_px must be odd and >= 5, flow_levels >= 0, got ", flow_window_px,
                     " and ", flow_levels));
  }
  if (!(flow_max_backward_error_px > 0.0) || !(flow_ransac_threshold_px > 0.0)) {
    return absl::InvalidArgumentError(
        "flow_max_backward_error_px and flow_ransac_threshold_px must be > 0");
  }
  if (!(flow_min_inlier_fraction >= 0.0 && flow_min_inlier_fraction <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("flow_min_inlier_fraction must be in [0, 1], got ", flow_min_inlier_fraction));
  }
  if (!(association_fraction > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("association_fraction must be > 0, got ", association_fraction));
  }
  if (max_lost_frames < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_lost_frames must be >= 0, got ", max_lost_frames));
  }
  if (verify_iterations < 1 || verify_coarse_levels < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("verify_iterations must be >= 1 and verify_coarse_levels >= 0, got ",
                     verify_iterations, " and ", verify_coarse_levels));
  }
  if (lost_full_frame_every < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("lost_full_frame_every must be >= 1, got ", lost_full_frame_every));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<Tracker>> Tracker::Create(const Identifier* identifier,
                                                         const TrackerOptions& options) {
  if (identifier == nullptr) return absl::InvalidArgumentError("tracker: null identifier");
  IAMRI_RETURN_IF_ERROR(options.Validate());
  return std::unique_ptr<Tracker>(new Tracker(identifier, options));
}

namespace {

// What a whole frame is identified with in a stream: the faces of the modules are tracked as
// templates (with the inlier pairs their module poses are fitted to), and their detections
// become module detections once the frame's are all known.
IdentifyOptions FacesOnly(const IdentifyOptions& identify_options) {
  IdentifyOptions faces = identify_options;
  if (!faces.modules.empty()) {
    faces.include_inlier_pairs = faces.include_inlier_pairs || faces.camera.has_value();
    faces.modules.clear();
  }
  return faces;
}

}  // namespace

absl::StatusOr<TrackedFrame> Tracker::Track(const cv::Mat& frame,
                                            absl::Span<const Template* const> templates,
                                            const IdentifyOptions& identify_options) {
  for (const Template* t : templates) {
    if (t == nullptr) return absl::InvalidArgumentError("track: null template");
  }
  const IdentifyOptions faces = FacesOnly(identify_options);
  absl::MutexLock lock(&mu_);
  return Run(frame, templates, identify_options,
             [&] { return identifier_->Identify(frame, templates, faces); });
}

absl::StatusOr<TrackedFrame> Tracker::Track(const cv::Mat& frame, const TemplateIndex& index,
                                            const IdentifyOptions& identify_options) {
  std::vector<const Template*> templates;
  templates.reserve(index.templates().size());
  for (const auto& t : index.templates()) templates.push_back(t.get());
  const IdentifyOptions faces = FacesOnly(identify_options);
  absl::MutexLock lock(&mu_);
  return Run(frame, templates, identify_options,
             [&] { return identifier_->Identify(frame, index, faces); });
}

void Tracker::Skip(int frames) {
  absl::MutexLock lock(&mu_);
  frame_number_ += std::max(0, frames);
}

absl::Status Tracker::IdentifyDeferred(absl::Span<const Template* const> templates,
                                       const IdentifyOptions& identify_options) {
  for (const Template* t : templates) {
    if (t == nullptr) return absl::InvalidArgumentError("track: null template");
  }
  return RunDeferred(FacesOnly(identify_options),
                     [&](const cv::Mat& gray, const IdentifyOptions& options) {
                       return identifier_->Identify(gray, templates, options);
                     });
}

absl::Status Tracker::IdentifyDeferred(const TemplateIndex& index,
                                       const IdentifyOptions& identify_options) {
  return RunDeferred(FacesOnly(identify_options),
                     [&](const cv::Mat& gray, const IdentifyOptions& options) {
                       return identifier_->Identify(gray, index, options);
                     });
}

void Tracker::CancelDeferred() {
  absl::MutexLock lock(&mu_);
  if (!identifying_) deferred_pending_ = false;
}

absl::Status Tracker::RunDeferred(const IdentifyOptions& identify_options,
                                  const FrameDetection& detect) {
  GivenFrame identified;
  {
    absl::MutexLock lock(&mu_);
    if (!deferred_pending_ || identifying_ || newest_.gray.empty()) {
      return absl::FailedPreconditionError("track: no whole frame is deferred");
    }
    identified = newest_;
    identifying_ = true;
    later_frames_.clear();
  }
  IdentifyOptions options = identify_options;
  if (identified.lens) options.camera = identified.lens->canvas_camera();
  absl::StatusOr<IdentifyResult> result = detect(identified.gray, options);
  if (!result.ok()) {
    absl::MutexLock lock(&mu_);
    EndDeferral();
    return result.status();
  }
  Adoption adoption;
  adoption.identified = identified.given;
  adoption.followed_to = identified.given;
  adoption.frame_size = identified.gray.size();
  for (const Detection& d : result->detections) {
    adoption.placed.push_back({d.homography, d.outline, identified});
  }
  adoption.detected = std::move(result->detections);
  // Followed through the frames given meanwhile without the lock, again while more come (this
  // may run on a low-priority thread: Track must not wait for it).
  for (int round = 0; round < kCatchUpRounds; ++round) {
    std::vector<GivenFrame> later;
    {
      absl::MutexLock lock(&mu_);
      later.assign(later_frames_.begin(), later_frames_.end());
    }
    if (later.empty() || later.back().given <= adoption.followed_to) break;
    FollowAdoption(later, &adoption);
  }
  absl::MutexLock lock(&mu_);
  adoption_ = std::move(adoption);
  return absl::OkStatus();
}

void Tracker::FollowAdoption(absl::Span<const GivenFrame> later, Adoption* adoption) const {
  // A detection the flow lost on the way stays where it was lost.
  for (Placed& at : adoption->placed) {
    if (at.frame.given == adoption->followed_to) at = CatchUp(at, later);
  }
  adoption->followed_to = later.back().given;
}

void Tracker::FinishAdoption() {
  Adoption adoption = std::move(*adoption_);
  adoption_.reset();
  if (!later_frames_.empty() && later_frames_.back().given > adoption.followed_to) {
    const std::vector<GivenFrame> rest(later_frames_.begin(), later_frames_.end());
    FollowAdoption(rest, &adoption);
  }
  if (adoption.frame_size == frame_size_) {
    Adopt(adoption.detected, adoption.placed, adoption.identified);
  }
  EndDeferral();
}

void Tracker::EndDeferral() {
  deferred_pending_ = false;
  identifying_ = false;
  later_frames_.clear();
}

absl::StatusOr<TrackedFrame> Tracker::Run(const cv::Mat& frame,
                                          absl::Span<const Template* const> templates,
                                          const IdentifyOptions& identify_options,
                                          const FullDetection& detect) {
  const Clock::time_point begin = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(const cv::Mat raw, ToGray8(frame));
  // With a lens the stream is followed on its rectified image (core/lens.h), and the answer
  // reported in the frame at the end.
  std::shared_ptr<const Lens> lens;
  if (identify_options.camera) {
    IAMRI_ASSIGN_OR_RETURN(lens, identifier_->LensFor(*identify_options.camera, raw.size()));
  }
  IAMRI_ASSIGN_OR_RETURN(const cv::Mat gray,
                         internal::GuardOpenCv("tracking", [&]() -> absl::StatusOr<cv::Mat> {
                           return lens ? lens->Rectify(raw) : raw;
                         }));
  ++frame_number_;
  ++given_frames_;
  ++frames_since_full_;
  if (adoption_) FinishAdoption();
  PrepareTracks(templates, gray.size());
  if (options_.local_search == LocalSearch::kOpticalFlow) {
    IAMRI_ASSIGN_OR_RETURN(pyramid_, internal::GuardOpenCv("tracking", [&] {
      return absl::StatusOr<std::shared_ptr<const std::vector<cv::Mat>>>(FlowPyramid(gray));
    }));
  }
  TrackedFrame answer;
  std::vector<Detection> found;
  const bool periodic = !options_.defer_full_frames &&
                        (tracks_.empty() || frames_since_full_ >= options_.full_frame_every);
  bool identify_whole = periodic;
  if (!periodic) {
    IAMRI_ASSIGN_OR_RETURN(const FollowOutcome followed,
                           FollowTracks(templates, gray, identify_options.should_continue, &found));
    const bool due = FullFrameDue(followed);
    if (!options_.defer_full_frames) {
      identify_whole = due;
    } else {
      // The caller may reuse its frame's pixels; the tracker keeps its own.
      answer.full_frame_deferred =
          KeepForDeferral(gray.data == frame.data ? gray.clone() : gray, lens, due);
    }
  }
  double tracking_ms = MillisecondsSince(begin);
  if (identify_whole) {
    IAMRI_ASSIGN_OR_RETURN(IdentifyResult detected, detect());
    const Clock::time_point after = Clock::now();
    if (lens) {
      for (Detection& d : detected.detections) {
        lens->ToCanvas(templates[TemplatePosition(templates, d.template_id)]->outline, &d);
      }
    }
    answer.full_detection = true;
    frames_since_full_ = 0;
    answer.result.timings = detected.timings;
    answer.result.frame_features = detected.frame_features;
    answer.result.identified_templates = detected.identified_templates;
    Associate(std::move(detected.detections), &found);
    // Tracks the whole frame did not find may still be followed (a small or partly hidden
    // module the frame's features miss).
    if (periodic) {
      IAMRI_RETURN_IF_ERROR(
          FollowTracks(templates, gray, identify_options.should_continue, &found).status());
    }
    tracking_ms += MillisecondsSince(after);
  }
  for (const Detection& d : found) {
    Update(d, gray);
  }
  IAMRI_RETURN_IF_ERROR(FinishDetections(templates, identify_options, lens.get(), &found));
  std::stable_sort(found.begin(), found.end(), [&](const Detection& a, const Detection& b) {
    const int pa = TemplatePosition(templates, a.template_id);
    const int pb = TemplatePosition(templates, b.template_id);
    return pa != pb ? pa < pb : a.score > b.score;
  });
  answer.result.detections = std::move(found);
  if (!identify_options.modules.empty()) {
    const Clock::time_point modules_begin = Clock::now();
    // Fitted where the tracks are followed: on the rectified image with a lens.
    IdentifyOptions on_canvas = identify_options;
    if (lens) on_canvas.camera = lens->canvas_camera();
    IAMRI_RETURN_IF_ERROR(FinishModules(gray, templates, on_canvas, &answer.result));
    tracking_ms += MillisecondsSince(modules_begin);
  }
  if (lens) {
    IAMRI_RETURN_IF_ERROR(internal::GuardOpenCv("tracking", [&]() -> absl::Status {
      const auto to_frame = [&](Detection& d) {
        lens->ToFrame(templates[TemplatePosition(templates, d.template_id)]->outline, &d);
      };
      for (Detection& d : answer.result.detections) to_frame(d);
      for (ModuleDetection& m : answer.result.modules) {
        for (Detection& d : m.face_detections) to_frame(d);
      }
      return absl::OkStatus();
    }));
  }
  answer.result.timings.tracking_ms = tracking_ms;
  answer.result.timings.total_ms = MillisecondsSince(begin);
  return answer;
}

absl::Status Tracker::FinishDetections(absl::Span<const Template* const> templates,
                                       const IdentifyOptions& identify_options, const Lens* lens,
                                       std::vector<Detection>* found) const {
  if (identify_options.camera) {
    IAMRI_ASSIGN_OR_RETURN(
        const PoseEstimator poses,
        PoseEstimator::Create(identifier_->options().pose,
                              lens != nullptr ? lens->canvas_camera() : *identify_options.camera));
    std::vector<Detection> tracked;
    for (Detection& d : *found) {
      if (d.tracked) tracked.push_back(std::move(d));
    }
    // Module poses are fitted to the faces' inliers (FinishModules clears them).
    poses.AddPoses(templates,
                   identify_options.include_inlier_pairs || !identify_options.modules.empty(),
                   &tracked);
    size_t next = 0;
    for (Detection& d : *found) {
      if (d.tracked) d = std::move(tracked[next++]);
    }
  } else if (!identify_options.include_inlier_pairs) {
    for (Detection& d : *found) d.inlier_pairs.clear();
  }
  return absl::OkStatus();
}

namespace {

// `branch` (newest rotation first) continued one frame at its last angular velocity.
cv::Matx33d PredictRotation(const std::vector<cv::Matx33d>& branch) {
  if (branch.size() < 2) return branch.front();
  return branch[0] * branch[1].t() * branch[0];
}

// `branch` with `rotation` as its newest.
void Extend(const cv::Matx33d& rotation, std::vector<cv::Matx33d>* branch) {
  branch->insert(branch->begin(), rotation);
  if (branch->size() > 2) branch->pop_back();
}

}  // namespace

absl::Status Tracker::FinishModules(const cv::Mat& gray,
                                    absl::Span<const Template* const> templates,
                                    const IdentifyOptions& identify_options,
                                    IdentifyResult* result) {
  const IdentifierOptions& options = identifier_->options();
  std::vector<ModulePrediction> predictions;
  for (const ModuleTrack& t : module_tracks_) {
    if (t.chosen.empty()) continue;
    predictions.push_back({t.module_id, {PredictRotation(t.chosen), t.translation_mm}});
    if (RotationAngleDeg(t.chosen.front(), t.alternative.front()) >
        options.pose.same_solution_deg) {
      predictions.push_back({t.module_id, {PredictRotation(t.alternative), t.translation_mm}});
    }
  }
  std::vector<std::optional<Pose>> others;
  IAMRI_RETURN_IF_ERROR(AddModules(identify_options, options.module_pose, options.pose,
                                   options.max_instances, gray, options.refinement, templates,
                                   result, &others, std::move(predictions)));
  const double threshold = 2.0 * std::log(options.pose.ambiguity_ratio);
  std::vector<bool> continued(module_tracks_.size(), false);
  for (size_t i = 0; i < result->modules.size(); ++i) {
    ModuleDetection& m = result->modules[i];
    const int track = ModuleTrackOf(m, continued);
    continued.resize(module_tracks_.size(), false);
    ModuleTrack& t = module_tracks_[track];
    continued[track] = true;
    t.last_given = given_frames_;
    t.face_tracks.clear();
    for (const Detection& d : m.face_detections) {
      if (d.track_id > 0) t.face_tracks.push_back(d.track_id);
    }
    m.track_id = t.id;
    if (m.module_pose) {
      Settle(threshold, options.pose.same_solution_deg, others[i], &t, &*m.module_pose);
    }
  }
  // Module tracks unseen for longer than a face track may stay lost are forgotten.
  std::vector<ModuleTrack> kept;
  for (ModuleTrack& t : module_tracks_) {
    if (given_frames_ - t.last_given <= options_.max_lost_frames + 1) kept.push_back(std::move(t));
  }
  module_tracks_ = std::move(kept);
  if (!identify_options.include_inlier_pairs) ClearInlierPairs(result);
  return absl::OkStatus();
}

int Tracker::ModuleTrackOf(const ModuleDetection& m, const std::vector<bool>& continued) {
  for (size_t i = 0; i < module_tracks_.size(); ++i) {
    const ModuleTrack& t = module_tracks_[i];
    if (continued[i] || t.module_id != m.module_id) continue;
    for (const Detection& d : m.face_detections) {
      if (d.track_id > 0 && std::find(t.face_tracks.begin(), t.face_tracks.end(), d.track_id) !=
                                t.face_tracks.end()) {
        return static_cast<int>(i);
      }
    }
  }
  ModuleTrack t;
  t.id = next_track_id_++;
  t.module_id = m.module_id;
  module_tracks_.push_back(std::move(t));
  return static_cast<int>(module_tracks_.size()) - 1;
}


void Tracker::Settle(double threshold, double same_solution_deg, const std::optional<Pose>& other,
                     ModuleTrack* track, Pose* pose) {
  track->translation_mm = pose->translation_mm;
  const double cap = kMaxModuleEvidence * threshold;
  if (!other) {
    // Every start joined in one pose (a face seen straight on, or a tilt the image shows):
    // nothing ambiguous in this frame, which counts as a frame at the single-frame rule's
    // bound; both branches pass through it.
    Extend(pose->rotation, &track->chosen);
    Extend(pose->rotation, &track->alternative);
    track->evidence = std::min(track->evidence + threshold, cap);
    pose->ambiguous = track->evidence < threshold;
    return;
  }
  // This frame's evidence for `pose` over `other`: the log of the ratio of their mean squared
  // errors (the single-frame rule's ratio, squared).
  const double evidence = 2.0 * std::log(std::max(other->reprojection_px, 1e-9) /
                                         std::max(pose->reprojection_px, 1e-9));
  bool on_chosen = true;
  if (track->chosen.empty()) {
    track->evidence = 0.0;
  } else {
    // Which branch this frame's pose continues: the one whose prediction is nearer.
    const cv::Matx33d chosen = PredictRotation(track->chosen);
    const cv::Matx33d alternative = PredictRotation(track->alternative);
    if (RotationAngleDeg(chosen, alternative) <= same_solution_deg) {
      // Both branches pass through one pose: the chosen one continues in the solution nearer
      // to it.
      on_chosen =
          RotationAngleDeg(pose->rotation, chosen) <= RotationAngleDeg(other->rotation, chosen);
    } else {
      on_chosen = RotationAngleDeg(pose->rotation, chosen) +
                      RotationAngleDeg(other->rotation, alternative) <=
                  RotationAngleDeg(pose->rotation, alternative) +
                      RotationAngleDeg(other->rotation, chosen);
    }
  }
  track->evidence += on_chosen ? evidence : -evidence;
  Extend(on_chosen ? pose->rotation : other->rotation, &track->chosen);
  Extend(on_chosen ? other->rotation : pose->rotation, &track->alternative);
  track->evidence = std::clamp(track->evidence, -cap, cap);
  if (track->evidence < 0.0) {
    // The history prefers the other branch.
    track->evidence = -track->evidence;
    std::swap(track->chosen, track->alternative);
    on_chosen = !on_chosen;
  }
  if (!on_chosen) {
    *pose = *other;
    track->translation_mm = pose->translation_mm;
  }
  pose->ambiguous = track->evidence < threshold;
}

bool Tracker::KeepForDeferral(const cv::Mat& gray, std::shared_ptr<const Lens> lens, bool due) {
  newest_ = {frame_number_, given_frames_, gray, pyramid_, std::move(lens)};
  if (identifying_) {
    // Only the newest keeps its pyramid (CatchUp builds the others' again, mostly on the
    // thread of IdentifyDeferred): a pyramid with its derivatives takes 7 times the frame's
    // bytes, and keeping each one would make every frame of a deferral fault in fresh memory.
    if (!later_frames_.empty()) later_frames_.back().pyramid = nullptr;
    later_frames_.push_back(newest_);
    if (static_cast<int>(later_frames_.size()) > options_.max_lost_frames + 1) {
      // Every other frame goes (the newest stays): the same memory then spans twice as many
      // frames, followed in steps of two.
      std::deque<GivenFrame> kept;
      for (size_t i = later_frames_.size() % 2 == 0 ? 1 : 0; i < later_frames_.size(); i += 2) {
        kept.push_back(std::move(later_frames_[i]));
      }
      later_frames_ = std::move(kept);
    }
  }
  if (!due || deferred_pending_) return false;
  deferred_pending_ = true;
  frames_since_full_ = 0;
  return true;
}

void Tracker::PrepareTracks(absl::Span<const Template* const> templates, cv::Size frame_size) {
  if (frame_size != frame_size_) {
    tracks_.clear();
    frame_size_ = frame_size;
  }
  const cv::Rect2d view(0.0, 0.0, frame_size.width, frame_size.height);
  std::vector<TrackState> kept;
  for (TrackState& track : tracks_) {
    const int position = TemplatePosition(templates, track.template_id);
    if (position < 0 || given_frames_ - track.last_given > options_.max_lost_frames + 1) {
      continue;
    }
    const Template& t = *templates[position];
    track.predicted = PredictHomography(track.history, t.image_size, frame_number_);
    track.predicted_outline = MapPoints(track.predicted, t.outline);
    if (!view.contains(PolygonCentroid(track.predicted_outline))) continue;  // It left the view.
    track.found = false;
    kept.push_back(std::move(track));
  }
  tracks_ = std::move(kept);
}

absl::StatusOr<Tracker::FollowOutcome> Tracker::FollowTracks(
    absl::Span<const Template* const> templates, const cv::Mat& gray,
    const ContinueCheck& should_continue, std::vector<Detection>* found) {
  FollowOutcome outcome;
  for (TrackState& track : tracks_) {
    if (track.found) continue;
    IAMRI_RETURN_IF_ERROR(AskToContinue(should_continue));
    const Template& t = *templates[TemplatePosition(templates, track.template_id)];
    IAMRI_ASSIGN_OR_RETURN(std::optional<Detection> detection, Follow(track, t, gray));
    if (!detection) {
      outcome.some_failed = true;
      outcome.just_lost = outcome.just_lost || track.last_given == given_frames_ - 1;
      continue;
    }
    track.found = true;
    detection->track_id = track.id;
    detection->tracked = true;
    found->push_back(std::move(*detection));
  }
  return outcome;
}

absl::StatusOr<std::optional<Detection>> Tracker::Follow(TrackState& track, const Template& t,
                                                         const cv::Mat& gray) const {
  // Without the template's pyramid (no photometric refinement) only the region search can
  // verify what it finds.
  if (options_.local_search == LocalSearch::kOpticalFlow && !t.pyramid.levels.empty()) {
    return internal::GuardOpenCv("tracking", [&]() -> absl::StatusOr<std::optional<Detection>> {
      return FollowByFlow(track, t, gray);
    });
  }
  const CandidateRegion region = RegionAround(PolygonCentroid(track.predicted_outline),
                                              PolygonDiameter(track.predicted_outline), gray.size(),
                                              identifier_->options().second_look);
  if (region.region.area() == 0) return std::nullopt;
  return identifier_->IdentifyInRegion(t, gray, region, /*include_inlier_pairs=*/true);
}

std::optional<Tracker::FlowStep> Tracker::FlowBetween(const std::vector<cv::Mat>& from_pyramid,
                                                      const std::vector<cv::Mat>& to_pyramid,
                                                      const std::vector<cv::Point2f>& points,
                                                      const cv::Matx33d& guess) const {
  if (static_cast<int>(points.size()) < options_.flow_min_inliers) return std::nullopt;
  std::vector<cv::Point2f> guessed;
  cv::perspectiveTransform(points, guessed, cv::Matx33f(guess));
  const cv::Size window(options_.flow_window_px, options_.flow_window_px);
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, kFlowIterations,
                                  kFlowEpsilon);
  std::vector<cv::Point2f> forward = guessed;
  std::vector<uchar> forward_ok;
  std::vector<float> error;
  cv::calcOpticalFlowPyrLK(from_pyramid, to_pyramid, points, forward, forward_ok, error, window,
                           options_.flow_levels, criteria, cv::OPTFLOW_USE_INITIAL_FLOW);
  std::vector<cv::Point2f> backward = points;
  std::vector<uchar> backward_ok;
  cv::calcOpticalFlowPyrLK(to_pyramid, from_pyramid, forward, backward, backward_ok, error, window,
                           options_.flow_levels, criteria, cv::OPTFLOW_USE_INITIAL_FLOW);
  FlowStep step;
  for (size_t i = 0; i < points.size(); ++i) {
    if (forward_ok[i] && backward_ok[i] &&
        cv::norm(backward[i] - points[i]) <= options_.flow_max_backward_error_px) {
      step.from.push_back(points[i]);
      step.to.push_back(forward[i]);
    }
  }
  if (static_cast<int>(step.from.size()) < options_.flow_min_inliers) return std::nullopt;
  const cv::Mat fitted =
      cv::findHomography(step.from, step.to, cv::RANSAC, options_.flow_ransac_threshold_px,
                         step.inlier, kFlowRansacIterations, kFlowRansacConfidence);
  step.inliers = static_cast<int>(std::count(step.inlier.begin(), step.inlier.end(), 1));
  if (fitted.empty() || step.inliers < options_.flow_min_inliers ||
      step.inliers < options_.flow_min_inlier_fraction * static_cast<double>(step.from.size())) {
    return std::nullopt;
  }
  step.motion = cv::Matx33d(fitted);
  return step;
}

std::optional<Detection> Tracker::FollowByFlow(TrackState& track, const Template& t,
                                               const cv::Mat& gray) const {
  // The points were chosen on the frame the track was last verified on.
  if (track.pyramid == nullptr) return std::nullopt;
  const cv::Matx33d& last = track.history.back().second;
  const std::optional<FlowStep> step =
      FlowBetween(*track.pyramid, *pyramid_, track.points, track.predicted * last.inv());
  if (!step) return std::nullopt;
  const std::vector<cv::Point2f>& from = step->from;
  const std::vector<cv::Point2f>& to = step->to;
  const std::vector<uchar>& inlier = step->inlier;
  const int inliers = step->inliers;
  const cv::Matx33d followed = Normalized(step->motion * last);
  const RobustHomographyOptions& ransac = identifier_->options().ransac;
  if (!IsPlausibleHomography(followed, t.outline, ransac.min_area_px2, ransac.max_side_scale)) {
    return std::nullopt;
  }
  // The verification: the template's own pixels must agree with this frame's.
  RefinementOptions verify = identifier_->options().refinement;
  verify.max_iterations = options_.verify_iterations;
  verify.coarse_levels = options_.verify_coarse_levels;
  absl::StatusOr<Refinement> refined =
      RefineHomography(t.pyramid, t.outline, gray, followed, verify, &track.refinement);
  if (!refined.ok()) return std::nullopt;
  Detection detection;
  detection.template_id = t.id;
  detection.homography = refined->homography;
  detection.outline = MapPoints(detection.homography, t.outline);
  detection.center = PolygonCentroid(detection.outline);
  detection.visible_fraction = refined->visible_fraction;
  detection.matches = static_cast<int>(from.size());
  detection.inliers = inliers;
  detection.score = identifier_->Score(inliers, detection.matches);
  const cv::Matx33d to_template = detection.homography.inv();
  for (size_t i = 0; i < to.size(); ++i) {
    if (inlier[i] != 1) continue;
    const std::vector<cv::Point2d> back = MapPoints(to_template, {cv::Point2d(to[i].x, to[i].y)});
    detection.inlier_pairs.emplace_back(cv::Point2f(back[0]), to[i]);
  }
  return detection;
}

bool Tracker::FullFrameDue(const FollowOutcome& followed) const {
  return tracks_.empty() || frames_since_full_ >= options_.full_frame_every || followed.just_lost ||
         (followed.some_failed && frames_since_full_ >= options_.lost_full_frame_every);
}

int Tracker::AssociatedTrack(const Detection& d) const {
  int best = -1;
  double best_distance = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < tracks_.size(); ++i) {
    const TrackState& track = tracks_[i];
    if (track.found || track.template_id != d.template_id || track.last_outline.empty()) {
      continue;
    }
    const double to_predicted = track.predicted_outline.empty()
                                    ? std::numeric_limits<double>::infinity()
                                    : cv::norm(d.center - PolygonCentroid(track.predicted_outline));
    const double distance =
        std::min(to_predicted, cv::norm(d.center - PolygonCentroid(track.last_outline)));
    const double radius = options_.association_fraction * PolygonDiameter(track.last_outline);
    if (distance <= radius && distance < best_distance) {
      best = static_cast<int>(i);
      best_distance = distance;
    }
  }
  return best;
}

void Tracker::Associate(std::vector<Detection> detected, std::vector<Detection>* found) {
  const size_t followed = found->size();
  for (Detection& d : detected) {
    bool repeated = false;
    for (size_t i = 0; i < followed; ++i) {
      repeated = repeated || ((*found)[i].template_id == d.template_id &&
                              ConvexContains((*found)[i].outline, d.center));
    }
    if (repeated) continue;
    int best = AssociatedTrack(d);
    if (best < 0) best = StartTrack(d.template_id);
    tracks_[best].found = true;
    d.track_id = tracks_[best].id;
    d.tracked = false;
    found->push_back(std::move(d));
  }
}

std::shared_ptr<const std::vector<cv::Mat>> Tracker::FlowPyramid(const cv::Mat& gray) const {
  auto pyramid = std::make_shared<std::vector<cv::Mat>>();
  cv::buildOpticalFlowPyramid(gray, *pyramid,
                              cv::Size(options_.flow_window_px, options_.flow_window_px),
                              options_.flow_levels);
  return pyramid;
}

Tracker::Placed Tracker::CatchUp(Placed at, absl::Span<const GivenFrame> later) const {
  if (at.frame.pyramid == nullptr) return at;
  std::vector<cv::Point2f> points = ChoosePoints(at.frame.gray, at.outline, options_);
  cv::Matx33d last_motion = cv::Matx33d::eye();
  for (GivenFrame next : later) {
    // Frames thinned out of later_frames_ make longer steps.
    if (next.given <= at.frame.given) continue;
    const std::optional<FlowStep> step =
        internal::GuardOpenCv("tracking", [&]() -> absl::StatusOr<std::optional<FlowStep>> {
          if (next.pyramid == nullptr) next.pyramid = FlowPyramid(next.gray);
          return FlowBetween(*at.frame.pyramid, *next.pyramid, points, last_motion);
        }).value_or(std::nullopt);
    if (!step) break;
    last_motion = step->motion;
    at.homography = Normalized(step->motion * at.homography);
    at.outline = MapPoints(step->motion, at.outline);
    at.frame = next;
    points.clear();
    for (size_t i = 0; i < step->to.size(); ++i) {
      if (step->inlier[i] == 1) points.push_back(step->to[i]);
    }
  }
  return at;
}

int Tracker::StartTrack(const std::string& template_id) {
  TrackState started;
  started.id = next_track_id_++;
  started.template_id = template_id;
  tracks_.push_back(std::move(started));
  return static_cast<int>(tracks_.size()) - 1;
}

void Tracker::Adopt(const std::vector<Detection>& detected, const std::vector<Placed>& placed,
                    int64_t identified) {
  for (TrackState& track : tracks_) track.found = false;
  for (size_t i = 0; i < detected.size(); ++i) {
    const Placed& at = placed[i];
    // Met with the tracks where the module is now.
    Detection d = detected[i];
    d.outline = at.outline;
    d.center = PolygonCentroid(at.outline);
    int associated = AssociatedTrack(d);
    if (associated >= 0 && tracks_[associated].last_given >= identified) {
      tracks_[associated].found = true;  // Verified on that frame or a newer one.
      continue;
    }
    if (associated < 0) associated = StartTrack(d.template_id);
    TrackState& track = tracks_[associated];
    track.found = true;
    // A lost track's older motion stays only when it is older than this frame.
    if (!track.history.empty() && track.history.back().first >= at.frame.frame_number) {
      track.history.clear();
    }
    Record(&track, at.homography, at.outline, at.frame.gray, at.frame.pyramid,
           at.frame.frame_number, at.frame.given);
  }
}

void Tracker::Update(const Detection& detection, const cv::Mat& gray) {
  for (TrackState& track : tracks_) {
    if (track.id != detection.track_id) continue;
    Record(&track, detection.homography, detection.outline, gray, pyramid_, frame_number_,
           given_frames_);
  }
}

void Tracker::Record(TrackState* track, const cv::Matx33d& homography,
                     std::vector<cv::Point2d> outline, const cv::Mat& gray,
                     std::shared_ptr<const std::vector<cv::Mat>> pyramid, int64_t frame_number,
                     int64_t given) {
  track->history.emplace_back(frame_number, homography);
  while (static_cast<int>(track->history.size()) > options_.motion_history) {
    track->history.pop_front();
  }
  track->last_given = given;
  if (options_.local_search == LocalSearch::kOpticalFlow) {
    track->points = ChoosePoints(gray, outline, options_);
    track->pyramid = std::move(pyramid);
  }
  track->last_outline = std::move(outline);
}

}  // namespace iamri
